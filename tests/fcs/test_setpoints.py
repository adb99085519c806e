"""Timed setpoint queue: effect-time order, arrival order on ties, refusals change nothing."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcs.setpoints import (
    PitchSetpoint,
    PositionSetpoint,
    SetpointError,
    TimedQueue,
    VelocitySetpoint,
)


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


# ----------------------------------------------------------------------------- MAVLink decoding (fcs.mavlink.decoding)



from fcs.mavlink.decoding import decode_attitude_target, decode_odometry, decode_position_target
from plumbing.dialect import mavlink2

MAV = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
IGNORE_ALL = 0b110111111111


def position_target(mask: int, x=0.0, z=0.0, vx=0.0, vz=0.0, t_ms=0, frame=mavlink2.MAV_FRAME_LOCAL_NED):
    return MAV.set_position_target_local_ned_encode(t_ms, 1, 1, frame, mask, x, 0.0, z, vx, 0.0, vz,
                                                     0.0, 0.0, 0.0, 0.0, 0.0)


def test_position_target_decoding() -> None:
    t, sp = decode_position_target(position_target(IGNORE_ALL & ~4 & ~32, z=-1002.0, vz=-1.5, t_ms=2500))
    assert t == 2.5 and sp == PositionSetpoint(h_m=1002.0, h_rate_m_per_s=1.5)
    t, sp = decode_position_target(position_target(IGNORE_ALL & ~1, x=12.0))
    assert t == 0.0 and sp == PositionSetpoint(x_m=12.0)
    _, sp = decode_position_target(position_target(IGNORE_ALL & ~8 & ~32, vx=-5.0, vz=0.5))
    assert sp == VelocitySetpoint(vx_m_per_s=-5.0, vz_m_per_s=0.5)


@pytest.mark.parametrize(
    "msg",
    [
        position_target(IGNORE_ALL),  # nothing used
        position_target(IGNORE_ALL & ~8, vx=1.0),  # velocity without vz
        position_target(IGNORE_ALL & ~4 & ~8, z=-10.0, vx=1.0),  # x rate without x
        position_target(IGNORE_ALL & ~4, z=math.nan),  # non-finite
        position_target(IGNORE_ALL & ~4, z=-10.0, frame=mavlink2.MAV_FRAME_BODY_NED),
    ],
)
def test_position_target_refusals(msg) -> None:
    with pytest.raises(SetpointError):
        decode_position_target(msg)


def test_attitude_target_decoding() -> None:
    half = math.radians(5.0) / 2
    q = [math.cos(half), 0.0, math.sin(half), 0.0]
    t, sp = decode_attitude_target(MAV.set_attitude_target_encode(1000, 1, 1, 0b01000101, q, 0, -0.01, 0, 0))
    assert t == 1.0 and sp.theta_rad == pytest.approx(math.radians(5.0)) and sp.rate_rad_per_s == 0.01
    _, sp = decode_attitude_target(MAV.set_attitude_target_encode(0, 1, 1, 0b01000111, q, 0, 0, 0, 0))
    assert sp.rate_rad_per_s is None
    with pytest.raises(SetpointError):
        decode_attitude_target(MAV.set_attitude_target_encode(0, 1, 1, 128, q, 0, 0, 0, 0))
    with pytest.raises(SetpointError):
        decode_attitude_target(MAV.set_attitude_target_encode(0, 1, 1, 7, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0))


def test_odometry_decoding_pairs_actuator_readings_by_time() -> None:
    theta = math.radians(-7.0)
    msg = MAV.odometry_encode(30_000, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 3.0, 0.0, -1000.0,
                              [math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0], 1.5, 0.0, -0.2, 0.0, 0.05, 0.0,
                              [math.nan] * 21, [math.nan] * 21, 0, 0, 100)
    readings = np.array([1.0, 2.0, 0.5, 0.6])
    state = decode_odometry(msg, (30_000, readings))
    assert state.time_usec == 30_000
    assert state.x == pytest.approx([1.5, -0.2, 0.05, theta, 3.0, -1000.0])
    assert state.actuator_position is readings
    assert decode_odometry(msg, (20_000, readings)).actuator_position is None
    bad = MAV.odometry_encode(0, mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0],
                              0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21, 0, 0, 100)
    with pytest.raises(ValueError):
        decode_odometry(bad, None)


def test_drop_removes_what_the_predicate_picks_and_keeps_the_release_order() -> None:
    """Oracle: the kept items in (effect time, arrival) order, as pop_due releases them without the drop."""
    import random

    rng = random.Random(7)
    queue: TimedQueue[int] = TimedQueue()
    pushed = [(rng.choice([0.0, 1.0, 2.5, 2.5, 7.0]), k) for k in range(200)]
    for t_s, k in pushed:
        queue.push(t_s, k)
    expected = [k for _, k in sorted(pushed, key=lambda p: (p[0], p[1])) if k % 3]
    assert queue.drop(lambda k: k % 3 == 0) == 200 - len(expected)
    assert len(queue) == len(expected)
    assert [entry.item for entry in queue.pop_due(10.0)] == expected
    assert queue.drop(lambda k: True) == 0
