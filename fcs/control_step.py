"""The control step: what the FCS does with one state, with no I/O and no clock.

:meth:`ControlStep.step` runs the stages of :mod:`fcs.step` in order, given the state being answered and the FCS
time:

0. the state source (:mod:`fcs.step.state_source`): the plant's truth, or the EKF's estimate of a sensor step; a
   state of the other kind is refused (not answered); without an estimate yet the guards answer (1);
1. guards (:mod:`fcs.step.guards`): a missing / stale state, a non-positive time step or a non-finite state holds
   the last valid command; disarmed, or ramping down in a forced disarm, the guards answer instead of 2-6;
2. guidance (:mod:`fcs.step.guidance`): the timed items whose effect time has come (setpoints, mode requests,
   FCS-only failure declarations), then ``FlightController.update`` (outer loops and NDI);
3. the tau_c guard (:mod:`fcs.step.guards`): a non-finite demand never reaches the allocator;
4. allocation (:mod:`fcs.step.allocation`): the allocator with effectiveness scaling and probing, its flags;
5. detection (:mod:`fcs.step.detection`) on the readings of this state; its locks go to the allocator (from the
   next allocation on);
6. output (:mod:`fcs.step.output`): the command and a :class:`~fcs.mavlink.telemetry.StepRecord`.

The stages share :class:`fcs.step.context.StepContext` (limits, settings in force, faults, armed state, last
command). A :class:`PositionHold` (the ground-link failsafe) makes the current position the position reference at
the next step. Allocator changes in flight (:meth:`ControlStep.rebuild_allocator`) are bumpless
(:mod:`fcs.step.allocation`).
"""

from __future__ import annotations

import logging
from operator import attrgetter

import numpy as np

from fcs.allocation import AllocationResult
from fcs.config import FcsConfig, VehicleConfig
from fcs.control import ControlOutput
from fcs.detection import DetectionSettings
from fcs.faults import FaultRegister
from fcs.mavlink.outbox import Outbox
from fcs.setpoints import TimedQueue
from fcs.step.allocation import AllocationStage
from fcs.step.context import StepContext, actuator_name
from fcs.step.detection import DetectionStage
from fcs.step.guards import Guards
from fcs.step.guidance import (
    LATCH_S,
    SETPOINT_TYPES,
    FailureDeclaration,
    Guidance,
    ModeRequest,
    PositionHold,
    Setpoint,
    TimedItem,
)
from fcs.step.output import Recorder, StepOutput, frozen
from fcs.step.state_source import PlantState, SensorState, StateSource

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


def _stage_attribute(stage: str, name: str, doc: str) -> property:
    """A property of the step that reads and sets the stage ``self.<stage>``'s attribute ``name`` (a test may swap
    in a stand-in)."""
    return property(attrgetter(f"{stage}.{name}"), lambda step, value: setattr(getattr(step, stage), name, value),
                    doc=doc)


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
        self.faults = faults
        self.queue = queue
        self._ctx = StepContext(vehicle, config, faults, outbox, armed)
        self._source = StateSource(self._ctx)
        self._allocation = AllocationStage(self._ctx)
        self._detection = DetectionStage(self._ctx, self._allocation, detection_settings)
        self._guidance = Guidance(self._ctx, queue, self._detection)
        self._recorder = Recorder(self._ctx, lambda: self._guidance.mode)
        self._guards = Guards(self._ctx, self._detection, self._recorder, queue)
        self.last_control: ControlOutput | None = None
        self.last_allocation: AllocationResult | None = None

    # ================================================================== state (read-only views of the stages)

    armed = property(attrgetter("_ctx.armed"), doc="Whether the commands are armed.")
    disarming = property(attrgetter("_ctx.disarming"),
                         doc="Whether a forced disarm is ramping the thrusts down (still armed until they reach 0).")
    armed_once = property(attrgetter("_ctx.armed_once"), doc="Whether the FCS has been armed at least once (the "
                                                             "lockstep answer gate, architecture §5).")
    method = property(attrgetter("_allocation.allocator.method"), doc="The running allocator method.")
    mode = property(attrgetter("_guidance.mode"), doc="The control mode (POSITION before the controller has started).")
    config = property(attrgetter("_ctx.config"),
                      doc="The settings in force (allocation changes by parameter included).")
    now_s = property(attrgetter("_ctx.now_s"), doc="FCS time of the latest step.")
    detector = property(attrgetter("_detection.detector"), doc="The actuator failure detector.")
    estimator_kind = property(attrgetter("_source.kind"), doc='``"truth"`` or ``"ekf"``: what the step flies on.')
    estimator = property(attrgetter("_source.estimator"), doc="The EKF (None when flying on the truth).")
    effectiveness = property(attrgetter("_allocation.effectiveness"),
                             doc="The thrust-effectiveness estimator (with the EKF only).")

    @property
    def last_command(self) -> np.ndarray | None:
        """A copy of the last command sent (SI), None before the first."""
        last = self._ctx.last_command
        return None if last is None else last.copy()

    controller = _stage_attribute("_guidance", "controller", "The outer loops and the NDI law.")
    allocator = _stage_attribute("_allocation", "allocator", "The running allocator (replaced when an allocation "
                                                             "parameter changes or the effectiveness does).")

    def set_armed(self, armed: bool) -> None:
        """Arm or disarm at once (:meth:`fcs.step.guards.Guards.set_armed`)."""
        self._guards.set_armed(armed)

    def begin_disarm(self) -> None:
        """Forced disarm: ramp every thrust to 0 at its rate limit, then disarm (:mod:`fcs.step.guards`)."""
        self._guards.begin_disarm()

    def rebuild_allocator(self, new_config: FcsConfig) -> None:
        """New allocator from ``new_config``: reset to the last command, locks re-applied (bumpless)."""
        self._allocation.rebuild(new_config)

    # ================================================================== setpoints

    def judge_setpoint(self, item: Setpoint) -> None:
        """Judge a setpoint's range now, on a copy of the controller (nothing changes).

        Raises SetpointRejected / ValueError with the reason when the controller would refuse it.
        """
        self._guidance.judge_setpoint(item, self._guards.last_valid_x)

    def reject_setpoint(self, reason: str) -> None:
        """SETPOINT_REJECTED (latched 1 s) with a STATUSTEXT giving ``reason``."""
        self._guidance.reject_setpoint(reason)

    # ================================================================== the control step

    def step(self, state: PlantState | SensorState | None, t_s: float) -> StepOutput | None:
        """One control step at FCS time ``t_s`` with the newest state (None: no new state this period).

        Returns None while nothing can be commanded yet (no state has ever arrived), and for a state of the
        kind this FCS does not fly on (refused).
        """
        ctx = self._ctx
        ctx.now_s = t_s
        self.faults.expire(t_s)
        if state is not None:  # 0. the state source
            if self._source.refuses(state):
                return None
            if isinstance(state, SensorState):
                estimated = self._source.estimate(state, t_s)
                if estimated is None:
                    return self._guards.waiting(t_s, state, self._source.readings(state))
                state = estimated
        admitted = self._guards.admit(state, t_s)  # 1. guards
        if state is None or admitted is None:
            return self._guards.hold(t_s, state)
        x, dt_s = admitted
        measured = self._source.readings(state)
        if not ctx.armed:
            return self._guards.disarmed(t_s, state, x, measured)
        if ctx.disarming:
            return self._guards.disarm_ramp(t_s, state, x, measured)
        if not ctx.started:
            self._start(x, t_s, measured)

        control = self._guidance.update(x, dt_s, t_s, hold_integrators=self._allocation.saturated)  # 2. guidance
        tau_c = np.asarray(control.tau_c, dtype=float)
        if not self._guards.demand_finite(tau_c, t_s):  # 3. the tau_c guard
            return self._guards.hold(t_s, state, observe=measured)
        result, command = self._allocation.allocate(tau_c, state, measured, t_s)  # 4. allocation
        self._detection.detect(measured, t_s)  # 5. detection
        self._detection.advance(command)
        ctx.last_command = frozen(command)  # 6. output
        self.last_control = control
        self.last_allocation = result
        record = self._recorder.record(t_s, int(state.time_usec), x, control, result, command, state.estimate)
        return StepOutput(command, True, record, True)

    def _start(self, x: np.ndarray, t_s: float, measured: np.ndarray | None) -> None:
        """Arming (or the first armed state): references := state, allocator from the last command sent."""
        ctx = self._ctx
        self._guidance.start(x, t_s)
        if ctx.last_command is not None:
            u0 = ctx.last_command
        elif measured is not None:
            u0 = measured
        else:
            u0 = self.vehicle.hover_trim()
        self._allocation.start(u0)
        ctx.started = True
        LOGGER.info("control started at t=%.2f s (allocator %s)", t_s, self._allocation.allocator.method)
