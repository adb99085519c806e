"""fcs.allocation.limits: incremental limits (eqs 51-54) and CA1's cartesian box (eqs 35-50), with numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcs.allocation.limits import cartesian_box, incremental_bounds

DT = 0.01
T_MAX = 5.7
T_RATE = 4.0
G_RATE = math.radians(30.0)


def _thrust_bounds(u0: float, lo: float = 0.0, hi: float = T_MAX) -> tuple[float, float]:
    du_min, du_max = incremental_bounds(np.array([u0]), np.array([lo]), np.array([hi]), np.array([T_RATE]), DT)
    return float(du_min[0]), float(du_max[0])


def test_rate_limit_binds_in_the_middle_of_the_range() -> None:
    assert _thrust_bounds(2.0) == pytest.approx((-0.04, 0.04), abs=1e-15)


def test_position_limit_binds_near_the_top_and_bottom() -> None:
    assert _thrust_bounds(5.68) == pytest.approx((-0.04, 0.02), abs=1e-12)  # eq 51: min(5.7 - 5.68, 0.04)
    assert _thrust_bounds(0.01) == pytest.approx((-0.01, 0.04), abs=1e-12)  # eq 52: max(0 - 0.01, -0.04)
    assert _thrust_bounds(5.7) == pytest.approx((-0.04, 0.0), abs=1e-15)
    assert _thrust_bounds(0.0) == pytest.approx((0.0, 0.04), abs=1e-15)


def test_previous_command_outside_the_box_moves_towards_it_at_the_rate_limit() -> None:
    assert _thrust_bounds(6.0) == pytest.approx((-0.04, -0.04), abs=1e-12)  # far above: full-rate step down
    assert _thrust_bounds(5.72) == pytest.approx((-0.04, -0.02), abs=1e-12)  # just above: may land in the box
    assert _thrust_bounds(-1.0) == pytest.approx((0.04, 0.04), abs=1e-12)  # far below: full-rate step up


def test_locked_actuator_ramps_to_its_lock_value_then_stays() -> None:
    # locked at 0 N (umin = umax = 0) from 1.635 N: -0.04 N per step, then exactly 0
    u = 1.635
    history = []
    for _ in range(45):
        du_min, du_max = _thrust_bounds(u, lo=0.0, hi=0.0)
        assert du_min == du_max
        u += du_min
        history.append(u)
    assert history[0] == pytest.approx(1.595, abs=1e-12)
    steps = np.diff([1.635] + history)
    assert np.all(steps >= -0.04 - 1e-12) and np.all(steps <= 0.0)
    first_zero = next(i for i, v in enumerate(history) if abs(v) < 1e-12)
    assert first_zero == math.ceil(1.635 / 0.04) - 1  # 41 steps of at most 0.04 N
    assert all(abs(v) < 1e-12 for v in history[first_zero:])


def test_tilt_bounds_vector_form_and_absolute_bounds() -> None:
    u0 = np.array([2.0, 5.69, math.radians(99.9), math.radians(0.1)])
    u_min = np.array([0.0, 0.0, math.radians(-30.0), 0.0])
    u_max = np.array([T_MAX, T_MAX, math.radians(100.0), math.radians(100.0)])
    rate = np.array([T_RATE, T_RATE, G_RATE, G_RATE])
    du_min, du_max = incremental_bounds(u0, u_min, u_max, rate, DT)
    np.testing.assert_allclose(du_max, [0.04, 0.01, math.radians(0.1), G_RATE * DT], atol=1e-12)
    np.testing.assert_allclose(du_min, [-0.04, -0.04, -G_RATE * DT, -math.radians(0.1)], atol=1e-12)
    lo, hi = u0 + du_min, u0 + du_max  # the absolute bounds stay inside the position box
    assert np.all(lo >= u_min - 1e-12) and np.all(hi <= u_max + 1e-12)


def test_bad_input_raises() -> None:
    one = np.array([1.0])
    with pytest.raises(ValueError, match="one length"):
        incremental_bounds(np.zeros(2), one, one, one, DT)
    with pytest.raises(ValueError, match="dt_s"):
        incremental_bounds(one, one * 0, one * 2, one, 0.0)
    with pytest.raises(ValueError, match="u_min"):
        incremental_bounds(one, one * 3, one * 2, one, DT)
    with pytest.raises(ValueError, match="rate_limit"):
        incremental_bounds(one, one * 0, one * 2, one * 0, DT)
    with pytest.raises(ValueError, match="same length"):
        cartesian_box(np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(1))


def test_cartesian_box_at_vertical_thrust_numbers() -> None:
    dg = G_RATE * DT  # 0.005236 rad
    lo, hi = cartesian_box(
        np.array([2.0]), np.array([math.pi / 2]), np.array([-0.04]), np.array([0.04]), np.array([-dg]), np.array([dg])
    )
    # Tx = -dG T0 (tilt moves the vertical thrust fore/aft), Tz = T0 + dT
    np.testing.assert_allclose(lo, [-2.0 * dg, 1.96], atol=1e-12)
    np.testing.assert_allclose(hi, [2.0 * dg, 2.04], atol=1e-12)


def test_cartesian_box_at_45_degrees_uses_the_four_corners() -> None:
    t0, g0 = 3.0, math.pi / 4
    dt_lo, dt_hi, dg_lo, dg_hi = -0.04, 0.02, -0.005, 0.003
    lo, hi = cartesian_box(*(np.array([v]) for v in (t0, g0, dt_lo, dt_hi, dg_lo, dg_hi)))
    c = s = math.sqrt(0.5)
    corners = [(t0 * c + a * c - b * t0 * s, t0 * s + a * s + b * t0 * c) for a in (dt_lo, dt_hi) for b in (dg_lo, dg_hi)]
    xs, zs = zip(*corners)
    np.testing.assert_allclose(lo, [min(xs), min(zs)], atol=1e-12)
    np.testing.assert_allclose(hi, [max(xs), max(zs)], atol=1e-12)
    # numbers: Tx in [T0 c + dT_lo c - dG_hi T0 s, T0 c + dT_hi c - dG_lo T0 s]
    assert lo[0] == pytest.approx(3.0 * c - 0.04 * c - 0.003 * 3.0 * s, abs=1e-12)
    assert hi[1] == pytest.approx(3.0 * s + 0.02 * s + 0.003 * 3.0 * c, abs=1e-12)


def test_cartesian_box_contains_the_polar_box_to_second_order() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        t0 = rng.uniform(0.0, T_MAX)
        g0 = rng.uniform(math.radians(-30.0), math.radians(100.0))
        dt_lo, dt_hi = sorted(rng.uniform(-0.04, 0.04, 2))
        dg_lo, dg_hi = sorted(rng.uniform(-G_RATE * DT, G_RATE * DT, 2))
        lo, hi = cartesian_box(*(np.array([v]) for v in (t0, g0, dt_lo, dt_hi, dg_lo, dg_hi)))
        for a in np.linspace(dt_lo, dt_hi, 5):
            for b in np.linspace(dg_lo, dg_hi, 5):
                tx, tz = (t0 + a) * math.cos(g0 + b), (t0 + a) * math.sin(g0 + b)
                slack = (t0 + 0.04) * (G_RATE * DT) ** 2 + 0.04 * G_RATE * DT + 1e-12  # neglected 2nd-order terms
                assert lo[0] - slack <= tx <= hi[0] + slack
                assert lo[1] - slack <= tz <= hi[1] + slack


def test_cartesian_box_at_zero_thrust_is_along_the_previous_tilt_only() -> None:
    g0 = math.radians(60.0)
    lo, hi = cartesian_box(*(np.array([v]) for v in (0.0, g0, 0.0, 0.04, -0.005, 0.005)))
    np.testing.assert_allclose(lo, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(hi, [0.04 * math.cos(g0), 0.04 * math.sin(g0)], atol=1e-15)


def test_locked_zero_thrust_gives_a_zero_box() -> None:
    lo, hi = cartesian_box(*(np.array([v]) for v in (0.0, 1.0, 0.0, 0.0, -0.005, 0.005)))
    np.testing.assert_array_equal(lo, [0.0, 0.0])
    np.testing.assert_array_equal(hi, [0.0, 0.0])
