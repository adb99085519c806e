"""ground/tlog_columns.py against pymavlink's MAVLink.decode: the same field values for every message of the
dialect, signed or not, MAVLink 1 and 2, read back from a tlog; a packet with a bad CRC, an unknown id or another
source is left out (pymavlink raises on the first two); sequence gaps counted as SequenceTracker counts them;
a broken file refused as the record reader refuses it."""

from __future__ import annotations

import math
import random
import struct
from pathlib import Path

import numpy as np
import pytest

from ground.tlog import SequenceTracker, TlogFormatError, iter_tlog
from ground.tlog_columns import read_source
from plumbing.dialect import mavlink2
from tests.test_wire import CLASSES, random_message

STAMP = struct.Struct(">Q")


def _write(path: Path, packets: list[bytes]) -> None:
    path.write_bytes(b"".join(STAMP.pack(1_000_000 + i) + p for i, p in enumerate(packets)))


def _plain(value: object) -> object:
    """A column value as pymavlink gives it: Python scalars, lists for arrays, bytes for char arrays."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _same(row: np.void, theirs: object) -> None:
    for name in theirs.fieldnames:
        a, b = _plain(row[name]), getattr(theirs, name)
        if isinstance(b, str):  # pymavlink gives some char arrays as text
            b = b.encode("ascii")
        if isinstance(b, (list, tuple)):
            assert a == list(b), name
        elif isinstance(b, float) and math.isnan(b):
            assert math.isnan(a), name
        else:
            assert a == b and type(a) is type(b), (theirs.get_type(), name, a, b)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_every_message_decodes_to_pymavlinks_fields(tmp_path: Path, signed: bool) -> None:
    rng = random.Random(11)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = bytes(range(32)), True, 1
    packets = []
    for cls in CLASSES:
        for _ in range(3):
            packets.append(bytes(random_message(cls, rng).pack(mav)))
            mav.seq = (mav.seq + 1) % 256
    _write(tmp_path / "all.tlog", packets)
    source = read_source(tmp_path / "all.tlog", 1, 1, [cls.id for cls in CLASSES])
    reader = mavlink2.MAVLink(None)
    seen = {msgid: 0 for msgid in source.columns}
    for packet in packets:
        theirs = reader.decode(bytearray(packet))
        msgid = theirs.get_msgId()
        _same(source.columns[msgid][seen[msgid]], theirs)
        seen[msgid] += 1
    assert seen == {msgid: rows.size for msgid, rows in source.columns.items()}
    assert len(seen) == len(CLASSES) and source.packets == len(packets)


def test_mavlink1_corrupt_unknown_and_foreign_packets(tmp_path: Path) -> None:
    v1 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    v2 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    other = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msgid = mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT
    first = bytes(mavlink2.MAVLink_named_value_int_message(1234, b"CA_ITER", -5).pack(v1, force_mavlink1=True))
    corrupt = bytes(mavlink2.MAVLink_named_value_int_message(1244, b"CA_ITER", 7).pack(v2))
    corrupt = corrupt[:12] + bytes([corrupt[12] ^ 0x40]) + corrupt[13:]
    with pytest.raises(mavlink2.MAVError):
        mavlink2.MAVLink(None).decode(bytearray(corrupt))  # what pymavlink does with it
    unknown = bytes([0xFD, 1, 0, 0, 2, 1, 1, 0xFF, 0xFF, 0xFF, 0, 0, 0])
    foreign = bytes(mavlink2.MAVLink_named_value_int_message(1, b"CA_ITER", 99).pack(other))
    trimmed = bytes(mavlink2.MAVLink_named_value_int_message(1254, b"", 0).pack(v2))  # all of its tail trimmed
    _write(tmp_path / "mix.tlog", [first, corrupt, unknown, foreign, trimmed])
    source = read_source(tmp_path / "mix.tlog", 1, 1, [msgid, 0xFFFFFF])
    rows = source.columns[msgid]
    assert [(_plain(r["time_boot_ms"]), _plain(r["name"]), _plain(r["value"])) for r in rows] == [
        (1234, b"CA_ITER", -5), (1254, b"", 0)]
    assert list(source.columns) == [msgid] and source.packets == 4  # the foreign one is not this source's


def test_sequence_gaps_are_counted_as_the_tracker_counts_them(tmp_path: Path) -> None:
    rng = random.Random(5)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    other = mavlink2.MAVLink(None, srcSystem=2, srcComponent=1)
    packets, tracker, seq = [], SequenceTracker(), 0
    for k in range(600):
        seq = (seq + rng.choice([1, 1, 1, 2, 5, 200])) % 256  # gaps, and jumps back (a restarted source)
        mav.seq = seq
        packets.append(bytes(mavlink2.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mav)))
        tracker.observe(1, 1, seq)
        if k % 7 == 0:
            packets.append(bytes(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(other)))
    _write(tmp_path / "seq.tlog", packets)
    source = read_source(tmp_path / "seq.tlog", 1, 1, [0])
    assert (source.lost, source.out_of_order, source.packets) == (tracker.lost, tracker.out_of_order, 600)
    assert tracker.lost > 0 and tracker.out_of_order > 0 and source.columns[0].size == 600


@pytest.mark.parametrize("cut", [3, 9, 20])
def test_a_broken_file_is_refused_as_the_record_reader_refuses_it(tmp_path: Path, cut: int) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = [bytes(mavlink2.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mav)) for _ in range(3)]
    path = tmp_path / "broken.tlog"
    _write(path, packets)
    path.write_bytes(path.read_bytes()[:-cut])
    with pytest.raises(TlogFormatError) as ours:
        read_source(path, 1, 1, [0])
    with pytest.raises(TlogFormatError) as records:
        list(iter_tlog(path))
    assert str(ours.value) == str(records.value)
    data = path.read_bytes()
    at = 2 * STAMP.size + len(packets[0])  # the second packet's first byte
    path.write_bytes(data[:at] + b"\x00" + data[at + 1:])
    with pytest.raises(TlogFormatError, match=f"byte {at}: not a MAVLink magic byte"):
        read_source(path, 1, 1, [0])
