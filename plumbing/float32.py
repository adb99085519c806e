"""The 32-bit float a MAVLink float field carries (a COMMAND_LONG parameter, PARAM_SET's and PARAM_VALUE's value).

One rounding for everyone who must judge a value as it will arrive: the ground station before it sends a failure
factor or a parameter, and the parameter check both ends share (:mod:`plumbing.param_specs`).
"""

from __future__ import annotations

import math
import struct

__all__ = ["FLOAT32_MAX", "as_float32"]

FLOAT32_MAX = struct.unpack("<f", b"\xff\xff\x7f\x7f")[0]  # the largest finite 32-bit float (a float field's)


def as_float32(value: float) -> float:
    """``value`` as a message's 32-bit float field carries it: rounded to nearest, +-inf beyond
    :data:`FLOAT32_MAX`."""
    try:
        return struct.unpack("<f", struct.pack("<f", value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)
