"""Real time re-synchronises after a gap (fcs.mavlink.runtime.NewestState): a lone state far ahead is dropped,
two consecutive ones re-sync the FCS to the plant's time, whatever the gap; no clock, states built by hand."""

from __future__ import annotations

import numpy as np

from fcs.mavlink.runtime import REALTIME_JUMP_USEC, NewestState
from fcs.step.state_source import PlantState

PERIOD_USEC = 10_000


def _state(t_usec: int) -> PlantState:
    return PlantState(t_usec, np.zeros(6), None)


def test_a_stall_longer_than_the_jump_limit_re_synchronises_on_the_second_fresh_state() -> None:
    newest = NewestState()
    for k in range(100):                          # 1 s of states, each stepped
        assert newest.offer(_state(k * PERIOD_USEC)) is None
        assert newest.take().time_usec == k * PERIOD_USEC
    assert newest.take() is None                  # nothing new: no state twice
    resumed = 99 * PERIOD_USEC + 3_000_000        # the FCS was stopped 3 s; the socket dropped what came meanwhile
    assert newest.offer(_state(resumed)) == 0     # alone it may be an outlier: held, not taken
    assert newest.take() is None
    assert newest.offer(_state(resumed + PERIOD_USEC)) == 3_000_000 + PERIOD_USEC   # confirmed: re-sync
    assert newest.take().time_usec == resumed + PERIOD_USEC
    for k in range(2, 50):                        # and it flies on at the plant's time
        assert newest.offer(_state(resumed + k * PERIOD_USEC)) is None
        assert newest.take().time_usec == resumed + k * PERIOD_USEC


def test_a_lone_outlier_changes_nothing_and_any_gap_length_recovers() -> None:
    newest = NewestState()
    newest.offer(_state(0))
    newest.take()
    assert newest.offer(_state(50_000_000)) == 0  # one state 50 s ahead, then the normal sequence again
    assert newest.offer(_state(PERIOD_USEC)) is None and newest.take().time_usec == PERIOD_USEC
    assert newest.offer(_state(50_000_000 + PERIOD_USEC)) == 0   # the held outlier was forgotten
    for gap_s in (1.5, 5.0, 600.0):               # stalls of any length
        t = newest._newest.time_usec + int(gap_s * 1e6)  # noqa: SLF001 - the newest time, read for the test
        assert newest.offer(_state(t)) == 0
        assert newest.offer(_state(t + PERIOD_USEC)) == t + PERIOD_USEC - (t - int(gap_s * 1e6))
        assert newest.take().time_usec == t + PERIOD_USEC
    assert REALTIME_JUMP_USEC == 1_000_000
