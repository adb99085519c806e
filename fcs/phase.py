"""Real time: the FCS's tick put just after the plant's state arrives (a phase lock), not at a random phase.

Both processes tick every 10 ms on the same monotonic clock, each on its own grid from its own start, so the
phase between them is whatever the start-up made it: the state the FCS steps with is 0-10 ms old (5 ms on average,
a different age in every run), and when it arrives during the FCS's tick that tick holds the last command and
the next one finds two states. Every :data:`RESAMPLE_S` the FCS waits for :data:`SAMPLES` states in the ``select``
of its waits (an early wake-up each; the rest of the wait is the clock's sleep), measures how long before each
tick it arrived (a state already there when the wait began arrived during the tick: the wait's start is taken),
and moves its tick grid (:meth:`fcs.scheduler.RealTimeScheduler.shift`) so that the median arrival is
:data:`LEAD_S` before the tick, unless the arrivals scatter wider than :data:`MAX_SPREAD_S`. The indices
(FCS time) and the period never change; one clock serves both processes, so the phase holds until the plant
restarts or stalls (docs/decisions/timing.md TIM-2).
"""

from __future__ import annotations

import math
import statistics

__all__ = ["LEAD_S", "MAX_SPREAD_S", "PhaseLock", "RESAMPLE_S", "SAMPLES", "TOLERANCE_S"]

LEAD_S = 0.001
"""How long before the FCS's tick the plant's state should arrive (a margin for the plant's wake-up, median
~0.07 ms late with a 1 us timer slack, more under load)."""
TOLERANCE_S = 0.0004
"""No shift while the median arrival is within this of :data:`LEAD_S` before the tick."""
SAMPLES = 8
"""Arrivals per estimate."""
RESAMPLE_S = 5.0
"""Time between two estimates."""
MAX_SPREAD_S = 0.002
"""No shift when the middle half of an estimate's arrivals spreads wider (a loaded machine: the plant's
wake-ups scatter by milliseconds, and a shift would only follow the noise)."""


class PhaseLock:
    """How far to move the tick grid so the plant's state arrives ``lead_s`` before each tick.

    Parameters
    ----------
    period_s
        The control period (both processes').
    lead_s, tolerance_s, samples, resample_s, max_spread_s
        :data:`LEAD_S`, :data:`TOLERANCE_S`, :data:`SAMPLES`, :data:`RESAMPLE_S`, :data:`MAX_SPREAD_S`.
    """

    def __init__(self, period_s: float, lead_s: float = LEAD_S, tolerance_s: float = TOLERANCE_S,
                 samples: int = SAMPLES, resample_s: float = RESAMPLE_S, max_spread_s: float = MAX_SPREAD_S) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0 and 0.0 <= lead_s < period_s / 2
                and 0.0 <= tolerance_s < period_s / 2 and samples >= 1 and resample_s >= 0.0):
            raise ValueError("phase lock: period > 0, lead and tolerance in [0, period / 2), samples >= 1")
        self._period_s = period_s
        self._lead_s = lead_s
        self._tolerance_s = tolerance_s
        self._samples = samples
        self._resample_s = resample_s
        self._max_spread_s = max_spread_s
        self._gaps_s: list[float] = []
        self._window_s = -math.inf  # due time from which the next estimate's arrivals are waited for
        self.shifts = 0  # counted by the loop that applies them
        self.unsteady = 0  # estimates left unused: the arrivals scattered more than max_spread_s
        self.last_median_s = math.nan  # the last estimate's median arrival before the tick, and its spread
        self.last_spread_s = math.nan

    def sampling(self, due_s: float) -> bool:
        """Whether the wait for the tick due at ``due_s`` should watch for the state's arrival."""
        return due_s >= self._window_s

    def sample(self, due_s: float, gap_s: float) -> float | None:
        """A state arrived ``gap_s`` before the tick due at ``due_s``. After :data:`SAMPLES` of them: the shift of
        the grid (s, in (-period / 2, period / 2], later when positive) that puts their median ``lead_s`` before
        the tick, or None within the tolerance (the next estimate then follows ``resample_s`` later)."""
        self._gaps_s.append(gap_s)
        if len(self._gaps_s) < self._samples:
            return None
        gaps, self._gaps_s = self._gaps_s, []
        self._window_s = due_s + self._resample_s
        first = gaps[0]  # the arrivals' phase is circular: unwrap them around the first
        unwrapped = [first + self._wrap(g - first) for g in gaps]
        median = statistics.median(unwrapped)
        ordered = sorted(unwrapped)
        self.last_median_s = median
        self.last_spread_s = ordered[(3 * len(ordered)) // 4] - ordered[len(ordered) // 4]  # ~ interquartile
        if self.last_spread_s > self._max_spread_s:
            self.unsteady += 1  # a loaded machine: the plant's wake-ups scatter by more than a shift would fix
            return None
        shift = self._wrap(self._lead_s - median)
        return None if abs(shift) <= self._tolerance_s else shift

    def _wrap(self, x_s: float) -> float:
        """``x_s`` moved by whole periods into (-period / 2, period / 2]."""
        half = self._period_s / 2
        return -((-x_s + half) % self._period_s - half)
