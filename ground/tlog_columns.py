"""A tlog's packets of one source decoded at once into columns: one numpy record array per message id.

Reading a flight's tlog is the analysis's largest cost, and it was mostly Python per packet (docs/performance.md,
"Campaigns"). Here the records are framed in one pass over their lengths (:func:`packet_starts`), the headers of all
of them are read as arrays, and the packets of each wanted message id are gathered into one zero-padded byte matrix,
checked against their CRCs and viewed as a structured array whose fields are the message's, in wire order, built
from pymavlink's own tables (the payload's struct format and field names): ``columns[msgid]["time_usec"]``. The
checks and conversions are those of pymavlink's ``MAVLink.decode``: the CRC with the message's CRC extra (a packet
that fails it is left out), a trimmed MAVLink 2 payload zero-padded, a longer one cut to the fields this dialect
knows; char arrays are numpy bytes (``S10``), whose trailing NULs numpy drops. The signature is not checked: a tlog
holds only what the ground link accepted (``ground.link``). tests/ground/test_tlog_columns.py holds every message of
the dialect to pymavlink's decode, MAVLink 1 and 2, signed or not.

Sequence numbers are counted as :class:`ground.tlog.SequenceTracker` counts them, over every packet of the source
(whatever its id or CRC).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
from fastcrc.crc16 import mcrf4xx

from ground.tlog import (CRC_LEN, HEADER_LEN_V1, HEADER_LEN_V2, IFLAG_SIGNED, MAGIC_V1, MAGIC_V2, SIGNATURE_LEN,
                         TIMESTAMP, TlogFormatError, iter_records)
from plumbing.dialect import mavlink2

__all__ = ["SourceColumns", "packet_starts", "payload_dtype", "read_source"]

_TOKEN = re.compile(r"(\d*)([a-zA-Z?])")
_NUMPY = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1",
          "f": "<f4", "d": "<f8", "c": "S1", "?": "?"}
_dtypes: dict[int, np.dtype] = {}


@dataclass(frozen=True)
class SourceColumns:
    """What one source (sysid, compid) sent, as the tlog holds it."""

    columns: dict[int, np.ndarray]  # msgid -> structured array, one row per packet with a good CRC, in file order
    packets: int                    # every packet of the source
    lost: int                       # sequence-number gaps, as SequenceTracker counts them
    out_of_order: int


def payload_dtype(msgid: int) -> np.dtype | None:
    """The structured dtype of message ``msgid``'s payload (wire order, pymavlink's field names); None for an id
    the dialect lacks."""
    if msgid in _dtypes:
        return _dtypes[msgid]
    cls = mavlink2.mavlink_map.get(msgid)
    if cls is None:
        return None
    fields = []
    tokens = _TOKEN.findall(cls.unpacker.format.lstrip("<"))
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens, strict=True):
        n = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{n}"))
        else:
            fields.append((name, _NUMPY[code], (n,)) if n > 1 else (name, _NUMPY[code]))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:  # pragma: no cover - a dialect this parser does not understand
        raise ValueError(f"{cls.msgname}: {dtype.itemsize} bytes from {cls.unpacker.format!r}, struct says "
                         f"{cls.unpacker.size}")
    _dtypes[msgid] = dtype
    return dtype


def packet_starts(data: bytes, where: str) -> np.ndarray:
    """The offsets of the MAVLink packets of a tlog's bytes (each after its 8-byte timestamp), framed from their
    headers' lengths.

    Raises
    ------
    TlogFormatError
        At the first record that is not a timestamp followed by a whole MAVLink packet (as
        :func:`ground.tlog.iter_tlog` says it).
    """
    starts: list[int] = []
    append = starts.append
    size = len(data)
    offset = 0
    stamp = TIMESTAMP.size
    try:
        while offset < size:
            start = offset + stamp
            magic = data[start]
            if magic == MAGIC_V2:
                end = start + HEADER_LEN_V2 + data[start + 1] + CRC_LEN + (
                    SIGNATURE_LEN if data[start + 2] & IFLAG_SIGNED else 0)
            elif magic == MAGIC_V1:
                end = start + HEADER_LEN_V1 + data[start + 1] + CRC_LEN
            else:
                break
            if end > size:
                break
            append(start)
            offset = end
    except IndexError:
        pass
    if offset < size:  # the record reader names what is wrong, and where
        for _ in iter_records(data, where, offset):
            pass
        raise TlogFormatError(where, offset, "not a whole record")  # pragma: no cover - iter_tlog raised
    return np.asarray(starts, dtype=np.int64)


def read_source(path: str | Path, sysid: int, compid: int, msgids: Iterable[int]) -> SourceColumns:
    """The packets of ``msgids`` that source (``sysid``, ``compid``) sent, decoded into columns
    (:class:`SourceColumns`); ids with no packet have no entry.

    Raises
    ------
    TlogFormatError
        When the file is not a sequence of whole records.
    """
    path = Path(path)
    data = path.read_bytes()
    starts = packet_starts(data, str(path))
    buf = np.frombuffer(data, dtype=np.uint8)
    v2 = buf[starts] == MAGIC_V2
    seq_at = starts + np.where(v2, 4, 2)
    mine = (buf[seq_at + 1] == sysid) & (buf[seq_at + 2] == compid)
    starts, v2, seq_at = starts[mine], v2[mine], seq_at[mine]
    seq = buf[seq_at].astype(np.int64)
    gaps = (np.diff(seq) - 1) & 0xFF
    lost = int(gaps[gaps <= 128].sum())
    out_of_order = int(np.count_nonzero(gaps > 128))
    header = np.where(v2, HEADER_LEN_V2, HEADER_LEN_V1)
    msgid = buf[starts + 5].astype(np.int64)  # MAVLink 1's id; MAVLink 2's is three bytes from byte 7
    if v2.any():
        at = starts[v2]
        msgid[v2] = buf[at + 7].astype(np.int64) | (buf[at + 8].astype(np.int64) << 8) | (
            buf[at + 9].astype(np.int64) << 16)
    length = buf[starts + 1].astype(np.int64)
    columns: dict[int, np.ndarray] = {}
    for wanted in sorted(set(msgids)):
        dtype = payload_dtype(wanted)
        rows = np.flatnonzero(msgid == wanted)
        if dtype is None or rows.size == 0:
            continue
        columns[wanted] = _decode(data, buf, starts[rows], header[rows], length[rows], dtype,
                                  mavlink2.mavlink_map[wanted].crc_extra)
    return SourceColumns(columns=columns, packets=int(starts.size), lost=lost, out_of_order=out_of_order)


def _decode(data: bytes, buf: np.ndarray, starts: np.ndarray, header: np.ndarray, length: np.ndarray,
            dtype: np.dtype, crc_extra: int) -> np.ndarray:
    """The payloads of the packets at ``starts`` (one message id) with a good CRC, as a ``dtype`` array."""
    payload = starts + header
    crc_at = payload + length
    extra = bytes((crc_extra,))
    stored = buf[crc_at].astype(np.int64) | (buf[crc_at + 1].astype(np.int64) << 8)
    computed = np.fromiter((mcrf4xx(data[a + 1:b] + extra, 0xFFFF) for a, b in zip(starts.tolist(), crc_at.tolist())),
                           dtype=np.int64, count=starts.size)
    good = stored == computed
    payload, length = payload[good], length[good]
    size = dtype.itemsize
    matrix = np.zeros((payload.size, size), dtype=np.uint8)
    columns = np.arange(size)
    inside = columns[None, :] < length[:, None]  # a trimmed payload's missing tail stays zero; a longer one is cut
    index = payload[:, None] + columns[None, :]
    matrix[inside] = buf[index[inside]]
    return matrix.view(dtype).reshape(payload.size)
