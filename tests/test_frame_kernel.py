"""The compiled framing path (plumbing/frame_kernel.py, plumbing/frame_batch.py) against its oracles: hashlib's
SHA-256, fastcrc's CRC, the interpreted Codec.encode_all and pymavlink's own bytes."""

from __future__ import annotations

import hashlib
import random

import numpy as np
import pytest

from plumbing import compiled, frame_batch, frame_kernel, wire
from plumbing.keys import SIGNING_EPOCH_UNIX_S
from tests.test_wire import CLASSES, FROZEN_S, KEY, _frozen, _pymavlink, random_message

needs_numba = pytest.mark.skipif(not compiled.enabled(), reason="kernels are not compiled here")


def _digest(data: bytes) -> bytes:
    work = frame_kernel.new_work(None)
    at = frame_kernel.SCRATCH_AT
    work[at:at + len(data)] = np.frombuffer(data, dtype=np.uint8)
    frame_kernel.sha256_into(work, len(data))
    return b"".join(int(word).to_bytes(4, "big") for word in work[frame_kernel.STATE:frame_kernel.STATE + 8])


def test_sha256_matches_hashlib_on_every_padding_case() -> None:
    """Interpreted (the same source numba compiles): lengths around each block boundary and the longest frame."""
    rng = random.Random(5)
    for length in [0, 1, 31, 32, 55, 56, 57, 63, 64, 65, 119, 120, 127, 128, 200, frame_kernel.scratch_bytes() - 72]:
        data = bytes(rng.randrange(256) for _ in range(length))
        assert _digest(data) == hashlib.sha256(data).digest(), length


def _batch(rng: random.Random, count: int) -> list[tuple[type, tuple]]:
    values = wire.Codec(1, 25)
    return [(cls, values.codec(cls.id).values_of(random_message(cls, rng))) for cls in rng.choices(CLASSES, k=count)]


@needs_numba
@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_compiled_frames_are_the_interpreted_frames_and_pymavlinks(key: bytes | None) -> None:
    """Random batches of 1-30 messages of the whole dialect (all-zero payloads and 300+ sequence numbers included),
    framed by the kernel: the datagram is the interpreted path's frames joined, its ends theirs, each frame
    pymavlink's, and the sequence number and timestamp move on alike."""
    rng = random.Random(24)
    codec = wire.Codec(1, 25, key=key, link_id=3, wall_s=_frozen)
    framer = frame_batch.BatchFramer(codec, frame_kernel.framer())
    reference = wire.Codec(1, 25, key=key, link_id=3, wall_s=_frozen)
    mav = _pymavlink(1, 25, key, codec.timestamp, link_id=3)
    zeros = [(cls, wire.Codec(1, 25).codec(cls.id).decode(b"")) for cls in CLASSES[:20]]
    batches = [zeros] + [_batch(rng, rng.randrange(1, 31)) for _ in range(60)]
    for batch in batches:
        data, ends = framer.encode(batch)
        frames = reference.encode_all(batch)
        assert data == b"".join(frames)
        assert list(ends) == list(np.cumsum([len(f) for f in frames]))
        for frame, (cls, values) in zip(frames, batch):
            assert frame == cls(*values).pack(mav), cls.msgname
            mav.seq = (mav.seq + 1) % 256
        assert (codec.seq, codec.timestamp) == (reference.seq, reference.timestamp)
    assert sum(len(b) for b in batches) > 256  # the sequence number wrapped


@needs_numba
def test_encode_packed_frames_batches_of_four_or_more_with_the_kernel(monkeypatch) -> None:
    """The threshold (WIR-24): smaller batches go the interpreted way; the bytes are the same either way."""
    calls = []
    codec = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    reference = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    codec.prepare_packed()
    encode = codec._batch.encode
    monkeypatch.setattr(codec._batch, "encode", lambda messages: calls.append(len(messages)) or encode(messages))
    rng = random.Random(2)
    for count in (1, 2, 3, 4, 5, 18):
        batch = _batch(rng, count)
        assert codec.encode_packed(batch)[0] == b"".join(reference.encode_all(batch))
    assert calls == [4, 5, 18] and wire.PACKED_MIN_FRAMES == 4


@needs_numba
def test_packed_frames_pass_a_receiver_and_timestamps_follow_the_wall_clock() -> None:
    """Signed datagrams parse on a codec with the key (signature, CRC, replay rules); each batch's timestamps are
    the wall clock read once, then + 1 per frame, never behind the last batch's."""
    rng = random.Random(3)
    clock = iter(FROZEN_S + 1e-3 * k for k in range(100))
    tx = wire.Codec(1, 25, key=KEY, wall_s=lambda: next(clock))
    rx = wire.Codec(255, 190, key=KEY, wall_s=_frozen)
    for k in range(20):
        batch = _batch(rng, 17)
        before = tx.timestamp
        data, _ = tx.encode_packed(batch)
        frames = rx.parse(data)
        assert [f.msgid for f in frames] == [cls.id for cls, _ in batch]
        stamps = [int.from_bytes(data[end - 12:end - 6], "little") for end in _ends(data)]
        wall = int((FROZEN_S + 1e-3 * (k + 1) - SIGNING_EPOCH_UNIX_S) * 100_000)  # read 0: the codec's start
        assert stamps == [max(wall, before) + i for i in range(17)]
    assert rx.rx.rejected_signing == 0 and rx.rx.malformed == 0


def _ends(data: bytes) -> list[int]:
    ends, pos = [], 0
    while pos < len(data):
        pos += 10 + data[pos + 1] + 2 + 13
        ends.append(pos)
    return ends


@needs_numba
def test_sequences_beyond_the_plans_go_the_interpreted_way_with_the_same_bytes(monkeypatch) -> None:
    monkeypatch.setattr(frame_batch, "MAX_PLANS", 2)
    rng = random.Random(9)
    tx = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    reference = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    tx.prepare_packed()
    kernel, framed = tx._batch._kernel, []
    monkeypatch.setattr(tx._batch, "_kernel", lambda *args: framed.append(1) or kernel(*args))
    for _ in range(6):
        batch = _batch(rng, 5)  # >= PACKED_MIN_FRAMES: the kernel's unless beyond the plans
        assert tx.encode_packed(batch)[0] == b"".join(reference.encode_all(batch))
    long_batch = _batch(rng, frame_batch.MAX_PLANNED_MESSAGES + 1)  # not planned: a one-off
    assert tx.encode_packed(long_batch)[0] == b"".join(reference.encode_all(long_batch))
    assert len(tx._batch._plans) == 2 and len(framed) == 2


@needs_numba
def test_the_longest_payloads_and_a_clock_standing_still() -> None:
    """Every message whose payload is 200 bytes or more, all bytes set (nothing trimmed), signed: the kernel's frames
    are the interpreted path's; with the clock standing still, each batch's timestamps run on from the last one."""
    longest = [cls for cls in CLASSES if cls.unpacker.size >= 200]
    assert any(cls.unpacker.size == 255 for cls in longest)
    full = wire.Codec(1, 25)
    batch = [(cls, full.codec(cls.id).decode(b"\xff" * cls.unpacker.size)) for cls in longest]
    tx = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    reference = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    framer = frame_batch.BatchFramer(tx, frame_kernel.framer())
    for k in range(3):
        before = tx.timestamp
        data, ends = framer.encode(batch)
        assert data == b"".join(reference.encode_all(batch))
        assert int.from_bytes(data[ends[0] - 12:ends[0] - 6], "little") == before  # not the frozen wall: behind it
        assert tx.timestamp == before + len(batch)


@needs_numba
def test_one_specialisation_of_each_kernel_whatever_is_sent() -> None:
    """The kernels are compiled for one argument type and closed (a second one would be a compile in a step): a
    planned batch of real values and a detector's flight add none."""
    from fcs import detection_kernel
    from fcs.config import load_vehicle
    from fcs.detection import FailureDetector
    from tests.paths import REPO

    tx = wire.Codec(1, 25, key=KEY)
    tx.prepare_packed()
    for count in (4, 9, 18):
        tx.encode_packed(_batch(random.Random(count), count))
    vehicle = load_vehicle(REPO / "configs" / "vehicles" / "paper.toml")
    detector = FailureDetector(vehicle, 0.01)
    command = vehicle.hover_trim()
    command.flags.writeable = False  # an allocation's command is read-only
    for k in range(50):
        detector.observe(command, 0.01 * k, armed=True)
        detector.advance(command)
    kernels = [frame_kernel.framer(), *detection_kernel._load().values()]
    assert [len(kernel.signatures) for kernel in kernels] == [1, 1, 1]


def test_without_numba_the_packed_path_is_the_interpreted_one(monkeypatch) -> None:
    monkeypatch.setenv("VTOL_NO_NUMBA", "1")
    tx = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    reference = wire.Codec(1, 25, key=KEY, wall_s=_frozen)
    batch = _batch(random.Random(1), 12)  # a kernel-sized batch
    data, ends = tx.encode_packed(batch)
    frames = reference.encode_all(batch)
    assert data == b"".join(frames) and list(ends) == list(np.cumsum([len(f) for f in frames]))
    assert tx._batch is False


@pytest.mark.parametrize("count", [3, 40, 90])  # below the kernel's threshold, one plan, over MAX_PLANNED_MESSAGES
def test_a_batch_longer_than_a_datagram_is_split_at_frame_ends_greedily(count: int) -> None:
    """fcs/mavlink/endpoint.py MavSocket.send_all on encode_packed's frame ends: every datagram at most
    MAX_PACKED_BYTES, whole frames only, in order, and a datagram is cut only where the next frame would not fit."""
    import socket

    from fcs.mavlink.endpoint import MAX_PACKED_BYTES, MavSocket

    rng = random.Random(count)
    params = [(wire.mavlink2.MAVLink_param_value_message,
               (f"P{k:03d}".encode(), rng.uniform(-1, 1), 9, count, k)) for k in range(count)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground:
        ground.bind(("127.0.0.1", 0))
        ground.settimeout(5.0)
        sender = MavSocket(f"udpout:127.0.0.1:{ground.getsockname()[1]}", key=KEY)
        try:
            sender.send_all(params)
            datagrams, frames = [], []
            rx = wire.Codec(255, 190, key=KEY)
            while sum(len(f) for f in frames) < count:
                data = ground.recv(65535)
                datagrams.append(data)
                frames.append(rx.parse(data))
        finally:
            sender.close()
    assert [f.fields()[4] for chunk in frames for f in chunk] == list(range(count))  # every frame, in order
    sizes = [len(d) for d in datagrams]
    assert max(sizes) <= MAX_PACKED_BYTES
    first_frames = [len(rx_frames[0].raw) for rx_frames in frames[1:]]
    assert all(size + nxt > MAX_PACKED_BYTES for size, nxt in zip(sizes, first_frames))  # greedy: cut only when full
    assert rx.rx.malformed == 0 and rx.rx.rejected_signing == 0
