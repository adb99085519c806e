"""Outer loops (§2.2.3) and the kinematic maps: inverse of eqs (10)-(11), PI/P laws, reference rates."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcs.config import OuterGains
from fcs.control.outer import (
    body_velocity_reference,
    body_velocity_reference_rate,
    check_outer_gains,
    flight_path_velocity,
    flight_path_velocity_rate,
    inertial_velocity_ned,
    pitch_rate_demand,
    position_loop,
)

GAINS = OuterGains(k_h_p_per_s=1.5, k_h_i_per_s2=0.2, k_theta_p_per_s=1.5, k_x_p_per_s=1.0, k_x_i_per_s2=0.005)
speed = st.floats(-80.0, 80.0)
angle = st.floats(-math.pi, math.pi)


@settings(max_examples=60, deadline=None)
@given(vx=speed, vz=speed, theta=angle)
def test_body_reference_inverts_eqs_10_11(vx: float, vz: float, theta: float) -> None:
    u_r, w_r = body_velocity_reference(vx, vz, theta)
    assert inertial_velocity_ned(u_r, w_r, theta) == pytest.approx((vx, vz), abs=1e-12)


def test_kinematics_signs() -> None:
    """Nose up 90 deg: body +x points up (NED -z); body +z points forward (+x)."""
    vx, vz = inertial_velocity_ned(1.0, 0.0, math.pi / 2)
    assert (vx, vz) == pytest.approx((0.0, -1.0), abs=1e-15)
    vx, vz = inertial_velocity_ned(0.0, 1.0, math.pi / 2)
    assert (vx, vz) == pytest.approx((1.0, 0.0), abs=1e-15)


@settings(max_examples=40, deadline=None)
@given(
    vx=speed, vz=speed, vx_dot=st.floats(-5, 5), vz_dot=st.floats(-5, 5), theta=angle, q=st.floats(-2, 2)
)
def test_body_reference_rate_is_the_derivative(
    vx: float, vz: float, vx_dot: float, vz_dot: float, theta: float, q: float
) -> None:
    """Central difference of body_velocity_reference along (vx + vx_dot t, vz + vz_dot t, theta + q t)."""
    h = 1e-6
    plus = body_velocity_reference(vx + vx_dot * h, vz + vz_dot * h, theta + q * h)
    minus = body_velocity_reference(vx - vx_dot * h, vz - vz_dot * h, theta - q * h)
    numeric = ((plus[0] - minus[0]) / (2 * h), (plus[1] - minus[1]) / (2 * h))
    assert body_velocity_reference_rate(vx, vz, vx_dot, vz_dot, theta, q) == pytest.approx(numeric, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(v=speed, lam=st.floats(-0.5, 0.5), v_dot=st.floats(-4, 4), lam_dot=st.floats(-0.1, 0.1))
def test_flight_path_velocity_rate_is_the_derivative(v: float, lam: float, v_dot: float, lam_dot: float) -> None:
    h = 1e-6
    plus = flight_path_velocity(v + v_dot * h, lam + lam_dot * h)
    minus = flight_path_velocity(v - v_dot * h, lam - lam_dot * h)
    numeric = ((plus[0] - minus[0]) / (2 * h), (plus[1] - minus[1]) / (2 * h))
    assert flight_path_velocity_rate(v, lam, v_dot, lam_dot) == pytest.approx(numeric, abs=1e-6)


def test_flight_path_velocity_convention() -> None:
    """V > 0, lambda > 0 climbs (vz < 0 in NED); V < 0 flies backwards."""
    vx, vz = flight_path_velocity(10.0, math.radians(4.0))
    assert vx > 0 and vz < 0 and math.hypot(vx, vz) == pytest.approx(10.0)
    assert flight_path_velocity(-5.0, 0.0) == (-5.0, 0.0)


def test_position_loop_numbers() -> None:
    out = position_loop(
        GAINS,
        x_ref_m=10.0,
        x_ref_rate_m_per_s=2.0,
        h_ref_m=1002.0,
        h_ref_rate_m_per_s=4.0,
        x_integral_m_per_s=0.1,
        h_integral_m_per_s=-0.3,
        x_m=9.0,
        z_m=-1000.0,
    )
    assert out.vx_m_per_s == pytest.approx(2.0 + 1.0 * 1.0 + 0.1)
    assert out.vz_m_per_s == pytest.approx(-(4.0 + 1.5 * 2.0 - 0.3))  # h up, z down
    assert out.x_integral_rate_m_per_s2 == pytest.approx(0.005 * 1.0)
    assert out.h_integral_rate_m_per_s2 == pytest.approx(0.2 * 2.0)


def test_pitch_rate_demand_numbers() -> None:
    q = pitch_rate_demand(GAINS, theta_ref_rad=0.1, theta_ref_rate_rad_per_s=0.007, theta_rad=0.08)
    assert q == pytest.approx(0.007 + 1.5 * 0.02)


@pytest.mark.parametrize(
    "field, value",
    [("k_h_p_per_s", 0.0), ("k_theta_p_per_s", -1.0), ("k_x_p_per_s", math.nan), ("k_h_i_per_s2", -0.1),
     ("k_x_i_per_s2", math.inf)],
)
def test_check_outer_gains(field: str, value: float) -> None:
    values = {"k_h_p_per_s": 1.0, "k_h_i_per_s2": 0.0, "k_theta_p_per_s": 1.0, "k_x_p_per_s": 1.0,
              "k_x_i_per_s2": 0.0}
    check_outer_gains(OuterGains(**values))  # zero integral gains are allowed (PI -> P)
    values[field] = value
    with pytest.raises(ValueError, match=field):
        check_outer_gains(OuterGains(**values))
