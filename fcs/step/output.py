"""The answer of one control step and its record (:class:`~fcs.mavlink.telemetry.StepRecord`)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from fcs.allocation import AllocationResult
from fcs.control import ControlMode, ControlOutput
from fcs.estimation import Estimate
from fcs.mavlink.telemetry import StepRecord
from fcs.records import record
from fcs.step.context import StepContext

__all__ = ["StepOutput", "Recorder", "frozen"]


@record
class StepOutput:
    """The answer of one control step."""

    command_u: np.ndarray  # (2n,) SI, what HIL_ACTUATOR_CONTROLS carries (normalised on the wire)
    armed: bool
    record: StepRecord
    fresh: bool  # False when the command was held (a guard acted, or disarmed before any command)


def frozen(a: np.ndarray) -> np.ndarray:
    """``a`` itself, made read-only: for an array the step created and nothing else holds, so that the command
    sent, its record and the last command can share it without copies."""
    a.setflags(write=False)  # (cheaper than the flags object)
    return a


class Recorder:
    """Builds the step's :class:`StepRecord`: armed state, mode and fault bits as they are when it is made, read
    from ``context`` (the stages' shared state) and ``mode`` (the control mode now; POSITION before the controller
    has started)."""

    def __init__(self, context: StepContext, mode: Callable[[], ControlMode]) -> None:
        self._ctx = context
        self._mode = mode

    def record(self, t_s: float, state_time_usec: int, x: np.ndarray | None, control: ControlOutput | None,
               result: AllocationResult | None, command: np.ndarray, estimate: Estimate | None = None) -> StepRecord:
        """The record; ``x`` (the state's values) and ``command`` are this step's read-only arrays."""
        return StepRecord(t_s=t_s, state_time_usec=state_time_usec, state=x, control=control, allocation=result,
                          command_u=command, armed=self._ctx.armed, mode=int(self._mode()),
                          faults=self._ctx.faults.bits, estimate=estimate)
