"""Replay protection as MAVLink's signing specification defines it (plumbing/wire.py, plumbing/signing.py, the FCS's
endpoint): the local signing clock follows the wall clock and never goes back; a new stream is taken only at most
one minute behind it; a stream advances only for a frame that passed every check; at most MAX_STREAMS streams.
The signing clock is injected (a list holding the wall time), never waited on."""

from __future__ import annotations

import select
import socket
import time

from fcs.mavlink.endpoint import PLANT_COMPID, PLANT_SYSID, MavSocket
from plumbing import signing, wire
from plumbing.dialect import mavlink2
from plumbing.keys import MAX_STREAMS, SIGNING_EPOCH_UNIX_S

KEY = bytes(range(32))
T0 = 1.75e9  # wall seconds (2025)
HB = (mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 0, 3, 3)


class Wall:
    """A wall clock the test moves."""

    def __init__(self, t_s: float) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def _stamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def test_local_signing_timestamp_follows_the_wall_clock_and_never_goes_back() -> None:
    wall = Wall(T0)
    tx = wire.Codec(1, 1, key=KEY, wall_s=wall)
    first = _stamp(tx.encode(*HB))
    assert first == int((T0 - SIGNING_EPOCH_UNIX_S) * 100_000)     # 10 us units since 2015-01-01
    assert _stamp(tx.encode(*HB)) == first + 1                     # a frozen clock: one more per frame
    wall.t_s += 2.5
    assert _stamp(tx.encode(*HB)) == first + 250_000               # the wall clock moved 2.5 s
    wall.t_s -= 100.0                                              # the wall clock stepped back
    assert _stamp(tx.encode(*HB)) == first + 250_001               # never behind the last one used


def test_a_new_stream_is_taken_only_within_one_minute_of_the_local_clock() -> None:
    wall = Wall(T0)
    rx = wire.Codec(1, 1, key=KEY, wall_s=wall)
    captured = wire.Codec(1, 25, key=KEY, link_id=1, wall_s=Wall(T0 - 61.0)).encode(*HB)   # an earlier run's frame
    recent = wire.Codec(1, 25, key=KEY, link_id=2, wall_s=Wall(T0 - 59.0)).encode(*HB)
    assert rx.parse(captured) == [] and rx.rx.replayed == 1
    assert len(rx.parse(recent)) == 1
    # Judged against the wall clock, not the receiver's process start: the replay 150 s later.
    late_rx = wire.Codec(1, 1, key=KEY, wall_s=wall)
    sent_before = wire.Codec(1, 25, key=KEY, wall_s=Wall(T0 - 2.0)).encode(*HB)
    wall.t_s += 150.0
    assert late_rx.parse(sent_before) == [] and late_rx.rx.replayed == 1
    verifier = signing.Verifier(KEY, wall_s=wall)
    assert not verifier.accept(sent_before) and verifier.rx.replayed == 1
    assert verifier.accept(wire.Codec(1, 25, key=KEY, wall_s=wall).encode(*HB))


def test_parse_without_commit_moves_no_stream_and_commit_refuses_a_duplicate() -> None:
    wall = Wall(T0)
    tx = wire.Codec(1, 25, key=KEY, wall_s=wall)
    rx = wire.Codec(1, 1, key=KEY, wall_s=wall)
    later = tx.encode(*HB)
    (frame,) = rx.parse(later, commit=False)
    (again,) = rx.parse(later, commit=False)                       # nothing moved: still fresh
    assert rx.commit(frame) and not rx.commit(again) and rx.rx.replayed == 1
    verifier = signing.Verifier(KEY, wall_s=wall)
    packet = tx.encode(*HB)
    assert verifier.check(packet) and verifier.check(packet)       # check changes nothing
    assert verifier.commit(packet) and not verifier.check(packet)


def test_the_stream_table_is_bounded() -> None:
    wall = Wall(T0)
    rx = wire.Codec(1, 1, key=KEY, wall_s=wall)
    verifier = signing.Verifier(KEY, wall_s=wall)
    for k in range(MAX_STREAMS):
        frame = wire.Codec(1, k, key=KEY, wall_s=wall).encode(*HB)
        assert len(rx.parse(frame)) == 1 and verifier.accept(frame)
    extra = wire.Codec(1, 200, key=KEY, wall_s=wall).encode(*HB)
    assert rx.parse(extra) == [] and rx.rx.streams_full == 1 and rx.rx.rejected_signing == 1
    assert not verifier.accept(extra) and verifier.rx.streams_full == 1
    wall.t_s += 0.01
    assert len(rx.parse(wire.Codec(1, 0, key=KEY, wall_s=wall).encode(*HB))) == 1  # known streams go on


def _receive(sock: MavSocket, before: int) -> list[object]:
    for _ in range(100):                          # the datagram is on loopback already: bounded polling
        got = sock.receive()
        if got or sock.rejected > before:
            return got
        select.select([sock], [], [], 0.02)
    return []


def test_a_replayed_later_frame_from_another_port_does_not_lock_the_pinned_peer_out() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    fcs = MavSocket(f"udpin:127.0.0.1:{port}", key=KEY, accept_ids=frozenset({(PLANT_SYSID, PLANT_COMPID)}))
    plant, attacker = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (plant, attacker):
        s.bind(("127.0.0.1", 0))
    wall = Wall(time.time())                      # the FCS's own signing clock is the real wall clock
    genuine = wire.Codec(PLANT_SYSID, PLANT_COMPID, key=KEY, wall_s=wall)
    later_run = wire.Codec(PLANT_SYSID, PLANT_COMPID, key=KEY, wall_s=Wall(wall.t_s + 3600.0))  # same key, later
    try:
        plant.sendto(genuine.encode(*HB), ("127.0.0.1", port))
        assert len(_receive(fcs, 0)) == 1 and fcs.peer == plant.getsockname()
        attacker.sendto(later_run.encode(*HB), ("127.0.0.1", port))   # valid signature, later timestamp
        assert _receive(fcs, 0) == [] and fcs.foreign == 1
        wall.t_s += 0.01
        plant.sendto(genuine.encode(*HB), ("127.0.0.1", port))        # the genuine plant is still heard
        assert len(_receive(fcs, fcs.rejected)) == 1
        assert fcs.codec.rx.replayed == 0 and fcs.peer == plant.getsockname() and fcs.repins == 0
    finally:
        fcs.close()
        plant.close()
        attacker.close()


def test_a_signed_run_writes_private_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import os
    import stat

    from plumbing.keys import PRIVATE_UMASK, private_outputs
    from sitl.config import load_vehicle
    from sitl.truthlog import TruthLog, meta_path

    old = os.umask(0o022)
    try:
        private_outputs()
        assert os.umask(0o022) == PRIVATE_UMASK == 0o077
        os.umask(0o022)                           # the truth log sets its mode whatever the umask
        path = tmp_path / "truth.npy"
        TruthLog(path, load_vehicle("configs/vehicles/paper.toml"), private=True).close()
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and stat.S_IMODE(meta_path(path).stat().st_mode) == 0o600


def test_screen_and_advance_decide_as_check_and_commit() -> None:
    wall = Wall(T0)
    screened, checked = signing.Verifier(KEY, wall_s=wall), signing.Verifier(KEY, wall_s=wall)
    fresh = wire.Codec(1, 25, key=KEY, wall_s=wall)
    old = wire.Codec(1, 26, key=KEY, wall_s=Wall(T0 - 61.0)).encode(*HB)     # a new stream too far behind
    wrong = wire.Codec(1, 25, key=bytes(32), wall_s=wall).encode(*HB)       # another key
    unsigned = wire.Codec(1, 25, wall_s=wall).encode(*HB)
    first = fresh.encode(*HB)
    packets = [first, first, fresh.encode(*HB), old, wrong, unsigned, fresh.encode(*HB), first]
    for packet in packets:
        got = screened.screen(packet)
        assert (got is not None) == checked.check(packet)
        if got is not None:
            assert got == ((packet[5], packet[6], packet[-13]), _stamp(packet))
            screened.advance(*got)
            assert checked.commit(packet)
    assert screened.rx == checked.rx and screened.rx.replayed == 3 and screened.rx.bad_signature == 1
    assert screened._streams == checked._streams
