"""Which ground-link packets the receiver reads as they arrive (ground/link_endpoint.py): the ids decoded at once,
the named ones kept per name (with their name's bytes in the payload), the ones that carry the FCS's clock; and the
look-ups by message type name."""

from __future__ import annotations

import struct

from plumbing.dialect import mavlink2

__all__ = ["CONTROL_IDS", "NAME_SLICES", "TIME_BOOT_MS_IDS", "U32", "is_ready", "msgid_of"]

# Message ids decoded as they arrive (everything else is recorded raw and decoded on request).
CONTROL_IDS = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
        mavlink2.MAVLINK_MSG_ID_COMMAND_ACK,
        mavlink2.MAVLINK_MSG_ID_PARAM_VALUE,
        mavlink2.MAVLINK_MSG_ID_STATUSTEXT,
    }
)
# Named messages: the newest one is kept per (msgid, name). Name field byte offsets in the payload.
NAME_SLICES = {
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT: (8, 18),      # time_boot_ms u32, value i32, name char[10]
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: (8, 18),    # time_boot_ms u32, value f32, name char[10]
    mavlink2.MAVLINK_MSG_ID_DEBUG_VECT: (20, 30),          # time_usec u64, x, y, z f32, name char[10]
}
# FCS-clock stamps (time_boot_ms, the payload's first field): the FCS's time, the one timed setpoints are due on.
# In lockstep it equals the plant's time_usec; in real time the FCS's own tick clock (started with the FCS).
TIME_BOOT_MS_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                              mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
U32 = struct.Struct("<I")


def is_ready(heartbeat: object | None) -> bool:
    """A HEARTBEAT of a system that has started (not MAV_STATE_BOOT)."""
    return heartbeat is not None and heartbeat.system_status != mavlink2.MAV_STATE_BOOT


def msgid_of(msg_type: str) -> int:
    """The id of a message type named as pymavlink names it (``"ACTUATOR_OUTPUT_STATUS"``); ValueError if unknown."""
    attr = f"MAVLINK_MSG_ID_{msg_type}"
    if not hasattr(mavlink2, attr):
        raise ValueError(f"unknown MAVLink message type {msg_type!r}")
    return int(getattr(mavlink2, attr))
