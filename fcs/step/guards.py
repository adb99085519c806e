"""Guards: what the control step does instead of controlling, and the armed state.

- a missing / stale state (real time: none new for :data:`STALE_PERIODS` periods), a non-positive time step, or a
  non-finite state or tau_c holds the last valid command (within limits by construction: it is a command already
  sent) and raises STATE_STALE / NONFINITE_GUARDED;
- no estimate yet: the last command is held, else the actuator readings are commanded (the vehicle holds its trim);
- disarmed: every thrust 0, tilts held, mode bit clear;
- a forced disarm (:meth:`Guards.begin_disarm`, :mod:`fcs.failsafe`) ramps every thrust down by its rate limit
  times dt per step, tilts hold the last command, the mode bit stays set (fault DISARMING) until every thrust
  command is 0, and only then the FCS is disarmed.
"""

from __future__ import annotations

import math

import numpy as np

from fcs.faults import Fault, Severity
from fcs.step.context import StepContext
from fcs.step.detection import DetectionStage
from fcs.step.output import Recorder, StepOutput, frozen
from fcs.step.state_source import PlantState, SensorState, finite_values
from fcs.setpoints import TimedQueue
from fcs.step.guidance import PositionHold, TimedItem

__all__ = ["Guards", "STALE_PERIODS"]

STALE_PERIODS = 3  # STATE_STALE after this many steps without a new state (architecture §6)


class Guards:
    """State admission, the holds, the disarmed step and the disarm ramp (module docstring).

    Parameters
    ----------
    context
        The stages' shared state.
    detection
        The detector the commands go to (and, in a hold after a non-finite tau_c, the readings).
    recorder
        Builds the records.
    queue
        The timed items waiting for their effect time (shared with guidance and the commander): a disarm drops
        what the ground queued in it.
    """

    def __init__(self, context: StepContext, detection: DetectionStage, recorder: Recorder,
                 queue: TimedQueue[TimedItem]) -> None:
        vehicle = context.vehicle
        self._ctx = context
        self._queue = queue
        self._detection = detection
        self._recorder = recorder
        self._rate_step = np.asarray(vehicle.rate_limit, dtype=float) * context.dt_s
        self._thrust_floor = np.maximum(context.u_min[: context.n], 0.0)  # where a disarm ramp ends
        self.last_valid_x: np.ndarray | None = None
        self._last_t_s: float | None = None
        self._last_time_usec: int = 0
        self._steps_without_state = 0

    # ------------------------------------------------------------------ the armed state

    def set_armed(self, armed: bool) -> None:
        """Arm or disarm at once (disarmed: every thrust commanded 0, mode bit clear). The commander decides
        whether; a disarm in flight goes through :meth:`begin_disarm`. Arming during a disarm ramp ends the ramp
        and control resumes from the last command (references := the state then)."""
        ctx = self._ctx
        if armed and ctx.disarming:
            ctx.disarming = False
            ctx.started = False
            ctx.faults.clear(Fault.DISARMING, "re-armed: control resumes from the last command", ctx.now_s)
            return
        if armed == ctx.armed:
            return
        ctx.armed = armed
        if armed:
            ctx.armed_once = True
        ctx.started = False
        if armed:
            ctx.outbox.text(Severity.NOTICE, "armed")
            return
        # The flight is over: what the ground had queued for it (an ACM's timeline, its failures) is not the next
        # flight's (docs/decisions/guidance.md GDN-5); the failsafe's own hold stays with its fault bit.
        dropped = self._queue.drop(lambda item: not isinstance(item, PositionHold))
        ctx.outbox.text(Severity.NOTICE, "disarmed: thrust 0" + (
            f"; the flight's {dropped} queued setpoint(s)/mode(s)/failure(s) dropped" if dropped else ""))

    def begin_disarm(self) -> None:
        """Forced disarm: ramp every thrust to 0 at its rate limit, then disarm (module docstring).

        Before any command was sent the ramp starts from the measured actuator positions of the next state (the
        plant holds its initial actuators until it hears a command); with every thrust already at 0 it disarms
        at once.
        """
        ctx = self._ctx
        if not ctx.armed or ctx.disarming:
            return
        if ctx.last_command is not None and not np.any(ctx.last_command[: ctx.n] > self._thrust_floor):
            self.set_armed(False)
            return
        ctx.disarming = True
        ctx.faults.set(Fault.DISARMING, "forced disarm: thrusts ramping to 0 at their rate limits, armed until "
                       "then", ctx.now_s)

    # ------------------------------------------------------------------ admission of a state

    def admit(self, state: PlantState | None, t_s: float) -> tuple[np.ndarray, float] | None:
        """This step's own copy of the state's values and the time step, or None when a guard holds instead
        (:meth:`hold` then answers)."""
        faults = self._ctx.faults
        dt_s = self._ctx.dt_s if self._last_t_s is None else t_s - self._last_t_s
        if state is None:
            self._steps_without_state += 1
            if self._steps_without_state >= STALE_PERIODS:
                faults.set(Fault.STATE_STALE, f"no new state for {self._steps_without_state} periods", t_s)
            return None
        self._steps_without_state = 0
        self._last_time_usec = int(state.time_usec)
        x = np.array(state.x, dtype=float)  # this step's own copy: the controller's input, its record, the last valid
        if finite_values(x, (6,)) is None:
            faults.set(Fault.NONFINITE_GUARDED, f"non-finite state at {t_s:.2f} s", t_s)
            return None
        if self._last_t_s is not None and dt_s <= 0.0:
            faults.set(Fault.STATE_STALE, f"time did not advance ({dt_s:+.3f} s)", t_s)
            return None
        faults.clear(Fault.STATE_STALE, "new state", t_s)
        self.last_valid_x = frozen(x)
        self._last_t_s = t_s
        return x, dt_s

    def demand_finite(self, tau_c: np.ndarray, t_s: float) -> bool:
        """The tau_c guard: a non-finite demand never reaches the allocator (NONFINITE_GUARDED)."""
        faults = self._ctx.faults
        if finite_values(tau_c, (3,)) is None:
            faults.set(Fault.NONFINITE_GUARDED, f"non-finite tau_c {tau_c.tolist()}", t_s)
            return False
        faults.clear(Fault.NONFINITE_GUARDED, "state and tau_c finite", t_s)
        return True

    # ------------------------------------------------------------------ steps that do not control

    def hold(self, t_s: float, state: PlantState | None, observe: np.ndarray | None = None) -> StepOutput | None:
        """Hold the last valid command (it was sent before, so it is within every limit)."""
        ctx = self._ctx
        if ctx.last_command is None:
            return None
        command = ctx.last_command  # read-only, like every command the step keeps
        if observe is not None:
            self._detection.detect(observe, t_s)
        self._detection.advance(command)
        time_usec = self._last_time_usec if state is None else int(state.time_usec)
        record = self._recorder.record(t_s, time_usec, self.last_valid_x, None, None, command)
        return StepOutput(command, ctx.armed, record, False)

    def waiting(self, t_s: float, state: SensorState, measured: np.ndarray | None) -> StepOutput:
        """No estimate yet: hold the last command, else command the readings (disarmed: thrusts 0)."""
        ctx = self._ctx
        n = ctx.n
        if ctx.last_command is not None:
            command = ctx.last_command
        else:
            base = measured if measured is not None else ctx.vehicle.hover_trim()
            command = np.clip(base, ctx.u_min, ctx.u_max)
            if not ctx.armed:
                command[:n] = np.clip(0.0, ctx.u_min[:n], ctx.u_max[:n])
            frozen(command)
        self._detection.advance(command)
        if ctx.armed_once:
            ctx.last_command = command
        self._last_time_usec = int(state.time_usec)
        record = self._recorder.record(t_s, int(state.time_usec), None, None, None, command)
        return StepOutput(command, ctx.armed, record, True)

    def disarmed(self, t_s: float, state: PlantState, x: np.ndarray, measured: np.ndarray | None) -> StepOutput:
        """Disarmed: every thrust 0, tilts held (the last command's, else the readings', else 90 deg)."""
        ctx = self._ctx
        n = ctx.n
        if ctx.last_command is not None:
            tilts = ctx.last_command[n:]
        elif measured is not None:
            tilts = measured[n:]
        else:
            tilts = np.clip(np.full(n, math.pi / 2.0), ctx.u_min[n:], ctx.u_max[n:])
        command = np.clip(np.concatenate([np.zeros(n), tilts]), ctx.u_min, ctx.u_max)
        self._detection.observe_disarmed(measured, t_s)
        self._detection.advance(command)
        if ctx.armed_once:
            # Before the first arm no command reaches the plant (both clocks gate it), so none counts as sent:
            # arming then starts the allocator from the measured positions, as in lockstep.
            ctx.last_command = command
        ctx.faults.clear(Fault.NONFINITE_GUARDED, "state finite", t_s)
        record = self._recorder.record(t_s, int(state.time_usec), x, None, None, frozen(command), state.estimate)
        return StepOutput(command, False, record, True)

    def disarm_ramp(self, t_s: float, state: PlantState, x: np.ndarray, measured: np.ndarray | None) -> StepOutput:
        """One step of a forced disarm: thrusts down by rate x dt (never below 0), tilts held; disarmed at 0."""
        ctx = self._ctx
        n = ctx.n
        if ctx.last_command is not None:
            last = ctx.last_command
        else:  # nothing sent yet: ramp from where the actuators are, as arming would start from there
            last = np.clip(measured if measured is not None else ctx.vehicle.hover_trim(), ctx.u_min, ctx.u_max)
        thrust = np.maximum(last[:n] - self._rate_step[:n], self._thrust_floor)
        command = np.concatenate([thrust, last[n:]])
        self._detection.observe_disarmed(measured, t_s)  # a ramp is no failure evidence
        self._detection.advance(command)
        ctx.last_command = frozen(command)
        if np.all(thrust <= self._thrust_floor):
            ctx.disarming = False
            ctx.faults.clear(Fault.DISARMING, "every thrust at 0", t_s)
            self.set_armed(False)
        record = self._recorder.record(t_s, int(state.time_usec), x, None, None, command, state.estimate)
        return StepOutput(command, ctx.armed, record, True)
