"""Decoding whole MAVLink packets into named tuples of their fields, from pymavlink's own message tables.

Reading a tlog decodes every packet of a run (a hundred thousand for an ACM 1 flight); pymavlink's
``MAVLink.decode`` builds a message object for each. :class:`PacketDecoder` gives what the readers use instead: the
fields in pymavlink's constructor order as a named tuple (``record.time_usec``, ``record.get_type()``), with the
checks and conversions of ``MAVLink.decode`` (the CRC with the message's CRC extra, a trimmed MAVLink 2 payload
zero-padded, arrays as sequences, char arrays as bytes with the trailing NULs stripped). The signature is not
checked: a tlog holds only what the ground link accepted (``ground.link``). tests/ground/test_decode.py holds it
to pymavlink's decode for every message the FCS sends.
"""

from __future__ import annotations

import struct
from collections import namedtuple
from typing import Any, NamedTuple

from fastcrc.crc16 import mcrf4xx

from plumbing.dialect import mavlink2

__all__ = ["PacketDecoder"]

_MAGIC_V1 = 0xFE
_IFLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13
_CRC = struct.Struct("<H")


class _Layout(NamedTuple):
    record: Any            # the named-tuple type
    unpack: Any            # struct.Struct.unpack of the whole payload
    size: int
    crc_extra: bytes
    gather: tuple[tuple[int, int], ...]  # (start, count) in the unpacked tuple, constructor order
    strings: tuple[int, ...]             # constructor positions of char arrays
    plain: bool                          # no arrays, no strings: one item per field


def _layout(cls: type) -> _Layout:
    lengths = list(cls.lengths)
    starts = [sum(lengths[:j]) for j in range(len(lengths))]
    gather = tuple((starts[j], lengths[j]) for j in cls.orders)
    strings = tuple(i for i, kind in enumerate(cls.fieldtypes) if kind == "char")
    base = namedtuple(cls.msgname.title().replace("_", "") + "Fields", cls.fieldnames, rename=True)  # type: ignore[misc]
    name = cls.msgname
    record = type(base.__name__, (base,), {"__slots__": (), "get_type": lambda self: name})
    return _Layout(record, cls.unpacker.unpack, cls.unpacker.size, bytes((cls.crc_extra,)), gather, strings,
                   not strings and all(n == 1 for n in lengths))


class PacketDecoder:
    """Decoder of whole packets (one tlog record's packet) of the common dialect, MAVLink 1 or 2."""

    def __init__(self) -> None:
        self._layouts: dict[int, _Layout] = {}

    def _learn(self, msgid: int) -> _Layout | None:
        """The layout of ``msgid`` from the dialect's tables, kept for the next packet (None: unknown id)."""
        cls = mavlink2.mavlink_map.get(msgid)
        if cls is not None:
            self._layouts[msgid] = _layout(cls)
        return self._layouts.get(msgid)

    def decode(self, packet: bytes) -> Any | None:
        """The fields of ``packet`` as a named tuple; None for a bad CRC or a message id the dialect lacks."""
        if packet[0] == _MAGIC_V1:
            msgid, start = packet[5], 6
            end = len(packet) - 2
        else:
            msgid, start = packet[7] | (packet[8] << 8) | (packet[9] << 16), 10
            end = len(packet) - 2 - (_SIGNATURE_LEN if packet[2] & _IFLAG_SIGNED else 0)
        layout = self._layouts.get(msgid) or self._learn(msgid)
        if layout is None:
            return None
        if _CRC.unpack_from(packet, end)[0] != mcrf4xx(packet[1:end] + layout.crc_extra, 0xFFFF):
            return None
        payload = packet[start:end]
        size = layout.size
        if len(payload) != size:
            payload = payload + bytes(size - len(payload)) if len(payload) < size else payload[:size]
        t = layout.unpack(payload)
        if layout.plain:
            return layout.record._make([t[s] for s, _ in layout.gather])
        fields = [t[s] if n == 1 else t[s:s + n] for s, n in layout.gather]
        for i in layout.strings:
            fields[i] = fields[i].rstrip(b"\x00")
        return layout.record._make(fields)
