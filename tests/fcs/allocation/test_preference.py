"""CA2's and CA3's preferred increment in one kernel (:func:`fcs.allocation.kernels.preference_kernel`) against the
Python path it replaces, kept here as the oracle, on seeded problems of both vehicles.

Oracle: ``u_abs = polar(pinv(B) tau_c)`` with numpy's hypot / arctan2 (a fan at or below 1e-9 N keeps its model tilt),
``u_inc = u0 + pinv(G) d`` with numpy's SVD pseudo-inverse, and the complementary filter before or after the WLS as
:meth:`fcs.allocation.ca2.IncrementalAllocator.propose` writes it. Tolerance ``TOL``: the kernel solves through a
Cholesky factorisation and sums in its own order, the oracle through the SVD; on these well-conditioned problems
(G of full row rank, cond(G G^T) below ~1e6 where the kernel answers) both agree to ~1e-12 of the entries' size;
1e-9 leaves room and catches any wrong term or factor. Then whole allocations: ca2 and ca3 with the kernel against
the same allocators with the kernel declining (the Python path), step by step from the same state.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from plumbing import compiled
from fcs.allocation import effectors, kernels, make_allocator
from fcs.allocation.base import ABSOLUTE_ZERO_THRUST_N
from fcs.config import load_fcs, load_vehicle

ROOT = Path(__file__).resolve().parents[3]
VEHICLES = ["paper.toml", "six_fan.toml"]
PATHS = ["python"] + (["compiled"] if compiled.enabled() else [])
TOL = 1e-9


@pytest.fixture(params=PATHS)
def k(request: pytest.FixtureRequest) -> dict[str, object]:
    if request.param == "compiled":
        return kernels.load()
    return {f.__name__: f for f in kernels._KERNELS}


def oracle(b: np.ndarray, tau_c: np.ndarray, u0: np.ndarray, g: np.ndarray, d: np.ndarray, delta: float,
           after_wls: bool) -> tuple[np.ndarray, np.ndarray]:
    n = len(u0) // 2
    cartesian = np.linalg.pinv(b) @ tau_c
    thrust = np.hypot(cartesian[:n], cartesian[n:])
    tilt = np.where(thrust > ABSOLUTE_ZERO_THRUST_N, np.arctan2(cartesian[n:], cartesian[:n]), u0[n:])
    u_abs = np.concatenate([thrust, tilt])
    u_inc = u0 + np.linalg.pinv(g) @ d
    du_pref = u_inc - u0 if after_wls else delta * u_inc + (1.0 - delta) * u_abs - u0
    return du_pref, u_abs


def problems(vehicle_file: str, count: int, seed: int):
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / vehicle_file)
    rng = np.random.default_rng(seed)
    x = np.array(vehicle.position_x_m, dtype=float)
    lo, hi = np.array(vehicle.u_min, dtype=float), np.array(vehicle.u_max, dtype=float)
    weight = vehicle.mass_kg * vehicle.gravity_m_per_s2
    b = effectors.extended_thrust_matrix(x)
    for i in range(count):
        u0 = rng.uniform(lo, hi)
        if i % 7 == 0:
            u0[: len(x)][rng.uniform(size=len(x)) < 0.3] = 0.0  # idle fans
        tau_c = np.array([rng.normal(0.0, 0.2), -weight * rng.uniform(0.5, 1.3), rng.normal(0.0, 0.5)]) * (
            0.0 if i % 11 == 0 else 1.0)  # and a zero demand: every fan of the absolute source at zero thrust
        if i % 2:
            g = effectors.tau_jacobian(u0, x)
            d = tau_c - effectors.tau(u0, x)
        else:  # CA3's rows
            g = effectors.polar_virtual_jacobian(u0, x)
            d = rng.normal(0.0, 1.0, 3)
        yield b, tau_c, u0, np.ascontiguousarray(g), d, rng


@pytest.mark.parametrize("vehicle_file", VEHICLES)
def test_preference_kernel_is_the_python_path(k: dict, vehicle_file: str) -> None:
    answered = 0
    for b, tau_c, u0, g, d, rng in problems(vehicle_file, 400, seed=22):
        delta, after_wls = float(rng.uniform(0.0, 1.0)), bool(rng.uniform() < 0.5)
        du_pref, u_abs = np.full(len(u0), np.nan), np.full(len(u0), np.nan)
        b_pinv = np.linalg.pinv(b)
        if not k["preference_kernel"](b_pinv, tau_c, u0, g, d, delta, after_wls, ABSOLUTE_ZERO_THRUST_N, du_pref,
                                      u_abs):
            assert np.all(np.isnan(du_pref))  # declined: the caller's checked path
            assert np.linalg.svd(g, compute_uv=False)[-1] ** 2 <= 1e-5 * float(np.max(np.sum(g * g, axis=1)))
            continue
        answered += 1
        want_pref, want_abs = oracle(b, tau_c, u0, g, d, delta, after_wls)
        size = 1.0 + float(np.max(np.abs(want_pref))) + float(np.max(np.abs(u0)))
        assert np.max(np.abs(du_pref - want_pref)) <= TOL * size
        n = len(u0) // 2
        assert np.max(np.abs(u_abs[:n] - want_abs[:n])) <= TOL * (1.0 + float(np.max(want_abs[:n])))
        tilt_error = np.abs(np.angle(np.exp(1j * (u_abs[n:] - want_abs[n:]))))  # a tilt near +-pi may wrap
        assert np.max(tilt_error) <= TOL
        assert np.array_equal(u_abs[n:][want_abs[:n] <= ABSOLUTE_ZERO_THRUST_N], u0[n:][want_abs[:n] <= 1e-9])
    assert answered >= 300


@pytest.mark.parametrize("vehicle_file", VEHICLES)
@pytest.mark.parametrize("method", ["ca2", "ca3"])
@pytest.mark.parametrize("config", ["fcs.toml", "fcs_paper.toml"])
def test_allocations_with_the_kernel_are_the_python_path(vehicle_file: str, method: str, config: str) -> None:
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / vehicle_file)
    settings = load_fcs(ROOT / "configs" / config)
    fast, slow = make_allocator(method, vehicle, settings), make_allocator(method, vehicle, settings)
    slow._kernels = {**slow._kernels, "preference_kernel": lambda *args: False}  # always the Python path
    weight = vehicle.mass_kg * vehicle.gravity_m_per_s2
    u = vehicle.hover_trim()
    for step in range(150):
        t = step * 0.01
        tau_c = np.array([3.0 * math.sin(0.7 * t), -weight * (1.0 + 0.3 * math.sin(1.3 * t)), 0.8 * math.cos(t)])
        fast.reset(u)
        slow.reset(u)
        a, b = fast.allocate(tau_c), slow.allocate(tau_c)
        assert np.max(np.abs(a.u - b.u)) <= 1e-7, (step, a.u - b.u)
        assert a.iterations == b.iterations or np.max(np.abs(a.u - b.u)) <= 1e-9
        u = a.u


def _oracle_ca3(u: np.ndarray, x: np.ndarray, tau_c: np.ndarray, wv: np.ndarray, cartesian: bool, min_force: float):
    """CA3's linearisation as it was written in numpy (the Python path the kernel replaces)."""
    p_c = np.array([np.hypot(tau_c[0], -tau_c[1]), np.arctan2(-tau_c[1], tau_c[0]), tau_c[2]])
    p_0, jacobian = effectors.polar_virtual_point_and_jacobian(u, x, min_force_n=min_force,
                                                               direction_if_zero_rad=float(p_c[1]))
    increment = p_c - p_0
    if p_c[0] > min_force and p_0[0] > min_force:
        increment[1] = (increment[1] + math.pi) % (2.0 * math.pi) - math.pi
    else:
        increment[1] = 0.0
        jacobian[1, :] = 0.0
    c, s = math.cos(p_c[1]), math.sin(p_c[1])
    j_h = np.array([[c, -p_c[0] * s, 0.0], [-s, -p_c[0] * c, 0.0], [0.0, 0.0, 1.0]])
    return p_c, jacobian, increment, (wv @ j_h if cartesian else wv)


@pytest.mark.parametrize("vehicle_file", VEHICLES)
def test_ca3_linearise_kernel_is_the_python_path(k: dict, vehicle_file: str) -> None:
    """Against numpy's polar demand, the polar Jacobian of :mod:`fcs.allocation.effectors`, a wrap by ``%`` and
    ``Wv J_h(p_c)`` by numpy: within 1e-12 of the entries' size (one rounding apart: a wrapped angle near +-pi may
    land on the other end, compared modulo 2 pi); Gamma_tau's row and entry exactly zero where a force is small."""
    vehicle = load_vehicle(ROOT / "configs" / "vehicles" / vehicle_file)
    x = np.array(vehicle.position_x_m, dtype=float)
    wv = np.diag([1.0, 2.0, 10.0])
    for _, tau_c, u0, _, _, rng in problems(vehicle_file, 300, seed=3):
        if rng.uniform() < 0.1:
            u0[: len(x)] = 0.0  # no resultant: the direction undefined
        cartesian = bool(rng.uniform() < 0.7)
        p_c, jacobian, increment, weights = np.empty(3), np.empty((3, len(u0))), np.empty(3), np.empty((3, 3))
        k["ca3_linearise_kernel"](u0, x, tau_c, wv, cartesian, 1e-3, p_c, jacobian, increment, weights)
        want = _oracle_ca3(u0, x, tau_c, wv, cartesian, 1e-3)
        for got, expected in zip((p_c, jacobian, weights), (want[0], want[1], want[3])):
            assert np.max(np.abs(got - expected)) <= 1e-12 * (1.0 + float(np.max(np.abs(expected))))
        assert abs(increment[0] - want[2][0]) <= 1e-12 * (1.0 + abs(p_c[0]))
        assert abs(increment[2] - want[2][2]) <= 1e-12 * (1.0 + abs(p_c[2]))
        assert abs(np.angle(np.exp(1j * (increment[1] - want[2][1])))) <= 1e-12
        if want[2][1] == 0.0 and not np.any(want[1][1]):
            assert increment[1] == 0.0 and not np.any(jacobian[1])
