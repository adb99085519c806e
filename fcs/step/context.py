"""What the stages of the control step share: the vehicle's limits, the settings in force, the fault register and
the outbox, the armed state and the last command sent (:mod:`fcs.control_step`)."""

from __future__ import annotations

import numpy as np

from fcs.config import FcsConfig, VehicleConfig
from fcs.faults import FaultRegister
from fcs.mavlink.outbox import Outbox

__all__ = ["StepContext", "actuator_name"]


class StepContext:
    """The state the stages of one FCS share (each stage keeps its own state to itself).

    Parameters
    ----------
    vehicle
        Onboard vehicle model.
    config
        FCS settings in force (an allocation change by parameter replaces them).
    faults, outbox
        The fault register, what waits to be sent.
    armed
        Start armed.
    """

    def __init__(self, vehicle: VehicleConfig, config: FcsConfig, faults: FaultRegister, outbox: Outbox,
                 armed: bool) -> None:
        self.vehicle = vehicle
        self.config = config
        self.n = vehicle.n_thrusters
        self.m = 2 * self.n
        self.dt_s = float(config.control_period_s)
        self.u_min = np.asarray(vehicle.u_min, dtype=float)
        self.u_max = np.asarray(vehicle.u_max, dtype=float)
        self.faults = faults
        self.outbox = outbox
        self.armed = armed
        self.armed_once = armed
        self.started = False  # controller/allocator initialised for the current armed period
        self.disarming = False  # a forced disarm is ramping the thrusts down
        self.last_command: np.ndarray | None = None  # last command sent (SI), read-only
        self.now_s = 0.0  # FCS time of the latest step


def actuator_name(j: int, n: int) -> str:
    """``T1``.. for thrusts, ``G1``.. for tilts (actuator index ``j`` of ``2 n``)."""
    return f"T{j + 1}" if j < n else f"G{j - n + 1}"
