"""Pilot-command shaping (Table 2): ramps, limits, notes, SetpointRejected leaving everything unchanged."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcs.config import FcsConfig, VehicleConfig
from plumbing.pilot_limits import PilotLimits
from fcs.control import ControlMode, ControlOutput, FlightController, SetpointRejected
from fcs.control.outer import flight_path_velocity
from fcs.control.shaping import (
    Ramp,
    airspeed_flight_path_from_velocity,
    altitude_ramp,
    flight_path_ramps_from_velocity_demand,
    pitch_ramp,
    velocity_targets,
    x_ramp,
)

DEG = math.pi / 180.0
DT = 0.01
HOVER = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1000.0])


@pytest.fixture(scope="module")
def limits(fcs_settings: FcsConfig) -> PilotLimits:
    return fcs_settings.pilot_limits


# ---------------------------------------------------------------------------------------------- Ramp


@settings(max_examples=80, deadline=None)
@given(
    value=st.floats(-10.0, 10.0),
    target=st.floats(-10.0, 10.0),
    rate=st.floats(1.0, 50.0),
    dt=st.floats(1e-2, 0.1),  # at most 2000 steps per example
)
def test_ramp_never_exceeds_its_rate_and_lands_exactly(value: float, target: float, rate: float, dt: float) -> None:
    ramp = Ramp(value=value, target=target, rate_per_s=rate)
    steps = 0
    low, high = min(value, target), max(value, target)
    while ramp.moving:
        nxt = ramp.advanced(dt)
        assert abs(nxt.value - ramp.value) <= rate * dt * (1 + 1e-12)
        assert low <= nxt.value <= high  # monotone towards the target, never past it
        ramp = nxt
        steps += 1
        assert steps <= math.ceil((high - low) / (rate * dt)) + 1
    assert ramp.value == target
    assert ramp.rate_now_per_s == 0.0
    assert ramp.advanced(dt) == ramp


def test_ramp_rate_now() -> None:
    assert Ramp(0.0, 1.0, 2.0).rate_now_per_s == 2.0
    assert Ramp(0.0, -1.0, 2.0).rate_now_per_s == -2.0
    assert Ramp.hold(3.0, 2.0).rate_now_per_s == 0.0


@pytest.mark.parametrize(
    "args", [(math.nan, 0.0, 1.0), (0.0, math.inf, 1.0), (0.0, 1.0, 0.0), (0.0, 1.0, -1.0), (0.0, 1.0, math.nan)]
)
def test_ramp_rejects_bad_values(args: tuple[float, float, float]) -> None:
    with pytest.raises(ValueError):
        Ramp(*args)


# --------------------------------------------------------------------------------- shaping functions


def test_altitude_rates_and_notes(limits: PilotLimits) -> None:
    at_1000 = Ramp.hold(1000.0, 1.0)
    ramp, notes = altitude_ramp(limits, at_1000, 1050.0, 4.0)
    assert (ramp.target, ramp.rate_per_s, notes) == (1050.0, 4.0, [])
    ramp, notes = altitude_ramp(limits, at_1000, 1050.0, 6.0)
    assert ramp.rate_per_s == 5.0
    assert notes == ["climb rate 6 m/s exceeds the 5 m/s limit: limited"]
    ramp, notes = altitude_ramp(limits, at_1000, 900.0, -4.5)  # magnitude: the sign is ignored
    assert ramp.rate_per_s == 4.0
    assert notes == ["descent rate 4.5 m/s exceeds the 4 m/s limit: limited"]
    ramp, notes = altitude_ramp(limits, at_1000, 900.0, None)
    assert (ramp.rate_per_s, notes) == (4.0, [])  # None: the limit, without a note
    ramp, notes = altitude_ramp(limits, at_1000, 1100.0, 5.0)
    assert (ramp.rate_per_s, notes) == (5.0, [])  # exactly at the limit is not limiting
    # Direction comes from the shaped reference: a climb limit applies above it, descent below.
    ramp, _ = altitude_ramp(limits, at_1000, 3000.0, None)
    assert ramp.rate_per_s == 5.0
    ramp, _ = altitude_ramp(limits, at_1000, -1000.0, None)
    assert ramp.rate_per_s == 4.0


@pytest.mark.parametrize(
    "h, rate, reason",
    [
        (math.nan, None, "finite"),
        (math.inf, None, "finite"),
        (3000.5, None, "outside"),
        (-1000.5, None, "outside"),
        (1050.0, 0.0, "> 0"),
        (1050.0, math.nan, "finite"),
        ("1050", None, "number"),
        (True, None, "number"),
    ],
)
def test_altitude_rejected(limits: PilotLimits, h: object, rate: object, reason: str) -> None:
    with pytest.raises(SetpointRejected, match=reason):
        altitude_ramp(limits, Ramp.hold(1000.0, 1.0), h, rate)


def test_pitch_limits_and_note(limits: PilotLimits) -> None:
    level = Ramp.hold(0.0, 1.0)
    ramp, notes = pitch_ramp(limits, level, 5.0 * DEG, 0.01)
    assert ramp.rate_per_s == pytest.approx(0.4 * DEG, rel=1e-15)
    assert notes == ["pitch rate 0.573 deg/s exceeds the 0.4 deg/s limit: limited"]
    ramp, notes = pitch_ramp(limits, level, math.radians(10.0), math.radians(0.4))
    assert ramp.target == limits.pitch_limit_rad and notes == []
    ramp, notes = pitch_ramp(limits, level, -math.radians(10.0), None)
    assert ramp.target == -limits.pitch_limit_rad and notes == []
    for bad in (math.radians(10.01), -math.radians(10.01), math.nan, -math.inf):
        with pytest.raises(SetpointRejected):
            pitch_ramp(limits, level, bad, None)


def test_x_ramp(limits: PilotLimits) -> None:
    ramp, notes = x_ramp(limits, Ramp.hold(0.0, 1.0), 1e6, 9.0)
    assert ramp.target == 1e6 and ramp.rate_per_s == 5.0
    assert notes == ["x rate 9 m/s exceeds the 5 m/s limit: limited"]
    with pytest.raises(SetpointRejected):
        x_ramp(limits, Ramp.hold(0.0, 1.0), math.nan, None)


def test_no_note_when_nothing_moves(limits: PilotLimits) -> None:
    """A rate above the limit towards the value already held limits nothing: no note."""
    _, notes = altitude_ramp(limits, Ramp.hold(1000.0, 1.0), 1000.0, 9.0)
    assert notes == []


def test_velocity_targets(limits: PilotLimits) -> None:
    assert velocity_targets(limits, -5.0, 0.0) == (-5.0, 0.0)  # ACM 2: reverse at -5 m/s
    assert velocity_targets(limits, 0.0, 0.0) == (0.0, 0.0)
    airspeed, fp = velocity_targets(limits, 20.0, -20.0 * math.tan(3.0 * DEG))  # climbing 3 deg
    assert fp == pytest.approx(3.0 * DEG, abs=1e-15) and airspeed == pytest.approx(20.0 / math.cos(3 * DEG))
    airspeed, fp = velocity_targets(limits, -4.0, 4.0 * math.tan(1.0 * DEG))  # backwards, lambda = +1 deg
    assert fp == pytest.approx(1.0 * DEG, abs=1e-15) and airspeed < 0
    for vx, vz, reason in [
        (0.0, -1.0, "flight-path"),  # vertical climb: lambda = 90 deg
        (10.0, 1.0, "flight-path"),  # descending 5.7 deg
        (-6.0, 0.0, "airspeed"),
        (81.0, 0.0, "airspeed"),
        (math.nan, 0.0, "vx"),
        (0.0, math.inf, "vz"),
    ]:
        with pytest.raises(SetpointRejected, match=reason):
            velocity_targets(limits, vx, vz)


@settings(max_examples=80, deadline=None)
@given(vx=st.floats(-80, 80), vz=st.floats(-80, 80))
def test_airspeed_flight_path_round_trip(vx: float, vz: float) -> None:
    airspeed, fp = airspeed_flight_path_from_velocity(vx, vz)
    assert -math.pi / 2 <= fp <= math.pi / 2
    back = flight_path_velocity(airspeed, fp)
    assert back == pytest.approx((vx, vz), abs=1e-12 * (1 + abs(vx) + abs(vz)))


def test_initial_flight_path_clamped_with_note(limits: PilotLimits) -> None:
    v_ramp, fp_ramp, notes = flight_path_ramps_from_velocity_demand(limits, 0.0, -4.0)  # climbing vertically
    assert fp_ramp.value == limits.flight_path_max_rad and not fp_ramp.moving
    assert len(notes) == 1 and "flight-path angle 90 deg" in notes[0] and "clamped to 4 deg" in notes[0]
    _, fp_ramp, notes = flight_path_ramps_from_velocity_demand(limits, 1e-4, -5e-4)  # at rest: lambda := 0
    assert fp_ramp.value == 0.0 and notes == []
    v_ramp, _, notes = flight_path_ramps_from_velocity_demand(limits, -8.0, 0.0)
    assert v_ramp.value == -5.0 and "airspeed" in notes[0]


@pytest.mark.parametrize("vx, vz", [(1.3e-5, -3e-3), (-2e-4, 0.02), (0.03, 0.035)])
def test_hover_demand_switches_to_velocity_without_a_note(limits: PilotLimits, vx: float, vz: float) -> None:
    """A hover's velocity demand is a few mm/s in any direction: its angle (89.6 deg for the first) is noise, so
    the switch to velocity mode takes lambda = 0 and raises no COMMAND_LIMITED note; the bump stays < 0.05 m/s."""
    v_ramp, fp_ramp, notes = flight_path_ramps_from_velocity_demand(limits, vx, vz)
    assert notes == [] and fp_ramp.value == 0.0
    assert math.hypot(v_ramp.value - vx, vz) < 0.05


# ---------------------------------------------------------------- the controller's shaping behaviour


def _same_future(a: FlightController, b: FlightController, steps: int = 300) -> None:
    """Both controllers produce bitwise identical outputs from here on (their memories are equal)."""
    for _ in range(steps):
        oa, ob = a.update(HOVER, DT), b.update(HOVER, DT)
        assert oa.tau_c.tobytes() == ob.tau_c.tobytes()
        assert oa.y_ref_dot.tobytes() == ob.y_ref_dot.tobytes()
        assert (oa.h_ref_m, oa.x_ref_m, oa.theta_ref_rad, oa.mode) == (ob.h_ref_m, ob.x_ref_m, ob.theta_ref_rad, ob.mode)


REJECTED_COMMANDS = [
    ("command_position", {"h_m": math.nan}),
    ("command_position", {"h_m": 3001.0}),
    ("command_position", {"h_m": -1001.0}),
    ("command_position", {"x_m": math.inf}),
    ("command_position", {"x_m": 5.0, "h_m": 5000.0}),  # x fine, h not: nothing changes at all
    ("command_position", {"h_m": 1100.0, "h_rate_m_per_s": 0.0}),
    ("command_position", {"h_m": 1100.0, "h_rate_m_per_s": math.nan}),
    ("command_position", {}),
    ("command_position", {"h_rate_m_per_s": 2.0, "x_m": 1.0}),
    ("command_velocity", {"vx_m_per_s": -6.0, "vz_m_per_s": 0.0}),
    ("command_velocity", {"vx_m_per_s": 90.0, "vz_m_per_s": 0.0}),
    ("command_velocity", {"vx_m_per_s": 0.0, "vz_m_per_s": -2.0}),
    ("command_velocity", {"vx_m_per_s": math.nan, "vz_m_per_s": 0.0}),
    ("command_pitch", {"theta_rad": 11.0 * DEG}),
    ("command_pitch", {"theta_rad": math.nan}),
    ("command_pitch", {"theta_rad": 1.0 * DEG, "rate_rad_per_s": math.inf}),
]


@pytest.mark.parametrize("start_mode", [ControlMode.POSITION, ControlMode.VELOCITY])
@pytest.mark.parametrize("method, kwargs", REJECTED_COMMANDS)
def test_rejected_command_changes_nothing(
    vehicle: VehicleConfig, fcs_settings: FcsConfig, start_mode: ControlMode, method: str, kwargs: dict[str, float]
) -> None:
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(HOVER, 0.0)
    fc.set_mode(start_mode, HOVER)
    # Some motion in progress so that a partial change would show.
    fc.command_pitch(theta_rad=2.0 * DEG)
    if start_mode == ControlMode.POSITION:
        fc.command_position(h_m=1010.0, x_m=-3.0, state=HOVER)
    else:
        fc.command_velocity(vx_m_per_s=2.0, vz_m_per_s=0.0, state=HOVER)
    for _ in range(10):
        fc.update(HOVER, DT)
    untouched = copy.deepcopy(fc)
    call_kwargs = dict(kwargs)
    if method != "command_pitch":
        call_kwargs["state"] = HOVER
    with pytest.raises(SetpointRejected) as info:
        getattr(fc, method)(**call_kwargs)
    assert info.value.reason and str(info.value) == info.value.reason
    assert fc.mode == start_mode
    _same_future(fc, untouched)


def test_bad_state_in_a_command_changes_nothing(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(HOVER, 0.0)
    untouched = copy.deepcopy(fc)
    bad = HOVER.copy()
    bad[0] = math.nan
    with pytest.raises(ValueError, match="state"):
        fc.command_velocity(vx_m_per_s=1.0, vz_m_per_s=0.0, state=bad)
    with pytest.raises(ValueError, match="state"):
        fc.command_position(h_m=1010.0, state=bad)
    with pytest.raises(ValueError, match="state"):
        fc.update(bad, DT)
    with pytest.raises(ValueError, match="dt_s"):
        fc.update(HOVER, 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        fc.update(HOVER, math.nan)
    assert fc.mode == ControlMode.POSITION
    _same_future(fc, untouched)


# Operations for the random command sequences: (name, arguments). Values reach beyond the limits.
_finite_or_not = st.one_of(st.floats(-5000, 5000), st.sampled_from([math.nan, math.inf, -math.inf]))
_operation = st.one_of(
    st.tuples(
        st.just("position"),
        st.one_of(st.none(), _finite_or_not),
        st.one_of(st.none(), _finite_or_not),
        st.one_of(st.none(), st.floats(-20, 20)),
        st.one_of(st.none(), st.floats(-20, 20)),
    ),
    st.tuples(st.just("velocity"), st.floats(-100, 100), st.floats(-10, 10)),
    st.tuples(st.just("pitch"), st.floats(-0.3, 0.3), st.one_of(st.none(), st.floats(-0.1, 0.1))),
    st.tuples(st.just("mode"), st.sampled_from([0, 1])),
    st.tuples(st.just("update"), st.integers(1, 120)),
)


@settings(max_examples=40, deadline=None)
@given(operations=st.lists(_operation, min_size=1, max_size=12))
def test_random_command_sequences_never_exceed_the_limits(
    vehicle: VehicleConfig, fcs_settings: FcsConfig, operations: list[tuple]
) -> None:
    """Whatever is commanded, every shaped reference stays inside Table 2 and moves no faster than its
    rate limit; every command either succeeds or raises SetpointRejected and changes nothing."""
    lim = fcs_settings.pilot_limits
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(HOVER, 0.0)
    previous: ControlOutput | None = None
    switched = False
    for op in operations:
        name = op[0]
        mode_before = fc.mode
        before = copy.deepcopy(fc)
        try:
            if name == "position":
                notes = fc.command_position(x_m=op[1], h_m=op[2], x_rate_m_per_s=op[3], h_rate_m_per_s=op[4], state=HOVER)
            elif name == "velocity":
                notes = fc.command_velocity(vx_m_per_s=op[1], vz_m_per_s=op[2], state=HOVER)
            elif name == "pitch":
                notes = fc.command_pitch(theta_rad=op[1], rate_rad_per_s=op[2])
            elif name == "mode":
                notes = fc.set_mode(op[1], HOVER)
            else:
                for _ in range(op[1]):
                    out = fc.update(HOVER, DT)
                    _check_output(out, previous if not switched else None, lim)
                    previous, switched = out, False
                continue
        except SetpointRejected:
            _same_future(copy.deepcopy(fc), copy.deepcopy(before), steps=3)
            continue
        assert all(isinstance(n, str) and n for n in notes)
        switched = switched or fc.mode != mode_before


def _check_output(out: ControlOutput, previous: ControlOutput | None, lim: PilotLimits) -> None:
    tol = 1e-9
    assert abs(out.theta_ref_rad) <= lim.pitch_limit_rad + tol
    if out.mode == ControlMode.POSITION:
        assert lim.altitude_min_m - tol <= out.h_ref_m <= lim.altitude_max_m + tol
    else:
        airspeed, fp = airspeed_flight_path_from_velocity(out.vx_ref_m_per_s, out.vz_ref_m_per_s)
        assert lim.airspeed_min_m_per_s - tol <= airspeed <= lim.airspeed_max_m_per_s + tol
        if abs(airspeed) > 1e-6:
            assert lim.flight_path_min_rad - tol <= fp <= lim.flight_path_max_rad + tol
    if previous is None:
        return
    assert abs(out.theta_ref_rad - previous.theta_ref_rad) <= lim.pitch_rate_limit_rad_per_s * DT + tol
    if out.mode == ControlMode.POSITION:
        dh = out.h_ref_m - previous.h_ref_m
        assert -lim.descent_rate_max_m_per_s * DT - tol <= dh <= lim.climb_rate_max_m_per_s * DT + tol
        assert abs(out.x_ref_m - previous.x_ref_m) <= lim.x_rate_limit_m_per_s * DT + tol
    else:
        a0, fp0 = airspeed_flight_path_from_velocity(previous.vx_ref_m_per_s, previous.vz_ref_m_per_s)
        a1, fp1 = airspeed_flight_path_from_velocity(out.vx_ref_m_per_s, out.vz_ref_m_per_s)
        assert abs(a1 - a0) <= lim.airspeed_rate_limit_m_per_s2 * DT + tol
        if min(abs(a0), abs(a1)) > 1e-6:
            assert abs(fp1 - fp0) <= lim.flight_path_rate_limit_rad_per_s * DT + tol
