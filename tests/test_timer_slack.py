"""Both processes' real-time clocks set the sleeping thread's timer slack (plumbing/timer_slack.py) on their first
sleep, for that thread only."""

import ctypes
import sys
import threading
from typing import Any

import pytest

from fcs.clock import MonotonicClock as FcsClock
from plumbing.timer_slack import TIMER_SLACK_NS
from sitl.clock import MonotonicClock as PlantClock

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_TIMERSLACK) is Linux's")


def _slack_ns() -> int:  # prctl(PR_GET_TIMERSLACK): the calling thread's
    return int(ctypes.CDLL(None).prctl(30, 0, 0, 0, 0))


@pytest.mark.parametrize("make", [FcsClock, PlantClock], ids=["fcs", "sitl"])
def test_first_sleep_sets_the_slack_of_its_thread(make: Any) -> None:
    seen: list[int] = []

    def in_thread() -> None:
        clock = make()
        seen.append(_slack_ns())
        clock.sleep_until(clock.now_s() + 0.001)
        seen.append(_slack_ns())

    own = _slack_ns()
    worker = threading.Thread(target=in_thread)
    worker.start()
    worker.join()
    assert seen == [own, TIMER_SLACK_NS]
    assert _slack_ns() == own
