"""Strict (sequential) priority, fcs/allocation/priority.py and ``[allocation] priority = "strict"``.

Oracle (independent of the active-set core and of any optimiser): each lexicographic level's exact range over the
box with the levels above held at the oracle's own achieved values, by enumerating the vertices of that polytope;
the achieved value = the demand clipped into it. (scipy's HiGHS declares these thin polytopes infeasible at
tolerances tight enough to judge 1e-8.) On the allocators: random demands beyond the thrust and the tilt authority held until the incremental
iteration has settled, i_max = 100.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from fcs.allocation import effectors, make_allocator
from fcs.allocation.limits import cartesian_box
from fcs.allocation.priority import channel_order, solve_strict
from fcs.config import FcsConfig, VehicleConfig, load_fcs, load_vehicle

ROOT = Path(__file__).resolve().parents[3]
FCS = load_fcs(ROOT / "configs" / "fcs.toml")
PAPER = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
SIX_FAN = load_vehicle(ROOT / "configs" / "vehicles" / "six_fan.toml")
ORDER = channel_order(FCS.allocation.strict_order)  # M, F_Z, F_X -> rows 2, 1, 0
DT = 0.01


def _settings(**changes: object) -> FcsConfig:
    return dataclasses.replace(FCS, allocation=dataclasses.replace(FCS.allocation, **changes))


def _level_range(row: np.ndarray, held: np.ndarray, values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """Exact range of ``row @ u`` over ``{lo <= u <= hi, held @ u = values}`` by enumerating the polytope's vertices:
    with k equalities, choose k free controls, put every other one on a bound, solve for the free ones."""
    m, k = row.size, held.shape[0]
    corners = np.array(list(itertools.product((0, 1), repeat=m - k)), dtype=float)
    best_lo, best_hi = math.inf, -math.inf
    for free in itertools.combinations(range(m), k):
        fixed = [i for i in range(m) if i not in free]
        u = np.empty((corners.shape[0], m))
        u[:, fixed] = lo[fixed] + corners * (hi[fixed] - lo[fixed])
        if k:
            a = held[:, list(free)]
            if abs(np.linalg.det(a)) < 1e-12:
                continue
            u[:, list(free)] = np.linalg.solve(a, (values[:, None] - held[:, fixed] @ u[:, fixed].T)).T
            inside = np.all((u >= lo - 1e-12) & (u <= hi + 1e-12), axis=1)
            u = u[inside]
        if u.size:
            best_lo, best_hi = min(best_lo, float(np.min(u @ row))), max(best_hi, float(np.max(u @ row)))
    return best_lo, best_hi


def _lexicographic_oracle(B: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          order: tuple[int, ...]) -> np.ndarray:
    """The achieved value of each level: its exact range over the box with the levels above held at the oracle's
    own values (:func:`_level_range`), the demand clipped into it."""
    values: list[float] = []
    for level, r in enumerate(order):
        low, high = _level_range(B[r], B[list(order[:level])], np.array(values), lo, hi)
        values.append(float(np.clip(v[r], low, high)))
    return np.array(values)


def _random_problem(rng: np.random.Generator, vehicle: VehicleConfig, kind: str) -> tuple[np.ndarray, ...]:
    """A linearised problem as an allocator builds it: CA2's G_u and increment box, or CA1's B and cartesian box."""
    n = vehicle.n_thrusters
    u0 = rng.uniform(vehicle.u_min + 0.05 * (vehicle.u_max - vehicle.u_min), vehicle.u_max - 0.02)
    u0[n:] = rng.uniform(math.radians(60), math.radians(99), n)
    step = vehicle.rate_limit * DT
    du_lo = np.maximum(vehicle.u_min - u0, -step)
    du_hi = np.minimum(vehicle.u_max - u0, step)
    if kind == "polar":
        B = effectors.tau_jacobian(u0, vehicle.position_x_m)
        return B, rng.normal(size=3) * [0.3, 0.4, 0.1], du_lo, du_hi, rng.normal(size=2 * n) * 0.01
    lo, hi = cartesian_box(u0[:n], u0[n:], du_lo[:n], du_hi[:n], du_lo[n:], du_hi[n:])
    B = effectors.extended_thrust_matrix(vehicle.position_x_m)
    v = B @ effectors.polar_to_cartesian(u0) + rng.normal(size=3) * [0.3, 0.4, 0.1]
    return B, v, lo, hi, effectors.polar_to_cartesian(u0) + rng.normal(size=2 * n) * 0.01


@pytest.mark.parametrize(("vehicle", "kind", "order"), [
    (PAPER, "polar", ORDER), (PAPER, "cartesian", ORDER), (SIX_FAN, "polar", ORDER), (SIX_FAN, "cartesian", ORDER),
    (PAPER, "polar", (1, 2, 0)),  # F_Z, M, F_X
])
def test_levels_match_the_vertex_oracle(vehicle: VehicleConfig, kind: str, order: tuple[int, ...]) -> None:
    """Cold start, i_max = 100, 40 problems each: every level's achieved value equal to the oracle's to 1e-8 (N,
    N m); iterations within the budget, summed over the levels."""
    rng = np.random.default_rng(20261215 + len(order) * vehicle.n_thrusters + (kind == "polar"))
    m = 2 * vehicle.n_thrusters
    for _ in range(40):
        B, v, lo, hi, u_pref = _random_problem(rng, vehicle, kind)
        achieved = _lexicographic_oracle(B, v, lo, hi, order)
        result = solve_strict(B, v, lo, hi, order=order, Wu=np.eye(m), u_pref=u_pref,
                              starts=[(np.zeros(m), np.zeros(m, dtype=np.int8))] * (len(order) + 1), i_max=100)
        assert result.converged and sum(result.level_iterations) == result.iterations <= 100
        assert np.all(result.u >= lo) and np.all(result.u <= hi)
        np.testing.assert_allclose([B[r] @ result.u for r in order], achieved, rtol=0, atol=1e-8)


def test_budget_is_shared_and_never_exceeded() -> None:
    """Every i_max from 1 to 12 on problems that need more: iterations <= i_max, the answer inside the bounds, and
    a first level reached is solved before the budget moves on (its value as with i_max = 100 when converged)."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        B, v, lo, hi, u_pref = _random_problem(rng, PAPER, "polar")
        starts = [(np.zeros(4), np.zeros(4, dtype=np.int8))] * 4
        full = solve_strict(B, v, lo, hi, order=ORDER, Wu=np.eye(4), u_pref=u_pref, starts=starts, i_max=100)
        for i_max in range(1, 13):
            r = solve_strict(B, v, lo, hi, order=ORDER, Wu=np.eye(4), u_pref=u_pref, starts=starts, i_max=i_max)
            assert r.iterations <= i_max and sum(r.level_iterations) == r.iterations
            assert np.all(r.u >= lo) and np.all(r.u <= hi)
            if r.converged:
                np.testing.assert_allclose(r.u, full.u, atol=1e-6)


def _moment_range(u_prev: np.ndarray, vehicle: VehicleConfig) -> tuple[float, float]:
    """M over the step's box (position limits and u_prev +- rate dt): separable, extremes at corners or +-90 deg."""
    n = vehicle.n_thrusters
    lo = np.maximum(vehicle.u_min, u_prev - vehicle.rate_limit * DT)
    hi = np.minimum(vehicle.u_max, u_prev + vehicle.rate_limit * DT)
    m_lo = m_hi = 0.0
    for i in range(n):
        tilts = [lo[n + i], hi[n + i]] + [g for g in (math.pi / 2, -math.pi / 2) if lo[n + i] < g < hi[n + i]]
        values = [vehicle.position_x_m[i] * t * math.sin(g) for t in (lo[i], hi[i]) for g in tilts]
        m_lo, m_hi = m_lo + min(values), m_hi + max(values)
    return m_lo, m_hi


def _settle(method: str, vehicle: VehicleConfig, demand: np.ndarray, priority: str) -> tuple[np.ndarray, bool]:
    """|tau_achieved - tau_c| after holding ``demand`` for 300 steps (i_max 100), and whether M alone was attainable
    within the last step's bounds."""
    allocator = make_allocator(method, vehicle, _settings(priority=priority, i_max=100))
    allocator.reset(vehicle.hover_trim())
    for _ in range(300):
        previous = allocator.u_previous
        result = allocator.allocate(demand)
        assert np.all(np.abs(result.u - previous) <= vehicle.rate_limit * DT + 1e-9)
        assert np.all(result.u >= vehicle.u_min - 1e-9) and np.all(result.u <= vehicle.u_max + 1e-9)
        assert result.iterations <= 100
    m_lo, m_hi = _moment_range(previous, vehicle)
    return np.abs(result.tau_achieved - demand), m_lo + 1e-6 <= demand[2] <= m_hi - 1e-6


def _demands(vehicle: VehicleConfig, seed: int) -> list[np.ndarray]:
    """Beyond the thrust (|F_Z| 2-25 % above the thrusters' sum) and the tilt authority (|F_X| 4-9 N); one with M = 0."""
    rng = np.random.default_rng(seed)
    total = float(np.sum(vehicle.u_max[: vehicle.n_thrusters]))
    out = [np.array([rng.choice([-1.0, 1.0]) * rng.uniform(4.0, 9.0), -rng.uniform(1.02, 1.25) * total,
                     rng.uniform(-1.5, 1.5)]) for _ in range(3)]
    return out + [np.array([rng.uniform(4.0, 9.0), -rng.uniform(1.02, 1.25) * total, 0.0])]


@pytest.mark.parametrize("method", ["ca1", "ca2", "ca3"])
@pytest.mark.parametrize("vehicle", [PAPER, SIX_FAN], ids=["paper", "six_fan"])
def test_strict_meets_the_moment_first_then_f_z(method: str, vehicle: VehicleConfig) -> None:
    """Demands beyond the thrust and tilt authority, settled: |M_c - M_achieved| <= 1e-6 N m whenever M alone was
    attainable within the step's bounds; where the weighted solution meets M too, strict's F_Z residual is no
    larger than the weighted one's (to 1e-6 N). Measured on these demands (both vehicles, every method): max
    |M_c - M_a| 1.6e-15 N m; the weighted solutions miss M by 0.024-0.079 N m except at M = 0."""
    attained = 0
    for demand in _demands(vehicle, 11 + vehicle.n_thrusters):
        strict, attainable = _settle(method, vehicle, demand, "strict")
        weighted, _ = _settle(method, vehicle, demand, "weighted")
        assert strict[1] > 0.1 and weighted[1] > 0.1  # really beyond the thrust
        if attainable:
            attained += 1
            assert strict[2] <= 1e-6, (demand, strict)
            if weighted[2] <= 1e-6:
                assert strict[1] <= weighted[1] + 1e-6, (demand, strict, weighted)
    assert attained >= 3
