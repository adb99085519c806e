"""tlog framing, writer/reader round trip (also read back by pymavlink itself), sequence-gap counting."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from plumbing.dialect import mavlink2, tlog_reader
from ground.tlog import (
    SequenceTracker,
    TlogFormatError,
    TlogWriter,
    iter_tlog,
    parse_header,
    split_datagram,
    split_packets,
)


def packets(count: int, *, sysid: int = 1, compid: int = 1, start_seq: int = 0) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = start_seq
    out = []
    for i in range(count):
        msg = mavlink2.MAVLink_named_value_int_message(i * 10, b"CA_ITER", i)
        out.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_header_of_v2_and_v1_packets() -> None:
    (pkt,) = packets(1, sysid=7, compid=9, start_seq=42)
    header = parse_header(pkt)
    assert (header.version, header.seq, header.sysid, header.compid) == (2, 42, 7, 9)
    assert header.msgid == mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT and header.length == len(pkt)
    v1 = bytes([0xFE, 2, 5, 1, 1, 0, 0xAA, 0xBB, 0x00, 0x00])
    h1 = parse_header(v1)
    assert (h1.version, h1.length, h1.seq, h1.msgid) == (1, 10, 5, 0)


@pytest.mark.parametrize(
    "data,reason",
    [(b"", "empty"), (b"\x00\x01\x02", "not a MAVLink magic"), (b"\xfd\x09\x00", "truncated MAVLink 2 header")],
)
def test_bad_datagrams_are_refused(data: bytes, reason: str) -> None:
    for split in (split_datagram, split_packets):
        with pytest.raises(TlogFormatError, match=reason):
            split(data)


def test_truncated_packet_is_refused() -> None:
    (pkt,) = packets(1)
    for split in (split_datagram, split_packets):
        with pytest.raises(TlogFormatError, match="truncated packet"):
            split(pkt[:-3])
        with pytest.raises(TlogFormatError, match="truncated packet"):
            split(pkt + pkt[:-1])  # the whole first packet does not save the datagram


def test_datagram_with_two_packets_splits() -> None:
    a, b = packets(2)
    v1 = bytes([0xFE, 2, 5, 1, 1, 0, 0xAA, 0xBB, 0x00, 0x00])
    signed = mavlink2.MAVLink(None, 1, 1)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(32), True
    c = bytes(mavlink2.MAVLink_named_value_int_message(0, b"CA_ITER", 1).pack(signed))
    parts = split_datagram(a + v1 + c + b)
    assert [p for _, p in parts] == [a, v1, c, b] == split_packets(a + v1 + c + b)
    assert [h.seq for h, _ in parts] == [0, 5, 0, 1] and [h.length for h, _ in parts] == [len(a), 10, len(c), len(b)]


def test_the_records_of_one_datagram_are_written_at_once_and_read_back_one_per_packet(tmp_path: Path) -> None:
    path = tmp_path / "d.tlog"
    sent = packets(5)
    with TlogWriter(path) as writer:
        writer.write_records(1_000, sent[:3])
        writer.write_records(2_000, [])
        writer.write(3_000, sent[3])
        writer.write_records(4_000, sent[4:])
        assert writer.records == 5
    records = list(iter_tlog(path))
    assert [(r.timestamp_us, r.packet) for r in records] == [(1_000, sent[0]), (1_000, sent[1]), (1_000, sent[2]),
                                                             (3_000, sent[3]), (4_000, sent[4])]
    assert [r.header.payload_offset for r in records] == [10] * 5
    with TlogWriter(tmp_path / "e.tlog") as writer, pytest.raises(ValueError, match="timestamp_us"):
        writer.write_records(-1, sent[:1])


def test_round_trip_and_pymavlink_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "x.tlog"
    sent = packets(300)
    with TlogWriter(path) as writer:
        for i, pkt in enumerate(sent):
            writer.write(1_700_000_000_000_000 + i * 1000, pkt)
        assert writer.records == 300
    records = list(iter_tlog(path))
    assert [r.packet for r in records] == sent
    assert [r.timestamp_us for r in records] == [1_700_000_000_000_000 + i * 1000 for i in range(300)]
    # Independent reader: pymavlink on the file.
    conn = tlog_reader(str(path))
    values = []
    while True:
        msg = conn.recv_match(type="NAMED_VALUE_INT")
        if msg is None:
            break
        values.append(msg.value)
        assert abs(msg._timestamp - (1_700_000_000 + msg.value * 1e-3)) < 1e-3
    conn.close()
    assert values == list(range(300))


def test_writer_is_thread_safe_and_refuses_bad_input(tmp_path: Path) -> None:
    path = tmp_path / "y.tlog"
    pkt = packets(1)[0]
    writer = TlogWriter(path)

    def work() -> None:
        for _ in range(500):
            writer.write(1, pkt)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with pytest.raises(ValueError):
        writer.write(-1, pkt)
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(ValueError, match="after close"):
        writer.write(1, pkt)
    assert sum(1 for _ in iter_tlog(path)) == 2000


def test_corrupt_tlog_names_the_offset(tmp_path: Path) -> None:
    path = tmp_path / "bad.tlog"
    good = packets(2)
    path.write_bytes(b"\x00" * 8 + good[0] + b"\x00" * 8 + b"\x11\x22\x33" + good[1])
    with pytest.raises(TlogFormatError) as info:
        list(iter_tlog(path))
    assert str(path) in str(info.value) and info.value.offset == 8 + len(good[0]) + 8


def test_sequence_gaps_count_lost_packets() -> None:
    tracker = SequenceTracker()
    for seq in [250, 251, 252, 255, 0, 1, 5]:  # 253, 254 lost; wrap; 2, 3, 4 lost
        tracker.observe(1, 1, seq)
    assert tracker.lost == 5
    tracker.observe(1, 1, 5)  # duplicate: not 255 losses
    assert tracker.lost == 5 and tracker.out_of_order == 1
    tracker.observe(2, 1, 100)  # another source starts its own count
    tracker.observe(2, 1, 102)
    assert tracker.lost == 6 and tracker.packets == 10


def test_observe_all_counts_a_datagram_as_observe_counts_its_packets_one_by_one() -> None:
    import random

    rng = random.Random(7)
    batched, single = SequenceTracker(), SequenceTracker()
    seq = 0
    for _ in range(300):
        seqs = []
        for _ in range(rng.randint(0, 20)):
            seq = (seq + rng.choice([1, 1, 1, 2, 5, 0, 200, 129, 128])) & 0xFF  # in order, gaps, repeats, jumps back
            seqs.append(seq)
        source = rng.choice([(1, 1), (1, 2)])
        found = batched.observe_all(*source, seqs)
        assert found == sum(single.observe(*source, s) for s in seqs)
    assert (batched.lost, batched.out_of_order, batched.packets) == (single.lost, single.out_of_order, single.packets)
    assert batched.lost > 0 and batched.out_of_order > 0
