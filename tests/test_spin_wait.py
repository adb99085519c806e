"""The lockstep busy-poll window (docs/decisions/wire.md WIR-15): the plant's and the FCS's waits see a
datagram that arrives inside the window without blocking, and with none they still wait out their timeout."""

from __future__ import annotations

import socket
import threading
import time

from fcs.mavlink.runtime import spin_select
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


def test_fcs_spin_select_returns_the_readable_socket_or_nothing_after_its_window() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        assert spin_select([a, b], 0.001) == []
        sender = _send_from_a_thread(b.getsockname()[1])
        assert spin_select([a, b], 2.0) == [b]
        sender.join()
