"""The detection stage: actuator failure detection (:mod:`fcs.detection`) on the readings of each state, its fault
bits and STATUSTEXTs, FCS-only declarations, and its locks handed to the allocation (from the next allocation on)."""

from __future__ import annotations

import numpy as np

from fcs.config import VehicleConfig
from fcs.detection import ActuatorStatus, DetectionEvent, DetectionSettings, FailureDetector
from fcs.faults import actuator_fault
from fcs.step.allocation import AllocationStage
from fcs.step.context import StepContext, actuator_name

__all__ = ["DetectionStage"]


class DetectionStage:
    """The failure detector and what its decisions do.

    Parameters
    ----------
    context
        The stages' shared state (faults, armed).
    allocation
        Where the locks go.
    settings
        Detection thresholds (defaults of :class:`fcs.detection.DetectionSettings`).
    """

    def __init__(self, context: StepContext, allocation: AllocationStage,
                 settings: DetectionSettings | None = None) -> None:
        vehicle: VehicleConfig = context.vehicle
        self._ctx = context
        self._allocation = allocation
        self.detector = FailureDetector(vehicle, context.dt_s, settings)

    def detect(self, measured: np.ndarray | None, t_s: float) -> None:
        """Observe this state's readings (armed or not as the FCS is), then hand the locks to the allocation."""
        if measured is not None:
            for event in self.detector.observe(measured, t_s, armed=self._ctx.armed):
                self._on_detection(event)
        self._allocation.apply_locks(self.detector, t_s)

    def observe_disarmed(self, measured: np.ndarray | None, t_s: float) -> None:
        """Readings while disarmed or ramping down: no failure evidence, the onboard model follows them."""
        if measured is not None:
            self.detector.observe(measured, t_s, armed=False)

    def advance(self, command: np.ndarray) -> None:
        """The command sent this step drives the onboard actuator model."""
        self.detector.advance(command)

    def declare(self, indices: tuple[int, ...], status: ActuatorStatus, t_s: float) -> None:
        """FCS-only declarations (HEALTHY: clear) of actuators ``indices``."""
        for j in indices:
            if status is ActuatorStatus.HEALTHY:
                event = self.detector.clear(j, t_s)
                if event is not None:
                    self._on_detection(event)
            else:
                self._on_detection(self.detector.declare(j, status, t_s))

    def _on_detection(self, event: DetectionEvent) -> None:
        faults = self._ctx.faults
        flag = actuator_fault(event.index)
        name = actuator_name(event.index, self._ctx.n)
        if event.declared:
            faults.set(flag, f"{name} {event.status.name} ({event.source}): {event.reason}", event.t_s)
        else:
            faults.clear(flag, f"{name} {event.status.name} cleared ({event.source}): {event.reason}", event.t_s)
        self._allocation.apply_locks(self.detector, event.t_s)
