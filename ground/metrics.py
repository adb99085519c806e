"""The metrics of one flight: constraint violations, tracking errors, the moment-priority check, CA iterations
per level, the final-state check and the estimation errors.

Float32 tolerance. The tlog's commands are float32 (ACTUATOR_OUTPUT_STATUS) and the plant's commands went
through float32 normalised controls (HIL_ACTUATOR_CONTROLS), so a value exactly on a bound can read up to one
float32 rounding beyond it and a difference up to two. A violation is counted only beyond
``float32_tolerance`` = 2 max(ulp32(max(|u_min|, |u_max|)), eps32 (u_max - u_min) / 2) + 1e-9 per actuator:
about 9.5e-7 N for a 5.7 N thrust and 2.7e-7 rad for a -30..100 deg tilt, five orders of magnitude below one
step's rate allowance (0.04 N, 5.2e-3 rad).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ground.acm import FinalTarget
from plumbing.vehicle import VehicleFile
from ground.faults import ACTUATOR_FAILED_BIT0
from ground.flightlog import CHANNELS, Channels, ESTIMATION_STATES, FlightLog
from plumbing.control_period import CONTROL_PERIOD_S
from ground.truthlog import TruthLog, truth_on_steps


EPS32 = float(np.finfo(np.float32).eps)
AT_BOUND_TOL = 1e-9              # docs/architecture.md §3: "at a bound" within 1e-9
ATTAINABLE_MARGIN_NM = 1e-6      # the moment demand must lie this far inside the attainable range
ESTIMATION_UNITS = {"x": "m", "h": "m", "u": "m/s", "w": "m/s", "theta": "rad", "q": "rad/s"}
#: Two-sided 95 % bounds of chi-square with 6 degrees of freedom.
NEES_BOUNDS = (1.24, 14.45)


# ---------------------------------------------------------------------------------------------- metrics
def float32_tolerance(u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """Per-actuator tolerance for counting violations in float32-carried commands (module docstring)."""
    u_min = np.asarray(u_min, dtype=float)
    u_max = np.asarray(u_max, dtype=float)
    magnitude = np.maximum(np.abs(u_min), np.abs(u_max)).astype(np.float32)
    ulp = np.spacing(magnitude).astype(float)
    return 2.0 * np.maximum(ulp, EPS32 * (u_max - u_min) / 2.0) + AT_BOUND_TOL


@dataclass(frozen=True)
class Violations:
    """Constraint violations of one actuator-value sequence."""

    position: int                 # samples x actuators beyond a position limit (+ tolerance)
    rate: int                     # consecutive-sample pairs x actuators beyond rate dt (+ tolerance)
    max_position_excess: float    # largest excess beyond a position limit (SI; 0 if none)
    max_rate_excess: float        # largest excess beyond the rate allowance (SI; 0 if none)
    per_actuator_position: tuple[int, ...]
    per_actuator_rate: tuple[int, ...]

    @property
    def total(self) -> int:
        """position + rate."""
        return self.position + self.rate


def count_violations(
    values: np.ndarray,
    step: np.ndarray,
    u_min: np.ndarray,
    u_max: np.ndarray,
    rate_limit: np.ndarray,
    tolerance: np.ndarray,
    *,
    dt_s: float = CONTROL_PERIOD_S,
    exclude: np.ndarray | None = None,
) -> Violations:
    """Count position and rate violations of a (K, m) sequence sampled at integer control steps ``step``.

    The rate allowance between two samples g steps apart is rate_limit dt g. ``exclude`` (K, m) bool masks
    samples that are not held to the limits (failed actuators); a pair is skipped when either end is excluded.
    NaN samples are skipped.
    """
    values = np.asarray(values, dtype=float)
    step = np.asarray(step)
    if values.ndim != 2 or values.shape[0] != step.shape[0]:
        raise ValueError(f"values must be (K, m) with K = len(step) (got {values.shape}, {step.shape})")
    m = values.shape[1]
    for label, array in (("u_min", u_min), ("u_max", u_max), ("rate_limit", rate_limit), ("tolerance", tolerance)):
        if np.shape(array) != (m,):
            raise ValueError(f"{label} must have shape ({m},) (got {np.shape(array)})")
    mask = np.isfinite(values)
    if exclude is not None:
        mask &= ~np.asarray(exclude, dtype=bool)
    below = np.where(mask, (u_min - tolerance) - values, -np.inf)
    above = np.where(mask, values - (u_max + tolerance), -np.inf)
    pos_excess = np.maximum(below, above)
    pos_viol = pos_excess > 0.0
    if values.shape[0] >= 2:
        gap = np.diff(step).astype(float)[:, None]
        allowance = rate_limit[None, :] * dt_s * gap + tolerance[None, :]
        pair_ok = mask[1:] & mask[:-1] & (gap > 0)
        rate_excess = np.where(pair_ok, np.abs(np.diff(values, axis=0)) - allowance, -np.inf)
    else:
        rate_excess = np.full((0, m), -np.inf)
    rate_viol = rate_excess > 0.0
    # The excess is reported beyond the limit itself (the tolerance added back).
    return Violations(
        position=int(pos_viol.sum()),
        rate=int(rate_viol.sum()),
        max_position_excess=float(np.max(pos_excess[pos_viol] + np.broadcast_to(tolerance, pos_excess.shape)[pos_viol]))
        if pos_viol.any() else 0.0,
        max_rate_excess=float(np.max(rate_excess[rate_viol] + np.broadcast_to(tolerance, rate_excess.shape)[rate_viol]))
        if rate_viol.any() else 0.0,
        per_actuator_position=tuple(int(v) for v in pos_viol.sum(axis=0)),
        per_actuator_rate=tuple(int(v) for v in rate_viol.sum(axis=0)),
    )


@dataclass(frozen=True)
class TrackingError:
    """RMS and peak of reference - actual over the samples where both exist (SI)."""

    channel: str
    rms: float
    peak: float
    samples: int


def tracking_errors(reference: Channels, actual: Channels) -> tuple[TrackingError, ...]:
    """Tracking error per channel (CHANNELS order); NaN statistics for a channel with no samples."""
    out = []
    for channel in CHANNELS:
        error = np.asarray(reference[channel], dtype=float) - np.asarray(actual[channel], dtype=float)
        error = error[np.isfinite(error)]
        if error.size == 0:
            out.append(TrackingError(channel, math.nan, math.nan, 0))
        else:
            out.append(TrackingError(channel, float(np.sqrt(np.mean(error**2))), float(np.max(np.abs(error))),
                                     int(error.size)))
    return tuple(out)


def moment_range(u_prev: np.ndarray, vehicle: VehicleFile, dt_s: float = CONTROL_PERIOD_S) -> tuple[float, float]:
    """Range of the pitch moment M = sum x_i T_i sin(Gamma_i) (architecture §0) reachable in one step from ``u_prev``.

    Each thruster's box is its position limits intersected with u_prev +- rate dt. M is separable over
    thrusters and, per thruster, linear in T for fixed Gamma, so its extremes lie at T in {T_lo, T_hi} and Gamma
    at a box corner or at +-90 deg when inside the box.
    """
    n = vehicle.n_thrusters
    lo = np.maximum(vehicle.u_min, u_prev - vehicle.rate_limit * dt_s)
    hi = np.minimum(vehicle.u_max, u_prev + vehicle.rate_limit * dt_s)
    m_lo = 0.0
    m_hi = 0.0
    for i in range(n):
        t_candidates = (lo[i], hi[i])
        g_lo, g_hi = lo[n + i], hi[n + i]
        g_candidates = [g_lo, g_hi] + [g for g in (math.pi / 2, -math.pi / 2) if g_lo < g < g_hi]
        values = [vehicle.position_x_m[i] * t * math.sin(g) for t in t_candidates for g in g_candidates]
        m_lo += min(values)
        m_hi += max(values)
    return m_lo, m_hi


@dataclass(frozen=True)
class MomentPriority:
    """|M_c - M_achieved| while the allocator is saturated (a working-set bound active)."""

    saturated_samples: int
    attainable_samples: int                 # saturated and the moment demand alone was attainable
    max_error_attainable_nm: float          # over the attainable ones (NaN if none)
    max_error_saturated_nm: float           # over every saturated sample (NaN if none)
    rms_error_attainable_nm: float
    max_fz_error_saturated_n: float
    max_fx_error_saturated_n: float


def moment_priority(flight: FlightLog, vehicle: VehicleFile) -> MomentPriority:
    """The pitch-moment priority check of the task (docs/architecture.md §3: Wv = diag(1, 2, 10), moment first).

    A sample counts when it is saturated (CA_WSET != 0), both TAU_C and TAU_A are present, the previous step's
    command is present (its rate box) and no actuator is declared failed (FAULTS bits 16+). It is "attainable"
    when M_c lies inside the one-step moment range from the previous command (:func:`moment_range`) by
    ATTAINABLE_MARGIN_NM.
    """
    saturated = (flight.ca_wset > 0) & np.all(np.isfinite(flight.tau_c), axis=1) & np.all(
        np.isfinite(flight.tau_a), axis=1)
    failed = (flight.faults >= 0) & ((flight.faults >> ACTUATOR_FAILED_BIT0) != 0)
    consecutive = np.zeros_like(saturated)
    consecutive[1:] = np.diff(flight.step) == 1
    usable = saturated & consecutive & ~failed
    err = np.abs(flight.tau_c - flight.tau_a)
    attainable = np.zeros_like(usable)
    for j in np.flatnonzero(usable):
        m_lo, m_hi = moment_range(flight.u_cmd[j - 1], vehicle)
        m_c = flight.tau_c[j, 2]
        attainable[j] = (m_lo + ATTAINABLE_MARGIN_NM) <= m_c <= (m_hi - ATTAINABLE_MARGIN_NM)

    def peak(values: np.ndarray) -> float:
        return float(np.max(values)) if values.size else math.nan

    att_err = err[attainable, 2]
    return MomentPriority(
        saturated_samples=int(usable.sum()),
        attainable_samples=int(attainable.sum()),
        max_error_attainable_nm=peak(att_err),
        max_error_saturated_nm=peak(err[usable, 2]),
        rms_error_attainable_nm=float(np.sqrt(np.mean(att_err**2))) if att_err.size else math.nan,
        max_fz_error_saturated_n=peak(err[usable, 1]),
        max_fx_error_saturated_n=peak(err[usable, 0]),
    )


@dataclass(frozen=True)
class LevelIterations:
    """How strict priority spent the iteration budget: per level (in strict_order), over the samples with CA_ITERL."""

    samples: int
    max_iterations: tuple[int, ...]
    mean_iterations: tuple[float, ...]
    share: tuple[float, ...]  # each level's part of all iterations spent


def level_iterations(word: np.ndarray, levels: int = 3) -> LevelIterations | None:
    """Unpack CA_ITERL (8 bits per level, the first level lowest); None when the run sent none (weighted)."""
    word = np.asarray(word, dtype=np.int64)
    valid = word >= 0
    if not valid.any():
        return None
    counts = np.stack([(word[valid] >> (8 * level)) & 0xFF for level in range(levels)], axis=1)
    total = float(counts.sum())
    return LevelIterations(
        samples=int(valid.sum()),
        max_iterations=tuple(int(c) for c in counts.max(axis=0)),
        mean_iterations=tuple(float(c) for c in counts.mean(axis=0)),
        share=tuple(float(c) / total if total else 0.0 for c in counts.sum(axis=0)),
    )


@dataclass(frozen=True)
class FinalCheck:
    """One final target checked at the last sample."""

    channel: str
    target: float
    actual: float
    tolerance: float

    @property
    def ok(self) -> bool:
        """|actual - target| <= tolerance."""
        return bool(abs(self.actual - self.target) <= self.tolerance)


def final_checks(targets: Sequence[FinalTarget], channels: Channels) -> tuple[FinalCheck, ...]:
    """Check each target against the channel's last finite value."""
    out = []
    for target in targets:
        values = np.asarray(channels[target.channel], dtype=float)
        finite = values[np.isfinite(values)]
        actual = float(finite[-1]) if finite.size else math.nan
        out.append(FinalCheck(target.channel, target.value, actual, target.tolerance))
    return tuple(out)


@dataclass(frozen=True)
class EstimationSummary:
    """Estimate - truth per state (SI), the NEES check and the innovations rejected."""

    samples: int
    rms: dict[str, float]
    peak: dict[str, float]
    nees_inside_fraction: float
    nees_median: float
    innovations_rejected: int

    def to_json(self) -> dict:
        """JSON-ready (units in the key names)."""
        return {"samples": self.samples,
                "rms_si": {k: _finite_or_none(v) for k, v in self.rms.items()},
                "peak_si": {k: _finite_or_none(v) for k, v in self.peak.items()},
                "units": dict(ESTIMATION_UNITS),
                "nees_bounds": list(NEES_BOUNDS),
                "nees_inside_fraction": _finite_or_none(self.nees_inside_fraction),
                "nees_median": _finite_or_none(self.nees_median),
                "innovations_rejected": self.innovations_rejected}


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def estimation_errors(flight: FlightLog, truth: TruthLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Estimate - truth (K, 6) over :data:`ESTIMATION_STATES`, the NEES (K,) and which steps have both."""
    assert flight.estimate is not None
    state, found = truth_on_steps(truth, flight.step)
    u, w, q, theta, x, z = (state[:, i] for i in range(6))
    truth6 = np.column_stack([x, -z, u, w, theta, q])
    error = flight.estimate.value - truth6
    error[:, 4] = (error[:, 4] + math.pi) % (2.0 * math.pi) - math.pi
    ok = found & np.all(np.isfinite(error), axis=1) & np.all(np.isfinite(flight.estimate.covariance), axis=(1, 2))
    nees = np.full(flight.step.size, np.nan)
    for j in np.flatnonzero(ok):
        try:
            nees[j] = float(error[j] @ np.linalg.solve(flight.estimate.covariance[j], error[j]))
        except np.linalg.LinAlgError:
            ok[j] = False
    return error, nees, ok


def estimation_summary(flight: FlightLog, truth: TruthLog) -> EstimationSummary | None:
    """:class:`EstimationSummary` of a run flown on the estimator (None when the tlog has no estimate)."""
    if flight.estimate is None:
        return None
    error, nees, ok = estimation_errors(flight, truth)
    if not ok.any():
        return None
    e = error[ok]
    rms = {name: float(np.sqrt(np.mean(e[:, i] ** 2))) for i, name in enumerate(ESTIMATION_STATES)}
    peak = {name: float(np.max(np.abs(e[:, i]))) for i, name in enumerate(ESTIMATION_STATES)}
    n = nees[ok]
    inside = float(np.mean((n >= NEES_BOUNDS[0]) & (n <= NEES_BOUNDS[1])))
    rejected = flight.estimate.rejected[flight.estimate.rejected >= 0]
    return EstimationSummary(samples=int(ok.sum()), rms=rms, peak=peak, nees_inside_fraction=inside,
                             nees_median=float(np.median(n)), innovations_rejected=int(rejected.max()) if rejected.size else 0)
