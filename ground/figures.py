"""PNG figures in the manner of the paper's Figs. 13-20 (matplotlib, Agg backend).

For one run or several on shared axes (``vtol-sim compare``):

- ``<prefix>states.png``: commanded (dashed) and actual states x, h, vx, vz (inertial NED), theta, q (Figs. 13, 17);
- ``<prefix>errors.png``: state errors, reference - actual (Figs. 14, 18);
- ``<prefix>effectors.png``: actuator commands (solid, tlog) and actual positions (dotted, truth log) with their
  position limits (Figs. 15, 19); ``<prefix>virtual.png``: virtual controls demanded (TAU_C) and achieved (TAU_A);
- ``<prefix>limits.png``: control-limitation status per actuator, W_i = -1 (lower bound), 0, +1 (upper bound),
  rate-bound samples marked, and the CA iterations (Figs. 16, 20);
- ``<prefix>estimation.png`` (only for runs flown on the FCS's estimator, with a truth log): truth, estimate and
  its 3-sigma band for x, h, u, w, theta, q.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ground.acm import VehicleLimits
from ground.analysis import (
    CHANNEL_SCALE,
    CHANNEL_UNITS,
    CHANNELS,
    ESTIMATION_STATES,
    ESTIMATION_UNITS,
    FlightLog,
    TruthLog,
    truth_channels,
    truth_on_steps,
    working_set_status,
)

if TYPE_CHECKING:
    import matplotlib.pyplot as plt

DPI = 110
COLOURS = {"pinv": "tab:gray", "ca1": "tab:blue", "ca2": "tab:green", "ca3": "tab:red"}
FALLBACK_COLOURS = ("tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
CHANNEL_TITLES = {"x": "x", "h": "altitude h", "vx": "v_x (NED)", "vz": "v_z (NED, down)", "theta": "pitch theta",
                  "q": "pitch rate q"}


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend, imported when the first figure is drawn (not with this module:
    ``vtol-sim run --no-figures`` and the campaign runs never pay its ~1 s import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot

    return pyplot


@dataclass(frozen=True, eq=False)
class RunData:
    """One run to draw: a label (the allocator), its telemetry and, when recorded, its truth log."""

    label: str
    flight: FlightLog
    truth: TruthLog | None


def _colour(label: str, index: int) -> str:
    return COLOURS[label] if label in COLOURS else FALLBACK_COLOURS[index % len(FALLBACK_COLOURS)]


def write_figures(runs: Sequence[RunData], vehicle: VehicleLimits, out_dir: str | Path, *, title: str,
                  prefix: str = "") -> list[Path]:
    """Draw every figure for ``runs`` (one or several on shared axes) into ``out_dir``; return the paths."""
    if not runs:
        raise ValueError("no runs to draw")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [
        _states(runs, out_dir / f"{prefix}states.png", title),
        _errors(runs, out_dir / f"{prefix}errors.png", title),
        _effectors(runs, vehicle, out_dir / f"{prefix}effectors.png", title),
        _virtual(runs, out_dir / f"{prefix}virtual.png", title),
        _limits(runs, vehicle, out_dir / f"{prefix}limits.png", title),
    ]
    estimated = [run for run in runs if run.flight.estimate is not None and run.truth is not None]
    if estimated:
        paths.append(_estimation(estimated, out_dir / f"{prefix}estimation.png", title))
    return paths


def _finish(fig: plt.Figure, legend_ax: plt.Axes, bottom_axes: Sequence[plt.Axes], suptitle: str, path: Path) -> Path:
    """The common end of every figure: a legend, time labels on the bottom row, the title, then save."""
    legend_ax.legend(fontsize=7, loc="best")
    for ax in bottom_axes:
        ax.set_xlabel("time [s]")
    fig.suptitle(suptitle)
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _pyplot().close(fig)
    return path


def _states(runs: Sequence[RunData], path: Path, title: str) -> Path:
    fig, axes = _pyplot().subplots(3, 2, figsize=(11, 8.5), sharex=True)
    for ax, channel in zip(axes.flat, CHANNELS):
        scale = CHANNEL_SCALE[channel]
        for i, run in enumerate(runs):
            colour = _colour(run.label, i)
            ref = run.flight.reference[channel]
            if np.any(np.isfinite(ref)):
                ax.plot(run.flight.t_s, ref * scale, "--", color=colour, lw=1.0, alpha=0.8,
                        label=f"{run.label} commanded")
            if run.truth is not None:
                ax.plot(run.truth.time_s, truth_channels(run.truth)[channel] * scale, "-", color=colour, lw=1.2,
                        label=f"{run.label} actual")
            else:
                ax.plot(run.flight.t_s, run.flight.actual[channel] * scale, "-", color=colour, lw=1.2,
                        label=f"{run.label} actual")
        ax.set_ylabel(f"{CHANNEL_TITLES[channel]} [{CHANNEL_UNITS[channel]}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - states (commanded dashed, actual solid)", path)


def _errors(runs: Sequence[RunData], path: Path, title: str) -> Path:
    fig, axes = _pyplot().subplots(3, 2, figsize=(11, 8.5), sharex=True)
    for ax, channel in zip(axes.flat, CHANNELS):
        scale = CHANNEL_SCALE[channel]
        for i, run in enumerate(runs):
            error = (run.flight.reference[channel] - run.flight.actual[channel]) * scale
            ax.plot(run.flight.t_s, error, color=_colour(run.label, i), lw=1.0, label=run.label)
        ax.set_ylabel(f"e_{channel} [{CHANNEL_UNITS[channel]}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - state errors (reference - actual)", path)


def _effectors(runs: Sequence[RunData], vehicle: VehicleLimits, path: Path, title: str) -> Path:
    n = vehicle.n_thrusters
    fig, axes = _pyplot().subplots(2, n, figsize=(max(5.5 * n, 11), 7), sharex=True, squeeze=False)
    names = vehicle.actuator_names
    for j in range(2 * n):
        ax = axes[j // n, j % n]
        scale = 1.0 if j < n else 180.0 / math.pi
        unit = "N" if j < n else "deg"
        for i, run in enumerate(runs):
            colour = _colour(run.label, i)
            ax.plot(run.flight.t_s, run.flight.u_cmd[:, j] * scale, "-", color=colour, lw=1.1,
                    label=f"{run.label} command")
            if run.truth is not None:
                ax.plot(run.truth.time_s, run.truth.actuator_position[:, j] * scale, ":", color=colour, lw=1.1,
                        label=f"{run.label} actual")
        for bound in (vehicle.u_min[j], vehicle.u_max[j]):
            ax.axhline(bound * scale, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{names[j]} [{unit}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - effector commands (solid), actual (dotted), position limits (black dashed)", path)


def _virtual(runs: Sequence[RunData], path: Path, title: str) -> Path:
    fig, axes = _pyplot().subplots(3, 1, figsize=(10, 8), sharex=True)
    labels = ("F_X [N]", "F_Z [N]", "M [N m]")
    for k, ax in enumerate(axes):
        for i, run in enumerate(runs):
            colour = _colour(run.label, i)
            ax.plot(run.flight.t_s, run.flight.tau_c[:, k], "--", color=colour, lw=1.0, label=f"{run.label} demanded")
            ax.plot(run.flight.t_s, run.flight.tau_a[:, k], "-", color=colour, lw=1.0, label=f"{run.label} achieved")
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0], [axes[-1]], f"{title} - virtual controls: demanded tau_c (dashed), achieved tau_a (solid)",
                   path)


def _limits(runs: Sequence[RunData], vehicle: VehicleLimits, path: Path, title: str) -> Path:
    m = 2 * vehicle.n_thrusters
    fig, axes = _pyplot().subplots(m + 1, 1, figsize=(10, 1.4 * (m + 1) + 1.5), sharex=True)
    names = vehicle.actuator_names
    offsets = np.linspace(-0.12, 0.12, len(runs)) if len(runs) > 1 else np.zeros(1)
    for i, run in enumerate(runs):
        colour = _colour(run.label, i)
        status, rate = working_set_status(run.flight.ca_wset, run.flight.ca_wrate, m)
        for j in range(m):
            ax = axes[j]
            ax.step(run.flight.t_s, status[:, j] + offsets[i], where="post", color=colour, lw=1.0, label=run.label)
            marked = rate[:, j]
            if marked.any():
                ax.plot(run.flight.t_s[marked], status[marked, j] + offsets[i], "x", color=colour, ms=3)
        iters = np.where(run.flight.ca_iter >= 0, run.flight.ca_iter, np.nan)
        axes[m].step(run.flight.t_s, iters, where="post", color=colour, lw=1.0, label=run.label)
    for j in range(m):
        axes[j].set_ylim(-1.4, 1.4)
        axes[j].set_yticks([-1, 0, 1])
        axes[j].set_ylabel(f"W {names[j]}", fontsize=8)
        axes[j].grid(True, alpha=0.3)
    axes[m].set_ylabel("CA_iter")
    axes[m].grid(True, alpha=0.3)
    axes[m].set_xlabel("time [s]")
    axes[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{title} - control limitation status (+1 upper, -1 lower bound; x = rate bound) and CA iterations")
    return _save(fig, path)


def _estimation(runs: Sequence[RunData], path: Path, title: str) -> Path:
    """Truth (solid black), estimate (coloured) and the estimate's 3-sigma band, per estimated state."""
    fig, axes = _pyplot().subplots(3, 2, figsize=(11, 8.5), sharex=True)
    for k, (ax, name) in enumerate(zip(axes.flat, ESTIMATION_STATES)):
        scale = 180.0 / math.pi if name in ("theta", "q") else 1.0
        unit = {"rad": "deg", "rad/s": "deg/s"}.get(ESTIMATION_UNITS[name], ESTIMATION_UNITS[name])
        for i, run in enumerate(runs):
            assert run.flight.estimate is not None and run.truth is not None
            colour = _colour(run.label, i)
            state, _ = truth_on_steps(run.truth, run.flight.step)
            u, w, q, theta, x, z = (state[:, j] for j in range(6))
            truth = (x, -z, u, w, theta, q)[k]
            value = run.flight.estimate.value[:, k]
            sigma = np.sqrt(np.maximum(run.flight.estimate.covariance[:, k, k], 0.0))
            t = run.flight.t_s
            ax.fill_between(t, (value - 3 * sigma) * scale, (value + 3 * sigma) * scale, color=colour, alpha=0.2,
                            lw=0, label=f"{run.label} 3 sigma")
            ax.plot(t, value * scale, "-", color=colour, lw=1.0, label=f"{run.label} estimate")
            ax.plot(t, truth * scale, "-", color="black", lw=0.8, alpha=0.8, label="truth" if i == 0 else None)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
    return _finish(fig, axes[0, 0], axes[-1], f"{title} - estimation: truth, estimate and its 3-sigma band", path)
