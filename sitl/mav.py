"""MAVLink for the plant: the one module that fixes the dialect (MAVLink 2, common; DESIGN §5).

Every other sitl module takes ``mavlink2`` and its connections from here.
"""

from __future__ import annotations

import os
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["mavlink2", "connection"]


def connection(url: str, **kwargs: Any) -> Any:
    """``mavutil.mavlink_connection(url, dialect="common", **kwargs)`` speaking MAVLink 2.

    mavutil picks its dialect from the ``MAVLINK20`` environment variable when a connection is made
    (``set_dialect``); this is the only place in the sitl package that sets it.
    """
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    return mavutil.mavlink_connection(url, dialect="common", **kwargs)
