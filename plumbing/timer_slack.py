"""The calling thread's timer slack (Linux): how late the kernel may wake a sleeping thread to merge wake-ups.

Linux's default is 50 us, added to every sleep of a 10 ms real-time loop; both processes' real-time clocks
(fcs/clock.py, sitl/clock.py) set :data:`TIMER_SLACK_NS` on their first sleep instead (docs/decisions/timing.md
TIM-1).
"""

from __future__ import annotations

import ctypes
import sys

__all__ = ["TIMER_SLACK_NS", "set_timer_slack"]

TIMER_SLACK_NS = 1000
"""The real-time clocks' timer slack."""

_PR_SET_TIMERSLACK = 29


def set_timer_slack(slack_ns: int) -> bool:
    """Set the calling thread's timer slack (``prctl(PR_SET_TIMERSLACK)``); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_TIMERSLACK, int(slack_ns), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False
