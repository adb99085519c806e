"""The control period every process steps by: 100 Hz (docs/architecture.md §0).

The FCS's loop, the plant's lockstep step and its sensor samples, and the ground station's telemetry samples all
count in it. The FCS reads its own from its config file (``[timing] control_period_s``, which configs/fcs.toml
sets to this value).
"""

from __future__ import annotations

__all__ = ["CONTROL_PERIOD_S", "CONTROL_PERIOD_US", "STEPS_PER_S"]

CONTROL_PERIOD_S = 0.01
STEPS_PER_S = round(1.0 / CONTROL_PERIOD_S)
CONTROL_PERIOD_US = round(CONTROL_PERIOD_S * 1e6)  # lockstep: step k is the state of time_usec = k * this
