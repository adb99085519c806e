"""The control loop on the fake clock: tick times, overruns, skips; lockstep caching without sleeping."""

import numpy as np
import pytest

from fcs.clock import FakeClock, LockstepClock
from fcs.scheduler import LockstepScheduler, LoopStats, RealTimeScheduler, RunHistogram


def run_ticks(sched: RealTimeScheduler, clock: FakeClock, compute_s: list[float]) -> list[tuple[int, float, bool]]:
    out = []
    for c in compute_s:
        tick = sched.wait_next_tick()
        clock.advance(c)
        overran = sched.finish_tick(tick)
        out.append((tick.index, tick.start_s, overran))
    return out


def test_ticks_on_absolute_grid_no_drift() -> None:
    clock = FakeClock(100.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start(100.0)
    # Irregular compute times below the period: starts stay exactly on t0 + k*period.
    ticks = run_ticks(sched, clock, [0.001, 0.0093, 0.0001, 0.005] * 250)
    for k, (index, start_s, overran) in enumerate(ticks):
        assert index == k
        assert start_s == pytest.approx(100.0 + k * 0.01, abs=1e-9)
        assert not overran
    s = sched.stats.summary()
    assert s.steps == 1000 and s.overruns == 0 and s.skipped_ticks == 0
    assert s.period_error_max_s < 1e-9
    assert s.compute_max_s == pytest.approx(0.0093, abs=1e-9)


def test_overrun_detected_and_missed_ticks_skipped_not_bunched() -> None:
    clock = FakeClock(0.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start(0.0)
    ticks = run_ticks(sched, clock, [0.002, 0.035, 0.002, 0.002])
    # tick 1 started at 0.01 and ended at 0.045: deadline 0.02 missed; ticks 2, 3, 4 (due 0.02..0.04) skipped,
    # the loop resumes at tick 5 (0.05), never runs the missed ones back to back.
    assert [t[0] for t in ticks] == [0, 1, 5, 6]
    assert [t[2] for t in ticks] == [False, True, False, False]
    assert ticks[2][1] == pytest.approx(0.05)
    assert sched.stats.overruns == 1
    assert sched.stats.skipped_ticks == 3


def test_overrun_by_a_little_skips_exactly_one_tick() -> None:
    clock = FakeClock(0.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start()
    ticks = run_ticks(sched, clock, [0.0101, 0.001])
    assert [t[0] for t in ticks] == [0, 2]
    assert sched.stats.skipped_ticks == 1 and sched.stats.overruns == 1


def test_finishing_exactly_at_deadline_is_not_an_overrun() -> None:
    clock = FakeClock(0.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start()
    ticks = run_ticks(sched, clock, [0.01, 0.001])
    assert [t[2] for t in ticks] == [False, False]
    assert [t[0] for t in ticks] == [0, 1]


class _TickingClock(FakeClock):
    """A fake clock that moves 1 us at every reading, as a real one does between two calls."""

    def now_s(self) -> float:
        self.advance(1e-6)
        return super().now_s()


def test_a_grid_anchored_now_is_already_late_the_default_a_period_ahead_is_not() -> None:
    clock = _TickingClock(0.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start(clock.now_s())  # tick 0 due "now": past by the time it is waited for (why the default is not)
    assert sched.wait_next_tick().index == 1 and sched.stats.skipped_ticks == 1
    clock = _TickingClock(0.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start()  # the default, one period ahead, as fcs.mavlink.runtime.FcsRuntime.run_realtime starts it
    ticks = run_ticks(sched, clock, [0.001] * 100)
    assert [t[0] for t in ticks] == list(range(100)) and sched.stats.skipped_ticks == 0


def test_finish_without_wait_is_an_error() -> None:
    clock = FakeClock(0.0)
    sched = RealTimeScheduler(clock, period_s=0.01)
    sched.start()
    tick = sched.wait_next_tick()
    sched.finish_tick(tick)
    with pytest.raises(RuntimeError):
        sched.finish_tick(tick)
    with pytest.raises(ValueError):
        RealTimeScheduler(clock, period_s=0.0)


def test_lockstep_one_step_per_state_duplicate_from_cache_never_sleeps() -> None:
    clock = LockstepClock()  # its sleep_until raises: any sleep would fail the test
    fake_timer = FakeClock()
    sched: LockstepScheduler[str] = LockstepScheduler(clock, timer=fake_timer.now_s)
    calls: list[float] = []

    def step() -> str:
        calls.append(clock.now_s())
        fake_timer.advance(0.0002)
        return f"cmd@{clock.time_usec}"

    a0, fresh0 = sched.answer(0, step)
    a0b, fresh0b = sched.answer(0, step)  # plant re-sent step 0
    a1, fresh1 = sched.answer(10_000, step)
    a1b, fresh1b = sched.answer(10_000, step)
    assert (a0, fresh0, a0b, fresh0b) == ("cmd@0", True, "cmd@0", False)
    assert (a1, fresh1, a1b, fresh1b) == ("cmd@10000", True, "cmd@10000", False)
    assert calls == [0.0, 0.01]
    assert sched.stats.steps == 2 and sched.stats.duplicates == 2
    assert sched.stats.summary().compute_median_s == pytest.approx(0.0002)


def test_stats_ring_buffer_bounded_and_ordered() -> None:
    stats = LoopStats(capacity=4)
    stats.record(0.0, -0.0)
    stats.record(1.0, -1.0)
    assert isinstance(stats.compute_times_s(), np.ndarray) and list(stats.compute_times_s()) == [0.0, 1.0]
    for i in range(2, 10):
        stats.record(float(i), -float(i))
    assert list(stats.compute_times_s()) == [6.0, 7.0, 8.0, 9.0]
    assert list(stats.period_errors_s()) == [-6.0, -7.0, -8.0, -9.0]
    assert stats.steps == 10
    assert stats.summary().compute_max_s == 9.0
    with pytest.raises(ValueError):
        LoopStats(capacity=0)


def test_summary_covers_the_whole_run_not_the_ring_buffer() -> None:
    # a 12.4 ms late tick early in a long run: the ring buffer has forgotten it, the summary has not
    stats = LoopStats(capacity=16)
    stats.record(0.0031, 0.0124)
    rng = np.random.default_rng(3)
    compute = rng.uniform(50e-6, 400e-6, size=5000)
    errors = rng.uniform(-200e-6, 300e-6, size=5000)
    for c, e in zip(compute, errors):
        stats.record(float(c), float(e))
    assert 0.0124 not in stats.period_errors_s()
    s = stats.summary()
    assert s.steps == 5001
    assert s.period_error_max_s == 0.0124 and s.compute_max_s == 0.0031
    every_compute = np.r_[0.0031, compute]
    every_error = np.abs(np.r_[0.0124, errors])
    for value, samples, q in (
        (s.compute_median_s, every_compute, 0.5),
        (s.compute_p99_s, every_compute, 0.99),
        (s.period_error_median_s, every_error, 0.5),
        (s.period_error_p99_s, every_error, 0.99),
    ):
        exact = np.sort(samples)[int(np.ceil(q * samples.size)) - 1]  # nearest rank
        assert exact <= value <= exact + 1e-6  # never below, at most the bin width above


def test_run_histogram_quantiles_are_exact_for_equal_samples_and_hold_long_ones() -> None:
    h = RunHistogram()
    assert h.quantile_s(0.99) == 0.0 and h.max_s == 0.0
    for _ in range(99):
        h.add(0.000123)
    h.add(1.5)  # beyond the last bin: counted there, the maximum kept exactly
    assert h.quantile_s(0.5) == 0.000123 and h.quantile_s(0.99) == 0.000123
    assert h.quantile_s(1.0) == 1.5 and h.max_s == 1.5 and h.samples == 100
    with pytest.raises(ValueError):
        h.quantile_s(0.0)
