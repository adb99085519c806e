"""Thrust-effectiveness estimation, WRONG declaration, null-space probing and the scaled allocator
(fcs.effectiveness), on synthetic IMU data with the default sensor noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcs.config import EstimationSettings, FcsConfig, VehicleConfig, load_vehicle
from fcs.allocation.scaled import ScaledAllocator
from fcs.effectiveness import EffectivenessEstimator, co_located_groups
from tests.paths import vehicle_toml

DT = 0.01


def _vehicle(name: str) -> VehicleConfig:
    return load_vehicle(vehicle_toml(name))


def _steady_hover(vehicle: VehicleConfig, e: np.ndarray) -> np.ndarray:
    """The thrusts a hover settles at when the true effectiveness is ``e`` while the allocation keeps identical
    co-located fans equal (it cannot tell them apart): zero moment and m g of lift, tilts at 90 deg."""
    n = vehicle.n_thrusters
    groups = [list(g) for g in co_located_groups(vehicle)]
    grouped = {j for g in groups for j in g}
    groups += [[j] for j in range(n) if j not in grouped]
    x = np.asarray(vehicle.position_x_m, dtype=float)
    a = np.array([[float(np.sum(e[g])) for g in groups], [float(np.sum(e[g] * x[g])) for g in groups]])
    common = np.linalg.pinv(a) @ np.array([vehicle.mass_kg * vehicle.gravity_m_per_s2, 0.0])
    thrust = np.zeros(n)
    for g, t in zip(groups, common):
        thrust[g] = t
    return thrust


def _fly(vehicle: VehicleConfig, estimation: EstimationSettings, e_true: np.ndarray, seconds: float,
         fault_s: float = 0.0, seed: int = 3) -> tuple[EffectivenessEstimator, list[tuple[float, int, float]],
                                                       list[np.ndarray]]:
    """Hover readings (the steady hover for the effectiveness in force, plus any probe offsets) and the IMU that
    the true effectiveness gives, with the default sensor noise."""
    rng = np.random.default_rng(seed)
    n = vehicle.n_thrusters
    est = EffectivenessEstimator(vehicle, estimation, DT)
    tilt = np.full(n, math.pi / 2.0)
    declared, offsets = [], []
    for k in range(int(round(seconds / DT))):
        t = k * DT
        e = e_true if t >= fault_s else np.ones(n)
        offset = est.probe_offsets(t)
        offsets.append(offset)
        thrust = _steady_hover(vehicle, e) + offset
        force = e * thrust
        f_x = float(np.sum(force * np.cos(tilt))) / vehicle.mass_kg + rng.normal(0.0, estimation.accel_noise_m_per_s2)
        f_z = -float(np.sum(force * np.sin(tilt))) / vehicle.mass_kg + rng.normal(0.0, estimation.accel_noise_m_per_s2)
        q = rng.normal(0.0, estimation.gyro_noise_rad_per_s)  # hover: the pitch loop holds q ~ 0 (noise only)
        for d in est.update(np.concatenate([thrust, tilt]), np.array([f_x, f_z]), q, t):
            declared.append((d.t_s, d.index, d.effectiveness))
    return est, declared, offsets


def test_co_located_groups() -> None:
    assert co_located_groups(_vehicle("paper")) == ()
    assert co_located_groups(_vehicle("six_fan")) == ((0, 1), (2, 3, 4, 5))


def test_paper_wing_fan_at_0_9_is_declared_after_the_hold_and_not_before(estimation: EstimationSettings) -> None:
    est, declared, _ = _fly(_vehicle("paper"), estimation, np.array([1.0, 0.9]), 4.0, fault_s=1.0)
    assert len(declared) == 1
    t_s, index, e = declared[0]
    assert index == 1 and e == pytest.approx(0.9, abs=0.02)
    assert 1.0 + estimation.effectiveness_hold_s <= t_s <= 1.0 + estimation.effectiveness_hold_s + 0.5
    assert est.e[0] == pytest.approx(1.0, abs=0.02)


def test_no_wrong_with_a_0_95_thrust_scale(estimation: EstimationSettings) -> None:
    for seed in (1, 2):
        est, declared, _ = _fly(_vehicle("paper"), estimation, np.array([1.0, 0.95]), 15.0, seed=seed)
        assert declared == []
        assert est.e[1] == pytest.approx(0.95, abs=0.015)


def test_six_fan_weak_wing_fan_is_isolated_by_a_bounded_zero_sum_probe(estimation: EstimationSettings) -> None:
    vehicle = _vehicle("six_fan")
    e_true = np.ones(6)
    e_true[4] = 0.6  # wing fan 3 of 4 (thruster 5)
    est, declared, offsets = _fly(vehicle, estimation, e_true, 4.0, fault_s=1.0)
    assert [index for _, index, _ in declared] == [4]
    assert declared[0][2] < 0.8  # 0.7 here: the allocator then follows the estimate as it converges
    assert declared[0][0] - 1.0 <= 2.0  # declared within 2 s
    probe = np.array(offsets)
    assert est.probes >= 1 and np.max(np.abs(probe)) <= estimation.probe_amplitude_n + 1e-12
    np.testing.assert_allclose(probe.sum(axis=1), 0.0, atol=1e-12)  # zero-sum: in the null space
    assert np.all(probe[:, :2] == 0.0)  # only the wing group is probed
    slope = np.max(np.abs(np.diff(probe, axis=0))) / DT
    assert slope <= estimation.probe_amplitude_n * math.pi / estimation.probe_slot_s + 1e-9
    assert np.all(probe[: int(1.0 / DT)] == 0.0)  # no probe before the fault


def test_scaled_allocator_commands_what_a_weak_fan_needs_within_the_limits(fcs_settings: FcsConfig) -> None:
    vehicle = _vehicle("paper")
    config = fcs_settings
    e = np.array([1.0, 0.9])
    allocator = ScaledAllocator("ca2", vehicle, config, e, np.zeros(2), np.zeros(2))
    trim = vehicle.hover_trim()
    allocator.reset(trim)
    previous = trim.copy()
    tau_c = np.array([0.0, -vehicle.mass_kg * vehicle.gravity_m_per_s2, 0.0])
    for _ in range(300):
        result = allocator.allocate(tau_c)
        u = np.asarray(result.u)
        assert np.all(u >= np.asarray(vehicle.u_min) - 1e-12) and np.all(u <= np.asarray(vehicle.u_max) + 1e-12)
        assert np.all(np.abs(u - previous) <= np.asarray(vehicle.rate_limit) * DT + 1e-9)
        previous = u
    thrust, tilt = previous[:2], previous[2:]
    true_force = e * thrust  # what the fans deliver
    assert -np.sum(true_force * np.sin(tilt)) == pytest.approx(tau_c[1], abs=1e-3)
    assert np.sum(np.array([1.0, -1.0]) * true_force * np.sin(tilt)) == pytest.approx(0.0, abs=1e-3)
    assert thrust[1] > thrust[0] * 1.1  # the weak wing fan is asked for more
