"""Clocks of the plant process: the only place in ``sitl`` that reads the wall clock or sleeps.

Lockstep: simulation time is owned by the plant and advances only when the FCS has answered a step
(``docs/architecture.md`` §5). The lockstep loop reads a monotonic clock to time its re-sends and may be
paced against the wall clock (``--speed``) by a :class:`LockstepPacer`; it never sleeps itself.

Real time: :class:`RealTimeTicker` keeps absolute 10 ms deadlines on a monotonic clock.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

from plumbing.control_period import CONTROL_PERIOD_S
from plumbing.timer_slack import TIMER_SLACK_NS, set_timer_slack


class Clock(Protocol):
    """A monotonic time source that can sleep until an absolute deadline."""

    def now_s(self) -> float:
        """Return monotonic time in seconds."""
        ...

    def sleep_until(self, deadline_s: float) -> None:
        """Return at or after ``deadline_s`` (monotonic seconds); at once if it has passed."""
        ...


class MonotonicClock:
    """The real-time clock: ``time.monotonic`` and an absolute-deadline sleep (the sleeping thread's timer slack
    set to :data:`plumbing.timer_slack.TIMER_SLACK_NS` on the first sleep, not Linux's default 50 us)."""

    def __init__(self) -> None:
        self._slack_set = False

    def now_s(self) -> float:
        """Return ``time.monotonic()`` in seconds."""
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        """Sleep until the absolute monotonic time ``deadline_s`` (no-op if it has passed)."""
        if not self._slack_set:
            self._slack_set = True
            set_timer_slack(TIMER_SLACK_NS)
        remaining_s = deadline_s - time.monotonic()
        if remaining_s > 0.0:
            time.sleep(remaining_s)


class LockstepPacer:
    """Paces lockstep steps to ``speed`` times real time; ``speed=None`` means as fast as possible.

    Step ``k`` may start no earlier than ``anchor + k * period_s / speed``. The anchor is set by
    :meth:`start` (the moment simulation time starts, i.e. the first answer). When the loop falls
    behind by more than ``max_lag_s`` (e.g. the FCS went silent), the pacer re-anchors instead of
    bursting to catch up.

    Parameters
    ----------
    speed : float or None
        Real-time factor (> 0, finite); ``None`` for no pacing (never sleeps).
    clock : Clock
        Monotonic clock; the only object that sleeps.
    period_s : float
        Simulation step (the control period).
    max_lag_s : float
        Lag beyond which the schedule is re-anchored.
    """

    def __init__(self, speed: float | None, clock: Clock, period_s: float = CONTROL_PERIOD_S,
                 max_lag_s: float = 0.1) -> None:
        if speed is not None and not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"speed must be a finite number > 0 or None (max), got {speed!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self._speed = speed
        self._clock = clock
        self._period_s = period_s
        self._max_lag_s = max_lag_s
        self._anchor_s: float | None = None
        self._anchor_step = 0
        self.reanchors = 0

    @property
    def speed(self) -> float | None:
        """Real-time factor, ``None`` for as fast as possible."""
        return self._speed

    def start(self, step: int = 0) -> None:
        """Anchor the schedule: step ``step`` starts now."""
        if self._speed is None:
            return
        self._anchor_s = self._clock.now_s()
        self._anchor_step = step

    def wait_for_step(self, step: int) -> None:
        """Block (inside the clock) until step ``step`` may start; never sleeps when unpaced."""
        if self._speed is None or self._anchor_s is None:
            return
        target_s = self._anchor_s + (step - self._anchor_step) * self._period_s / self._speed
        now_s = self._clock.now_s()
        if now_s < target_s:
            self._clock.sleep_until(target_s)
        elif now_s - target_s > self._max_lag_s:
            self._anchor_s = now_s
            self._anchor_step = step
            self.reanchors += 1


class RealTimeTicker:
    """Absolute deadlines every ``period_s`` on a monotonic clock (real-time mode).

    Parameters
    ----------
    clock : Clock
        Monotonic clock; sleeps until each deadline.
    period_s : float
        Tick period (the control period).
    """

    def __init__(self, clock: Clock, period_s: float = CONTROL_PERIOD_S) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self._clock = clock
        self._period_s = period_s
        self._start_s: float | None = None
        self.overruns = 0

    def start(self) -> None:
        """Tick 0 is now."""
        self._start_s = self._clock.now_s()

    def elapsed_s(self) -> float:
        """Monotonic seconds since :meth:`start`."""
        if self._start_s is None:
            raise RuntimeError("RealTimeTicker.start() was not called")
        return self._clock.now_s() - self._start_s

    def wait_for_tick(self, tick: int) -> None:
        """Sleep until the absolute deadline of ``tick``; count an overrun if it has already passed
        by more than one period (the loop then catches up without sleeping)."""
        if self._start_s is None:
            raise RuntimeError("RealTimeTicker.start() was not called")
        deadline_s = self._start_s + tick * self._period_s
        if self._clock.now_s() > deadline_s + self._period_s:
            self.overruns += 1
        self._clock.sleep_until(deadline_s)
