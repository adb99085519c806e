"""Property tests: for every allocator, both vehicles and random demand/lock sequences, every command is
finite, inside its position limits and within rate*dt of the previous command (1e-9); flags and
tau_achieved are consistent; locked actuators ramp to their (clipped) lock value and stay there."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fcs.allocation import effectors, make_allocator
from fcs.config import FcsConfig, load_fcs, load_vehicle

ROOT = Path(__file__).resolve().parents[3]
FCS = load_fcs(ROOT / "configs" / "fcs.toml")
VEHICLES = {name: load_vehicle(ROOT / "configs" / "vehicles" / f"{name}.toml") for name in ("paper", "six_fan")}
TOL = 1e-9


def _variant(name: str) -> FcsConfig:
    changes: dict[str, object] = {
        "default": {},
        "line_search": {"incremental_line_search": True},
        "ca3_paper_weights": {"ca3_weighting": "paper"},
        "fd_jacobian": {"ca2_jacobian": "finite_difference"},
        "few_iterations": {"i_max": 1, "gamma": 1e9},
        "no_filter": {"complementary_gain": 1.0},
        "filter_after_wls": {"complementary_filter": "after_wls"},
    }[name]
    return dataclasses.replace(FCS, allocation=dataclasses.replace(FCS.allocation, **changes))


VARIANTS = {name: _variant(name) for name in ("default", "line_search", "ca3_paper_weights", "fd_jacobian",
                                              "few_iterations", "no_filter", "filter_after_wls")}

demand = st.tuples(st.floats(-25.0, 25.0), st.floats(-35.0, 12.0), st.floats(-12.0, 12.0))
segment = st.tuples(demand, st.integers(1, 15))
lock_event = st.tuples(
    st.integers(0, 60),  # at which step
    st.integers(0, 11),  # actuator (taken modulo 2n)
    st.one_of(st.none(), st.floats(-0.1, 1.1)),  # None unlocks; else a fraction of the range (may be outside)
)


@pytest.mark.parametrize("method", ["pinv", "ca1", "ca2", "ca3"])
@settings(max_examples=60, deadline=None)
@given(
    vehicle_name=st.sampled_from(sorted(VEHICLES)),
    variant=st.sampled_from(sorted(VARIANTS)),
    start=st.lists(st.floats(-0.3, 1.3), min_size=12, max_size=12),
    segments=st.lists(segment, min_size=1, max_size=12),
    locks=st.lists(lock_event, max_size=3),
)
def test_limits_never_exceeded_and_results_consistent(
    method: str,
    vehicle_name: str,
    variant: str,
    start: list[float],
    segments: list[tuple[tuple[float, float, float], int]],
    locks: list[tuple[int, int, float | None]],
) -> None:
    vehicle = VEHICLES[vehicle_name]
    m = 2 * vehicle.n_thrusters
    span = vehicle.u_max - vehicle.u_min
    step = vehicle.rate_limit * FCS.control_period_s
    allocator = make_allocator(method, vehicle, VARIANTS[variant])
    allocator.reset(vehicle.u_min + np.array(start[:m]) * span)
    assert np.all(allocator.u_previous >= vehicle.u_min) and np.all(allocator.u_previous <= vehicle.u_max)

    demands = [np.array(d) for d, hold in segments for _ in range(hold)]
    events: dict[int, list[tuple[int, float | None]]] = {}
    for at, index, fraction in locks:
        i = index % m
        value = None if fraction is None else float(vehicle.u_min[i] + fraction * span[i])
        events.setdefault(at, []).append((i, value))

    for k, tau_c in enumerate(demands):
        for i, value in events.get(k, []):
            allocator.set_locked(i, value)
        previous = allocator.u_previous
        locks_now = allocator.locks
        result = allocator.allocate(tau_c)
        u = result.u
        # the guarantee
        assert np.all(np.isfinite(u))
        assert np.all(u >= vehicle.u_min - TOL), (u - vehicle.u_min).min()
        assert np.all(u <= vehicle.u_max + TOL), (u - vehicle.u_max).max()
        assert np.all(np.abs(u - previous) <= step + TOL), (np.abs(u - previous) - step).max()
        # locked actuators: model at the lock value; command ramps to the clipped lock value at the rate limit
        locked = ~np.isnan(locks_now)
        model = allocator.u_model
        np.testing.assert_array_equal(model[locked], locks_now[locked])
        np.testing.assert_array_equal(model[~locked], u[~locked])
        target = np.clip(locks_now, vehicle.u_min, vehicle.u_max)
        for i in np.flatnonzero(locked):
            expected = previous[i] + float(np.clip(target[i] - previous[i], -step[i], step[i]))
            assert u[i] == pytest.approx(expected, abs=1e-12)
        # tau_achieved through the onboard model at the model position
        np.testing.assert_allclose(result.tau_achieved, effectors.tau(model, vehicle.position_x_m), atol=1e-9)
        np.testing.assert_array_equal(result.tau_c, tau_c)
        # flags mean what they say
        pos, rate = result.position_bound, result.rate_bound
        assert np.all(np.abs(u[pos == -1] - vehicle.u_min[pos == -1]) <= TOL)
        assert np.all(np.abs(u[pos == 1] - vehicle.u_max[pos == 1]) <= TOL)
        assert np.all(np.abs(u[rate == -1] - (previous - step)[rate == -1]) <= TOL)
        assert np.all(np.abs(u[rate == 1] - (previous + step)[rate == 1]) <= TOL)
        assert not np.any((pos != 0) & (rate != 0))
        assert not np.any(pos[locked]) and not np.any(rate[locked])
        free = ~locked
        at_low = free & (np.abs(u - vehicle.u_min) <= TOL)
        assert np.all(pos[at_low] == -1)
        assert 0 <= result.iterations <= VARIANTS[variant].allocation.i_max
        assert result.converged or method != "pinv"


@settings(max_examples=30, deadline=None)
@given(
    vehicle_name=st.sampled_from(sorted(VEHICLES)),
    method=st.sampled_from(["pinv", "ca1", "ca2", "ca3"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_same_inputs_give_bitwise_identical_commands(vehicle_name: str, method: str, seed: int) -> None:
    """Allocation is deterministic (reproducible SITL runs): two allocators fed the same sequence agree exactly."""
    vehicle = VEHICLES[vehicle_name]
    rng = np.random.default_rng(seed)
    demands = rng.uniform([-5.0, -25.0, -3.0], [5.0, -5.0, 3.0], size=(30, 3))
    first, second = (make_allocator(method, vehicle, FCS) for _ in range(2))
    for allocator in (first, second):
        allocator.reset(vehicle.hover_trim())
    for tau_c in demands:
        np.testing.assert_array_equal(first.allocate(tau_c).u, second.allocate(tau_c).u)


def test_hover_trim_is_a_fixed_point_of_every_allocator() -> None:
    """At hover from hover trim nothing moves (and nothing is flagged)."""
    for vehicle in VEHICLES.values():
        hover = np.array([0.0, -vehicle.mass_kg * vehicle.gravity_m_per_s2, 0.0])
        for method in ("pinv", "ca1", "ca2", "ca3"):
            allocator = make_allocator(method, vehicle, FCS)
            allocator.reset(vehicle.hover_trim())
            for _ in range(20):
                result = allocator.allocate(hover)
            np.testing.assert_allclose(result.u, vehicle.hover_trim(), atol=1e-9)
            assert not result.projected and not np.any(result.position_bound) and not np.any(result.rate_bound)
            assert math.isclose(float(np.abs(result.tau_achieved - hover).max()), 0.0, abs_tol=1e-9)
