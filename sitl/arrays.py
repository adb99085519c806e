"""Read-only arrays, made one way for the whole plant (the vehicle's parameters, the failure table)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["readonly"]


def readonly(values: Any, dtype: Any = None) -> np.ndarray:
    """``values`` as a read-only array: an array (of ``dtype``, when given) is marked read-only in place and
    returned, anything else is converted first. For arrays the caller has just made and nobody else holds."""
    array = np.asarray(values, dtype=dtype)
    array.flags.writeable = False
    return array
