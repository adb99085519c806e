"""Read-only arrays, made one way for the whole FCS (configuration values, control outputs: DESIGN §7's frozen
results that nobody downstream can change)."""

from __future__ import annotations

from typing import Iterable

import numpy as np

__all__ = ["readonly_floats"]


def readonly_floats(values: Iterable[float] | np.ndarray) -> np.ndarray:
    """A read-only float64 array of ``values`` (always a copy: the caller's list or array stays its own)."""
    array = np.array(values, dtype=float)
    array.setflags(write=False)  # (half the cost of setting it through the flags object)
    return array
