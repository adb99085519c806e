"""Timed setpoint queue: effect-time order, arrival order on ties, refusals change nothing."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcs.setpoints import PitchSetpoint, PositionSetpoint, SetpointError, TimedQueue, VelocitySetpoint


def test_released_in_effect_time_then_arrival_order() -> None:
    q: TimedQueue[str] = TimedQueue()
    q.push(2.0, "b")
    q.push(1.0, "a")
    q.push(2.0, "c")
    q.push(0.0, "now")
    assert [e.item for e in q.pop_due(0.5)] == ["now"]
    assert [e.item for e in q.pop_due(1.99)] == ["a"]
    assert len(q) == 2
    assert [e.item for e in q.pop_due(2.0)] == ["b", "c"]
    assert len(q) == 0


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(min_value=0.0, max_value=100.0), min_size=1, max_size=40))
def test_pop_is_sorted_and_complete(times: list[float]) -> None:
    q: TimedQueue[int] = TimedQueue()
    for i, t in enumerate(times):
        q.push(t, i)
    out = q.pop_due(50.0) + q.pop_due(100.0)
    assert len(out) == len(times) and len(q) == 0
    keys = [(e.effect_time_s, e.seq) for e in out]
    assert keys == sorted(keys)


@pytest.mark.parametrize("t", [math.nan, math.inf, -0.1])
def test_bad_effect_time_refused_queue_unchanged(t: float) -> None:
    q: TimedQueue[str] = TimedQueue()
    q.push(1.0, "a")
    with pytest.raises(SetpointError):
        q.push(t, "bad")
    assert len(q) == 1 and q.peek_times_s() == [1.0]


def test_full_queue_refused() -> None:
    q: TimedQueue[int] = TimedQueue(capacity=2)
    q.push(1.0, 1)
    q.push(2.0, 2)
    with pytest.raises(SetpointError):
        q.push(3.0, 3)
    assert q.peek_times_s() == [1.0, 2.0]


def test_setpoint_validation() -> None:
    PositionSetpoint(h_m=1000.0, h_rate_m_per_s=1.0)
    PositionSetpoint(x_m=5.0)
    with pytest.raises(SetpointError):
        PositionSetpoint()
    with pytest.raises(SetpointError):
        PositionSetpoint(h_m=math.nan)
    with pytest.raises(SetpointError):
        PositionSetpoint(h_m=10.0, h_rate_m_per_s=-1.0)
    with pytest.raises(SetpointError):
        PositionSetpoint(h_m=10.0, x_rate_m_per_s=1.0)
    with pytest.raises(SetpointError):
        VelocitySetpoint(vx_m_per_s=math.inf, vz_m_per_s=0.0)
    with pytest.raises(SetpointError):
        PitchSetpoint(theta_rad=0.1, rate_rad_per_s=math.nan)
