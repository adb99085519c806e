"""PNG figures in the manner of the paper's Figs. 13-20 (matplotlib, Agg backend).

For one run or several on shared axes (``vtol-sim compare``):

- ``<prefix>states.png``: commanded (dashed) and actual states x, h, vx, vz (inertial NED), theta, q (Figs. 13, 17);
- ``<prefix>errors.png``: state errors, reference - actual (Figs. 14, 18);
- ``<prefix>effectors.png``: actuator commands (solid, tlog) and actual positions (dotted, truth log) with their
  position limits (Figs. 15, 19); ``<prefix>virtual.png``: virtual controls demanded (TAU_C) and achieved (TAU_A);
- ``<prefix>limits.png``: control-limitation status per actuator, W_i = -1 (lower bound), 0, +1 (upper bound),
  rate-bound samples marked, and the CA iterations (Figs. 16, 20);
- ``<prefix>estimation.png`` (only for runs flown on the FCS's estimator, with a truth log): truth, estimate and
  its 3-sigma band for x, h, u, w, theta, q;
- ``<prefix>attainable.png`` (one run whose FCS sent CA_SCALE): the F_Z-M slices of the one-step attainable set at
  the ACM's event times with the demand marked, and the scaling over time (:mod:`ground.attainable_figure`).

Every time axis carries the ACM's events (:func:`event_markers`): a dotted vertical line at each event time and
its label. With several runs the methods share one legend above the panels (a figure legend, so every panel
is read with it), and in the limitation-status figure each method has a lane of its own, so that one method's
chatter cannot paint over another's status.
"""

from __future__ import annotations

import contextvars
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ground.acm import (
    CUSTOM_MODES,
    FAILURE_TYPES,
    FAILURE_UNITS,
    Acm,
    FailureEvent,
    ModeEvent,
    ParamEvent,
    PitchEvent,
    PositionEvent,
    VelocityEvent,
)
from ground.attainable_figure import draw_attainable
from ground.constraints import working_set_status
from ground.figure_layout import DPI, TRANSIENT_GID, FigurePool, Margins, grid_figure, layout, put_title, save_png
from ground.flightlog import CHANNELS, CHANNEL_SCALE, CHANNEL_UNITS, ESTIMATION_STATES, FlightLog
from ground.metrics import ESTIMATION_UNITS
from ground.styles import method_style
from ground.truthlog import TruthLog, truth_channels, truth_on_steps
from plumbing.vehicle import VehicleFile

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

CHANNEL_TITLES = {"x": "x", "h": "altitude h", "vx": "v_x (NED)", "vz": "v_z (NED, down)", "theta": "pitch theta",
                  "q": "pitch rate q"}

# The fixed layout, in inches (docs/decisions/ground.md GND-8): room for y tick labels of
# up to 6 characters and the y label on the left of every column, the x tick labels and "time [s]" under the bottom
# row, a y offset text between rows. The title and the compare legend above are measured (two artists, cheap).
# A figure whose labels do not fit (checked after its draw) is laid out by matplotlib's tight_layout instead.
LEFT_IN = 1.0
RIGHT_IN = 0.2
BOTTOM_IN = 0.62
COLUMN_GAP_IN = 1.0
ROW_GAP_IN = 0.24
TITLE_GAP_IN = 0.06
TOP_GAP_IN = 0.2
"""Between the title (or the legend under it) and the top row: the top y tick label's upper half, an offset text."""


TIME_SERIES = "3x2 time series"
"""The kind of states, errors and estimation: the same grid, labels and grid lines, so they share kept figures."""

_POOL: contextvars.ContextVar[FigurePool | None] = contextvars.ContextVar("figure_pool", default=None)
"""The pool of the :func:`write_figures` call in progress (None: every figure new)."""


def _figure(nrows: int, ncols: int, figsize: tuple[float, float], *, kind: str,
            squeeze: bool = True) -> tuple[Figure, Any]:
    """:func:`grid_figure` at :data:`DPI` on the current :class:`FigurePool` (the drawing function, or
    :data:`TIME_SERIES`, as the kind)."""
    return grid_figure(nrows, ncols, figsize, kind=kind, squeeze=squeeze, pool=_POOL.get())


EVENT_COLOUR = "0.35"
Events = Sequence[tuple[float, str]]
"""(time s, label) per marker, in time order."""


def _event_label(event: object) -> str:
    if isinstance(event, PositionEvent):
        parts = [f"x {event.x_m:g} m" if event.x_m is not None else "", f"h {event.h_m:g} m" if event.h_m is not None else ""]
        return "position " + ", ".join(p for p in parts if p)
    if isinstance(event, VelocityEvent):
        return f"velocity vx {event.vx_m_per_s:g}, vz {event.vz_m_per_s:g} m/s"
    if isinstance(event, PitchEvent):
        return f"pitch {math.degrees(event.theta_rad):g} deg"
    if isinstance(event, ModeEvent):
        names = {v: k for k, v in CUSTOM_MODES.items()}
        return f"mode {names.get(event.mode, event.mode)}"
    if isinstance(event, FailureEvent):
        unit = {v: k for k, v in FAILURE_UNITS.items()}.get(event.unit, str(event.unit))
        kind = {v: k for k, v in FAILURE_TYPES.items()}.get(event.failure_type, str(event.failure_type))
        which = "all" if event.instance == 0 else str(event.instance)
        return f"{unit} {which} {'cleared' if kind == 'ok' else kind}" + (" (FCS)" if event.target == 1 else "")
    if isinstance(event, ParamEvent):
        return f"{event.name} = {event.value:g}"
    return type(event).__name__


def event_markers(acm: Acm) -> list[tuple[float, str]]:
    """The ACM's events as figure markers: one per event time, the labels of simultaneous events joined."""
    by_time: dict[float, list[str]] = {}
    for event in acm.events:
        by_time.setdefault(float(event.t_s), []).append(_event_label(event))
    return [(t, "; ".join(labels)) for t, labels in sorted(by_time.items())]


EVENT_FONT_PT = 8.0
"""The event labels' size (the tags above the top panels and the list under the title)."""
EVENT_TAG_IN = 0.2
"""Room above the top row for the event tags (an 8 pt number and its offset)."""
EVENTS_GID = TRANSIENT_GID
"""The gid of the figure text listing the events (removed when a kept figure is reset)."""


def _event_groups(events: Events, span_s: float) -> list[tuple[float, str]]:
    """Tags for the events, numbered from 1 in time order: events closer than 3 % of the time span share one tag
    ("2,3") at the first's time, so that tags never print over each other."""
    groups: list[tuple[float, list[int]]] = []
    for k, (t_s, _) in enumerate(events, start=1):
        if groups and t_s - groups[-1][0] < 0.03 * span_s:
            groups[-1][1].append(k)
        else:
            groups.append((t_s, [k]))
    return [(t_s, ",".join(str(k) for k in numbers)) for t_s, numbers in groups]


def _mark_events(axes: Sequence[Axes], events: Events) -> None:
    """A dotted line at each event time on every time axis and, above each panel of the top row (clear of every
    trace and of the limitation lanes), the event's number; the list of numbered events is under the title
    (:func:`_event_list`)."""
    for ax in axes:
        for t_s, _ in events:
            ax.axvline(t_s, color=EVENT_COLOUR, ls=":", lw=0.9, zorder=0.5)
        if events and ax.get_subplotspec().is_first_row():
            low, high = ax.get_xlim()
            for t_s, tag in _event_groups(events, abs(high - low) or 1.0):
                ax.annotate(tag, xy=(t_s, 1.0), xycoords=ax.get_xaxis_transform(), xytext=(0.0, 1.5),
                            textcoords="offset points", ha="center", va="bottom", fontsize=EVENT_FONT_PT,
                            color=EVENT_COLOUR, annotation_clip=False)


def _event_list(events: Events, width_in: float) -> str:
    """``"events: (1) 5 s: position h 1050 m; pitch 5 deg   (2) 45 s: ..."`` wrapped to the figure's width (an
event's text is broken only when it alone is longer than a line)."""
    import textwrap

    items = [f"({k}) {t_s:g} s: {label}".replace(" ", "\u00a0") for k, (t_s, label) in enumerate(events, 1)]
    per_line = max(40, int(width_in * 72.0 / (0.55 * EVENT_FONT_PT)))
    return "\n".join(line.replace("\u00a0", " ") for line in textwrap.wrap("events: " + "   ".join(items), per_line))


@dataclass(frozen=True, eq=False)
class RunData:
    """One run to draw: a label (the allocator), its telemetry and, when recorded, its truth log."""

    label: str
    flight: FlightLog
    truth: TruthLog | None


def _trace(run: RunData, several: bool) -> dict[str, Any]:
    """The colour and line style of a run's main trace: its method's line style when several runs share the axes
    (one run: solid)."""
    style = method_style(run.label)
    return {"color": style.colour, "ls": style.linestyle if several else "-"}


def write_figures(runs: Sequence[RunData], vehicle: VehicleFile, out_dir: str | Path, *, title: str,
                  prefix: str = "", events: Events = (), pool: FigurePool | None = None) -> list[Path]:
    """Draw every figure for ``runs`` (one or several on shared axes) into ``out_dir``; return the paths.

    ``events`` (:func:`event_markers` of the ACM flown) are marked on every time axis. With a ``pool``, each
    figure is drawn on a kept figure of its kind when the pool has one, and kept there after its PNG is written.
    """
    if not runs:
        raise ValueError("no runs to draw")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    token = _POOL.set(pool)
    try:
        return _write_all(runs, vehicle, out_dir, title, prefix, events)
    finally:
        _POOL.reset(token)


def _write_all(runs: Sequence[RunData], vehicle: VehicleFile, out_dir: Path, title: str, prefix: str,
               events: Events) -> list[Path]:
    paths = [
        _states(runs, out_dir / f"{prefix}states.png", title, events),
        _errors(runs, out_dir / f"{prefix}errors.png", title, events),
        _effectors(runs, vehicle, out_dir / f"{prefix}effectors.png", title, events),
        _virtual(runs, out_dir / f"{prefix}virtual.png", title, events),
        _limits(runs, vehicle, out_dir / f"{prefix}limits.png", title, events),
    ]
    estimated = [run for run in runs if run.flight.estimate is not None and run.truth is not None]
    if estimated:
        paths.append(_estimation(estimated, out_dir / f"{prefix}estimation.png", title, events))
    if len(runs) == 1 and np.isfinite(runs[0].flight.ca_scale).any():  # the FCS sent its attainable set
        paths.append(draw_attainable(runs[0].flight, vehicle, out_dir / f"{prefix}attainable.png", title, events,
                                     dpi=DPI, save=save_png))
    return paths


def _finish(fig: Figure, legend_ax: Axes, bottom_axes: Sequence[Axes], suptitle: str, path: Path,
            events: Events = (), *, n_runs: int = 1) -> Path:
    """The common end of every figure: event markers on every axis, a legend (one run: in ``legend_ax``;
    several: one figure legend above the panels, for all of them), time labels on the bottom row, the title."""
    _mark_events(fig.axes, events)
    for ax in bottom_axes:
        ax.set_xlabel("time [s]")
    width_in, height_in = fig.get_size_inches()
    top_in = put_title(fig, suptitle)
    renderer = fig.canvas.get_renderer()
    if events:
        listed = fig.text(0.5, 1.0 - (top_in + TITLE_GAP_IN) / height_in, _event_list(events, width_in), ha="center",
                          va="top", fontsize=EVENT_FONT_PT, color=EVENT_COLOUR, gid=EVENTS_GID)
        top_in += TITLE_GAP_IN + listed.get_window_extent(renderer).height / fig.dpi
    if n_runs > 1:
        handles, labels = legend_ax.get_legend_handles_labels()
        legend = fig.legend(handles, labels, loc="upper center",
                            bbox_to_anchor=(0.5, 1.0 - (top_in + TITLE_GAP_IN) / height_in),
                            ncol=min(len(labels), 4), fontsize=7, frameon=False)
        top_in += TITLE_GAP_IN + legend.get_window_extent(renderer).height / fig.dpi
    else:
        legend_ax.legend(fontsize=7, loc="best")
    layout(fig, top_in + TOP_GAP_IN + (EVENT_TAG_IN if events else 0.0), time_series_margins())
    save_png(fig, path)
    pool = _POOL.get()
    if pool is not None:
        pool.give_back(fig)
    return path


def time_series_margins() -> Margins:
    """The run figures' layout (:data:`LEFT_IN` ... :data:`TOP_GAP_IN`, read now: the tests squeeze them)."""
    return Margins(LEFT_IN, RIGHT_IN, BOTTOM_IN, COLUMN_GAP_IN, ROW_GAP_IN, TOP_GAP_IN)


def _states(runs: Sequence[RunData], path: Path, title: str, events: Events = ()) -> Path:
    fig, axes = _figure(3, 2, (11, 8.5), kind=TIME_SERIES)
    for ax, channel in zip(axes.flat, CHANNELS):
        scale = CHANNEL_SCALE[channel]
        for run in runs:
            trace = _trace(run, len(runs) > 1)
            ref = run.flight.reference[channel]
            if np.any(np.isfinite(ref)):
                ax.plot(run.flight.t_s, ref * scale, "--", color=trace["color"], lw=0.8, alpha=0.6,
                        label=f"{run.label} commanded")
            if run.truth is not None:
                ax.plot(run.truth.time_s, truth_channels(run.truth)[channel] * scale, **trace, lw=1.4,
                        label=f"{run.label} actual")
            else:
                ax.plot(run.flight.t_s, run.flight.actual[channel] * scale, **trace, lw=1.4,
                        label=f"{run.label} actual")
        ax.set_ylabel(f"{CHANNEL_TITLES[channel]} [{CHANNEL_UNITS[channel]}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - states (commanded thin dashed, actual thick"
                   + (": each method its line style)" if len(runs) > 1 else ")"), path, events,
                   n_runs=len(runs))


def _errors(runs: Sequence[RunData], path: Path, title: str, events: Events = ()) -> Path:
    fig, axes = _figure(3, 2, (11, 8.5), kind=TIME_SERIES)
    for ax, channel in zip(axes.flat, CHANNELS):
        scale = CHANNEL_SCALE[channel]
        for run in runs:
            error = (run.flight.reference[channel] - run.flight.actual[channel]) * scale
            ax.plot(run.flight.t_s, error, **_trace(run, len(runs) > 1), lw=1.2, label=run.label)
        ax.set_ylabel(f"e_{channel} [{CHANNEL_UNITS[channel]}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - state errors (reference - actual)", path, events,
                   n_runs=len(runs))


def _effectors(runs: Sequence[RunData], vehicle: VehicleFile, path: Path, title: str,
               events: Events = ()) -> Path:
    n = vehicle.n_thrusters
    fig, axes = _figure(2, n, (max(5.5 * n, 11), 7), kind="effectors", squeeze=False)
    names = vehicle.actuator_names
    for j in range(2 * n):
        ax = axes[j // n, j % n]
        scale = 1.0 if j < n else 180.0 / math.pi
        unit = "N" if j < n else "deg"
        for run in runs:
            trace = _trace(run, len(runs) > 1)
            ax.plot(run.flight.t_s, run.flight.u_cmd[:, j] * scale, **trace, lw=1.2, label=f"{run.label} command")
            if run.truth is not None:
                ax.plot(run.truth.time_s, run.truth.actuator_position[:, j] * scale, ":", color=trace["color"],
                        lw=0.8, alpha=0.7, label=f"{run.label} actual")
        for bound in (vehicle.u_min[j], vehicle.u_max[j]):
            ax.axhline(bound * scale, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{names[j]} [{unit}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1],
                   f"{title} - effector commands (thick"
                   + (", each method its line style" if len(runs) > 1 else "")
                   + "), actual (thin dotted), position limits (black dashed)", path, events,
                   n_runs=len(runs))


def _virtual(runs: Sequence[RunData], path: Path, title: str, events: Events = ()) -> Path:
    fig, axes = _figure(3, 1, (10, 8), kind="virtual")
    labels = ("F_X [N]", "F_Z [N]", "M [N m]")
    for k, ax in enumerate(axes):
        for run in runs:
            trace = _trace(run, len(runs) > 1)
            ax.plot(run.flight.t_s, run.flight.tau_c[:, k], "--", color=trace["color"], lw=0.8, alpha=0.6,
                    label=f"{run.label} demanded")
            ax.plot(run.flight.t_s, run.flight.tau_a[:, k], **trace, lw=1.2, label=f"{run.label} achieved")
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0], [axes[-1]], f"{title} - virtual controls: demanded tau_c (thin dashed), achieved tau_a (thick)",
                   path, events, n_runs=len(runs))


def _limits(runs: Sequence[RunData], vehicle: VehicleFile, path: Path, title: str,
            events: Events = ()) -> Path:
    """Limitation status W_i per actuator (+1 upper, -1 lower bound, x = rate bound) and the CA iterations.

    One run: W_i on -1..+1. Several: each method in a lane of its own (lane k centred on -k, W_i drawn at
    -k + 0.35 W_i, the lane labelled with the method), so one method's chatter never hides another's status.
    """
    m = 2 * vehicle.n_thrusters
    k_runs = len(runs)
    lane_h = 1.4 if k_runs == 1 else 0.75 + 0.55 * k_runs
    fig, axes = _figure(m + 1, 1, (10, lane_h * m + 2.5), kind="limits")
    names = vehicle.actuator_names
    amplitude = 1.0 if k_runs == 1 else 0.35
    for i, run in enumerate(runs):
        trace = _trace(run, k_runs > 1)
        colour = trace["color"]
        centre = 0.0 if k_runs == 1 else -float(i)
        status, rate = working_set_status(run.flight.ca_wset, run.flight.ca_wrate, m)
        for j in range(m):
            ax = axes[j]
            ax.step(run.flight.t_s, centre + amplitude * status[:, j], where="post", color=colour, lw=0.9,
                    label=run.label)
            marked = rate[:, j]
            if marked.any():
                ax.plot(run.flight.t_s[marked], centre + amplitude * status[marked, j], "x", color=colour, ms=3)
        iters = np.where(run.flight.ca_iter >= 0, run.flight.ca_iter, np.nan)
        axes[m].step(run.flight.t_s, iters, where="post", **trace, lw=1.2, label=run.label)
    for j in range(m):
        if k_runs == 1:
            axes[j].set_ylim(-1.4, 1.4)
            axes[j].set_yticks([-1, 0, 1])
        else:
            axes[j].set_ylim(-(k_runs - 1) - 0.6, 0.6)
            axes[j].set_yticks([-float(i) for i in range(k_runs)])
            axes[j].set_yticklabels([run.label for run in runs], fontsize=7)
            for i in range(1, k_runs):
                axes[j].axhline(-i + 0.5, color="0.8", lw=0.6)
        axes[j].set_ylabel(f"W {names[j]}", fontsize=8)
        axes[j].grid(True, axis="x", alpha=0.3)
    axes[m].set_ylabel("CA_iter")
    axes[m].grid(True, alpha=0.3)
    how = ("+1 upper, -1 lower bound" if k_runs == 1
           else "one lane per method: up = upper bound, down = lower bound, centre = free")
    return _finish(fig, axes[0], [axes[m]],
                   f"{title} - control limitation status and CA iterations\n({how}; x = rate bound)", path, events,
                   n_runs=k_runs)


def _estimation(runs: Sequence[RunData], path: Path, title: str, events: Events = ()) -> Path:
    """Truth (solid black), estimate (coloured) and the estimate's 3-sigma band, per estimated state."""
    fig, axes = _figure(3, 2, (11, 8.5), kind=TIME_SERIES)
    for k, (ax, name) in enumerate(zip(axes.flat, ESTIMATION_STATES)):
        scale = 180.0 / math.pi if name in ("theta", "q") else 1.0
        unit = {"rad": "deg", "rad/s": "deg/s"}.get(ESTIMATION_UNITS[name], ESTIMATION_UNITS[name])
        for i, run in enumerate(runs):
            assert run.flight.estimate is not None and run.truth is not None
            trace = _trace(run, len(runs) > 1)
            colour = trace["color"]
            state, _ = truth_on_steps(run.truth, run.flight.step)
            u, w, q, theta, x, z = (state[:, j] for j in range(6))
            truth = (x, -z, u, w, theta, q)[k]
            value = run.flight.estimate.value[:, k]
            sigma = np.sqrt(np.maximum(run.flight.estimate.covariance[:, k, k], 0.0))
            t = run.flight.t_s
            ax.fill_between(t, (value - 3 * sigma) * scale, (value + 3 * sigma) * scale, color=colour, alpha=0.2,
                            lw=0, label=f"{run.label} 3 sigma")
            ax.plot(t, value * scale, **trace, lw=1.2, label=f"{run.label} estimate")
            ax.plot(t, truth * scale, "-", color="black", lw=0.8, alpha=0.8, label="truth" if i == 0 else None)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - estimation: truth, estimate and its 3-sigma band", path,
                   events, n_runs=len(runs))
