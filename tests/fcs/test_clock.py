"""Clocks: lockstep time from time_usec (never sleeps), fake clock advances instantly."""

import math
import time

import pytest

from fcs.clock import ClockError, FakeClock, LockstepClock, MonotonicClock


def test_lockstep_time_from_time_usec() -> None:
    clock = LockstepClock()
    assert clock.now_s() == 0.0
    clock.set_time_usec(1_230_000)
    assert clock.now_s() == pytest.approx(1.23, abs=1e-12)
    assert clock.time_usec == 1_230_000


def test_lockstep_never_sleeps() -> None:
    clock = LockstepClock()
    with pytest.raises(ClockError):
        clock.sleep_until(1.0)


def test_lockstep_rejects_negative_time_and_keeps_old() -> None:
    clock = LockstepClock()
    clock.set_time_usec(10_000)
    with pytest.raises(ClockError):
        clock.set_time_usec(-1)
    assert clock.time_usec == 10_000


def test_fake_clock_sleep_and_advance() -> None:
    clock = FakeClock(5.0)
    clock.sleep_until(7.5)
    assert clock.now_s() == 7.5
    clock.sleep_until(6.0)  # in the past: no change
    assert clock.now_s() == 7.5
    clock.advance(0.25)
    assert clock.now_s() == 7.75
    assert clock.sleep_calls == 2
    with pytest.raises(ClockError):
        clock.advance(-1.0)
    with pytest.raises(ClockError):
        clock.advance(math.nan)
    assert clock.now_s() == 7.75


def test_monotonic_clock_past_target_returns_at_once() -> None:
    clock = MonotonicClock()
    t = clock.now_s()
    clock.sleep_until(t - 1.0)  # past: must not block
    assert clock.now_s() >= t
    with pytest.raises(ClockError):
        MonotonicClock(spin_s=-1.0)


def test_monotonic_clock_sleeps_without_spinning() -> None:
    """The default clock waits in the OS: a 30 ms wait costs the thread well under 1 ms of CPU, and it wakes on
    time or after (never before)."""
    clock = MonotonicClock()
    target = clock.now_s() + 0.03
    cpu0 = time.thread_time()
    clock.sleep_until(target)
    assert clock.now_s() >= target
    assert time.thread_time() - cpu0 < 0.001
