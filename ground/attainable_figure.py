"""``attainable.png``: the F_Z-M slice of the one-step attainable set at the ACM's event times, and the scaling over time.

At the first step at or after each event time, from the previous command ``u_prev`` (the tlog's
ACTUATOR_OUTPUT_STATUS) and the vehicle file, the set of wrenches one control step can reach through the
linearisation at ``u_prev`` is ``g(u_prev) + {B du : du in box}`` (box: the position limits intersected with one step
of the rate limits, minus ``u_prev``; ``B = dg/du``): the set the FCS judges each demand against (CA_ATTN), drawn
here from the ground's own model of the thrusters (architecture §0's sums; locked actuators are not known to the ground and
are drawn free). Its slice is taken at the F_X where the demand's ray ``g(u_prev) + s' d_tau`` leaves the set
(``s' = min(1, CA_SCALE)``; the demanded F_X itself when attainable), so the slice always holds that point: a polygon
in (F_Z, M), its support in :data:`DIRECTIONS` directions (scipy's HiGHS linear program), with the ray from
``g(u_prev)`` (+) towards the demand ``tau_c`` (x) and the achieved ``tau_a`` (o). Below, the largest
attainable scaling of the demand increment (NAMED_VALUE_FLOAT CA_SCALE, capped for the plot) over the run, 1 marked.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

import numpy as np

from ground.flightlog import FlightLog
from plumbing.control_period import CONTROL_PERIOD_S
from plumbing.vehicle import VehicleFile

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["DIRECTIONS", "SCALE_CAP", "draw_attainable", "one_step_slice"]

DIRECTIONS = 48
"""Support directions of a slice (its polygon has at most this many vertices)."""

SCALE_CAP = 5.0
"""The scaling is drawn up to this (a demand increment of zero has an infinite one)."""

MAX_PANELS = 6
"""Slices drawn at most (the first events)."""


def _wrench_and_jacobian(u: np.ndarray, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``g(u) = [sum T cos G, -sum T sin G, sum x T sin G]`` and its Jacobian over ``[T_1..T_n, G_1..G_n]``."""
    n = x_m.size
    thrust, tilt = u[:n], u[n:]
    c, s = np.cos(tilt), np.sin(tilt)
    wrench = np.array([np.sum(thrust * c), -np.sum(thrust * s), np.sum(x_m * thrust * s)])
    jacobian = np.vstack([np.concatenate([c, -thrust * s]), np.concatenate([-s, -thrust * c]),
                          np.concatenate([x_m * s, x_m * thrust * c])])
    return wrench, jacobian


def one_step_slice(u_prev: np.ndarray, vehicle: VehicleFile, f_x: float,
                   dt_s: float = CONTROL_PERIOD_S) -> np.ndarray:
    """``(k, 2)`` vertices (F_Z, M) of the one-step set's slice at ``F_X = f_x``, in angle order; empty when the slice
    is (F_X beyond the set's reach; an ``f_x`` on its F_X face, to the float32 rounding, is taken just inside)."""
    from scipy.optimize import linprog

    u_prev = np.asarray(u_prev, dtype=float)
    wrench, b = _wrench_and_jacobian(u_prev, np.asarray(vehicle.position_x_m, dtype=float))
    step = np.asarray(vehicle.rate_limit, dtype=float) * dt_s
    lower = np.maximum(np.asarray(vehicle.u_min, dtype=float) - u_prev, -step)
    upper = np.minimum(np.asarray(vehicle.u_max, dtype=float) - u_prev, step)
    lower, upper = np.minimum(lower, 0.0), np.maximum(upper, 0.0)
    bounds = list(zip(lower, upper))
    reach_lo = wrench[0] + float(np.sum(np.minimum(b[0] * lower, b[0] * upper)))
    reach_hi = wrench[0] + float(np.sum(np.maximum(b[0] * lower, b[0] * upper)))
    margin = 1e-6 * max(1.0, abs(reach_lo), abs(reach_hi))  # the float32 telemetry: an exit on the F_X face
    if not reach_lo - margin <= f_x <= reach_hi + margin:
        return np.empty((0, 2))
    f_x = min(max(f_x, reach_lo + margin), reach_hi - margin) if reach_hi - reach_lo > 2 * margin else f_x
    points = []
    for angle in np.linspace(0.0, 2.0 * math.pi, DIRECTIONS, endpoint=False):
        direction = math.cos(angle) * b[1] + math.sin(angle) * b[2]
        result = linprog(-direction, A_eq=b[:1], b_eq=[f_x - wrench[0]], bounds=bounds, method="highs")
        if result.status != 0:
            return np.empty((0, 2))
        points.append(wrench[1:] + b[1:] @ result.x)
    return np.array(points)


def _event_steps(flight: FlightLog, events: Sequence[tuple[float, str]]) -> list[tuple[int, float, str]]:
    """(index into the log, event time, label) of the first step at or after each event that has a previous step."""
    out = []
    for t_s, label in events:
        later = np.flatnonzero((flight.t_s >= t_s - 1e-9) & np.all(np.isfinite(flight.tau_c), axis=1))
        later = later[later >= 1]
        if later.size and flight.step[later[0]] - flight.step[later[0] - 1] == 1:
            out.append((int(later[0]), float(t_s), label))
    return out[:MAX_PANELS]


def draw_attainable(flight: FlightLog, vehicle: VehicleFile, path: Path, title: str,
                    events: Sequence[tuple[float, str]], *, dpi: float,
                    save: Callable[[Figure, Path], Path]) -> Path:
    """Draw ``attainable.png`` for one run (module docstring) at ``dpi``, written by ``save`` (the figures' PNG
    writer); returns ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = _event_steps(flight, events)
    columns = max(1, len(panels))
    fig = Figure(figsize=(max(10.0, 3.2 * columns), 7.5), dpi=dpi)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, columns, height_ratios=(1.4, 1.0))
    x_m = np.asarray(vehicle.position_x_m, dtype=float)
    for column, (j, t_s, label) in enumerate(panels):
        ax = fig.add_subplot(grid[0, column])
        start, _ = _wrench_and_jacobian(flight.u_cmd[j - 1], x_m)
        scale = float(flight.ca_scale[j])
        reached = min(1.0, scale) if math.isfinite(scale) else 1.0
        exit_x = start[0] + reached * (flight.tau_c[j, 0] - start[0])
        polygon = one_step_slice(flight.u_cmd[j - 1], vehicle, float(exit_x))
        if polygon.size:
            ax.fill(polygon[:, 0], polygon[:, 1], color="tab:blue", alpha=0.3, lw=0.8, ec="tab:blue",
                    label="one-step set")
        else:
            ax.text(0.5, 0.5, "no slice (a locked actuator?)", transform=ax.transAxes, ha="center", fontsize=7)
        ax.plot([start[1], flight.tau_c[j, 1]], [start[2], flight.tau_c[j, 2]], ":", color="tab:red", lw=0.8)
        ax.plot(start[1], start[2], "+", color="0.3", ms=7, label="g(u_prev)")
        ax.plot(flight.tau_c[j, 1], flight.tau_c[j, 2], "x", color="tab:red", ms=8, label="demand tau_c")
        ax.plot(flight.tau_a[j, 1], flight.tau_a[j, 2], "o", color="black", ms=4, mfc="none", label="achieved")
        attainable = flight.ca_attn[j] == 1
        ax.set_title(f"t = {flight.t_s[j]:.2f} s, s = {scale:.3g} ({'attainable' if attainable else 'not attainable'})"
                     f"\nslice F_X = {exit_x:.3f} N; {label[:36]}", fontsize=7)
        ax.set_xlabel("F_Z [N]", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.ticklabel_format(useOffset=False)
        if column == 0:
            ax.set_ylabel("M [N m]", fontsize=7)
            ax.legend(fontsize=6, loc="best")
    ax = fig.add_subplot(grid[1, :])
    scaling = np.minimum(flight.ca_scale, SCALE_CAP)
    ax.plot(flight.t_s, scaling, "-", color="tab:blue", lw=0.8, label=f"largest scaling s (capped at {SCALE_CAP:g})")
    ax.axhline(1.0, color="tab:red", ls="--", lw=0.8, label="s = 1: attainable above")
    for t_s, _ in events:
        ax.axvline(t_s, color="0.35", ls=":", lw=0.9)
    ax.set_ylim(0.0, SCALE_CAP * 1.05)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("scaling s")
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title} - one-step attainable set: F_Z-M slices at the ACM's events, and the scaling", fontsize=9)
    fig.tight_layout()
    return save(fig, path)
