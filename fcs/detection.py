"""Actuator failure detection from the plant's feedback against an onboard actuator model.

The onboard model (:class:`OnboardActuatorModel`) is the vehicle file's second-order actuator,
``x'' = omega_n^2 (u_cmd - x) - 2 zeta omega_n x'`` (paper Table 3), discretised exactly (zero-order hold) at
the 10 ms control period, followed by rate saturation (|x'| and the position change of a step limited by the
rate limit) and position saturation. It is driven by the commands the FCS sends and predicts what each
actuator reads (``ACTUATOR_OUTPUT_STATUS``) one period later; the residual is ``measured - predicted``.

Because the FCS's commands already respect the position limits and move by at most rate * dt per period,
the actuators' saturations hardly ever act, and the 10 ms model then equals the plant's 1 ms one exactly
(both discretise the same linear system under the same held command). The residual of a healthy actuator is
therefore tiny in lockstep (numbers in ``tests/fcs/test_detection.py`` and docs/decisions/fcs-loop.md FCS-8); thresholds sit
well above it and above the one-period timing slack of real-time mode.

What is declared (each within 0.3 s of becoming visible; :class:`DetectionSettings` holds the numbers):

OFF (thrusts only)
    The thrust reads ~0 (<= 2 % of its range above its minimum) while the prediction is clearly above
    (>= 10 % of the range), for 3 samples. Reconfiguration: thrust locked at its minimum (0 N), that fan's
    tilt locked where it is (its column is zero anyway).
STUCK
    The reading does not move (|change per sample| below a few 1e-4 of the range) while the residual exceeds
    5 % of the thrust range or 1.5 deg of tilt, for 3 samples: the prediction moves away from a reading that
    stays put. Reconfiguration: the actuator locked at its measured position, the lock following the
    measurement when it changes.
SLOW (flag only)
    The reading moves towards the prediction but the residual exceeds 1.5 times the STUCK threshold for
    5 samples. The allocator is not reconfigured; the flag clears after the residual has stayed below the
    STUCK threshold for 1 s.

What can and cannot be seen (limits):

- A failure is only visible when the commands move the actuator: a tilt stuck at the position it is commanded
  to hold looks healthy until a manoeuvre moves the command (the prediction must leave the reading by the
  STUCK threshold: ~0.1 s at full rate, longer when the command moves slowly).
- A WRONG failure (effectiveness changed, the feedback unaware) is invisible here by definition: the reading is
  nominal. Only the flight-control loops see its effect.
- Recovery of an OFF fan or of a STUCK actuator cannot be seen while the actuator is locked where it reads
  (a healthy fan commanded 0 N reads 0 N). So the detector *probes*: every 2 s the lock of a detected failure
  moves by a small known amount for 0.4 s (an OFF fan's thrust to 3 % of its range, a STUCK actuator by
  3 % of the thrust range or 2 deg towards the middle of its range). Only the command moves: the allocator's
  model keeps the actuator where it reads (:meth:`ActuatorFailureDetector.model_locks`), so probing a dead
  actuator disturbs nothing; only a recovered one gives that small force for up to 0.4 s. If the reading follows
  the probe by half its size, the failure is cleared and the actuator unlocked.
- Failures declared by the ground (MAV_CMD_INJECT_FAILURE with param6 = 1) are latched: no probing, no
  automatic clearing; the ground clears them (FAILURE_TYPE_OK). The ground can also clear a detected failure;
  if it persists, detection declares it again.
- While disarmed the plant ignores the commands (thrust 0, tilts hold): detection is suspended and the model is
  re-seeded from the readings, so nothing is declared on the ground.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass
from operator import attrgetter
from typing import Protocol

import numpy as np
import scipy.linalg

from fcs import detection_kernel

__all__ = [
    "ActuatorStatus",
    "DetectionEvent",
    "DetectionSettings",
    "FailureDetector",
    "OnboardActuatorModel",
    "VehicleLimits",
    "discretise_second_order_zoh",
]

LOGGER = logging.getLogger(__name__)


class ActuatorStatus(enum.IntEnum):
    """Declared state of one actuator (values are MAVLink FAILURE_TYPE codes)."""

    HEALTHY = 0
    OFF = 1
    STUCK = 2
    SLOW = 5


class VehicleLimits(Protocol):
    """What detection needs from the vehicle (``fcs.config.VehicleConfig``)."""

    @property
    def n_thrusters(self) -> int: ...

    u_min: np.ndarray
    u_max: np.ndarray
    rate_limit: np.ndarray
    omega_n_rad_per_s: np.ndarray
    zeta: np.ndarray


def discretise_second_order_zoh(omega_n_rad_per_s: float, zeta: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``x'' = omega^2 (u - x) - 2 zeta omega x'`` (Table 3 dynamics).

    Returns
    -------
    (A_d, B_d)
        (2, 2) and (2,) with ``[x, x']_{k+1} = A_d [x, x']_k + B_d u_k``.
    """
    if not (omega_n_rad_per_s > 0.0 and zeta > 0.0 and dt_s > 0.0):
        raise ValueError(f"omega_n, zeta and dt must be > 0 (got {omega_n_rad_per_s}, {zeta}, {dt_s})")
    w = float(omega_n_rad_per_s)
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0] = -w * w
    m[1, 1] = -2.0 * zeta * w
    m[1, 2] = w * w
    e = scipy.linalg.expm(m * dt_s)
    return e[:2, :2].copy(), e[:2, 2].copy()


class OnboardActuatorModel:
    """All 2n actuators' second-order model at the control period, with rate and position saturation.

    Parameters
    ----------
    vehicle
        Limits and dynamics (arrays ordered as u).
    dt_s
        Control period (s).
    """

    def __init__(self, vehicle: VehicleLimits, dt_s: float) -> None:
        m = 2 * vehicle.n_thrusters
        self._m = m
        self._u_min = np.asarray(vehicle.u_min, dtype=float).copy()
        self._u_max = np.asarray(vehicle.u_max, dtype=float).copy()
        self._rate = np.asarray(vehicle.rate_limit, dtype=float).copy()
        self._dt_s = float(dt_s)
        a = np.empty((m, 2, 2))
        b = np.empty((m, 2))
        for j in range(m):
            a[j], b[j] = discretise_second_order_zoh(
                float(vehicle.omega_n_rad_per_s[j]), float(vehicle.zeta[j]), self._dt_s
            )
        rate, move = self._rate, self._rate * self._dt_s
        self._coefficients = np.ascontiguousarray(np.stack([  # fcs/detection_kernel.py's layout
            a[:, 0, 0], a[:, 0, 1], a[:, 1, 0], a[:, 1, 1], b[:, 0], b[:, 1], rate, -rate, move, -move,
            self._u_min, self._u_max]))
        self._coefficient_values = self._coefficients.tolist()  # the interpreted path's form, made once
        self._state = np.zeros((2, m))  # predicted position, predicted rate
        self._state[0] = np.clip(np.zeros(m), self._u_min, self._u_max)
        self._command = np.zeros(m)  # the step's command, copied here: one array type for the kernel

    position = property(lambda model: model._state[0].copy(), doc="(2n,) predicted positions (a copy).")
    velocity = property(lambda model: model._state[1].copy(), doc="(2n,) predicted rates (a copy).")

    def state_array(self) -> np.ndarray:
        """The (2, 2n) predicted positions and rates (the model's own array: read, do not change)."""
        return self._state

    def seed(self, position: np.ndarray, velocity: np.ndarray | None = None, mask: np.ndarray | None = None) -> None:
        """Set the model state (all actuators, or those in ``mask``) from readings."""
        pos = np.clip(np.asarray(position, dtype=float), self._u_min, self._u_max)
        vel = np.zeros_like(pos) if velocity is None else np.clip(np.asarray(velocity, dtype=float),
                                                                  -self._rate, self._rate)
        if mask is None:
            self._state[0] = pos
            self._state[1] = vel
        else:
            mask = np.asarray(mask, dtype=bool)
            self._state[0, mask] = pos[mask]
            self._state[1, mask] = vel[mask]

    def step(self, command: np.ndarray | list[float]) -> None:
        """Advance one control period with ``command`` held (ZOH), then the rate and position limits
        (:func:`fcs.detection_kernel.model_step`)."""
        self._command[:] = command
        detection_kernel.run_model_step(self._coefficients, self._coefficient_values, self._state, self._command)


@dataclass(frozen=True)
class DetectionSettings:
    """Detection thresholds (fractions are of each thrust's range ``thrust_max - thrust_min``)."""

    off_measured_max_frac: float = 0.02
    off_predicted_min_frac: float = 0.10
    off_samples: int = 3
    stuck_residual_thrust_frac: float = 0.05
    stuck_residual_tilt_rad: float = math.radians(1.5)
    still_thrust_frac_per_sample: float = 3.0e-4
    still_tilt_rad_per_sample: float = 1.0e-4
    stuck_samples: int = 3
    slow_residual_factor: float = 1.5
    slow_samples: int = 5
    slow_clear_s: float = 1.0
    lock_follow_thrust_frac: float = 0.005
    lock_follow_tilt_rad: float = math.radians(0.2)
    probe_period_s: float = 2.0
    probe_duration_s: float = 0.4
    probe_thrust_frac: float = 0.03
    probe_tilt_rad: float = math.radians(2.0)
    recover_fraction: float = 0.5
    settle_samples: int = 3

    def __post_init__(self) -> None:
        for name in ("off_samples", "stuck_samples", "slow_samples", "settle_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        for name, value in self.__dict__.items():
            if isinstance(value, float) and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0 (got {value})")
        if self.probe_duration_s >= self.probe_period_s:
            raise ValueError("probe_duration_s must be < probe_period_s")


@dataclass(frozen=True)
class DetectionEvent:
    """A declaration or a clearing of one actuator's failure."""

    index: int
    status: ActuatorStatus
    declared: bool
    source: str  # "detection" or "ground"
    t_s: float
    reason: str


@dataclass
class _Failure:
    status: ActuatorStatus
    source: str
    t_declared_s: float
    lock_value: float  # STUCK: where it reads; OFF: thrust minimum
    tilt_lock: float | None = None  # OFF: where the fan's tilt is held
    probe_start_s: float | None = None
    probe_origin: float = 0.0
    probe_value: float = 0.0
    quiet_since_s: float | None = None  # SLOW: since when the residual has been small


class FailureDetector:
    """Compare each reading with the onboard model; declare, reconfigure (locks), probe and clear.

    Use per control step: :meth:`observe` with the readings of the state being answered (they reflect the
    command sent one step earlier), then :meth:`locks` for the allocator, then :meth:`advance` with the
    command actually sent.

    Parameters
    ----------
    vehicle
        Limits and dynamics.
    dt_s
        Control period.
    settings
        Thresholds.
    """

    def __init__(self, vehicle: VehicleLimits, dt_s: float, settings: DetectionSettings | None = None) -> None:
        self._n = vehicle.n_thrusters
        m = 2 * self._n
        self._m = m
        self._dt_s = float(dt_s)
        self.settings = settings if settings is not None else DetectionSettings()
        s = self.settings
        self._u_min = np.asarray(vehicle.u_min, dtype=float).copy()
        self._u_max = np.asarray(vehicle.u_max, dtype=float).copy()
        thrust_range = self._u_max[: self._n] - self._u_min[: self._n]
        is_thrust = np.arange(m) < self._n
        self._is_thrust = is_thrust
        self._thrust_range = thrust_range
        self._stuck_res = np.where(
            is_thrust, s.stuck_residual_thrust_frac * np.tile(thrust_range, 2), s.stuck_residual_tilt_rad
        )
        self._still = np.where(
            is_thrust, s.still_thrust_frac_per_sample * np.tile(thrust_range, 2), s.still_tilt_rad_per_sample
        )
        self._lock_follow = np.where(
            is_thrust, s.lock_follow_thrust_frac * np.tile(thrust_range, 2), s.lock_follow_tilt_rad
        )
        self._probe_step = np.where(is_thrust, s.probe_thrust_frac * np.tile(thrust_range, 2), s.probe_tilt_rad)
        self._off_meas_max = self._u_min[: self._n] + s.off_measured_max_frac * thrust_range
        self._off_pred_min = self._u_min[: self._n] + s.off_predicted_min_frac * thrust_range
        self._slow_res = s.slow_residual_factor * self._stuck_res
        thresholds = np.zeros((detection_kernel.THRESHOLD_ROWS, m))  # fcs/detection_kernel.py's layout
        thresholds[detection_kernel.STILL] = self._still
        thresholds[detection_kernel.STUCK_RESIDUAL] = self._stuck_res
        thresholds[detection_kernel.SLOW_RESIDUAL] = self._slow_res
        thresholds[detection_kernel.OFF_MEASURED_MAX, : self._n] = self._off_meas_max
        thresholds[detection_kernel.OFF_PREDICTED_MIN, : self._n] = self._off_pred_min
        self._thresholds = thresholds
        self._samples = np.array([s.off_samples, s.stuck_samples, s.slow_samples], dtype=np.int64)
        self.model = OnboardActuatorModel(vehicle, dt_s)
        detection_kernel.warm_up()  # the kernels are loaded here, never in a control step
        self._failures: dict[int, _Failure] = {}
        self._memory = np.zeros((detection_kernel.MEMORY_ROWS, m))  # last reading, residual, peak, healthy
        self._memory[detection_kernel.HEALTHY] = 1.0  # 0.0 where declared failed (the peaks' mask)
        self._counts = np.zeros((detection_kernel.COUNT_ROWS, m), dtype=np.int64)  # OFF (first n), STUCK, SLOW
        self._readings = np.zeros(m)  # this sample's readings, copied here: one array type for the kernel
        self._measured = False  # a reading has been seen (the memory's last reading is one)
        self._armed_samples = 0
        self._seeded = False

    # ------------------------------------------------------------------ queries

    size = property(attrgetter("_m"), doc="Number of actuators 2n.")
    last_residual = property(lambda detector: detector._memory[detection_kernel.RESIDUAL].copy(),
                             doc="(2n,) reading minus prediction of the last armed sample (a copy).")
    max_abs_residual = property(lambda detector: detector._memory[detection_kernel.PEAK].copy(),
                                doc="(2n,) largest |residual| over the healthy, armed, settled samples so far (a "
                                    "copy; diagnostics).")

    @property
    def any_failed(self) -> bool:
        """Whether any actuator is declared failed (any status but HEALTHY)."""
        return bool(self._failures)

    def status(self, index: int) -> ActuatorStatus:
        """Declared status of actuator ``index``."""
        return self._failures[index].status if index in self._failures else ActuatorStatus.HEALTHY

    def source(self, index: int) -> str | None:
        """Who declared actuator ``index`` failed (None when healthy)."""
        return self._failures[index].source if index in self._failures else None

    def failed_indices(self) -> list[int]:
        """Actuators currently declared failed (any status but HEALTHY), ascending."""
        return sorted(self._failures)

    def locks(self, t_s: float) -> list[float | None]:
        """The command each locked actuator is sent at time ``t_s`` (None = free), probes included."""
        return self._locks(t_s, probes=True)

    def model_locks(self, t_s: float) -> list[float | None]:
        """Where the allocator's model holds each locked actuator (None = free): probes excluded, so a probe of a
        failed actuator does not tell the model a force that is not there."""
        return self._locks(t_s, probes=False)

    def _locks(self, t_s: float, *, probes: bool) -> list[float | None]:
        out: list[float | None] = [None] * self._m
        for j, f in self._failures.items():
            if f.status is ActuatorStatus.SLOW:
                continue
            value = f.probe_value if probes and self._probing(f, t_s) else f.lock_value
            out[j] = value
        for j, f in self._failures.items():
            if f.status is ActuatorStatus.OFF and f.tilt_lock is not None:
                tilt = self._n + j
                if tilt not in self._failures or self._failures[tilt].status is ActuatorStatus.SLOW:
                    out[tilt] = f.tilt_lock
        return out

    def _probing(self, f: _Failure, t_s: float) -> bool:
        return f.probe_start_s is not None and f.probe_start_s <= t_s < f.probe_start_s + self.settings.probe_duration_s

    # ------------------------------------------------------------------ per-step use

    def advance(self, command: np.ndarray) -> None:
        """Propagate the model with the command sent this step (it predicts the next readings)."""
        if self._seeded:
            self.model.step(command)

    def observe(self, measured: np.ndarray, t_s: float, armed: bool) -> list[DetectionEvent]:
        """Compare the readings of this step with the prediction; return declarations and clearings.

        Parameters
        ----------
        measured
            (2n,) ACTUATOR_OUTPUT_STATUS readings (SI, ordered as u). Non-finite readings skip the step.
        t_s
            FCS time.
        armed
            Whether the commands reach the actuators (disarmed: suspended, model re-seeded).
        """
        meas = np.asarray(measured, dtype=float)
        memory = self._memory
        if meas.shape != (self._m,) or ((not armed or not self._seeded) and not np.isfinite(meas).all()):
            LOGGER.debug("actuator readings unusable (shape %s): detection skipped", meas.shape)
            return []
        if not armed or not self._seeded:
            velocity = None if not self._measured else (meas - memory[detection_kernel.MEASURED]) / self._dt_s
            memory[detection_kernel.MEASURED] = meas
            self._measured = True
            self.model.seed(meas, velocity)
            self._seeded = True
            self._armed_samples = 0 if not armed else 1
            self._reset_counts()
            return []
        s = self.settings
        self._readings[:] = meas
        due = detection_kernel.run_observe(self._readings, self._armed_samples + 1 > s.settle_samples, self._n,
                                           self._samples, self.model.state_array(), self._thresholds, memory,
                                           self._counts)
        if due < 0:
            LOGGER.debug("actuator readings not finite: detection skipped")
            return []
        self._armed_samples += 1
        events: list[DetectionEvent] = []
        if due:
            events += self._declare_from_counts(meas, t_s)
        if self._failures:
            events += self._supervise_failures(meas, memory[detection_kernel.RESIDUAL], t_s)
        return events

    def _reset_counts(self) -> None:
        self._counts[:] = 0

    def _last_measured(self) -> np.ndarray | None:
        """The last readings seen (a copy), None before the first."""
        return self._memory[detection_kernel.MEASURED].copy() if self._measured else None

    def _declare_from_counts(self, meas: np.ndarray, t_s: float) -> list[DetectionEvent]:
        s = self.settings
        events: list[DetectionEvent] = []
        for j in np.flatnonzero(self._counts[detection_kernel.OFF, : self._n] >= s.off_samples).tolist():
            if j in self._failures and self._failures[j].status is not ActuatorStatus.SLOW:
                continue
            events.append(self._declare(j, ActuatorStatus.OFF, "detection", t_s, meas,
                                        f"reads {meas[j]:.3f} N, predicted {self.model.position[j]:.3f} N"))
        for j in np.flatnonzero(self._counts[detection_kernel.STUCK] >= s.stuck_samples).tolist():
            if j in self._failures and self._failures[j].status is not ActuatorStatus.SLOW:
                continue
            events.append(self._declare(j, ActuatorStatus.STUCK, "detection", t_s, meas,
                                        f"reads {meas[j]:.4f}, predicted {self.model.position[j]:.4f}, not moving"))
        for j in np.flatnonzero(self._counts[detection_kernel.SLOW] >= s.slow_samples).tolist():
            if j in self._failures:
                continue
            events.append(self._declare(j, ActuatorStatus.SLOW, "detection", t_s, meas,
                                        f"lags the model by {meas[j] - self.model.position[j]:+.4f}"))
        return events

    def _supervise_failures(self, meas: np.ndarray, residual: list[float], t_s: float) -> list[DetectionEvent]:
        s = self.settings
        events: list[DetectionEvent] = []
        for j, f in list(self._failures.items()):
            if f.status is ActuatorStatus.SLOW:
                if f.source != "detection":
                    continue
                if abs(residual[j]) <= self._stuck_res[j]:
                    if f.quiet_since_s is None:
                        f.quiet_since_s = t_s
                    elif t_s - f.quiet_since_s >= s.slow_clear_s:
                        events.append(self._clear(j, "detection", t_s, meas, "follows the model again"))
                else:
                    f.quiet_since_s = None
                continue
            if f.source != "detection":
                continue  # ground declarations are latched
            if self._probing(f, t_s):
                moved = meas[j] - f.probe_origin
                wanted = f.probe_value - f.probe_origin
                if wanted != 0.0 and moved * math.copysign(1.0, wanted) >= s.recover_fraction * abs(wanted):
                    events.append(self._clear(j, "detection", t_s, meas,
                                              f"followed the probe ({moved:+.4f} of {wanted:+.4f})"))
                    continue
            elif f.probe_start_s is not None and t_s >= f.probe_start_s + s.probe_duration_s:
                f.probe_start_s = f.probe_start_s + s.probe_period_s
                f.probe_origin = meas[j] if f.status is ActuatorStatus.STUCK else f.lock_value
                f.probe_value = self._probe_target(j, f)
            if f.status is ActuatorStatus.STUCK and not self._probing(f, t_s):
                if abs(meas[j] - f.lock_value) > self._lock_follow[j]:
                    f.lock_value = float(meas[j])  # the lock follows the measurement
                    f.probe_origin = f.lock_value
                    f.probe_value = self._probe_target(j, f)
        return events

    def _probe_target(self, j: int, f: _Failure) -> float:
        origin = f.lock_value
        middle = 0.5 * (self._u_min[j] + self._u_max[j])
        direction = 1.0 if (f.status is ActuatorStatus.OFF or origin <= middle) else -1.0
        return float(np.clip(origin + direction * self._probe_step[j], self._u_min[j], self._u_max[j]))

    # ------------------------------------------------------------------ declarations

    def _declare(self, j: int, status: ActuatorStatus, source: str, t_s: float, meas: np.ndarray | list[float] | None,
                 reason: str) -> DetectionEvent:
        if status is ActuatorStatus.OFF and j >= self._n:
            status = ActuatorStatus.STUCK  # an unpowered servo holds where it is
        reading = None if meas is None else float(meas[j])
        if status is ActuatorStatus.OFF:
            lock = float(self._u_min[j])
        else:
            lock = float(np.clip(reading if reading is not None else self.model.position[j],
                                 self._u_min[j], self._u_max[j]))
        f = _Failure(status=status, source=source, t_declared_s=t_s, lock_value=lock)
        if status is ActuatorStatus.OFF:
            tilt = self._n + j
            f.tilt_lock = float(np.clip(meas[tilt] if meas is not None else self.model.position[tilt],
                                        self._u_min[tilt], self._u_max[tilt]))
        if source == "detection" and status is not ActuatorStatus.SLOW and self.settings.probe_period_s > 0.0:
            f.probe_start_s = t_s + self.settings.probe_period_s
            f.probe_origin = lock
            f.probe_value = self._probe_target(j, f)
        self._failures[j] = f
        self._memory[detection_kernel.HEALTHY, j] = 0.0
        self._counts[:, j] = 0  # OFF's row is zero beyond the thrusts anyway
        LOGGER.warning("actuator %d declared %s by %s at t=%.2f s: %s", j, status.name, source, t_s, reason)
        return DetectionEvent(j, status, True, source, t_s, reason)

    def _clear(self, j: int, source: str, t_s: float, meas: np.ndarray | list[float] | None, reason: str) -> DetectionEvent:
        f = self._failures.pop(j)
        self._memory[detection_kernel.HEALTHY, j] = 1.0
        reseed = np.zeros(self._m, dtype=bool)
        reseed[j] = True
        if f.status is ActuatorStatus.OFF:
            reseed[self._n + j] = True
        if meas is not None:
            self.model.seed(meas, np.zeros(self._m), mask=reseed)
        self._counts[detection_kernel.STUCK, reseed] = 0
        self._counts[detection_kernel.SLOW, reseed] = 0
        if j < self._n:
            self._counts[detection_kernel.OFF, j] = 0
        LOGGER.warning("actuator %d cleared (%s) by %s at t=%.2f s: %s", j, f.status.name, source, t_s, reason)
        return DetectionEvent(j, f.status, False, source, t_s, reason)

    def declare(self, index: int, status: ActuatorStatus, t_s: float) -> DetectionEvent:
        """Ground declaration (latched until the ground clears it). OFF of a tilt is taken as STUCK.

        Raises
        ------
        ValueError
            Bad index or status (nothing changed).
        """
        if not 0 <= index < self._m:
            raise ValueError(f"actuator index must be in 0..{self._m - 1} (got {index})")
        if status is ActuatorStatus.HEALTHY:
            raise ValueError("declare a failure status, not HEALTHY (use clear)")
        return self._declare(index, status, "ground", t_s, self._last_measured(), "declared by the ground")

    def clear(self, index: int, t_s: float) -> DetectionEvent | None:
        """Ground clearing of actuator ``index`` (None when it was not declared failed)."""
        if not 0 <= index < self._m:
            raise ValueError(f"actuator index must be in 0..{self._m - 1} (got {index})")
        if index not in self._failures:
            return None
        return self._clear(index, "ground", t_s, self._last_measured(), "cleared by the ground")
