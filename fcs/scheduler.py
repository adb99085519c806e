"""The one control loop of the FCS, on either of two clocks (docs/architecture.md §5, §7).

Lockstep (:class:`LockstepScheduler`): the plant owns time. Each state message is answered by exactly one
command; the FCS time is the state's ``time_usec``; a duplicate state (same ``time_usec``, re-sent by the
plant after its resend timeout) is answered from the cache without a second control step. It never sleeps.

Real time (:class:`RealTimeScheduler`): tick k is due at ``t0 + k * period`` on the clock (absolute
deadlines, so no drift accumulates). The scheduler sleeps until the tick is due (the real-time clock only
sleeps, with a 1 us timer slack: :class:`fcs.clock.MonotonicClock`). A tick's deadline is the next tick's due
time; a tick that ends after it is an overrun (fault DEADLINE_OVERRUN), and ticks whose due time has already
passed are skipped (counted), never run back to back to catch up. The grid may be moved by less than a period
between ticks (:meth:`RealTimeScheduler.shift`, the phase lock of :mod:`fcs.phase`); indices never change.

Both record the per-step compute time and (real time) the start-time error in :class:`LoopStats`: counters,
whole-run statistics (exact maxima, quantiles from 1 µs histograms) and a bounded ring buffer of the most
recent steps.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Generic, TypeVar

import numpy as np

from fcs.clock import Clock, LockstepClock
from plumbing.control_period import CONTROL_PERIOD_S

__all__ = ["LoopStats", "LoopStatsSummary", "LockstepScheduler", "RealTimeScheduler", "RunHistogram", "Tick"]

T = TypeVar("T")


class RunHistogram:
    """Whole-run distribution of a non-negative duration in 1 µs bins: bounded memory, O(1) per sample.

    Each bin keeps its count and its largest sample, so a quantile is reported as the largest sample in the bin
    that holds it: never below the exact quantile, at most the bin width (1 µs) above it, and exact when the
    samples there are equal. Samples at or beyond the last bin (:attr:`BINS` µs) share it (a quantile there is
    the run's maximum).
    """

    BINS: int = 65536
    """Number of 1 µs bins (the last one also holds every longer sample)."""

    def __init__(self) -> None:
        self._count = [0] * self.BINS
        self._largest_s = [0.0] * self.BINS
        self.samples: int = 0
        self.max_s: float = 0.0

    def add(self, value_s: float) -> None:
        """Add one sample (seconds, >= 0; a negative one is counted as 0)."""
        i = int(value_s * 1e6) if value_s > 0.0 else 0
        if i >= self.BINS:
            i = self.BINS - 1
        self._count[i] += 1
        if value_s > self._largest_s[i]:
            self._largest_s[i] = value_s
        self.samples += 1
        if value_s > self.max_s:
            self.max_s = value_s

    def quantile_s(self, q: float) -> float:
        """The nearest-rank ``q``-quantile (0 < q <= 1) of every sample so far (0.0 before the first)."""
        if not 0.0 < q <= 1.0:
            raise ValueError(f"quantile must be in (0, 1] (got {q})")
        if self.samples == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.samples))
        cumulative = np.cumsum(np.asarray(self._count))
        i = int(np.searchsorted(cumulative, rank))
        return self._largest_s[i]


@dataclass(frozen=True)
class LoopStatsSummary:
    """Counters and whole-run statistics of a control loop (times in seconds; quantiles to 1 µs).

    ``period_error`` is the magnitude of a tick's start-time error (actual start - due time); lockstep steps
    record 0.
    """

    steps: int
    overruns: int
    skipped_ticks: int
    duplicates: int
    compute_median_s: float
    compute_p99_s: float
    compute_max_s: float
    period_error_median_s: float
    period_error_p99_s: float
    period_error_max_s: float
    last_compute_s: float


class LoopStats:
    """Per-step compute time and period error: counters, whole-run histograms and a ring buffer of recent steps.

    Parameters
    ----------
    capacity
        Number of most recent steps kept in the ring buffer (>= 1); the summary covers every step.
    """

    def __init__(self, capacity: int = 1024) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1 (got {capacity})")
        self._compute_s = [0.0] * capacity  # lists, not arrays: a numpy item store costs ~9 us more CPU after a sleep
        self._period_error_s = [0.0] * capacity
        self._capacity = capacity
        self._compute_hist = RunHistogram()
        self._error_hist = RunHistogram()
        self.steps: int = 0
        self.overruns: int = 0
        self.skipped_ticks: int = 0
        self.duplicates: int = 0
        self.last_compute_s: float = 0.0

    @property
    def capacity(self) -> int:
        """Ring-buffer length."""
        return self._capacity

    def record(self, compute_s: float, period_error_s: float = 0.0) -> None:
        """Record one control step."""
        i = self.steps % self._capacity
        self._compute_s[i] = compute_s
        self._period_error_s[i] = period_error_s
        self._compute_hist.add(compute_s)
        self._error_hist.add(abs(period_error_s))
        self.steps += 1
        self.last_compute_s = compute_s

    def compute_times_s(self) -> np.ndarray:
        """The buffered compute times, oldest first (a copy)."""
        return self._ordered(self._compute_s)

    def period_errors_s(self) -> np.ndarray:
        """The buffered start-time errors (actual start - due time), oldest first (a copy)."""
        return self._ordered(self._period_error_s)

    def _ordered(self, buf: list[float]) -> np.ndarray:
        n = min(self.steps, self._capacity)
        if self.steps <= self._capacity:
            return np.array(buf[:n], dtype=float)
        i = self.steps % self._capacity
        return np.array(buf[i:] + buf[:i], dtype=float)

    def summary(self) -> LoopStatsSummary:
        """Counters and statistics over every step of the run (zeros before the first step)."""
        compute, errors = self._compute_hist, self._error_hist
        return LoopStatsSummary(
            steps=self.steps,
            overruns=self.overruns,
            skipped_ticks=self.skipped_ticks,
            duplicates=self.duplicates,
            compute_median_s=compute.quantile_s(0.5),
            compute_p99_s=compute.quantile_s(0.99),
            compute_max_s=compute.max_s,
            period_error_median_s=errors.quantile_s(0.5),
            period_error_p99_s=errors.quantile_s(0.99),
            period_error_max_s=errors.max_s,
            last_compute_s=self.last_compute_s,
        )


class LockstepScheduler(Generic[T]):
    """One control step per state message; FCS time from ``time_usec``; never sleeps.

    Parameters
    ----------
    clock
        The lockstep clock, set from each new state's ``time_usec``.
    timer
        Wall/CPU timer used only to measure compute time (statistics, SYS_STATUS load), never for control.
    stats
        Where the per-step numbers go (a new one when omitted).
    """

    def __init__(
        self,
        clock: LockstepClock,
        *,
        timer: Callable[[], float] = time.perf_counter,
        stats: LoopStats | None = None,
    ) -> None:
        self._clock = clock
        self._timer = timer
        self.stats = stats if stats is not None else LoopStats()
        self._cached_time_usec: int | None = None
        self._cached_answer: T | None = None

    @property
    def cached_time_usec(self) -> int | None:
        """``time_usec`` of the last state answered (None before the first)."""
        return self._cached_time_usec

    def answer(self, time_usec: int, step: Callable[[], T]) -> tuple[T, bool]:
        """Answer the state stamped ``time_usec``.

        Parameters
        ----------
        time_usec
            The state's simulation time (µs).
        step
            Runs one control step (called with the clock already set to ``time_usec``) and returns the answer.

        Returns
        -------
        (answer, fresh)
            ``fresh`` is False when the state was a duplicate answered from the cache (no control step).
        """
        if self._cached_time_usec is not None and time_usec == self._cached_time_usec:
            self.stats.duplicates += 1
            assert self._cached_answer is not None
            return self._cached_answer, False
        self._clock.set_time_usec(time_usec)
        start_s = self._timer()
        answer = step()
        self.stats.record(self._timer() - start_s, 0.0)
        self._cached_time_usec = time_usec
        self._cached_answer = answer
        return answer, True


@dataclass(frozen=True)
class Tick:
    """One real-time tick: its index on the grid, due time, deadline and actual start time (clock seconds)."""

    index: int
    due_s: float
    deadline_s: float
    start_s: float
    skipped_before: int


class RealTimeScheduler:
    """Absolute 10 ms deadlines on a (sleeping) clock; overruns detected; missed ticks skipped.

    Parameters
    ----------
    clock
        A clock that may sleep (:class:`fcs.clock.MonotonicClock`, or :class:`fcs.clock.FakeClock` in tests).
    period_s
        Control period (s), > 0.
    stats
        Where the per-tick numbers go (a new one when omitted).
    """

    def __init__(self, clock: Clock, *, period_s: float = CONTROL_PERIOD_S, stats: LoopStats | None = None) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be finite and > 0 (got {period_s})")
        self._clock = clock
        self._period_s = period_s
        self.stats = stats if stats is not None else LoopStats()
        self._t0_s: float | None = None
        self._next_index: int = 0
        self._current: Tick | None = None

    @property
    def period_s(self) -> float:
        """Control period (s)."""
        return self._period_s

    @property
    def t0_s(self) -> float | None:
        """Due time of tick 0 (None before :meth:`start`)."""
        return self._t0_s

    def start(self, t0_s: float | None = None) -> None:
        """Anchor the tick grid: tick 0 is due at ``t0_s``; when omitted, one period from now (anchored at "now"
        itself, tick 0 would already be microseconds past when first waited for, a skipped tick in every run)."""
        self._t0_s = self._clock.now_s() + self._period_s if t0_s is None else float(t0_s)
        self._next_index = 0
        self._current = None

    def due_s(self, index: int) -> float:
        """Due time of tick ``index`` (absolute: no drift)."""
        if self._t0_s is None:
            raise RuntimeError("RealTimeScheduler.start() was not called")
        return self._t0_s + index * self._period_s

    @property
    def next_due_s(self) -> float:
        """Due time of the next tick to wait for (before any skipping :meth:`wait_next_tick` may do)."""
        return self.due_s(self._next_index)

    def shift(self, offset_s: float) -> None:
        """Move the whole grid by ``offset_s`` (|offset| < one period; later when positive), between ticks: the
        phase of the ticks changes, their indices (FCS time) and the period do not."""
        if self._current is not None:
            raise RuntimeError("shift() during a tick")
        if not (math.isfinite(offset_s) and abs(offset_s) < self._period_s):
            raise ValueError(f"a shift must be finite and shorter than one period (got {offset_s})")
        self.due_s(0)  # started
        self._t0_s += offset_s  # type: ignore[operator]

    def wait_next_tick(self) -> Tick:
        """Sleep until the next tick is due and return it.

        Ticks whose due time has already passed when this is called are skipped (counted in
        ``stats.skipped_ticks``): the loop resumes on the grid, at the first tick still in the future.
        """
        if self._current is not None:
            raise RuntimeError("finish_tick() was not called for the previous tick")
        now_s = self._clock.now_s()
        index = self._next_index
        due_s = self.due_s(index)
        skipped = 0
        if now_s > due_s:
            # Late: resume at the first grid point not yet passed (never bunch the missed ones).
            first_future = int(math.ceil((now_s - self.due_s(0)) / self._period_s - 1e-9))
            first_future = max(first_future, index)
            skipped = first_future - index
            index = first_future
            due_s = self.due_s(index)
            if due_s < now_s:  # rounding at the exact grid point
                index += 1
                skipped += 1
                due_s = self.due_s(index)
        self.stats.skipped_ticks += skipped
        self._clock.sleep_until(due_s)
        start_s = self._clock.now_s()
        tick = Tick(
            index=index, due_s=due_s, deadline_s=self.due_s(index + 1), start_s=start_s, skipped_before=skipped
        )
        self._current = tick
        return tick

    def finish_tick(self, tick: Tick) -> bool:
        """Record the end of ``tick`` (compute time, start error); return True when it overran its deadline."""
        if self._current is None or tick.index != self._current.index:
            raise RuntimeError("finish_tick() called for a tick that is not running")
        end_s = self._clock.now_s()
        overrun = end_s > tick.deadline_s
        if overrun:
            self.stats.overruns += 1
        self.stats.record(end_s - tick.start_s, tick.start_s - tick.due_s)
        self._next_index = tick.index + 1
        self._current = None
        return overrun
