"""The effectiveness-scaling wrapper (fcs/allocation/scaled.py): an Allocator in actuator units around any method.

Oracles: with every effectiveness 1 and no margins the wrapper is the plain allocator, bit for bit (a scaling by 1.0 is
exact); locks and positions read back in the units they were given; a probe margin A keeps every thrust command A
inside its box whatever the demand.
"""

from __future__ import annotations

import numpy as np
import pytest

from fcs.allocation import Allocator, make_allocator
from fcs.allocation.scaled import ScaledAllocator
from fcs.config import FcsConfig, VehicleConfig

METHODS = ("pinv", "ca1", "ca2", "ca3")


def _demands(vehicle: VehicleConfig, steps: int) -> list[np.ndarray]:
    """Hover, then a climb with a pitch moment and a forward force (deterministic)."""
    weight = vehicle.mass_kg * vehicle.gravity_m_per_s2
    k = np.arange(steps)
    return [np.array([50.0 * np.sin(0.05 * i), -weight * (1.0 + 0.1 * np.sin(0.03 * i)), 20.0 * np.cos(0.07 * i)])
            for i in k]


@pytest.mark.parametrize("method", METHODS)
def test_with_every_effectiveness_1_it_is_the_plain_allocator_bit_for_bit(
        method: str, vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    n = vehicle.n_thrusters
    plain = make_allocator(method, vehicle, fcs_settings)
    scaled = ScaledAllocator(method, vehicle, fcs_settings, np.ones(n), np.zeros(n), np.zeros(n))
    assert isinstance(scaled, Allocator)
    assert (scaled.method, scaled.solver_space, scaled.n_actuators) == (plain.method, plain.solver_space, 2 * n)
    trim = vehicle.hover_trim()
    plain.reset(trim)
    scaled.reset(trim)
    for i, tau_c in enumerate(_demands(vehicle, 120)):
        if i == 60:  # a tilt locked where it is, mid-way
            for allocator in (plain, scaled):
                allocator.set_locked(n, float(allocator.u_previous[n]))
        a, b = plain.allocate(tau_c), scaled.allocate(tau_c)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.tau_achieved, b.tau_achieved)
        assert (a.iterations, a.converged, a.projected) == (b.iterations, b.converged, b.projected)
    np.testing.assert_array_equal(plain.u_previous, scaled.u_previous)
    np.testing.assert_array_equal(plain.locks, scaled.locks)
    assert plain.projections == scaled.projections


def test_locks_and_positions_read_back_in_actuator_units(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    n = vehicle.n_thrusters
    e = np.array([1.0, 0.5])
    scaled = ScaledAllocator("ca2", vehicle, fcs_settings, e, np.zeros(n), np.zeros(n))
    trim = vehicle.hover_trim()
    scaled.reset(trim)
    np.testing.assert_allclose(scaled.u_previous, np.clip(trim, vehicle.u_min, vehicle.u_max), rtol=1e-15)
    np.testing.assert_allclose(scaled.inner.u_previous[:n], e * scaled.u_previous[:n], rtol=1e-15)
    scaled.set_locked(1, 30.0)
    assert scaled.locks[1] == pytest.approx(30.0, rel=1e-15)
    assert scaled.inner.locks[1] == pytest.approx(15.0, rel=1e-15)  # effective thrust inside
    assert scaled.u_model[1] == pytest.approx(30.0, rel=1e-15)
    assert np.isnan(scaled.locks[0]) and np.isnan(scaled.locks[n])
    scaled.set_locked(1, None)
    assert np.all(np.isnan(scaled.locks))


@pytest.mark.parametrize("method", METHODS)
def test_a_probe_margin_keeps_every_thrust_command_that_far_inside_its_box(
        method: str, vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    n = vehicle.n_thrusters
    margin = 1.0  # of a 5.7 N range
    e = np.array([0.8, 1.0])
    scaled = ScaledAllocator(method, vehicle, fcs_settings, e, np.full(n, margin), np.zeros(n))
    scaled.reset(vehicle.hover_trim())
    u_min, u_max = np.asarray(vehicle.u_min), np.asarray(vehicle.u_max)
    highest = np.zeros(n)
    for tau_c in ([0.0, -1e6, 0.0], [0.0, 1e6, 0.0]):  # far beyond what the fans can give, up then down
        for _ in range(400):
            thrust = np.asarray(scaled.allocate(np.array(tau_c)).u)[:n]
            assert np.all(thrust >= u_min[:n] + margin - 1e-9)
            assert np.all(thrust <= u_max[:n] - margin + 1e-9)
            highest = np.maximum(highest, thrust)
    np.testing.assert_allclose(highest, u_max[:n] - margin, atol=1e-6)  # and it does get there
