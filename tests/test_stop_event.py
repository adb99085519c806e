"""A stop request wakes a loop blocked in ``select`` (plumbing/stop_event.py, docs/decisions/timing.md TIM-9): the
event is readable once set, also when a signal handler sets it during the wait (PEP 475 then retries the select,
which must see the pipe), and the plant's socket wait ends on it. Each blocking wait here has a timeout far longer
than the test: only the wake can end it, so a missing wake fails the test instead of slowing it."""

from __future__ import annotations

import os
import select
import signal
import threading

import pytest

from plumbing.stop_event import StopEvent
from sitl.transport import UdpTransport

LONG_S = 30.0  # a wait that only the wake ends


def test_the_event_is_readable_once_set_and_stays_so() -> None:
    stop = StopEvent()
    try:
        assert select.select([stop], [], [], 0.0)[0] == [] and not stop.is_set()
        stop.set()
        stop.set()  # twice: one readable pipe, no error
        assert stop.is_set()
        for _ in range(2):  # never drained: every later wait sees it too
            assert select.select([stop], [], [], 0.0)[0] == [stop]
        assert stop.wait(0.0)  # still a threading.Event
    finally:
        stop.close()
    stop.set()  # after close: the flag only, no error


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals need the main thread")
def test_a_signal_handler_that_sets_it_ends_a_select_in_progress() -> None:
    stop = StopEvent()
    previous = signal.signal(signal.SIGUSR1, lambda _signum, _frame: stop.set())
    sender = threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGUSR1))
    try:
        sender.start()
        readable, _, _ = select.select([stop], [], [], LONG_S)  # the handler runs inside; select is called again
        assert readable == [stop] and stop.is_set()
    finally:
        sender.cancel()
        signal.signal(signal.SIGUSR1, previous)
        stop.close()


def test_the_plants_socket_wait_ends_on_a_stop_and_reports_no_datagram() -> None:
    stop = StopEvent()
    transport = UdpTransport("udpin:127.0.0.1:0", wake=stop)
    result: list[bool] = []
    waiter = threading.Thread(target=lambda: result.append(transport.wait(LONG_S)), daemon=True)
    try:
        waiter.start()
        stop.set()
        waiter.join(timeout=LONG_S / 3)
        assert not waiter.is_alive() and result == [False]
        assert transport.wait(LONG_S) is False  # once stopped, every wait returns at once
    finally:
        transport.close()
        stop.close()


def test_clear_drains_it_and_a_collected_event_closes_its_pipe() -> None:
    import gc

    stop = StopEvent()
    stop.set()
    stop.clear()
    assert not stop.is_set() and select.select([stop], [], [], 0.0)[0] == []
    stop.set()
    assert select.select([stop], [], [], 0.0)[0] == [stop]
    fds = (stop._read_fd, stop._write_fd)
    del stop
    gc.collect()
    for fd in fds:
        with pytest.raises(OSError):
            os.fstat(fd)
