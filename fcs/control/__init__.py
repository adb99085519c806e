"""Control laws: NDI inner loop, outer position/attitude loops, pilot-command shaping, modes (paper §2.2).

Public API (used by the FCS runtime)::

    fc = FlightController(vehicle, settings)
    fc.reset(state, t_s)
    fc.command_position(...), fc.command_velocity(...), fc.command_pitch(...)   # -> list[str] notes
    out = fc.update(state, dt_s, hold_integrators=False)                       # -> ControlOutput
"""

from fcs.control.controller import (
    GAIN_NAMES,
    ControlMode,
    ControlOutput,
    FlightController,
)
from fcs.control.ndi import NdiInnerLoop
from fcs.control.shaping import SetpointRejected

__all__ = [
    "GAIN_NAMES",
    "ControlMode",
    "ControlOutput",
    "FlightController",
    "NdiInnerLoop",
    "SetpointRejected",
]
