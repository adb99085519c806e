"""The commander: the ground's commands and setpoints, and the link's facts, turned into what the FCS does.

- COMMAND_LONG: MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_SET_MESSAGE_INTERVAL and the
  failure-injection protocol MAV_CMD_INJECT_FAILURE (forwarded to the plant, or with param6 = 1 declared in
  the FCS only), each answered by a COMMAND_ACK;
- setpoints: judged on receipt (on a copy of the controller) and queued for their effect time; while disarmed a
  setpoint or mode due at once that supersedes earlier ones waiting for the arm says so (:mod:`fcs.step.at_arm`);
- link and scheduler facts: ground HEARTBEATs and the ground-link watchdog (GROUND_LINK_LOST; in real time the
  position-hold failsafe), a deadline overrun of an armed tick (a flag, cleared after 1 s without one).

The failsafes (forced disarm only, ground-link loss) are described in :mod:`fcs.failsafe`.

Whether the FCS is armed and what it flies is the control step's state (:mod:`fcs.control_step`); the
commander decides what a request changes there.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

from fcs.control import ControlMode, SetpointRejected
from fcs.control_step import SETPOINT_TYPES, ControlStep, FailureDeclaration, ModeRequest, PositionHold, TimedItem
from fcs.detection import ActuatorStatus
from fcs.failsafe import FORCE_DISARM_MAGIC, GroundLinkWatchdog, LinkChange
from fcs.faults import Fault, Severity
from fcs.mavlink.outbox import Outbox
from fcs.setpoints import MAX_EFFECT_AHEAD_S, SetpointError
from fcs.step.at_arm import channels, describe
from fcs.mavlink.telemetry import CommandAck, GroundMessage, PlantCommand, TelemetryRates

__all__ = [
    "Commander",
    "CommandLong",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_INJECT_FAILURE",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
]

# MAVLink numbers used here (common dialect), kept local so the commander needs no pymavlink.
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_INJECT_FAILURE = 420
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAX_AWAITING_PLANT = 8  # forwarded failure injections whose plant verdict is still owed to the ground
FAILURE_UNIT_SYSTEM_MOTOR = 101
FAILURE_UNIT_SYSTEM_SERVO = 102
FAILURE_UNIT_SENSOR_GPS = 4
GPS_TYPES_FORWARDED = (0, 1, 4)  # OK, OFF (no fixes), WRONG (param4 = north offset, m): the plant's sensors
FAILURE_TYPES_FORWARDED = (0, 1, 2, 4, 5)  # OK, OFF, STUCK, WRONG, SLOW: what the plant applies
FAILURE_TYPES_DECLARED = {1: ActuatorStatus.OFF, 2: ActuatorStatus.STUCK, 5: ActuatorStatus.SLOW}

OVERRUN_HOLD_S = 1.0  # DEADLINE_OVERRUN clears after this long without an overrun
HOLD_WAITS_FOR_S = 30.0  # the ground-loss hold waits only for uploaded setpoints due within this (FCS s)

LOGGER = logging.getLogger(__name__)


@dataclass(frozen=True)
class CommandLong:
    """A COMMAND_LONG from the ground (already addressed to this FCS)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


class Commander:
    """The ground's requests and the link's facts, acting on ``step`` (module docstring).

    Parameters
    ----------
    step
        The control step (armed state, controller, queue, faults).
    outbox
        Where notices and forwarded plant commands wait.
    rates
        The telemetry rates MAV_CMD_SET_MESSAGE_INTERVAL changes.
    watchdog
        The ground-link watchdog (its timeout is the parameter FS_GCS_TIMEOUT_S).
    realtime
        Whether the FCS runs in real time (only then does a ground-link loss engage the position hold).
    """

    def __init__(self, step: ControlStep, outbox: Outbox, rates: TelemetryRates, *,
                 watchdog: GroundLinkWatchdog | None = None, realtime: bool = False) -> None:
        self._step = step
        self._outbox = outbox
        self._rates = rates
        self._n = step.vehicle.n_thrusters
        self._last_overrun_s: float | None = None
        self.watchdog = watchdog if watchdog is not None else GroundLinkWatchdog()
        self.realtime = realtime
        self._hold_pending = False  # this loss of the ground link still owes a position hold
        self._hold_deferred_told = False
        self._awaiting_plant: deque[tuple[int, int]] = deque()  # who asked, per forwarded injection, in order

    # ================================================================== COMMAND_LONG

    def command(self, cmd: CommandLong, *, plant_reachable: bool) -> list[GroundMessage]:
        """COMMAND_LONG from the ground, answered by COMMAND_ACK (plus STATUSTEXTs)."""
        if cmd.command == MAV_CMD_COMPONENT_ARM_DISARM:
            result = self._arm_disarm(cmd.params[0], cmd.params[1], plant_reachable)
        elif cmd.command == MAV_CMD_DO_SET_MODE:
            result = self._set_mode(cmd.params[1])
        elif cmd.command == MAV_CMD_INJECT_FAILURE:
            result = self._inject_failure(cmd, plant_reachable)
        elif cmd.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(cmd.params[0], cmd.params[1])
        else:
            result = MAV_RESULT_UNSUPPORTED
        out = self._outbox.drain_ground()
        out.append(CommandAck(cmd.command, result, cmd.source_system, cmd.source_component))
        return out

    def arm(self, armed: bool) -> None:
        """Arm, or disarm safely: in flight (armed) the thrusts ramp to 0 at their rate limits first."""
        if armed:
            self._step.set_armed(True)
        else:
            self._step.begin_disarm()

    def _arm_disarm(self, p1: float, p2: float, plant_reachable: bool) -> int:
        if p1 == 1.0:
            if not self._step.armed and not plant_reachable:  # a pre-arm check: nothing to fly yet
                self._outbox.text(Severity.WARNING, "arm refused: no plant heard on the simulation link yet (a plant "
                                  "with another key is refused: see the FCS's wrong-key line)")
                return MAV_RESULT_TEMPORARILY_REJECTED
            self.arm(True)
        elif p1 == 0.0:
            if self._step.armed and p2 != FORCE_DISARM_MAGIC:
                self._outbox.text(Severity.WARNING, "disarm refused: armed in flight (param2 = 21196 forces it: "
                                  "the thrusts then ramp to 0 at their rate limits)")
                return MAV_RESULT_DENIED
            self.arm(False)
        else:
            self._outbox.text(Severity.WARNING, f"ARM_DISARM param1 must be 0 or 1 (got {p1})")
            return MAV_RESULT_DENIED
        return MAV_RESULT_ACCEPTED

    def _set_mode(self, custom_mode: float) -> int:
        try:
            mode = ControlMode(int(custom_mode)) if float(custom_mode).is_integer() else None
        except (ValueError, OverflowError):
            mode = None
        if mode is None:
            self._outbox.text(Severity.WARNING, f"DO_SET_MODE: unknown custom mode {custom_mode}")
            return MAV_RESULT_DENIED
        request = ModeRequest(mode)
        superseded = self._superseded(0.0, request)
        try:
            self._step.queue.push(0.0, request)
        except SetpointError as err:
            self._outbox.text(Severity.WARNING, f"DO_SET_MODE refused: {err}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        self._tell_superseded(request, superseded)
        return MAV_RESULT_ACCEPTED

    def _superseded(self, effect_time_s: float, item: TimedItem) -> int:
        """While disarmed, how many items waiting for the arm ``item`` (due at once) supersedes: those due by now
        that set no channel ``item`` does not (:mod:`fcs.step.at_arm`: only the last per channel counts at arm)."""
        step = self._step
        mine = channels(item)
        if step.armed or not mine or effect_time_s > step.now_s:
            return 0
        return step.queue.count(lambda other: bool(channels(other)) and channels(other) <= mine, step.now_s)

    def _tell_superseded(self, item: TimedItem, superseded: int) -> None:
        if superseded:
            self._outbox.text(Severity.NOTICE, f"{describe(item)} supersedes {superseded} earlier one(s) waiting "
                              "for the arm: only the last per channel and the last mode count at arm")

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        if not (math.isfinite(msg_id) and float(msg_id).is_integer()):
            return MAV_RESULT_DENIED
        try:
            self._rates.set_interval_us(int(msg_id), interval_us)
        except KeyError:
            return MAV_RESULT_UNSUPPORTED
        except ValueError as err:
            self._outbox.text(Severity.WARNING, f"SET_MESSAGE_INTERVAL refused: {err}")
            return MAV_RESULT_DENIED
        return MAV_RESULT_ACCEPTED

    def _inject_failure(self, cmd: CommandLong, plant_reachable: bool) -> int:
        p = cmd.params
        unit, kind, instance, target = p[0], p[1], p[2], p[5]
        text = self._outbox.text
        if not math.isnan(p[4]) and not math.isfinite(p[4]):
            text(Severity.WARNING, f"INJECT_FAILURE refused: non-finite time (param5 = {p[4]:g})")
            return MAV_RESULT_DENIED
        if unit == FAILURE_UNIT_SENSOR_GPS:
            return self._inject_gps_failure(cmd, plant_reachable)
        if unit not in (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_UNIT_SYSTEM_SERVO) or kind not in FAILURE_TYPES_FORWARDED:
            text(Severity.WARNING, f"INJECT_FAILURE refused: unit {unit:g} type {kind:g} unsupported")
            return MAV_RESULT_UNSUPPORTED
        if not (math.isfinite(instance) and float(instance).is_integer() and 0 <= instance <= self._n):
            text(Severity.WARNING, f"INJECT_FAILURE refused: instance must be 0..{self._n} (got {instance:g})")
            return MAV_RESULT_DENIED
        fcs_only = target == 1.0
        if not fcs_only and not (math.isnan(target) or target == 0.0):
            text(Severity.WARNING, f"INJECT_FAILURE refused: param6 must be 0 or 1 (got {target:g})")
            return MAV_RESULT_DENIED
        if not fcs_only:
            return self._forward_to_plant(cmd, plant_reachable)
        if kind == 0:
            status = ActuatorStatus.HEALTHY
        elif int(kind) in FAILURE_TYPES_DECLARED:
            status = FAILURE_TYPES_DECLARED[int(kind)]
        else:
            text(Severity.WARNING, f"INJECT_FAILURE refused: type {kind:g} cannot be declared in the FCS")
            return MAV_RESULT_UNSUPPORTED
        offset = 0 if unit == FAILURE_UNIT_SYSTEM_MOTOR else self._n
        thrusters = range(self._n) if instance == 0 else [int(instance) - 1]
        effect_s = p[4] if not math.isnan(p[4]) and p[4] > 0.0 else 0.0  # NaN (unset) or <= 0: at once
        if (ahead := self._too_far_ahead(effect_s)) is not None:
            text(Severity.WARNING, f"INJECT_FAILURE refused: {ahead}")
            return MAV_RESULT_DENIED
        try:
            self._step.queue.push(effect_s, FailureDeclaration(tuple(offset + t for t in thrusters), status))
        except SetpointError as err:
            text(Severity.WARNING, f"INJECT_FAILURE refused: {err}")
            return MAV_RESULT_TEMPORARILY_REJECTED
        return MAV_RESULT_ACCEPTED

    def _too_far_ahead(self, effect_time_s: float) -> str | None:
        """Why an effect time lies too far ahead (more than MAX_EFFECT_AHEAD_S past the FCS's now), or None."""
        if effect_time_s > self._step.now_s + MAX_EFFECT_AHEAD_S:
            return (f"effect time {effect_time_s:g} s is more than {MAX_EFFECT_AHEAD_S:g} s ahead of "
                    f"{self._step.now_s:g} s")
        return None

    def _inject_gps_failure(self, cmd: CommandLong, plant_reachable: bool) -> int:
        """A GPS failure is the plant's (its sensors): forwarded when the FCS flies on its estimator."""
        text = self._outbox.text
        kind, instance, target = cmd.params[1], cmd.params[2], cmd.params[5]
        if self._step.estimator is None or kind not in GPS_TYPES_FORWARDED:
            text(Severity.WARNING, f"INJECT_FAILURE refused: GPS type {kind:g} unsupported"
                 + (" (the FCS flies on the plant's true state, without sensors)" if self._step.estimator is None
                    else ""))
            return MAV_RESULT_UNSUPPORTED
        if instance not in (0.0, 1.0) or not (math.isnan(target) or target == 0.0):
            text(Severity.WARNING,
                 f"INJECT_FAILURE refused: GPS needs instance 0/1 and param6 0 (got {instance:g}, {target:g})")
            return MAV_RESULT_DENIED
        return self._forward_to_plant(cmd, plant_reachable)

    def _forward_to_plant(self, cmd: CommandLong, plant_reachable: bool) -> int:
        """Forward a failure injection the plant judges (its limits, its sensors): IN_PROGRESS now, the plant's
        own verdict later (:meth:`plant_verdict`), as MAVLink answers its long-running commands."""
        text = self._outbox.text
        if not plant_reachable:
            text(Severity.WARNING, "INJECT_FAILURE refused for now: no plant on the simulation link yet")
            return MAV_RESULT_TEMPORARILY_REJECTED
        if len(self._awaiting_plant) >= MAX_AWAITING_PLANT:
            text(Severity.WARNING, f"INJECT_FAILURE refused: {len(self._awaiting_plant)} injections still wait "
                                   f"for the plant's answer")
            return MAV_RESULT_TEMPORARILY_REJECTED
        params = tuple(float(v) for v in cmd.params)
        self._outbox.to_plant(PlantCommand(MAV_CMD_INJECT_FAILURE, params))  # type: ignore[arg-type]
        self._awaiting_plant.append((cmd.source_system, cmd.source_component))
        return MAV_RESULT_IN_PROGRESS

    def plant_verdict(self, command: int, result: int, reason: str = "") -> list[GroundMessage]:
        """The plant's COMMAND_ACK of a forwarded injection: the final COMMAND_ACK to the ground station that
        asked (oldest first), after a STATUSTEXT with the plant's reason when it refused. An answer nobody
        waits for is logged and dropped."""
        if command != MAV_CMD_INJECT_FAILURE or not self._awaiting_plant or result == MAV_RESULT_IN_PROGRESS:
            LOGGER.info("plant answer %d to command %d dropped (none awaited)", result, command)
            return []
        system, component = self._awaiting_plant.popleft()
        if result != MAV_RESULT_ACCEPTED:
            self._outbox.text(Severity.WARNING, f"INJECT_FAILURE refused by the plant (result {result})"
                              + (f": {reason}" if reason else ""))
        out = self._outbox.drain_ground()
        out.append(CommandAck(command, result, system, component))
        return out

    # ================================================================== setpoints

    def submit(self, effect_time_s: float, item: TimedItem) -> list[GroundMessage]:
        """Queue a setpoint (or mode request / FCS-only declaration) for ``effect_time_s`` (FCS s).

        A setpoint is judged on receipt when a state is known (the sender hears a refusal at once); the real
        application at the effect time judges it again. A refusal raises SETPOINT_REJECTED (latched 1 s) with
        a STATUSTEXT and changes nothing.
        """
        step = self._step
        if (ahead := self._too_far_ahead(effect_time_s)) is not None:
            return self.reject_setpoint(f"setpoint rejected: {ahead}")
        if isinstance(item, SETPOINT_TYPES):
            try:
                step.judge_setpoint(item)
            except (SetpointRejected, ValueError) as err:
                return self.reject_setpoint(f"setpoint rejected on receipt: {err}")
        superseded = self._superseded(effect_time_s, item)
        try:
            step.queue.push(effect_time_s, item)
        except SetpointError as err:
            return self.reject_setpoint(f"setpoint rejected: {err}")
        self._tell_superseded(item, superseded)
        if isinstance(item, SETPOINT_TYPES):
            step.faults.clear(Fault.FAILSAFE_HOLD, "new setpoint from the ground", step.now_s)
        return self._outbox.drain_ground()

    def reject_setpoint(self, reason: str) -> list[GroundMessage]:
        """A setpoint refused (or one the link could not even decode): SETPOINT_REJECTED with ``reason``."""
        self._step.reject_setpoint(reason)
        return self._outbox.drain_ground()

    # ================================================================== link and scheduler facts

    def ground_heartbeat(self, now_s: float) -> None:
        """A ground HEARTBEAT at ``now_s`` (the FCS's monotonic clock): GROUND_LINK_LOST clears (a hold stays)."""
        if self.watchdog.heartbeat(now_s) is LinkChange.BACK:
            self._hold_pending = False
            self._step.faults.clear(Fault.GROUND_LINK_LOST, "ground HEARTBEAT received", self._step.now_s)

    def watch_ground_link(self, now_s: float) -> None:
        """The ground-link watchdog at ``now_s`` (monotonic): GROUND_LINK_LOST, and in real time the hold.

        The position hold engages once per loss, only while armed (not disarming) and only when no uploaded
        setpoint is due within HOLD_WAITS_FOR_S (an uploaded timeline flies on; the hold follows once it
        is done, should the link still be lost then; a far-future setpoint does not defer it). The hold is the
        FCS's own item: it takes a reserved slot of the queue, so a queue the ground filled cannot refuse it.
        """
        step = self._step
        if self.watchdog.check(now_s) is LinkChange.LOST:
            self._hold_pending = self.realtime
            self._hold_deferred_told = False
            step.faults.set(Fault.GROUND_LINK_LOST, f"no ground HEARTBEAT for {self.watchdog.timeout_s:g} s",
                            step.now_s)
        if not self._hold_pending:
            return
        if not step.armed or step.disarming:
            self._hold_pending = False
            return
        waiting = step.queue.count(lambda item: isinstance(item, SETPOINT_TYPES), step.now_s + HOLD_WAITS_FOR_S)
        if waiting:
            if not self._hold_deferred_told:
                self._hold_deferred_told = True
                LOGGER.warning("ground link lost: %d uploaded setpoint(s) still queued; the hold waits for them",
                               waiting)
            return
        self._hold_pending = False
        silence_s = self.watchdog.silence_s(now_s)
        reason = f"ground link lost for {silence_s:.1f} s: holding position until the ground sends a setpoint"
        step.faults.set(Fault.FAILSAFE_HOLD, reason, step.now_s)
        if not step.queue.count(lambda item: isinstance(item, PositionHold)):  # at most one waits
            step.queue.push(0.0, PositionHold(reason), own=True)

    def report_overrun(self, t_s: float, overran: bool) -> None:
        """Real-time scheduler: the last tick overran its deadline (flag up, cleared after 1 s without).

        The deadline is the command's: only a tick whose command flies the vehicle (armed, a forced disarm's ramp
        included) can miss it. A disarmed tick sends no command before the first arm and thrust 0 after (the plant
        applies it the same, late or not), so its lateness is no DEADLINE_OVERRUN; the loop statistics still count
        every late tick. On a loaded machine an idle FCS's ticks end late because the OS did not run it (measured:
        12-19 ms of wall time for 0.7 ms of CPU, no garbage collection), which the flag used to report as a fault.
        """
        faults = self._step.faults
        if overran and self._step.armed:
            self._last_overrun_s = t_s
            faults.set(Fault.DEADLINE_OVERRUN, f"tick ended after its deadline at {t_s:.2f} s", t_s)
        elif self._last_overrun_s is not None and t_s - self._last_overrun_s >= OVERRUN_HOLD_S:
            faults.clear(Fault.DEADLINE_OVERRUN, f"no overrun for {OVERRUN_HOLD_S:g} s", t_s)
            self._last_overrun_s = None
