"""`vtol-gcs acm run` stops waiting when it has lost the FCS, the plant or the plant's state
(ground.operations.FlightWatch); station times passed in, no clock."""

from __future__ import annotations

import pytest

from ground.operations import FlightWatch


def test_a_flight_going_on_is_never_reported_lost() -> None:
    watch = FlightWatch(5.0, 0.0)
    for k in range(400):                          # 100 s of station time, the FCS clock moving, heard every 0.25 s
        assert watch.check(0.25 * k, 0.05, 0.25 * k, stale=False) is None


def test_a_silent_fcs_is_lost_after_the_timeout() -> None:
    watch = FlightWatch(5.0, 0.0)
    assert watch.check(1.0, 0.1, 1.0, stale=False) is None
    assert watch.check(6.0, 5.0, 1.0, stale=False) is None        # exactly the timeout: not yet
    lost = watch.check(6.1, 5.1, 1.0, stale=False)
    assert lost is not None and lost.startswith("lost the FCS: no packet from it for 5.1 s")


def test_a_clock_that_stands_while_the_fcs_is_heard_means_no_plant() -> None:
    watch = FlightWatch(5.0, 0.0)
    assert watch.check(2.0, 0.1, 12.5, stale=False) is None       # the plant stepped it to 12.5 s, then died
    assert watch.check(7.0, 0.1, 12.5, stale=False) is None
    lost = watch.check(7.25, 0.1, 12.5, stale=False)
    assert lost is not None and "lost the plant: the FCS's clock stood at 12.50 s for 5.2 s" in lost


def test_state_stale_for_longer_than_the_timeout_is_lost_and_a_short_one_is_not() -> None:
    watch = FlightWatch(2.0, 0.0)
    t = 0.0
    for k in range(8):                            # 1.75 s stale, then fresh again: flies on
        t = 0.25 * k
        assert watch.check(t, 0.05, t, stale=True) is None
    assert watch.check(t + 0.25, 0.05, t + 0.25, stale=False) is None
    start = t + 0.5
    lost = None
    for k in range(20):
        lost = watch.check(start + 0.25 * k, 0.05, start + 0.25 * k, stale=True)
        if lost is not None:
            break
    assert lost is not None and "STATE_STALE for 2.2 s" in lost and k == 9
    with pytest.raises(ValueError):
        FlightWatch(0.0, 0.0)
