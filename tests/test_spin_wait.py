"""The lockstep busy-poll window (docs/decisions/wire.md WIR-15, WIR-25): the plant's and the FCS's waits see a
datagram that arrives inside the window without blocking, and with none they still wait out their timeout; the
time a spin lost to another thread is counted (plumbing/busy_poll.py, on fake clocks)."""

from __future__ import annotations

import select
import socket
import threading
import time

import pytest

from plumbing.busy_poll import BusyPoll
from sitl.transport import UdpTransport


def _send_from_a_thread(port: int) -> threading.Thread:
    """One datagram to ``port`` from another thread, started now (it lands while the caller waits, or before)."""
    def send() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"x", ("127.0.0.1", port))
    thread = threading.Thread(target=send)
    thread.start()
    return thread


def test_plant_wait_sees_a_datagram_within_its_spin_window_and_times_out_without_one() -> None:
    transport = UdpTransport("udpin:127.0.0.1:0", spin_s=0.5)
    port = transport._sock.getsockname()[1]
    try:
        assert transport.wait(0.0) is False  # a zero timeout never spins
        sender = _send_from_a_thread(port)
        assert transport.wait(2.0) is True
        sender.join()
        assert transport._sock.recvfrom(16)[0] == b"x"
        started = time.monotonic()
        assert transport.wait(0.05) is False  # spin capped by the timeout, which is then waited out
        assert time.monotonic() - started >= 0.05
    finally:
        transport.close()


def test_fcs_spin_returns_the_readable_socket_or_nothing_after_its_window() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))

        def readable() -> list:
            return select.select([a, b], [], [], 0.0)[0]

        assert BusyPoll(0.001).spin(readable) == []
        sender = _send_from_a_thread(b.getsockname()[1])
        assert BusyPoll(2.0).spin(readable) == [b]
        sender.join()
        assert BusyPoll(0.0).spin(readable) is None  # no window: no spin, the caller blocks


class _Clocks:
    """A wall clock that a spin's polls move: each poll takes ``step_s``, and every ``every``-th poll another thread
    holds the CPU for ``held_s`` as well (0: nobody)."""

    def __init__(self, step_s: float, held_s: float = 0.0, every: int = 1) -> None:
        self.wall_s = 0.0
        self.step_s, self.held_s, self.every = step_s, held_s, every
        self.polls = 0

    def check(self) -> bool:
        self.polls += 1
        self.wall_s += self.step_s + (self.held_s if self.polls % self.every == 0 else 0.0)
        return False

    def poll(self, window_s: float = 0.001) -> BusyPoll:
        return BusyPoll(window_s, clock=lambda: self.wall_s, yield_cpu=lambda: None)


def test_the_time_another_thread_held_the_cpu_is_counted_and_a_cooperative_one_is_not() -> None:
    hog = _Clocks(20e-6, held_s=3e-3, every=5)  # a 3 ms slice at every 5th poll
    poll = hog.poll(window_s=0.001)
    for _ in range(10):
        assert poll.spin(hog.check) is False
    assert poll.report() == {"spins": 10, "contended_spins": 10, "lost_ms": pytest.approx(10 * 3.02, abs=1e-6)}
    for clocks in (_Clocks(20e-6), _Clocks(20e-6, held_s=60e-6, every=2)):  # alone; beside the ground receiver
        poll = clocks.poll()
        for _ in range(100):
            poll.spin(clocks.check)
        assert poll.contended == 0 and poll.lost_s == 0.0 and poll.spins == 100
