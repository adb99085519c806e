"""fcs.allocation.effectors: signs, Jacobians against central finite differences, B against g(u)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcs.allocation import effectors as ef
from fcs.config import VehicleConfig, load_vehicle
from tests.paths import vehicle_toml

VEHICLES = {name: load_vehicle(vehicle_toml(name)) for name in ("paper", "six_fan")}
N_POINTS = 250


def _random_admissible(vehicle: VehicleConfig, rng: np.random.Generator, count: int) -> np.ndarray:
    return rng.uniform(vehicle.u_min, vehicle.u_max, size=(count, vehicle.u_min.shape[0]))


def _arms_and_points(name: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The moment arms of vehicle ``name`` and N_POINTS admissible actuator vectors drawn with ``seed``."""
    vehicle = VEHICLES[name]
    return vehicle.position_x_m, _random_admissible(vehicle, np.random.default_rng(seed), N_POINTS)


def _fd(function, u: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """An independent central-difference Jacobian (not the module's own helper)."""
    cols = []
    for j in range(u.shape[0]):
        e = np.zeros_like(u)
        e[j] = h
        cols.append((function(u + e) - function(u - e)) / (2 * h))
    return np.array(cols).T


def _assert_close_relative(analytic: np.ndarray, numeric: np.ndarray, rel: float = 1e-6) -> None:
    scale = max(1.0, float(np.max(np.abs(analytic))))
    err = float(np.max(np.abs(analytic - numeric)))
    assert err <= rel * scale, f"max error {err:.3e} > {rel:.0e} * {scale:.3g}"


def test_signs_of_the_model_match_design_section_2() -> None:
    x = np.array([1.0, -1.0])
    up = math.pi / 2
    # canard thrust straight up: lift (F_Z < 0, z is down) and nose-up moment (+M)
    np.testing.assert_allclose(ef.tau(np.array([1.0, 0.0, up, up]), x), [0.0, -1.0, 1.0], atol=1e-15)
    # wing thrust straight up: nose-down moment
    np.testing.assert_allclose(ef.tau(np.array([0.0, 1.0, up, up]), x), [0.0, -1.0, -1.0], atol=1e-15)
    # tilt 0: thrust forward along +x, no moment
    np.testing.assert_allclose(ef.tau(np.array([2.0, 0.0, 0.0, up]), x), [2.0, 0.0, 0.0], atol=1e-15)
    # paper hover trim balances the weight with zero moment
    np.testing.assert_allclose(ef.tau(VEHICLES["paper"].hover_trim(), x), [0.0, -9.81, 0.0], atol=1e-12)


def test_tau_jacobian_known_values_at_hover() -> None:
    u = np.array([4.905, 4.905, math.pi / 2, math.pi / 2])
    expected = np.array(
        [
            [0.0, 0.0, -4.905, -4.905],
            [-1.0, -1.0, 0.0, 0.0],
            [1.0, -1.0, 0.0, 0.0],
        ]
    )
    np.testing.assert_allclose(ef.tau_jacobian(u, np.array([1.0, -1.0])), expected, atol=1e-12)


@pytest.mark.parametrize("name", ["paper", "six_fan"])
def test_tau_jacobian_matches_finite_differences(name: str) -> None:
    x, points = _arms_and_points(name, 1)
    for u in points:
        _assert_close_relative(ef.tau_jacobian(u, x), _fd(lambda v: ef.tau(v, x), u))


@pytest.mark.parametrize("name", ["paper", "six_fan"])
def test_polar_virtual_jacobian_matches_finite_differences(name: str) -> None:
    x, points = _arms_and_points(name, 2)
    worst = 0.0
    for u in points:
        analytic = ef.polar_virtual_jacobian(u, x)
        numeric = _fd(lambda v: ef.polar_virtual_controls(v, x), u)
        _assert_close_relative(analytic, numeric)
        worst = max(worst, float(np.max(np.abs(analytic - numeric))))
    assert worst > 0.0  # the comparison is real (finite differences never match to the last bit)


@pytest.mark.parametrize("name", ["paper", "six_fan"])
def test_module_finite_difference_helper_matches_analytic(name: str) -> None:
    x, points = _arms_and_points(name, 3)
    for u in points:
        _assert_close_relative(ef.tau_jacobian(u, x), ef.central_difference_jacobian(lambda v: ef.tau(v, x), u))


def test_central_difference_helper_on_a_polynomial() -> None:
    f = lambda v: np.array([v[0] ** 2 * v[1], 3.0 * v[1] ** 3])  # noqa: E731
    u = np.array([2.0, -1.0])
    np.testing.assert_allclose(
        ef.central_difference_jacobian(f, u, step=1e-4), [[2 * 2 * -1, 4.0], [0.0, 9.0]], rtol=1e-7
    )


def test_polar_jacobian_matches_corrected_eq_77_for_two_thrusters() -> None:
    # eq 77 rows 1-2 with d = 1/F and Gamma_tau2 = G_a - G_f, signs corrected (derived, see module docstring)
    tf, ta, gf, ga = 3.0, 2.0, 1.2, 1.9
    x = np.array([1.0, -1.0])
    u = np.array([tf, ta, gf, ga])
    gbar = ga - gf
    d = 1.0 / math.sqrt(ta**2 + 2 * ta * tf * math.cos(gbar) + tf**2)
    expected_f = [(tf + ta * math.cos(gbar)) * d, (ta + tf * math.cos(gbar)) * d,
                  ta * tf * math.sin(gbar) * d, -ta * tf * math.sin(gbar) * d]
    expected_g = [-ta * math.sin(gbar) * d**2, tf * math.sin(gbar) * d**2,
                  tf * (tf + ta * math.cos(gbar)) * d**2, ta * (ta + tf * math.cos(gbar)) * d**2]
    expected_m = [math.sin(gf), -math.sin(ga), tf * math.cos(gf), -ta * math.cos(ga)]
    np.testing.assert_allclose(ef.polar_virtual_jacobian(u, x), [expected_f, expected_g, expected_m], atol=1e-12)


def test_polar_jacobian_at_zero_force_is_finite_with_undefined_direction_row_zeroed() -> None:
    x = np.array([1.0, -1.0])
    u = np.array([0.0, 0.0, math.pi / 2, math.pi / 2])
    jac = ef.polar_virtual_jacobian(u, x, direction_if_zero_rad=math.pi / 2)
    assert np.all(np.isfinite(jac))
    np.testing.assert_allclose(jac[0], [1.0, 1.0, 0.0, 0.0], atol=1e-15)  # thrust adds along the demanded direction
    np.testing.assert_array_equal(jac[1], 0.0)


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(["paper", "six_fan"]),
    st.lists(st.floats(-20.0, 20.0), min_size=12, max_size=12),
    st.lists(st.floats(-7.0, 7.0), min_size=6, max_size=6),
)
def test_extended_thrust_matrix_times_cartesian_equals_g(name: str, thrusts: list[float], tilts: list[float]) -> None:
    x = VEHICLES[name].position_x_m
    n = x.shape[0]
    u = np.array(thrusts[:n] + tilts[:n])
    b = ef.extended_thrust_matrix(x)
    assert b.shape == (3, 2 * n)
    np.testing.assert_allclose(b @ ef.polar_to_cartesian(u), ef.tau(u, x), rtol=1e-12, atol=1e-12)


def test_extended_thrust_matrix_is_eq_25_for_the_paper_vehicle() -> None:
    np.testing.assert_array_equal(
        ef.extended_thrust_matrix(np.array([1.0, -1.0])),
        [[1, 1, 0, 0], [0, 0, -1, -1], [0, 0, 1, -1]],
    )


def test_polar_cartesian_roundtrip_and_zero_thrust_keeps_fallback_tilt() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        u = np.concatenate([rng.uniform(0.01, 6.0, 3), rng.uniform(-math.pi + 1e-6, math.pi, 3)])
        np.testing.assert_allclose(ef.cartesian_to_polar(ef.polar_to_cartesian(u), np.zeros(3)), u, atol=1e-12)
    back = ef.cartesian_to_polar(np.array([0.0, 3.0, 0.0, 4.0]), np.array([1.1, 0.0]))
    np.testing.assert_allclose(back, [0.0, 5.0, 1.1, math.atan2(4.0, 3.0)])


def test_cartesian_demand_to_polar_agrees_with_polar_virtual_controls() -> None:
    rng = np.random.default_rng(5)
    vehicle = VEHICLES["six_fan"]
    for u in _random_admissible(vehicle, rng, 200):
        np.testing.assert_allclose(
            ef.cartesian_demand_to_polar(ef.tau(u, vehicle.position_x_m)),
            ef.polar_virtual_controls(u, vehicle.position_x_m),
            atol=1e-12,
        )
    np.testing.assert_allclose(ef.cartesian_demand_to_polar(np.array([0.0, -9.81, 0.5])), [9.81, math.pi / 2, 0.5])


def test_bad_shapes_raise() -> None:
    x = np.array([1.0, -1.0])
    with pytest.raises(ValueError, match="shape"):
        ef.tau(np.zeros(3), x)
    with pytest.raises(ValueError, match="shape"):
        ef.tau_jacobian(np.zeros(6), x)
    with pytest.raises(ValueError, match="shape"):
        ef.cartesian_demand_to_polar(np.zeros(4))
    with pytest.raises(ValueError, match="shape"):
        ef.cartesian_to_polar(np.zeros(4), np.zeros(3))


def test_minimum_norm_solution_is_eq_69_and_falls_back_to_the_pseudo_inverse() -> None:
    rng = np.random.default_rng(6)
    for _ in range(50):
        a = rng.normal(size=(3, 4))
        b = rng.normal(size=3)
        np.testing.assert_allclose(ef.minimum_norm_solution(a, b), np.linalg.pinv(a) @ b, atol=1e-10)
    # rank deficient (all thrusts zero at 90 deg: the F_X row vanishes): no exception, the pinv answer
    g = ef.tau_jacobian(np.array([0.0, 0.0, math.pi / 2, math.pi / 2]), np.array([1.0, -1.0]))
    rhs = np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(ef.minimum_norm_solution(g, rhs), np.linalg.pinv(g) @ rhs, atol=1e-12)
    np.testing.assert_array_equal(ef.minimum_norm_solution(np.zeros((3, 4)), rhs), np.zeros(4))
