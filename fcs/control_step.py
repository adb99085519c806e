"""The control step: what the FCS does with one state, with no I/O and no clock.

:meth:`ControlStep.step`, given the state being answered and the FCS time:

0. the state source: with ``[estimation] estimator = "ekf"`` the plant sends sensors (:class:`SensorState`)
   and the step flies on the EKF's estimate (:mod:`fcs.estimation`); with ``"truth"`` it flies on the plant's
   ODOMETRY. A state of the other kind is refused (not answered; one ERROR STATUSTEXT says why). Until the
   EKF has its first GPS fix, and armed until it knows x and h to ``start_sigma_m`` and theta to
   ``start_sigma_theta_deg``, the step commands the
   actuator readings (the vehicle holds its trim) and sends no state telemetry; a GPS fix failing its gate raises ESTIMATE_REJECTED;
1. guards: a missing / stale state (real time: none new for 3 periods), a non-positive time step, or a
   non-finite state holds the last valid command (within limits by construction: it is a command already
   sent) and raises STATE_STALE / NONFINITE_GUARDED;
2. timed items whose effect time has come are applied: setpoints (rejections raise SETPOINT_REJECTED, latched
   1 s, with a STATUSTEXT; limit notes raise COMMAND_LIMITED), mode requests, FCS-only failure declarations;
3. ``FlightController.update`` (outer integrators held while the previous allocation was saturated);
4. tau_c guard: a non-finite demand never reaches the allocator (last command held, NONFINITE_GUARDED);
5. ``Allocator.allocate``; its flags CA_ITER_LIMIT (a non-converged answer is feasible and used),
   CA_SATURATED and CA_PROJECTED;
6. actuator failure detection (:mod:`fcs.detection`) on the readings of this state; its locks go to the
   allocator (from the next allocation on);
7. the command (disarmed: every thrust 0, tilts held, mode bit clear) and a :class:`~fcs.telemetry.StepRecord`.

A forced disarm (:meth:`ControlStep.begin_disarm`, :mod:`fcs.failsafe`) replaces 2-7 by a ramp: every thrust
steps down by its rate limit times dt per step, tilts hold the last command, the mode bit stays set (fault
DISARMING) until every thrust command is 0, and only then the FCS is disarmed. A :class:`PositionHold` (the
ground-link failsafe) makes the current position the position reference at the next step.

Allocator changes in flight (:meth:`ControlStep.rebuild_allocator`): a new allocator is built, reset to the
last command and given the current locks, so no command moves by more than its rate limit times dt across the
switch.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass
from typing import Union

import numpy as np

from fcs.allocation import AllocationResult, Allocator, make_allocator
from fcs.allocation.scaled import ScaledAllocator
from fcs.config import FcsConfig, VehicleConfig
from fcs.control import ControlMode, ControlOutput, FlightController, SetpointRejected
from fcs.detection import ActuatorStatus, DetectionEvent, DetectionSettings, FailureDetector
from fcs.effectiveness import Declaration, EffectivenessEstimator
from fcs.estimation import Estimate, StateEstimator
from fcs.faults import Fault, FaultRegister, Severity, actuator_fault
from fcs.mavlink.outbox import Outbox
from fcs.mavlink.sensor_messages import SensorState
from fcs.setpoints import PitchSetpoint, PositionSetpoint, TimedQueue, VelocitySetpoint
from fcs.mavlink.telemetry import StepRecord

__all__ = [
    "ControlStep",
    "PlantState",
    "StepOutput",
    "FailureDeclaration",
    "ModeRequest",
    "PositionHold",
    "TimedItem",
    "SETPOINT_TYPES",
    "LATCH_S",
    "actuator_name",
]

LOGGER = logging.getLogger(__name__)

STALE_PERIODS = 3  # STATE_STALE after this many steps without a new state (architecture §6)
LATCH_S = 1.0  # SETPOINT_REJECTED and COMMAND_LIMITED stay up this long (FCS time)
EFFECTIVENESS_UPDATE = 0.004  # a declared thrust's effectiveness goes to the allocator again when it moves this much

SETPOINT_TYPES = (PositionSetpoint, VelocitySetpoint, PitchSetpoint)


@dataclass(frozen=True, eq=False)
class PlantState:
    """One state from the plant: ODOMETRY decoded, with the ACTUATOR_OUTPUT_STATUS of the same step."""

    time_usec: int
    x: np.ndarray  # (6,) [u, w, q, theta, x, z]
    actuator_position: np.ndarray | None  # (2n,) readings, SI, ordered as u; None if not received
    estimate: Estimate | None = None  # set when x is the EKF's estimate (covariance, biases, flags)


@dataclass(frozen=True)
class FailureDeclaration:
    """An FCS-only declaration / clearing (MAV_CMD_INJECT_FAILURE param6 = 1)."""

    indices: tuple[int, ...]
    status: ActuatorStatus  # HEALTHY = clear


@dataclass(frozen=True)
class ModeRequest:
    """MAV_CMD_DO_SET_MODE: switch at the next step (the state then is the new reference)."""

    mode: ControlMode


@dataclass(frozen=True)
class PositionHold:
    """The ground-link failsafe (:mod:`fcs.failsafe`): hold position at the state of the step it applies at."""

    reason: str


Setpoint = Union[PositionSetpoint, VelocitySetpoint, PitchSetpoint]
TimedItem = Union[PositionSetpoint, VelocitySetpoint, PitchSetpoint, ModeRequest, FailureDeclaration, PositionHold]


@dataclass(frozen=True, eq=False)
class StepOutput:
    """The answer of one control step."""

    command_u: np.ndarray  # (2n,) SI, what HIL_ACTUATOR_CONTROLS carries (normalised on the wire)
    armed: bool
    record: StepRecord
    fresh: bool  # False when the command was held (a guard acted, or disarmed before any command)


def _frozen(a: np.ndarray) -> np.ndarray:
    """``a`` itself, made read-only: for an array this module created and nothing else holds, so that the command
    sent, its record and the last command can share it without copies."""
    a.setflags(write=False)  # (cheaper than the flags object)
    return a


def _finite_values(a: np.ndarray, shape: tuple[int, ...]) -> list[float] | None:
    """The entries of float array ``a`` as floats, or None unless it has ``shape`` and every entry is finite."""
    if a.shape != shape:
        return None
    values = a.tolist()
    return values if all(map(math.isfinite, values)) else None


def actuator_name(j: int, n: int) -> str:
    """``T1``.. for thrusts, ``G1``.. for tilts (actuator index ``j`` of ``2 n``)."""
    return f"T{j + 1}" if j < n else f"G{j - n + 1}"


def _bounds_text(position_bound: np.ndarray, rate_bound: np.ndarray, n: int) -> str:
    """e.g. ``T1 pos+, G2 rate-`` (which actuators sit at which bound), or ``no bound active``."""
    parts = []
    for j in np.flatnonzero((position_bound != 0) | (rate_bound != 0)):
        p, r = int(position_bound[j]), int(rate_bound[j])
        kind, sign = ("pos", p) if p else ("rate", r)
        parts.append(f"{actuator_name(int(j), n)} {kind}{'+' if sign > 0 else '-'}")
    return ", ".join(parts) if parts else "no bound active"


class ControlStep:
    """The flight-control step (module docstring).

    Parameters
    ----------
    vehicle
        Onboard vehicle model.
    config
        FCS settings (gains, allocation, pilot limits, control period).
    faults, outbox, queue
        Shared with the commander and the parameters: the fault register, what waits to be sent, the timed
        items waiting for their effect time.
    armed
        Start armed.
    detection_settings
        Detection thresholds (defaults of :class:`fcs.detection.DetectionSettings`).
    """

    def __init__(
        self,
        vehicle: VehicleConfig,
        config: FcsConfig,
        *,
        faults: FaultRegister,
        outbox: Outbox,
        queue: TimedQueue[TimedItem],
        armed: bool = False,
        detection_settings: DetectionSettings | None = None,
    ) -> None:
        self.vehicle = vehicle
        self._config = config
        self._n = vehicle.n_thrusters
        self._m = 2 * self._n
        self._dt_s = float(config.control_period_s)
        self._u_min = np.asarray(vehicle.u_min, dtype=float)
        self._u_max = np.asarray(vehicle.u_max, dtype=float)
        self._rate_step = np.asarray(vehicle.rate_limit, dtype=float) * self._dt_s
        self._thrust_floor = np.maximum(self._u_min[: self._n], 0.0)  # where a disarm ramp ends
        self._disarming = False
        self.faults = faults
        self._outbox = outbox
        self.queue = queue
        self.controller = FlightController(vehicle, config)
        self.allocator: Allocator = make_allocator(config.allocation.method, vehicle, config)
        self._effectiveness = np.ones(self._n)  # handed to the allocator (declared WRONG thrusts < 1)
        self._probing = False                   # the allocator keeps room for probe offsets
        self._allocator_stale = False           # the effectiveness handed to the allocator changed
        self._probe_offset = np.zeros(self._n)   # probe offsets in the last command (not the allocator's)
        self.detector = FailureDetector(vehicle, self._dt_s, detection_settings)
        self.estimator_kind = "truth" if config.estimation is None else config.estimation.estimator
        self.estimator: StateEstimator | None = None
        if config.estimation is not None and self.estimator_kind == "ekf":
            self.estimator = StateEstimator(config.estimation, vehicle.gravity_m_per_s2)
        self._refused_kind: str | None = None
        self.effectiveness: EffectivenessEstimator | None = None
        if self.estimator is not None and config.estimation is not None:
            self.effectiveness = EffectivenessEstimator(vehicle, config.estimation, self._dt_s)
        self._armed = armed
        self._armed_once = armed
        self._started = False  # controller/allocator initialised for the current armed period
        self._last_command: np.ndarray | None = None  # last command sent (SI)
        self._last_valid_x: np.ndarray | None = None
        self._last_t_s: float | None = None
        self._last_time_usec: int = 0
        self._steps_without_state = 0
        self._saturated = False
        self._applied_locks: list[tuple[float | None, float | None]] = [(None, None)] * self._m  # (model, command)
        self._locks_applied = False  # some entry of _applied_locks is not (None, None)
        self._now_s = 0.0
        self.last_control: ControlOutput | None = None
        self.last_allocation: AllocationResult | None = None

    # ================================================================== state

    @property
    def armed(self) -> bool:
        """Whether the commands are armed."""
        return self._armed

    @property
    def disarming(self) -> bool:
        """Whether a forced disarm is ramping the thrusts down (still armed until they reach 0)."""
        return self._disarming

    @property
    def armed_once(self) -> bool:
        """Whether the FCS has been armed at least once (the lockstep answer gate, architecture §5)."""
        return self._armed_once

    @property
    def method(self) -> str:
        """The running allocator method."""
        return self.allocator.method

    @property
    def mode(self) -> ControlMode:
        """The control mode (POSITION before the controller has started)."""
        return self.controller.mode if self._started else ControlMode.POSITION

    @property
    def config(self) -> FcsConfig:
        """The settings in force (allocation changes by parameter included)."""
        return self._config

    @property
    def now_s(self) -> float:
        """FCS time of the latest step."""
        return self._now_s

    @property
    def last_command(self) -> np.ndarray | None:
        """A copy of the last command sent (SI), None before the first."""
        return None if self._last_command is None else self._last_command.copy()

    def set_armed(self, armed: bool) -> None:
        """Arm or disarm at once (disarmed: every thrust commanded 0, mode bit clear). The commander decides
        whether; a disarm in flight goes through :meth:`begin_disarm`. Arming during a disarm ramp ends the ramp
        and control resumes from the last command (references := the state then)."""
        if armed and self._disarming:
            self._disarming = False
            self._started = False
            self.faults.clear(Fault.DISARMING, "re-armed: control resumes from the last command", self._now_s)
            return
        if armed == self._armed:
            return
        self._armed = armed
        if armed:
            self._armed_once = True
        self._started = False
        self._outbox.text(Severity.NOTICE, "armed" if armed else "disarmed: thrust 0")

    def begin_disarm(self) -> None:
        """Forced disarm: ramp every thrust to 0 at its rate limit, then disarm (module docstring).

        Before any command was sent the ramp starts from the measured actuator positions of the next state (the
        plant holds its initial actuators until it hears a command); with every thrust already at 0 it disarms
        at once.
        """
        if not self._armed or self._disarming:
            return
        if self._last_command is not None and not np.any(self._last_command[: self._n] > self._thrust_floor):
            self.set_armed(False)
            return
        self._disarming = True
        self.faults.set(Fault.DISARMING, "forced disarm: thrusts ramping to 0 at their rate limits, armed until "
                        "then", self._now_s)

    def _make_allocator(self, config: FcsConfig) -> Allocator:
        """The allocator for ``config``: over effective thrusts when some thrust is declared WRONG or a probe
        needs room (:class:`fcs.allocation.scaled.ScaledAllocator`), else the plain one."""
        margins = (self.effectiveness.probe_margins() if self.effectiveness is not None and self._probing
                   else (np.zeros(self._n), np.zeros(self._n)))
        if np.all(self._effectiveness == 1.0) and not self._probing:
            return make_allocator(config.allocation.method, self.vehicle, config)
        return ScaledAllocator(config.allocation.method, self.vehicle, config, self._effectiveness, *margins)

    def rebuild_allocator(self, new_config: FcsConfig) -> None:
        """New allocator from ``new_config``: reset to the last command, locks re-applied (bumpless)."""
        new = self._make_allocator(new_config)
        if self._last_command is None:
            new.reset(self.allocator.u_previous)
        else:  # the allocation sent last: the command without its probe offsets
            new.reset(self._last_command - np.concatenate([self._probe_offset, np.zeros(self._n)]))
        for j, (model, command) in enumerate(self._applied_locks):
            if model is not None:
                new.set_locked(j, model, command)
        old_method = self.allocator.method
        self.allocator = new
        self._config = new_config
        LOGGER.info("allocator rebuilt: %s -> %s", old_method, new.method)

    # ================================================================== setpoints

    def judge_setpoint(self, item: Setpoint) -> None:
        """Judge a setpoint's range now, on a copy of the controller (nothing changes).

        Raises SetpointRejected / ValueError with the reason when the controller would refuse it. Before the
        first state nothing can be judged yet: the application at the effect time judges it then.
        """
        if self._last_valid_x is not None:
            trial = copy.deepcopy(self.controller)
            if not self._started:
                # Disarmed (real time steps before arming): judge against the references arming would set.
                trial.reset(self._last_valid_x, self._now_s)
            self._command(trial, item, self._last_valid_x)

    def reject_setpoint(self, reason: str) -> None:
        """SETPOINT_REJECTED (latched 1 s) with a STATUSTEXT giving ``reason``."""
        LOGGER.warning("%s", reason)
        self.faults.latch(Fault.SETPOINT_REJECTED, reason, self._now_s, LATCH_S)
        self._outbox.text(Severity.WARNING, reason)

    def _apply_due(self, x: np.ndarray, t_s: float) -> None:
        for entry in self.queue.pop_due(t_s):
            try:
                notes = self._apply_item(entry.item, x, t_s)
            except (SetpointRejected, ValueError) as err:
                self.reject_setpoint(f"setpoint at {entry.effect_time_s:.2f} s rejected: {err}")
                continue
            if notes:
                self.faults.latch(Fault.COMMAND_LIMITED, "; ".join(notes), t_s, LATCH_S)

    @staticmethod
    def _command(c: FlightController, item: Setpoint, x: np.ndarray) -> list[str]:
        """Hand a setpoint to controller ``c``; raises SetpointRejected (nothing changed) when out of range."""
        if isinstance(item, PositionSetpoint):
            return c.command_position(x_m=item.x_m, h_m=item.h_m, x_rate_m_per_s=item.x_rate_m_per_s,
                                      h_rate_m_per_s=item.h_rate_m_per_s, state=x)
        if isinstance(item, VelocitySetpoint):
            return c.command_velocity(vx_m_per_s=item.vx_m_per_s, vz_m_per_s=item.vz_m_per_s, state=x)
        return c.command_pitch(theta_rad=item.theta_rad, rate_rad_per_s=item.rate_rad_per_s)

    def _apply_item(self, item: TimedItem, x: np.ndarray, t_s: float) -> list[str]:
        c = self.controller
        if isinstance(item, SETPOINT_TYPES):
            return self._command(c, item, x)
        if isinstance(item, ModeRequest):
            return c.set_mode(item.mode, x)
        if isinstance(item, PositionHold):
            if c.mode is not ControlMode.POSITION:
                return c.set_mode(ControlMode.POSITION, x)  # x_r, h_r := the measured position
            return c.command_position(x_m=float(x[4]), h_m=float(-x[5]), state=x)
        if isinstance(item, FailureDeclaration):
            for j in item.indices:
                if item.status is ActuatorStatus.HEALTHY:
                    event = self.detector.clear(j, t_s)
                    if event is not None:
                        self._on_detection(event)
                else:
                    self._on_detection(self.detector.declare(j, item.status, t_s))
            return []
        raise TypeError(f"unknown timed item {item!r}")

    # ================================================================== the control step

    def step(self, state: PlantState | SensorState | None, t_s: float) -> StepOutput | None:
        """One control step at FCS time ``t_s`` with the newest state (None: no new state this period).

        Returns None while nothing can be commanded yet (no state has ever arrived), and for a state of the
        kind this FCS does not fly on (refused).
        """
        self._now_s = t_s
        self.faults.expire(t_s)
        if state is not None:
            if self._refuses(state):
                return None
            if isinstance(state, SensorState):
                estimated = self._estimate(state, t_s)
                if estimated is None:
                    return self._waiting_step(t_s, state)
                state = estimated
        dt_s = self._dt_s if self._last_t_s is None else t_s - self._last_t_s
        if state is None:
            self._steps_without_state += 1
            if self._steps_without_state >= STALE_PERIODS:
                self.faults.set(Fault.STATE_STALE, f"no new state for {self._steps_without_state} periods", t_s)
            return self._hold(t_s, None)
        self._steps_without_state = 0
        self._last_time_usec = int(state.time_usec)
        x = np.array(state.x, dtype=float)  # this step's own copy: the controller's input, its record, the last valid
        if _finite_values(x, (6,)) is None:
            self.faults.set(Fault.NONFINITE_GUARDED, f"non-finite state at {t_s:.2f} s", t_s)
            return self._hold(t_s, state)
        if self._last_t_s is not None and dt_s <= 0.0:
            self.faults.set(Fault.STATE_STALE, f"time did not advance ({dt_s:+.3f} s)", t_s)
            return self._hold(t_s, state)
        self.faults.clear(Fault.STATE_STALE, "new state", t_s)
        self._last_valid_x = _frozen(x)
        self._last_t_s = t_s
        measured = self._readings(state)

        if not self._armed:
            return self._disarmed_step(t_s, state, x, measured)
        if self._disarming:
            return self._disarm_ramp_step(t_s, state, x, measured)
        if not self._started:
            self._start(x, t_s, measured)

        self._apply_due(x, t_s)
        control = self.controller.update(x, max(dt_s, 1e-6), hold_integrators=self._saturated)
        tau_c = np.asarray(control.tau_c, dtype=float)
        if _finite_values(tau_c, (3,)) is None:
            self.faults.set(Fault.NONFINITE_GUARDED, f"non-finite tau_c {tau_c.tolist()}", t_s)
            return self._hold(t_s, state, observe=measured)
        self.faults.clear(Fault.NONFINITE_GUARDED, "state and tau_c finite", t_s)

        self._probe_allocator(t_s)
        result = self.allocator.allocate(tau_c)
        self._allocator_flags(result, t_s)
        command = np.array(result.u, dtype=float)
        if self.effectiveness is not None:
            self._probe_offset = self.effectiveness.probe_offsets(t_s)
            command[: self._n] += self._probe_offset
            if state.estimate is not None and measured is not None:
                for declaration in self.effectiveness.update(measured, state.estimate.specific_force,
                                                             float(state.estimate.x[2]), t_s):
                    self._declare_wrong(declaration)
        self._detect(measured, t_s)
        self.detector.advance(command)
        self._last_command = _frozen(command)
        self.last_control = control
        self.last_allocation = result
        record = self._record(t_s, state, x, control, result, command)
        return StepOutput(command, True, record, True)

    def _refuses(self, state: PlantState | SensorState) -> bool:
        """A state of the other kind: refused, with one ERROR STATUSTEXT naming both kinds and the fix."""
        if isinstance(state, SensorState) == (self.estimator is not None):
            return False
        sent = "sensors (HIL_SENSOR)" if isinstance(state, SensorState) else "its true state (ODOMETRY)"
        if self._refused_kind != sent:
            self._refused_kind = sent
            fix = ("run vtol-fcs --estimator ekf" if isinstance(state, SensorState)
                   else "start the plant with --sensors FILE, or run vtol-fcs --estimator truth")
            text = f"state refused: the plant sends {sent} but estimator = {self.estimator_kind}: {fix}"
            LOGGER.error("%s", text)
            self._outbox.text(Severity.ERROR, text)
        return True

    def _estimate(self, state: SensorState, t_s: float) -> PlantState | None:
        """The EKF's estimate of a sensor step as a :class:`PlantState` (None until the filter has started)."""
        assert self.estimator is not None
        try:
            estimate = self.estimator.step(state.sensors)
        except ValueError as exc:
            self.faults.set(Fault.NONFINITE_GUARDED, f"sensor step refused by the estimator: {exc}", t_s)
            return None
        if estimate is None:
            return None
        if not self._started and self._armed and self._config.estimation is not None:
            limit = self._config.estimation.start_sigma_m ** 2
            if (estimate.covariance[0, 0] > limit or estimate.covariance[1, 1] > limit
                    or estimate.covariance[4, 4] > self._config.estimation.start_sigma_theta_rad ** 2):
                return None  # the references would start from a state known only to the first fixes' noise
        if estimate.gps_glitch != self.faults.is_set(Fault.ESTIMATE_REJECTED):
            self.faults.assign(Fault.ESTIMATE_REJECTED, estimate.gps_glitch,
                               f"GPS fix rejected (test ratio {estimate.gps_test_ratio:.0f})" if estimate.gps_glitch
                               else "GPS fix accepted", t_s)
        return PlantState(state.time_usec, estimate.x, state.actuator_position, estimate)

    def _waiting_step(self, t_s: float, state: SensorState) -> StepOutput | None:
        """No estimate yet: hold the last command, else command the readings (disarmed: thrusts 0)."""
        measured = self._readings(state)
        if self._last_command is not None:
            command = self._last_command
        else:
            base = measured if measured is not None else self.vehicle.hover_trim()
            command = np.clip(base, self._u_min, self._u_max)
            if not self._armed:
                command[: self._n] = np.clip(0.0, self._u_min[: self._n], self._u_max[: self._n])
            _frozen(command)
        self.detector.advance(command)
        if self._armed_once:
            self._last_command = command
        self._last_time_usec = int(state.time_usec)
        record = StepRecord(t_s=t_s, state_time_usec=int(state.time_usec), state=None, control=None,
                            allocation=None, command_u=command, armed=self._armed, mode=int(self.mode),
                            faults=self.faults.bits)
        return StepOutput(command, self._armed, record, True)

    def _probe_allocator(self, t_s: float) -> None:
        """Before an allocation: hand the allocator a changed effectiveness, give it room for a probe when one
        starts, take the room back when it has ended (bumpless: reset to the command sent last)."""
        if self.effectiveness is None:
            return
        estimate = self.effectiveness.e
        declared = self.effectiveness.declared
        for j in (np.flatnonzero(declared) if np.count_nonzero(declared) else ()):
            if abs(estimate[j] - self._effectiveness[j]) > EFFECTIVENESS_UPDATE:  # follow the estimate once declared
                self._effectiveness[j] = max(float(estimate[j]), 0.05)
                self._allocator_stale = True
                LOGGER.info("t=%.2f %s effectiveness %.3f to the allocator", t_s, actuator_name(int(j), self._n),
                            self._effectiveness[j])
        wanted = self.effectiveness.probe_group is not None
        if wanted != self._probing or self._allocator_stale:
            started = wanted and not self._probing
            self._probing = wanted
            self._allocator_stale = False
            self.rebuild_allocator(self._config)
            if started:
                assert self.effectiveness is not None
                members = [actuator_name(j, self._n) for j in self.effectiveness.probe_group or ()]
                self._outbox.text(Severity.INFO, f"probing {', '.join(members)} (zero-sum thrust pattern)")

    def _declare_wrong(self, declaration: Declaration) -> None:
        """A thrust declared WRONG: its fault bit and STATUSTEXT; the allocator takes its effectiveness."""
        j = declaration.index
        self.faults.set(actuator_fault(j), f"{actuator_name(j, self._n)} WRONG (effectiveness): {declaration.reason}",
                        declaration.t_s)
        self._effectiveness[j] = max(declaration.effectiveness, 0.05)
        self._allocator_stale = True  # rebuilt before the next allocation, from the command sent now

    def _readings(self, state: PlantState | SensorState) -> np.ndarray | None:
        if state.actuator_position is None:
            return None
        meas = np.asarray(state.actuator_position, dtype=float)
        return None if _finite_values(meas, (self._m,)) is None else meas

    def _start(self, x: np.ndarray, t_s: float, measured: np.ndarray | None) -> None:
        """Arming (or the first armed state): references := state, allocator from the last command sent."""
        notes = self.controller.reset(x, t_s)
        if notes:
            self.faults.latch(Fault.COMMAND_LIMITED, "; ".join(notes), t_s, LATCH_S)
        if self._last_command is not None:
            u0 = self._last_command
        elif measured is not None:
            u0 = measured
        else:
            u0 = self.vehicle.hover_trim()
        self.allocator.reset(np.clip(u0, self._u_min, self._u_max))
        self._saturated = False
        self._started = True
        LOGGER.info("control started at t=%.2f s (allocator %s)", t_s, self.allocator.method)

    def _disarmed_step(self, t_s: float, state: PlantState, x: np.ndarray,
                       measured: np.ndarray | None) -> StepOutput:
        if self._last_command is not None:
            tilts = self._last_command[self._n:]
        elif measured is not None:
            tilts = measured[self._n:]
        else:
            tilts = np.clip(np.full(self._n, math.pi / 2.0), self._u_min[self._n:], self._u_max[self._n:])
        command = np.clip(np.concatenate([np.zeros(self._n), tilts]), self._u_min, self._u_max)
        if measured is not None:
            self.detector.observe(measured, t_s, armed=False)
        self.detector.advance(command)
        if self._armed_once:
            # Before the first arm no command reaches the plant (both clocks gate it), so none counts as sent:
            # arming then starts the allocator from the measured positions, as in lockstep.
            self._last_command = command
        self.faults.clear(Fault.NONFINITE_GUARDED, "state finite", t_s)
        record = self._record(t_s, state, x, None, None, _frozen(command))
        return StepOutput(command, False, record, True)

    def _disarm_ramp_step(self, t_s: float, state: PlantState, x: np.ndarray,
                          measured: np.ndarray | None) -> StepOutput:
        """One step of a forced disarm: thrusts down by rate x dt (never below 0), tilts held; disarmed at 0."""
        if self._last_command is not None:
            last = self._last_command
        else:  # nothing sent yet: ramp from where the actuators are, as arming would start from there
            last = np.clip(measured if measured is not None else self.vehicle.hover_trim(), self._u_min, self._u_max)
        thrust = np.maximum(last[: self._n] - self._rate_step[: self._n], self._thrust_floor)
        command = np.concatenate([thrust, last[self._n:]])
        if measured is not None:
            self.detector.observe(measured, t_s, armed=False)  # a ramp is no failure evidence
        self.detector.advance(command)
        self._last_command = _frozen(command)
        if np.all(thrust <= self._thrust_floor):
            self._disarming = False
            self.faults.clear(Fault.DISARMING, "every thrust at 0", t_s)
            self.set_armed(False)
        record = self._record(t_s, state, x, None, None, command)
        return StepOutput(command, self._armed, record, True)

    def _hold(self, t_s: float, state: PlantState | None, observe: np.ndarray | None = None) -> StepOutput | None:
        """Hold the last valid command (it was sent before, so it is within every limit)."""
        if self._last_command is None:
            return None
        command = self._last_command  # read-only, like every command this module keeps
        if observe is not None:
            self._detect(observe, t_s)
        self.detector.advance(command)
        time_usec = self._last_time_usec if state is None else int(state.time_usec)
        record = StepRecord(t_s=t_s, state_time_usec=time_usec, state=self._last_valid_x, control=None,
                            allocation=None, command_u=command, armed=self._armed, mode=int(self.mode),
                            faults=self.faults.bits)
        return StepOutput(command, self._armed, record, False)

    def _allocator_flags(self, result: AllocationResult, t_s: float) -> None:
        """CA_ITER_LIMIT, CA_SATURATED, CA_PROJECTED from this allocation (reason texts built on changes only)."""
        faults = self.faults
        method = self.allocator.method
        not_converged = not result.converged
        if not_converged != faults.is_set(Fault.CA_ITER_LIMIT):
            faults.assign(Fault.CA_ITER_LIMIT, not_converged,
                          f"{method}: i_max reached ({result.iterations} iterations)" if not_converged
                          else f"{method}: converged", t_s)
        position_bound = np.asarray(result.position_bound)
        rate_bound = np.asarray(result.rate_bound)
        self._saturated = bool(np.count_nonzero(position_bound) or np.count_nonzero(rate_bound))
        if self._saturated != faults.is_set(Fault.CA_SATURATED):
            faults.assign(Fault.CA_SATURATED, self._saturated,
                          _bounds_text(position_bound, rate_bound, self._n), t_s)
        projected = bool(result.projected)
        if projected != faults.is_set(Fault.CA_PROJECTED):
            faults.assign(Fault.CA_PROJECTED, projected,
                          f"{method}: answer pulled inside the limits" if projected else f"{method}: inside", t_s)

    def _detect(self, measured: np.ndarray | None, t_s: float) -> None:
        if measured is not None:
            for event in self.detector.observe(measured, t_s, armed=self._armed):
                self._on_detection(event)
        self._apply_locks(t_s)

    def _on_detection(self, event: DetectionEvent) -> None:
        flag = actuator_fault(event.index)
        name = actuator_name(event.index, self._n)
        if event.declared:
            self.faults.set(flag, f"{name} {event.status.name} ({event.source}): {event.reason}", event.t_s)
        else:
            self.faults.clear(flag, f"{name} {event.status.name} cleared ({event.source}): {event.reason}",
                              event.t_s)
        self._apply_locks(event.t_s)

    def _apply_locks(self, t_s: float) -> None:
        if not self._locks_applied and not self.detector.any_failed:
            return  # nothing locked, nothing to lock
        wanted = list(zip(self.detector.model_locks(t_s), self.detector.locks(t_s)))
        self._locks_applied = any(lock != (None, None) for lock in wanted)
        for j, (old, new) in enumerate(zip(self._applied_locks, wanted)):
            if old != new:
                self.allocator.set_locked(j, *new)
        self._applied_locks = wanted

    def _record(self, t_s: float, state: PlantState, x: np.ndarray, control: ControlOutput | None,
                result: AllocationResult | None, command: np.ndarray) -> StepRecord:
        """The step's record; ``x`` (the state's values) and ``command`` are this step's read-only arrays."""
        return StepRecord(t_s=t_s, state_time_usec=int(state.time_usec), state=x, control=control,
                          allocation=result, command_u=command, armed=self._armed, mode=int(self.mode),
                          faults=self.faults.bits, estimate=state.estimate)
