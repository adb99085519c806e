"""How many physics steps make a period: the one rule the plant integrates by and ``--physics-dt-ms`` is checked
against before anything starts (numpy-free, so the command line can check it at once)."""

from __future__ import annotations

import math

from plumbing.control_period import CONTROL_PERIOD_S  # the physics step must divide it

__all__ = ["CONTROL_PERIOD_S", "step_count"]

_STEP_TOLERANCE = 1e-9


def step_count(period_s: float, step_s: float, what: str) -> int:
    """Number of physics steps in ``period_s``; ValueError unless it is a positive integer."""
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"{what} must be finite and > 0 (got {period_s})")
    count = round(period_s / step_s)
    if count < 1 or abs(count * step_s - period_s) > _STEP_TOLERANCE * max(1.0, period_s):
        raise ValueError(f"{what} = {period_s} s is not an integer multiple of the physics step {step_s} s")
    return int(count)
