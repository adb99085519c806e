"""The real-time phase lock (fcs/phase.py): the shift that puts the plant's state LEAD_S before the tick, by hand."""

import math

import pytest

from fcs.clock import FakeClock
from fcs.phase import PhaseLock
from fcs.scheduler import RealTimeScheduler

P = 0.01


def estimate(lock: PhaseLock, gaps: list[float], due_s: float = 1.0) -> float | None:
    out = None
    for gap in gaps:
        assert lock.sampling(due_s)
        out = lock.sample(due_s, gap)
    return out


def test_shift_puts_the_median_arrival_lead_before_the_tick() -> None:
    lock = PhaseLock(P, lead_s=0.001, tolerance_s=0.0004, samples=5, resample_s=5.0)
    # arrivals ~4 ms before the tick (one outlier at 9 ms): the tick moves 3.1 ms earlier
    assert estimate(lock, [0.004, 0.009, 0.0041, 0.0042, 0.0040]) == pytest.approx(0.001 - 0.0041)
    # the spread: sorted[3 n // 4] - sorted[n // 4], the outlier outside it
    assert lock.last_median_s == pytest.approx(0.0041) and lock.last_spread_s == pytest.approx(0.0042 - 0.0040)
    assert not lock.sampling(5.99) and lock.sampling(6.0)  # the next estimate 5 s on


def test_arrivals_just_after_the_tick_move_it_later_not_a_period_earlier() -> None:
    lock = PhaseLock(P, lead_s=0.001, tolerance_s=0.0004, samples=3)
    # 9.5 ms before the next tick is 0.5 ms after the previous one: move 1.5 ms later (not 8.5 ms earlier)
    assert estimate(lock, [0.0095, 0.0096, 0.0094]) == pytest.approx(0.0015)


def test_arrivals_around_the_period_boundary_are_unwrapped() -> None:
    lock = PhaseLock(P, lead_s=0.001, tolerance_s=0.0004, samples=3)
    # 9.9 ms and 0.1 ms before the tick are 0.2 ms apart on the circle: the median is the middle one, ~10.0 ms
    assert estimate(lock, [0.0099, 0.0001, 0.0100]) == pytest.approx(0.001 - 0.0100 + P)


def test_within_the_tolerance_no_shift() -> None:
    lock = PhaseLock(P, lead_s=0.001, tolerance_s=0.0004, samples=2)
    assert estimate(lock, [0.0012, 0.0013]) is None
    assert not math.isnan(lock.last_median_s)


def test_scattered_arrivals_no_shift() -> None:
    lock = PhaseLock(P, lead_s=0.001, samples=4, max_spread_s=0.002)
    # sorted 1, 3, 6, 8 ms: sorted[3] - sorted[1] = 5 ms, over 2 ms
    assert estimate(lock, [0.003, 0.008, 0.001, 0.006]) is None
    assert lock.unsteady == 1 and lock.last_spread_s == pytest.approx(0.008 - 0.003)


def test_bad_settings_refused() -> None:
    with pytest.raises(ValueError):
        PhaseLock(P, lead_s=0.006)
    with pytest.raises(ValueError):
        PhaseLock(P, samples=0)


def test_scheduler_shift_moves_the_grid_not_the_indices() -> None:
    clock = FakeClock()
    sched = RealTimeScheduler(clock, period_s=P)
    sched.start(0.0)
    tick = sched.wait_next_tick()
    sched.finish_tick(tick)
    assert sched.next_due_s == pytest.approx(P)
    sched.shift(0.003)
    tick = sched.wait_next_tick()
    assert (tick.index, tick.due_s, tick.deadline_s) == (1, pytest.approx(0.013), pytest.approx(0.023))
    assert sched.stats.skipped_ticks == 0
    with pytest.raises(RuntimeError):
        sched.shift(0.001)  # during a tick
    sched.finish_tick(tick)
    sched.shift(-0.004)
    assert sched.next_due_s == pytest.approx(0.019)
    with pytest.raises(ValueError):
        sched.shift(P)
