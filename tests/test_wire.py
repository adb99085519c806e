"""The wire codec (plumbing/wire.py) against pymavlink, both ways, signed and unsigned, and the signing rules of
the codec, of the ground's packet check (plumbing/signing.py) and of key files (plumbing/keys.py)."""

from __future__ import annotations

import math
import os
import random
import struct
from pathlib import Path

import pytest

from plumbing import keys, signing, wire
from plumbing.dialect import mavlink2

KEY = bytes(range(32))
FROZEN_S = 1.75e9  # a wall clock that stands still: the signing timestamps then advance by one per frame only


def _frozen() -> float:
    return FROZEN_S
CLASSES = sorted(mavlink2.mavlink_map.values(), key=lambda c: c.id)

_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
               "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
               "int64_t": (-2**63, 2**63 - 1)}


def _value(kind: str, rng: random.Random) -> object:
    if kind in _INT_RANGES:
        lo, hi = _INT_RANGES[kind]
        return rng.choice([0, lo, hi, rng.randint(lo, hi)])
    if kind == "float":
        return struct.unpack("<f", struct.pack("<f", rng.choice([0.0, 1.5, -2.25e3, rng.uniform(-1e6, 1e6)])))[0]
    if kind == "double":
        return rng.choice([0.0, -1.0, rng.uniform(-1e9, 1e9)])
    raise AssertionError(kind)


def random_message(cls: type, rng: random.Random) -> object:
    """A pymavlink message of ``cls`` with random field values (arrays full length, strings ASCII)."""
    values = []
    for i, name in enumerate(cls.fieldnames):
        kind = cls.fieldtypes[i]
        n = cls.array_lengths[cls.orders[i]]
        if kind == "char":
            values.append(bytes(rng.choice(b"ABCXYZ_09") for _ in range(rng.randint(0, max(n, 1)))))
        elif n:
            values.append([_value(kind, rng) for _ in range(n)])
        else:
            values.append(_value(kind, rng))
    return cls(*values)


def _pymavlink(sysid: int, compid: int, key: bytes | None, timestamp: int, link_id: int = 0) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp
    return mav


def _same_fields(a: object, b: object) -> None:
    for name in a.fieldnames:
        va, vb = getattr(a, name), getattr(b, name)
        if isinstance(va, float) and math.isnan(va):
            assert math.isnan(vb), name
        else:
            assert list(va) == list(vb) if isinstance(va, (list, tuple)) else va == vb, (name, va, vb)


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_every_message_is_byte_identical_to_pymavlink_both_ways(key: bytes | None) -> None:
    rng = random.Random(7)
    codec = wire.Codec(1, 25, key=key, link_id=3, wall_s=_frozen)
    mav = _pymavlink(1, 25, key, codec.timestamp, link_id=3)
    reader = mavlink2.MAVLink(None, 255, 190)  # pymavlink decodes (unsigned reader: signature not checked)
    checker = wire.Codec(255, 190, key=key, wall_s=_frozen)
    from_values = wire.Codec(1, 25, key=key, link_id=3, wall_s=_frozen)  # the per-step path: no message object
    from_values.timestamp = codec.timestamp
    for cls in CLASSES:
        for _ in range(2):
            msg = random_message(cls, rng)
            ours = codec.pack(msg)
            theirs = msg.pack(mav)
            mav.seq = (mav.seq + 1) % 256
            assert ours == theirs, cls.msgname
            values = codec.codec(cls.id).values_of(msg)
            assert from_values.encode_values(cls, values) == theirs, cls.msgname
            # pymavlink decodes our bytes into the same fields, and we decode pymavlink's
            _same_fields(msg, reader.decode(bytearray(ours)))
            (frame,) = checker.parse(theirs)
            assert (frame.msgid, frame.sysid, frame.compid, frame.signed) == (cls.id, 1, 25, key is not None)
            _same_fields(reader.decode(bytearray(theirs)), frame.message())
    assert checker.rx.frames == 2 * len(CLASSES) and checker.rx.rejected_signing == 0


def test_encode_from_values_equals_pack_and_pymavlink() -> None:
    codec = wire.Codec(1, 1, key=KEY, wall_s=_frozen)
    mav = _pymavlink(1, 1, KEY, codec.timestamp)
    controls = [0.25 * k - 1.0 for k in range(16)]
    ours = codec.encode(mavlink2.MAVLink_hil_actuator_controls_message, 10_000, controls, 128, 1)
    assert ours == mav.hil_actuator_controls_encode(10_000, controls, 128, 1).pack(mav)
    assert codec.timestamp == mav.signing.timestamp  # +1 per packet, as pymavlink


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_encode_all_is_byte_identical_to_pymavlink_and_to_one_frame_at_a_time(key: bytes | None) -> None:
    """The batch path (one loop, lookups hoisted: every per-step datagram) gives pymavlink's bytes for every message
    of the dialect, 300 sequence numbers on (the 8-bit wrap included), and the bytes, sequence numbers and
    timestamps of encode_values called frame by frame while the clock stands still, which is what a batch sees: it
    reads the clock once, at its start (WIR-24); between datagrams the clock moves."""
    rng = random.Random(22)
    batch = [(cls, wire.Codec(1, 25).codec(cls.id).values_of(random_message(cls, rng))) for cls in CLASSES for _ in (0, 1)]
    batch = (batch * 2)[:300]
    codec = wire.Codec(1, 25, key=key, link_id=3, wall_s=_frozen)
    mav = _pymavlink(1, 25, key, codec.timestamp, link_id=3)
    frames = codec.encode_all(batch)
    for frame, (cls, values) in zip(frames, batch):
        assert frame == cls(*values).pack(mav), cls.msgname
        mav.seq = (mav.seq + 1) % 256
    assert (codec.seq, codec.timestamp) == (300 % 256, mav.signing.timestamp if key is not None else codec.timestamp)
    now = [FROZEN_S]  # one wall clock for both, moved between datagrams (a batch reads it once)
    one_by_one = wire.Codec(1, 25, key=key, link_id=3, wall_s=lambda: now[0])
    batched = wire.Codec(1, 25, key=key, link_id=3, wall_s=lambda: now[0])
    for start in range(0, 300, 17):  # datagrams of 17 messages (a telemetry step), then one frame, interleaved
        chunk = batch[start:start + 17]
        now[0] += 3e-5 * (start % 5)  # sometimes not at all: the timestamps then run on from the last one
        assert batched.encode_all(chunk) == [one_by_one.encode_values(cls, values) for cls, values in chunk]
        assert batched.encode_values(*batch[start]) == one_by_one.encode_values(*batch[start])
        assert (batched.seq, batched.timestamp) == (one_by_one.seq, one_by_one.timestamp)


def test_several_frames_per_datagram_and_truncation_costs_only_its_own_datagram() -> None:
    tx = wire.Codec(1, 25, key=KEY)
    rx = wire.Codec(1, 1, key=KEY)
    frames = [tx.encode(mavlink2.MAVLink_heartbeat_message, 6, 8, 0, k, 3, 3) for k in range(3)]
    assert [f.fields()[3] for f in rx.parse(b"".join(frames))] == [0, 1, 2]
    cut = tx.encode(mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 3, 3, 3)
    assert rx.parse(cut[:-4]) == []  # truncated: dropped, counted
    assert rx.rx.malformed == 1
    nxt = tx.encode(mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 4, 3, 3)
    assert [f.fields()[3] for f in rx.parse(nxt)] == [4]  # the next datagram is whole
    assert [f.fields()[3] for f in rx.parse(b"\x00junk" + nxt[:3] + b"\xfd\xfd")] == []
    assert rx.rx.malformed >= 2
    before = rx.rx.malformed
    assert rx.parse(b"") == [] and rx.rx.malformed == before + 1  # an empty datagram is counted too


def test_with_a_key_unsigned_bad_v1_and_replayed_frames_are_dropped_and_counted() -> None:
    good = wire.Codec(1, 25, key=KEY)
    plain = wire.Codec(1, 25)
    wrong = wire.Codec(1, 25, key=bytes(32))
    rx = wire.Codec(1, 1, key=KEY)
    hb = (mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 0, 3, 3)
    first = good.encode(*hb)
    assert len(rx.parse(first)) == 1
    assert rx.parse(plain.encode(*hb)) == []
    assert rx.parse(wrong.encode(*hb)) == []
    assert rx.parse(first) == []  # replay
    v1 = mavlink2.MAVLink(None, 1, 25)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    assert rx.parse(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 3, 3).pack(v1, force_mavlink1=True)) == []
    assert (rx.rx.unsigned, rx.rx.bad_signature, rx.rx.replayed) == (2, 1, 1)
    assert len(rx.parse(good.encode(*hb))) == 1  # the genuine stream goes on
    # without a key, unsigned and signed frames are both taken (today's behaviour)
    open_rx = wire.Codec(1, 1)
    assert len(open_rx.parse(plain.encode(*hb) + good.encode(*hb))) == 2


def _forge_timestamp(frame: bytes, stamp: int) -> bytes:
    """The frame with its signing timestamp replaced (the signature no longer matches)."""
    return frame[:-12] + stamp.to_bytes(6, "little") + frame[-6:]


@pytest.mark.parametrize("checker", ["codec", "verifier"])
def test_a_badly_signed_frame_with_timestamp_2_48_minus_1_never_locks_the_stream_out(checker: str) -> None:
    """pymavlink 2.4.50 records the timestamp before checking the signature: one forged frame with the
    largest timestamp then locks out every later genuine frame of the stream. Ours checks first."""
    tx = wire.Codec(1, 25, key=KEY)
    hb = (mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 0, 3, 3)
    genuine = [tx.encode(*hb) for _ in range(3)]
    forged = _forge_timestamp(genuine[0], 2**48 - 1)
    verifier = wire.Codec(1, 1, key=KEY) if checker == "codec" else signing.Verifier(KEY)
    accept = (lambda raw: len(verifier.parse(raw)) == 1) if checker == "codec" else verifier.accept
    assert accept(genuine[0])
    assert not accept(forged)
    assert accept(genuine[1]) and accept(genuine[2])
    assert verifier.rx.bad_signature == 1 and verifier.rx.replayed == 0
    # the pymavlink behaviour this guards against (so the test shows the attack is real)
    victim = _pymavlink(1, 1, KEY, tx.timestamp)
    victim.signing.sign_outgoing = False
    victim.decode(bytearray(genuine[0]))
    with pytest.raises(mavlink2.MAVError):
        victim.decode(bytearray(forged))
    with pytest.raises(mavlink2.MAVError):
        victim.decode(bytearray(genuine[1]))


def test_outgoing_timestamp_follows_mavutil() -> None:
    wall = 1_700_000_000.25
    assert keys.mavutil_timestamp(wall) == int((wall - 1420070400) * 100_000)
    assert keys.mavutil_timestamp(0.0) == 0


def test_key_file_rules(tmp_path: Path) -> None:
    import hashlib

    good = tmp_path / "key"
    good.write_bytes(b"s3cret-pass\r\nignored\n")
    good.chmod(0o600)
    assert keys.load_key(good) == hashlib.sha256(b"s3cret-pass").digest()
    good.chmod(0o644)
    with pytest.raises(keys.KeyFileError, match=r"key.*0600"):
        keys.load_key(good)
    for body, reason in ((b"\n", "empty"), (b"two words\n", "printable"), (b"caf\xc3\xa9\n", "printable")):
        bad = tmp_path / f"bad{len(body)}"
        bad.write_bytes(body)
        os.chmod(bad, 0o600)
        with pytest.raises(keys.KeyFileError, match=reason):
            keys.load_key(bad)
    with pytest.raises(keys.KeyFileError, match="missing"):
        keys.load_key(tmp_path / "missing")


def test_every_codec_of_a_process_shares_one_message_codec_per_message() -> None:
    """plumbing.wire.message_codec: built once per process (a warm start server builds the links' hot ones for its
    children: fcs.mavlink.endpoint.warm_up, sitl.link.warm_up), None for an id the dialect lacks."""
    from fcs.mavlink.endpoint import HOT_MESSAGES
    from fcs.mavlink.endpoint import warm_up as fcs_warm_up
    from plumbing.wire import message_codec
    from sitl.link import SIM_LINK_MESSAGES
    from sitl.link import warm_up as sitl_warm_up

    assert fcs_warm_up() == len(HOT_MESSAGES) and sitl_warm_up() == len(SIM_LINK_MESSAGES)
    for cls in (*HOT_MESSAGES, *SIM_LINK_MESSAGES):
        shared = message_codec(cls.id)
        assert shared is not None and shared.cls is cls
        assert wire.Codec(1, 1).codec(cls.id) is shared is wire.Codec(2, 3, key=bytes(32)).codec(cls.id)
    assert message_codec(65_000) is None and wire.Codec(1, 1).codec(65_000) is None
