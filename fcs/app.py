"""FlightControlApp: everything one control step does, and the ground's requests, with no I/O and no clock.

One step (:meth:`FlightControlApp.step`), given the state being answered and the FCS time:

1. guards: a missing / stale state (real time: none new for 3 periods), a non-positive time step, or a
   non-finite state holds the last valid command (within limits by construction: it is a command already
   sent) and raises STATE_STALE / NONFINITE_GUARDED;
2. timed setpoints whose effect time has come are applied (rejections raise SETPOINT_REJECTED, latched 1 s,
   with a STATUSTEXT; limit notes raise COMMAND_LIMITED);
3. ``FlightController.update`` (outer integrators held while the previous allocation was saturated);
4. tau_c guard: a non-finite demand never reaches the allocator (last command held, NONFINITE_GUARDED);
5. ``Allocator.allocate``; its flags CA_ITER_LIMIT (a non-converged answer is feasible and used),
   CA_SATURATED and CA_PROJECTED;
6. actuator failure detection (:mod:`fcs.detection`) on the readings of this state; its locks go to the
   allocator (from the next allocation on);
7. the command (disarmed: every thrust 0, tilts held, mode bit clear) and a :class:`~fcs.telemetry.StepRecord`.

Ground requests (parameters, setpoints, COMMAND_LONG) are methods that return the messages to send back.
Messages produced by a step (fault STATUSTEXTs) wait in :meth:`drain_ground_messages`; failure injections to
forward wait in :meth:`drain_plant_commands`.

Allocator changes in flight (CA_METHOD, CA_IMAX, CA_GAMMA, CA_WV_*, CA_CF_GAIN): a new allocator is built
(``make_allocator`` with ``dataclasses.replace``-d settings), reset to the last command and given the current
locks, so no command moves by more than its rate limit times dt across the switch.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Union

import numpy as np

from fcs.allocation import AllocationResult, Allocator, make_allocator
from fcs.config import FcsConfig, VehicleConfig
from fcs.control import (
    GAIN_NAMES,
    ControlMode,
    ControlOutput,
    FlightController,
    SetpointRejected,
)
from fcs.detection import (
    ActuatorStatus,
    DetectionEvent,
    DetectionSettings,
    FailureDetector,
)
from fcs.faults import Fault, FaultRegister, Severity, actuator_fault
from fcs.params import ParamError, ParamTable, ParamValue, method_code, method_name
from fcs.setpoints import (
    PitchSetpoint,
    PositionSetpoint,
    SetpointError,
    TimedQueue,
    VelocitySetpoint,
)
from fcs.telemetry import (
    CommandAck,
    GroundMessage,
    PlantCommand,
    StatusText,
    StepRecord,
    TelemetryRates,
)

__all__ = [
    "FlightControlApp",
    "PlantState",
    "StepOutput",
    "CommandLong",
    "FailureDeclaration",
    "ModeRequest",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_INJECT_FAILURE",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
]

LOGGER = logging.getLogger(__name__)

# MAVLink numbers used here (common dialect), kept local so the app needs no pymavlink.
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_INJECT_FAILURE = 420
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_UNIT_SYSTEM_SERVO = 102
FAILURE_TYPES_FORWARDED = (0, 1, 2, 4, 5)  # OK, OFF, STUCK, WRONG, SLOW: what the plant applies
FAILURE_TYPES_DECLARED = {1: ActuatorStatus.OFF, 2: ActuatorStatus.STUCK, 5: ActuatorStatus.SLOW}

STALE_PERIODS = 3  # STATE_STALE after this many steps without a new state (architecture §6)
LATCH_S = 1.0  # SETPOINT_REJECTED and COMMAND_LIMITED stay up this long (FCS time)
OVERRUN_HOLD_S = 1.0  # DEADLINE_OVERRUN clears after this long without an overrun

_ALLOCATION_PARAMS = ("CA_METHOD", "CA_IMAX", "CA_GAMMA", "CA_WV_FX", "CA_WV_FZ", "CA_WV_M", "CA_CF_GAIN")


@dataclass(frozen=True, eq=False)
class PlantState:
    """One state from the plant: ODOMETRY decoded, with the ACTUATOR_OUTPUT_STATUS of the same step."""

    time_usec: int
    x: np.ndarray  # (6,) [u, w, q, theta, x, z]
    actuator_position: np.ndarray | None  # (2n,) readings, SI, ordered as u; None if not received


@dataclass(frozen=True)
class CommandLong:
    """A COMMAND_LONG from the ground (already addressed to this FCS)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


@dataclass(frozen=True)
class FailureDeclaration:
    """An FCS-only declaration / clearing (MAV_CMD_INJECT_FAILURE param6 = 1)."""

    indices: tuple[int, ...]
    status: ActuatorStatus  # HEALTHY = clear


@dataclass(frozen=True)
class ModeRequest:
    """MAV_CMD_DO_SET_MODE: switch at the next step (the state then is the new reference)."""

    mode: ControlMode


TimedItem = Union[PositionSetpoint, VelocitySetpoint, PitchSetpoint, ModeRequest, FailureDeclaration]


@dataclass(frozen=True, eq=False)
class StepOutput:
    """The answer of one control step."""

    command_u: np.ndarray  # (2n,) SI, what HIL_ACTUATOR_CONTROLS carries (normalised on the wire)
    armed: bool
    record: StepRecord
    fresh: bool  # False when the command was held (a guard acted, or disarmed before any command)


def _readonly(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float, copy=True)
    out.flags.writeable = False
    return out


def _actuator_name(j: int, n: int) -> str:
    return f"T{j + 1}" if j < n else f"G{j - n + 1}"


def _bounds_text(position_bound: np.ndarray, rate_bound: np.ndarray, n: int) -> str:
    """e.g. ``T1 pos+, G2 rate-`` (which actuators sit at which bound), or ``no bound active``."""
    parts = []
    for j in np.flatnonzero((position_bound != 0) | (rate_bound != 0)):
        p, r = int(position_bound[j]), int(rate_bound[j])
        kind, sign = ("pos", p) if p else ("rate", r)
        parts.append(f"{_actuator_name(int(j), n)} {kind}{'+' if sign > 0 else '-'}")
    return ", ".join(parts) if parts else "no bound active"


class FlightControlApp:
    """The flight-control step and the ground's requests (module docstring).

    Parameters
    ----------
    vehicle
        Onboard vehicle model.
    config
        FCS settings (gains, allocation, pilot limits, control period).
    method
        Allocator method overriding ``config.allocation.method`` (CLI ``--method``).
    armed
        Start armed (CLI ``--armed``).
    detection_settings
        Detection thresholds (defaults of :class:`fcs.detection.DetectionSettings`).
    """

    def __init__(
        self,
        vehicle: VehicleConfig,
        config: FcsConfig,
        *,
        method: str | None = None,
        armed: bool = False,
        detection_settings: DetectionSettings | None = None,
    ) -> None:
        if method is not None:
            method_code(method)  # validates
            config = dataclasses.replace(config, allocation=dataclasses.replace(config.allocation, method=method))
        self.vehicle = vehicle
        self._config = config
        self._n = vehicle.n_thrusters
        self._m = 2 * self._n
        self._dt_s = float(config.control_period_s)
        self._u_min = np.asarray(vehicle.u_min, dtype=float)
        self._u_max = np.asarray(vehicle.u_max, dtype=float)
        self.controller = FlightController(vehicle, config)
        self.allocator: Allocator = make_allocator(config.allocation.method, vehicle, config)
        self.detector = FailureDetector(vehicle, self._dt_s, detection_settings)
        self.faults = FaultRegister()
        self.rates = TelemetryRates(default_interval_s=self._dt_s)
        self.queue: TimedQueue[TimedItem] = TimedQueue()
        self._setpoint_count = 0  # accepted setpoints waiting (SP_QUEUED)
        self.params = ParamTable(self._initial_params())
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
        self._last_overrun_s: float | None = None
        self._now_s = 0.0
        self._ground_out: list[GroundMessage] = []
        self._plant_out: list[PlantCommand] = []
        self.last_control: ControlOutput | None = None
        self.last_allocation: AllocationResult | None = None

    # ================================================================== properties

    @property
    def armed(self) -> bool:
        """Whether the commands are armed."""
        return self._armed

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
    def last_command(self) -> np.ndarray | None:
        """A copy of the last command sent (SI), None before the first."""
        return None if self._last_command is None else self._last_command.copy()

    # ================================================================== outboxes

    def drain_ground_messages(self) -> list[GroundMessage]:
        """Messages for the ground produced since the last call (fault changes first, in order)."""
        self._collect_fault_texts()
        out, self._ground_out = self._ground_out, []
        return out

    def drain_plant_commands(self) -> list[PlantCommand]:
        """COMMAND_LONGs to forward to the plant."""
        out, self._plant_out = self._plant_out, []
        return out

    def _collect_fault_texts(self) -> None:
        for change in self.faults.drain_changes():
            self._ground_out.append(StatusText(int(change.severity), change.text()))

    def _text(self, severity: Severity, text: str) -> None:
        self._collect_fault_texts()
        self._ground_out.append(StatusText(int(severity), text))

    # ================================================================== parameters

    def _initial_params(self) -> dict[str, float]:
        a = self._config.allocation
        gains = self.controller.gains()
        values: dict[str, float] = {
            "CA_METHOD": float(method_code(a.method)),
            "CA_IMAX": float(a.i_max),
            "CA_GAMMA": float(a.gamma),
            "CA_WV_FX": float(a.wv[0]),
            "CA_WV_FZ": float(a.wv[1]),
            "CA_WV_M": float(a.wv[2]),
            "CA_CF_GAIN": float(a.complementary_gain),
            "SP_QUEUED": 0.0,
        }
        for name in GAIN_NAMES:
            values[name] = float(gains[name])
        return values

    def param_list(self) -> list[ParamValue]:
        """PARAM_REQUEST_LIST: every PARAM_VALUE."""
        self._sync_queue_param()
        return self.params.read_all()

    def param_read(self, name: str | None, index: int) -> list[GroundMessage]:
        """PARAM_REQUEST_READ by name (``index`` = -1) or by index; unknown: a STATUSTEXT and no value."""
        self._sync_queue_param()
        try:
            value = self.params.read_index(index) if index >= 0 else self.params.read(name or "")
        except ParamError as err:
            return [StatusText(int(Severity.WARNING), f"PARAM_REQUEST_READ refused: {err}")]
        return [value]

    def param_set(self, name: str, value: float) -> list[GroundMessage]:
        """PARAM_SET: apply and answer PARAM_VALUE; a refusal answers the unchanged value and a STATUSTEXT."""
        self._sync_queue_param()
        try:
            spec_name = self.params.spec(name).name
        except ParamError as err:
            return [StatusText(int(Severity.WARNING), f"PARAM_SET refused: {err}")]
        try:
            checked = self.params.check(spec_name, value)
            self._apply_param(spec_name, checked)
        except (ParamError, ValueError, KeyError) as err:
            LOGGER.warning("PARAM_SET %s=%r refused: %s", name, value, err)
            return [StatusText(int(Severity.WARNING), f"PARAM_SET {name} refused: {err}"),
                    self.params.read(spec_name)]
        answer = self.params.set(spec_name, checked)
        LOGGER.info("parameter %s = %g", spec_name, checked)
        return [answer]

    def _apply_param(self, name: str, value: float) -> None:
        """Make a checked parameter change effective; raises (changing nothing) if it cannot be."""
        if name in GAIN_NAMES:
            self.controller.set_gain(name, value)
            return
        if name not in _ALLOCATION_PARAMS:
            raise ParamError(f"{name}: no effect defined")
        a = self._config.allocation
        if name == "CA_METHOD":
            new_alloc = dataclasses.replace(a, method=method_name(value))
        elif name == "CA_IMAX":
            new_alloc = dataclasses.replace(a, i_max=int(value))
        elif name == "CA_GAMMA":
            new_alloc = dataclasses.replace(a, gamma=float(value))
        elif name == "CA_CF_GAIN":
            new_alloc = dataclasses.replace(a, complementary_gain=float(value))
        else:
            wv = np.array(a.wv, dtype=float)
            wv[{"CA_WV_FX": 0, "CA_WV_FZ": 1, "CA_WV_M": 2}[name]] = float(value)
            wv.flags.writeable = False
            new_alloc = dataclasses.replace(a, wv=wv)
        new_config = dataclasses.replace(self._config, allocation=new_alloc)
        self._rebuild_allocator(new_config)

    def _rebuild_allocator(self, new_config: FcsConfig) -> None:
        """New allocator from ``new_config``: reset to the last command, locks re-applied (bumpless)."""
        new = make_allocator(new_config.allocation.method, self.vehicle, new_config)
        new.reset(self.allocator.u_previous)
        for j, (model, command) in enumerate(self._applied_locks):
            if model is not None:
                new.set_locked(j, model, command)
        old_method = self.allocator.method
        self.allocator = new
        self._config = new_config
        LOGGER.info("allocator rebuilt: %s -> %s", old_method, new.method)

    def _sync_queue_param(self) -> None:
        self.params.update_read_only("SP_QUEUED", float(self._setpoint_count))

    # ================================================================== setpoints

    def submit(self, effect_time_s: float, item: TimedItem) -> list[GroundMessage]:
        """Queue a setpoint (or mode request / FCS-only declaration) for ``effect_time_s`` (FCS s).

        A refusal raises SETPOINT_REJECTED (latched 1 s) with a STATUSTEXT and changes nothing.
        """
        is_setpoint = isinstance(item, (PositionSetpoint, VelocitySetpoint, PitchSetpoint))
        if is_setpoint and self._last_valid_x is not None:
            # Judge the range now, on a copy, so a bad setpoint is refused on receipt (the sender hears it at once)
            # instead of when it falls due; the real application at the effect time judges it again.
            try:
                trial = copy.deepcopy(self.controller)
                if not self._started:
                    # Disarmed (real time steps before arming): judge against the references arming would set.
                    trial.reset(self._last_valid_x, self._now_s)
                self._command(trial, item, self._last_valid_x)
            except (SetpointRejected, ValueError) as err:
                self._reject_setpoint(f"setpoint rejected on receipt: {err}")
                return self.drain_ground_messages()
        try:
            self.queue.push(effect_time_s, item)
        except SetpointError as err:
            self._reject_setpoint(f"setpoint rejected: {err}")
            return self.drain_ground_messages()
        if isinstance(item, (PositionSetpoint, VelocitySetpoint, PitchSetpoint)):
            self._setpoint_count += 1
        self._sync_queue_param()
        return []

    def reject_setpoint(self, reason: str) -> list[GroundMessage]:
        """A setpoint the link could not even decode: SETPOINT_REJECTED with ``reason``."""
        self._reject_setpoint(reason)
        return self.drain_ground_messages()

    def _reject_setpoint(self, reason: str) -> None:
        LOGGER.warning("%s", reason)
        self.faults.latch(Fault.SETPOINT_REJECTED, reason, self._now_s, LATCH_S)
        self._text(Severity.WARNING, reason)

    def _apply_due(self, x: np.ndarray, t_s: float) -> None:
        due = self.queue.pop_due(t_s)
        if not due:
            return
        for entry in due:
            item = entry.item
            if isinstance(item, (PositionSetpoint, VelocitySetpoint, PitchSetpoint)):
                self._setpoint_count -= 1
            try:
                notes = self._apply_item(item, x, t_s)
            except (SetpointRejected, ValueError) as err:
                self._reject_setpoint(f"setpoint at {entry.effect_time_s:.2f} s rejected: {err}")
                continue
            if notes:
                self.faults.latch(Fault.COMMAND_LIMITED, "; ".join(notes), t_s, LATCH_S)
        self._sync_queue_param()

    @staticmethod
    def _command(c: FlightController, item: PositionSetpoint | VelocitySetpoint | PitchSetpoint,
                 x: np.ndarray) -> list[str]:
        """Hand a setpoint to controller ``c``; raises SetpointRejected (nothing changed) when out of range."""
        if isinstance(item, PositionSetpoint):
            return c.command_position(x_m=item.x_m, h_m=item.h_m, x_rate_m_per_s=item.x_rate_m_per_s,
                                      h_rate_m_per_s=item.h_rate_m_per_s, state=x)
        if isinstance(item, VelocitySetpoint):
            return c.command_velocity(vx_m_per_s=item.vx_m_per_s, vz_m_per_s=item.vz_m_per_s, state=x)
        return c.command_pitch(theta_rad=item.theta_rad, rate_rad_per_s=item.rate_rad_per_s)

    def _apply_item(self, item: TimedItem, x: np.ndarray, t_s: float) -> list[str]:
        c = self.controller
        if isinstance(item, (PositionSetpoint, VelocitySetpoint, PitchSetpoint)):
            return self._command(c, item, x)
        if isinstance(item, ModeRequest):
            return c.set_mode(item.mode, x)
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

    # ================================================================== commands

    def command(self, cmd: CommandLong, *, plant_reachable: bool) -> list[GroundMessage]:
        """COMMAND_LONG from the ground, answered by COMMAND_ACK (plus STATUSTEXTs)."""
        if cmd.command == MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(cmd.params[0])
        elif cmd.command == MAV_CMD_DO_SET_MODE:
            result = self._set_mode(cmd.params[1])
        elif cmd.command == MAV_CMD_INJECT_FAILURE:
            result = self._inject_failure(cmd.params, plant_reachable)
        elif cmd.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(cmd.params[0], cmd.params[1])
        else:
            result = MAV_RESULT_UNSUPPORTED
        out = self.drain_ground_messages()
        out.append(CommandAck(cmd.command, result, cmd.source_system, cmd.source_component))
        return out

    def arm(self, armed: bool) -> None:
        """Arm or disarm (disarmed: every thrust commanded 0, mode bit clear)."""
        if armed == self._armed:
            return
        self._armed = armed
        if armed:
            self._armed_once = True
        self._started = False
        self._text(Severity.NOTICE, "armed" if armed else "disarmed: thrust 0")

    def _arm_disarm(self, p1: float) -> int:
        if p1 == 1.0:
            self.arm(True)
        elif p1 == 0.0:
            self.arm(False)
        else:
            self._text(Severity.WARNING, f"ARM_DISARM param1 must be 0 or 1 (got {p1})")
            return MAV_RESULT_DENIED
        return MAV_RESULT_ACCEPTED

    def _set_mode(self, custom_mode: float) -> int:
        try:
            mode = ControlMode(int(custom_mode)) if float(custom_mode).is_integer() else None
        except (ValueError, OverflowError):
            mode = None
        if mode is None:
            self._text(Severity.WARNING, f"DO_SET_MODE: unknown custom mode {custom_mode}")
            return MAV_RESULT_DENIED
        self.queue.push(0.0, ModeRequest(mode))
        return MAV_RESULT_ACCEPTED

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and float(msg_id).is_integer()):
            return MAV_RESULT_DENIED
        try:
            self.rates.set_interval_us(int(msg_id), interval_us)
        except KeyError:
            return MAV_RESULT_UNSUPPORTED
        except ValueError as err:
            self._text(Severity.WARNING, f"SET_MESSAGE_INTERVAL refused: {err}")
            return MAV_RESULT_DENIED
        return MAV_RESULT_ACCEPTED

    def _inject_failure(self, p: tuple[float, ...], plant_reachable: bool) -> int:
        unit, kind, instance, target = p[0], p[1], p[2], p[5]
        if unit not in (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_UNIT_SYSTEM_SERVO) or kind not in FAILURE_TYPES_FORWARDED:
            self._text(Severity.WARNING, f"INJECT_FAILURE unit {unit:g} type {kind:g} unsupported")
            return MAV_RESULT_UNSUPPORTED
        if not (math.isfinite(instance) and float(instance).is_integer() and 0 <= instance <= self._n):
            self._text(Severity.WARNING, f"INJECT_FAILURE instance must be 0..{self._n} (got {instance:g})")
            return MAV_RESULT_DENIED
        fcs_only = target == 1.0
        if not fcs_only and not (math.isnan(target) or target == 0.0):
            self._text(Severity.WARNING, f"INJECT_FAILURE param6 must be 0 or 1 (got {target:g})")
            return MAV_RESULT_DENIED
        if not fcs_only:
            if not plant_reachable:
                self._text(Severity.WARNING, "INJECT_FAILURE: no plant on the simulation link yet")
                return MAV_RESULT_TEMPORARILY_REJECTED
            params = tuple(float(v) for v in p)
            self._plant_out.append(PlantCommand(MAV_CMD_INJECT_FAILURE, params))  # type: ignore[arg-type]
            return MAV_RESULT_ACCEPTED
        if kind == 0:
            status = ActuatorStatus.HEALTHY
        elif int(kind) in FAILURE_TYPES_DECLARED:
            status = FAILURE_TYPES_DECLARED[int(kind)]
        else:
            self._text(Severity.WARNING, f"INJECT_FAILURE type {kind:g} cannot be declared in the FCS")
            return MAV_RESULT_UNSUPPORTED
        offset = 0 if unit == FAILURE_UNIT_SYSTEM_MOTOR else self._n
        thrusters = range(self._n) if instance == 0 else [int(instance) - 1]
        effect_s = p[4] if math.isfinite(p[4]) and p[4] > 0.0 else 0.0
        self.queue.push(effect_s, FailureDeclaration(tuple(offset + t for t in thrusters), status))
        return MAV_RESULT_ACCEPTED

    # ================================================================== link and scheduler facts

    def set_ground_link_lost(self, lost: bool, reason: str) -> None:
        """GROUND_LINK_LOST from the link (no ground HEARTBEAT for 3 s of wall time). Flag only."""
        self.faults.assign(Fault.GROUND_LINK_LOST, lost, reason, self._now_s)

    def report_overrun(self, t_s: float, overran: bool) -> None:
        """Real-time scheduler: the last tick overran its deadline (flag up, cleared after 1 s without)."""
        if overran:
            self._last_overrun_s = t_s
            self.faults.set(Fault.DEADLINE_OVERRUN, f"tick ended after its deadline at {t_s:.2f} s", t_s)
        elif self._last_overrun_s is not None and t_s - self._last_overrun_s >= OVERRUN_HOLD_S:
            self.faults.clear(Fault.DEADLINE_OVERRUN, f"no overrun for {OVERRUN_HOLD_S:g} s", t_s)
            self._last_overrun_s = None

    # ================================================================== the control step

    def step(self, state: PlantState | None, t_s: float) -> StepOutput | None:
        """One control step at FCS time ``t_s`` with the newest state (None: no new state this period).

        Returns None while nothing can be commanded yet (no state has ever arrived).
        """
        self._now_s = t_s
        self.faults.expire(t_s)
        dt_s = self._dt_s if self._last_t_s is None else t_s - self._last_t_s
        if state is None:
            self._steps_without_state += 1
            if self._steps_without_state >= STALE_PERIODS:
                self.faults.set(Fault.STATE_STALE, f"no new state for {self._steps_without_state} periods", t_s)
            return self._hold(t_s, None)
        self._steps_without_state = 0
        self._last_time_usec = int(state.time_usec)
        x = np.asarray(state.x, dtype=float)
        if x.shape != (6,) or not np.all(np.isfinite(x)):
            self.faults.set(Fault.NONFINITE_GUARDED, f"non-finite state at {t_s:.2f} s", t_s)
            return self._hold(t_s, state)
        if self._last_t_s is not None and dt_s <= 0.0:
            self.faults.set(Fault.STATE_STALE, f"time did not advance ({dt_s:+.3f} s)", t_s)
            return self._hold(t_s, state)
        self.faults.clear(Fault.STATE_STALE, "new state", t_s)
        self._last_valid_x = x.copy()
        self._last_t_s = t_s
        measured = self._readings(state)

        if not self._armed:
            return self._disarmed_step(t_s, state, x, measured)
        if not self._started:
            self._start(x, t_s, measured)

        self._apply_due(x, t_s)
        control = self.controller.update(x, max(dt_s, 1e-6), hold_integrators=self._saturated)
        tau_c = np.asarray(control.tau_c, dtype=float)
        if tau_c.shape != (3,) or not np.all(np.isfinite(tau_c)):
            self.faults.set(Fault.NONFINITE_GUARDED, f"non-finite tau_c {tau_c.tolist()}", t_s)
            return self._hold(t_s, state, observe=measured)
        self.faults.clear(Fault.NONFINITE_GUARDED, "state and tau_c finite", t_s)

        result = self.allocator.allocate(tau_c)
        self._allocator_flags(result, t_s)
        command = np.array(result.u, dtype=float)
        self._detect(measured, t_s)
        self.detector.advance(command)
        self._last_command = command
        self.last_control = control
        self.last_allocation = result
        record = self._record(t_s, state, control, result, command)
        return StepOutput(_readonly(command), True, record, True)

    def _readings(self, state: PlantState) -> np.ndarray | None:
        if state.actuator_position is None:
            return None
        meas = np.asarray(state.actuator_position, dtype=float)
        if meas.shape != (self._m,) or not np.all(np.isfinite(meas)):
            return None
        return meas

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
        record = self._record(t_s, state, None, None, command)
        return StepOutput(_readonly(command), False, record, True)

    def _hold(self, t_s: float, state: PlantState | None, observe: np.ndarray | None = None) -> StepOutput | None:
        """Hold the last valid command (it was sent before, so it is within every limit)."""
        if self._last_command is None:
            return None
        command = self._last_command
        if observe is not None:
            self._detect(observe, t_s)
        self.detector.advance(command)
        time_usec = self._last_time_usec if state is None else int(state.time_usec)
        x = self._last_valid_x
        record = StepRecord(t_s=t_s, state_time_usec=time_usec, state=None if x is None else _readonly(x),
                            control=None, allocation=None, command_u=_readonly(command), armed=self._armed,
                            mode=int(self.mode), faults=int(self.faults.active))
        return StepOutput(_readonly(command), self._armed, record, False)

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
        self._saturated = bool(position_bound.any() or rate_bound.any())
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
        name = _actuator_name(event.index, self._n)
        if event.declared:
            self.faults.set(flag, f"{name} {event.status.name} ({event.source}): {event.reason}", event.t_s)
        else:
            self.faults.clear(flag, f"{name} {event.status.name} cleared ({event.source}): {event.reason}",
                              event.t_s)
        self._apply_locks(event.t_s)

    def _apply_locks(self, t_s: float) -> None:
        wanted = list(zip(self.detector.model_locks(t_s), self.detector.locks(t_s)))
        for j, (old, new) in enumerate(zip(self._applied_locks, wanted)):
            if old != new:
                self.allocator.set_locked(j, *new)
        self._applied_locks = wanted

    def _record(self, t_s: float, state: PlantState, control: ControlOutput | None,
                result: AllocationResult | None, command: np.ndarray) -> StepRecord:
        return StepRecord(t_s=t_s, state_time_usec=int(state.time_usec), state=_readonly(state.x), control=control,
                          allocation=result, command_u=_readonly(command), armed=self._armed, mode=int(self.mode),
                          faults=int(self.faults.active))
