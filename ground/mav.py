"""MAVLink for the ground station: the one module that fixes the dialect (MAVLink 2, common; DESIGN §5).

Every other ground module takes ``mavlink2`` from here. The ground link uses raw sockets and the dialect
module; ``mavutil`` is needed only to read a tlog the way other MAVLink tools do (:func:`tlog_reader`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["mavlink2", "tlog_reader"]


def tlog_reader(path: str | Path) -> Any:
    """``mavutil.mavlink_connection`` on a tlog, decoding MAVLink 2.

    mavutil picks its dialect from the ``MAVLINK20`` environment variable when a connection is made
    (``set_dialect``); this is the only place in the ground package that sets it.
    """
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    return mavutil.mavlink_connection(str(path), dialect="common")
