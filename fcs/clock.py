"""Clocks of the flight-control process (docs/architecture.md §7: time comes from a clock object).

Three clocks share one small interface, :class:`Clock`:

- :class:`LockstepClock`: FCS time is the simulation time, set from each state's ``time_usec``. It never
  sleeps (asking it to is a programming error and raises).
- :class:`MonotonicClock`: real time from :func:`time.monotonic`, measured from its creation. The only clock
  that may sleep.
- :class:`FakeClock`: virtual time for tests; :meth:`FakeClock.sleep_until` and :meth:`FakeClock.advance`
  move it forward instantly.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

from plumbing.timer_slack import TIMER_SLACK_NS, set_timer_slack

__all__ = ["Clock", "LockstepClock", "MonotonicClock", "FakeClock", "ClockError", "TIMER_SLACK_NS"]


class ClockError(RuntimeError):
    """A clock was used in a way it does not support (sleeping in lockstep, time going backwards)."""


class Clock(Protocol):
    """What the scheduler needs from a clock."""

    def now_s(self) -> float:
        """Current FCS time in seconds."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Block until :meth:`now_s` >= ``t_s`` (returns at once if it already is)."""
        ...


class LockstepClock:
    """FCS time driven by the plant: the ``time_usec`` of the state being answered.

    Time starts at 0 s and only moves when :meth:`set_time_usec` is called. It never sleeps.
    """

    def __init__(self) -> None:
        self._time_usec: int = 0

    @property
    def time_usec(self) -> int:
        """The current FCS time in microseconds (the last state's ``time_usec``)."""
        return self._time_usec

    def set_time_usec(self, time_usec: int) -> None:
        """Set FCS time from a state's ``time_usec``.

        Raises
        ------
        ClockError
            If ``time_usec`` is negative.
        """
        if time_usec < 0:
            raise ClockError(f"time_usec must be >= 0 (got {time_usec})")
        self._time_usec = int(time_usec)

    def now_s(self) -> float:
        """FCS time in seconds."""
        return self._time_usec * 1e-6

    def sleep_until(self, t_s: float) -> None:
        """Never allowed: in lockstep the plant owns time.

        Raises
        ------
        ClockError
            Always.
        """
        raise ClockError("the lockstep clock never sleeps (the plant owns time)")


class MonotonicClock:
    """Real time (``time.perf_counter``, monotonic) measured from the clock's creation.

    Parameters
    ----------
    spin_s
        ``sleep_until`` sleeps (OS timer) until ``spin_s`` before the target, then busy-waits for the rest.
        0 (the default): it only sleeps, the sleeping thread's timer slack set to
        :data:`plumbing.timer_slack.TIMER_SLACK_NS` (Linux's default 50 us is added to every wake-up), so a 10 ms
        loop spends no CPU time waiting and wakes a little late (docs/decisions/timing.md TIM-1 has the figures).
    """

    def __init__(self, spin_s: float = 0.0) -> None:
        if not (math.isfinite(spin_s) and spin_s >= 0.0):
            raise ClockError(f"spin_s must be finite and >= 0 (got {spin_s})")
        self._spin_s = spin_s
        self._t0_s: float = time.perf_counter()
        self._slack_set = False

    def now_s(self) -> float:
        """Seconds since the clock was created."""
        return time.perf_counter() - self._t0_s

    def sleep_until(self, t_s: float) -> None:
        """Sleep until ``spin_s`` before ``t_s``, then spin until ``t_s``; returns at once if it has passed."""
        if not self._slack_set:
            self._slack_set = True
            set_timer_slack(TIMER_SLACK_NS)
        coarse_s = t_s - self._spin_s - self.now_s()
        if coarse_s > 0.0:
            time.sleep(coarse_s)
        while self.now_s() < t_s:
            pass


class FakeClock:
    """Virtual time for tests: sleeping and advancing are instant.

    Parameters
    ----------
    start_s
        Initial time (s).
    """

    def __init__(self, start_s: float = 0.0) -> None:
        if not math.isfinite(start_s):
            raise ClockError(f"start_s must be finite (got {start_s})")
        self._now_s: float = float(start_s)
        self.sleep_calls: int = 0

    def now_s(self) -> float:
        """Current virtual time (s)."""
        return self._now_s

    def sleep_until(self, t_s: float) -> None:
        """Jump to ``t_s`` if it is in the future (counts the call)."""
        self.sleep_calls += 1
        if t_s > self._now_s:
            self._now_s = float(t_s)

    def advance(self, dt_s: float) -> None:
        """Move virtual time forward by ``dt_s`` >= 0 (e.g. to model compute time)."""
        if not math.isfinite(dt_s) or dt_s < 0.0:
            raise ClockError(f"dt_s must be finite and >= 0 (got {dt_s})")
        self._now_s += dt_s
