"""sitl.failures: request parsing, and each failure mode changing the physics as specified; OK restores it.

Physics checks run a failed plant beside a healthy twin fed the same commands.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.config import load_vehicle
from sitl.failures import (
    FailureFactorError,
    FailureInstanceError,
    FailureKind,
    FailureTable,
    FailureUnit,
    UnsupportedFailureError,
    inject,
    parse_kind,
    parse_unit,
    target_indices,
)
from sitl.plant import Plant, hover_trim
from sitl.rigid_body import RigidBody
from tests.paths import PAPER_TOML, SIX_FAN_TOML

PAPER = load_vehicle(PAPER_TOML)
SIX_FAN = load_vehicle(SIX_FAN_TOML)
BODY = RigidBody(PAPER.mass_kg, PAPER.gravity_m_per_s2, PAPER.inertia_yy_kg_m2, PAPER.position_x_m,
                 PAPER.thrust_scale)
DEG = math.pi / 180.0


def _twins(vehicle=PAPER) -> tuple[Plant, Plant, np.ndarray]:
    _, trim = hover_trim(vehicle)
    return Plant(vehicle), Plant(vehicle), trim


def _run(plants: tuple[Plant, ...], command: np.ndarray, steps: int) -> None:
    for _ in range(steps):
        for plant in plants:
            plant.step(command)


# ------------------------------------------------------------------------------------------- requests


def test_parse_unit_and_kind() -> None:
    assert parse_unit("thrust") is FailureUnit.THRUST and parse_unit("TILT") is FailureUnit.TILT
    assert parse_unit(101) is FailureUnit.THRUST and parse_unit(102) is FailureUnit.TILT
    assert parse_kind("stuck") is FailureKind.STUCK and parse_kind(5) is FailureKind.SLOW
    assert parse_kind(FailureKind.WRONG) is FailureKind.WRONG
    assert [int(k) for k in FailureKind] == [0, 1, 2, 4, 5]
    for bad_unit in ("rotor", 100, 103, True, 1.5):
        with pytest.raises(UnsupportedFailureError):
            parse_unit(bad_unit)
    for bad_kind in (3, 6, 7, "garbage", True, 2.0):
        with pytest.raises(UnsupportedFailureError):
            parse_kind(bad_kind)


def test_instances() -> None:
    np.testing.assert_array_equal(target_indices(FailureUnit.THRUST, 0, 2), [0, 1])
    np.testing.assert_array_equal(target_indices(FailureUnit.TILT, 0, 2), [2, 3])
    np.testing.assert_array_equal(target_indices(FailureUnit.THRUST, 2, 6), [1])
    np.testing.assert_array_equal(target_indices(FailureUnit.TILT, 6, 6), [11])
    for bad in (-1, 3, True, 1.0):
        with pytest.raises(FailureInstanceError):
            target_indices(FailureUnit.THRUST, bad, 2)


@pytest.mark.parametrize(("kind", "factor"), [("wrong", -0.1), ("wrong", 2.5), ("wrong", math.nan),
                                              ("slow", 0.0), ("slow", 1.5), ("slow", math.inf), ("slow", "0.5")])
def test_bad_factor_changes_nothing(kind: str, factor: float) -> None:
    plant = Plant(PAPER)
    _run((plant,), hover_trim(PAPER)[1] + [0.3, 0.0, 0.0, 0.0], 5)
    before = (plant.failure_code, plant.actuator_position, plant.actuator_velocity, plant.state)
    with pytest.raises(FailureFactorError):
        plant.inject("thrust", kind, 1, factor)
    after = (plant.failure_code, plant.actuator_position, plant.actuator_velocity, plant.state)
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)


def test_bad_requests_change_nothing() -> None:
    plant = Plant(PAPER)
    for args in (("rotor", "off", 1), ("thrust", 3, 1), ("thrust", "off", 3), ("tilt", "stuck", -1)):
        with pytest.raises((UnsupportedFailureError, FailureInstanceError)):
            plant.inject(*args)
    np.testing.assert_array_equal(plant.failure_code, np.zeros(4, dtype=np.int8))


def test_factor_ignored_where_unused() -> None:
    plant = Plant(PAPER)
    assert plant.inject("thrust", "stuck", 1, math.nan) == (0,)
    assert plant.failure_code.tolist() == [2, 0, 0, 0]


def test_inject_is_pure() -> None:
    table = FailureTable.healthy(2)
    position = np.array([4.0, 5.0, 1.0, 1.5])
    velocity = np.array([0.5, 0.1, 0.2, 0.0])
    new_table, new_position, new_velocity, indices = inject(table, 101, 1, 0, 0.0, position, velocity, position)
    assert table.code.tolist() == [0, 0, 0, 0]                           # old table untouched
    assert new_table.code.tolist() == [1, 1, 0, 0]
    assert new_position.tolist() == [0.0, 0.0, 1.0, 1.5] and position.tolist() == [4.0, 5.0, 1.0, 1.5]
    assert new_velocity.tolist() == [0.0, 0.0, 0.2, 0.0]
    assert indices.tolist() == [0, 1]
    with pytest.raises(ValueError):
        new_table.code[0] = 0


# --------------------------------------------------------------------------------------------- physics


def test_thrust_off_reads_zero_and_produces_nothing_until_ok() -> None:
    failed, healthy, trim = _twins()
    assert failed.inject("thrust", FailureKind.OFF, 1) == (0,)
    assert failed.actuator_position[0] == 0.0
    assert failed.failure_code.tolist() == [1, 0, 0, 0]
    # the canard fan's force is gone: only the wing's lift and (nose-down) moment remain
    np.testing.assert_allclose(failed.forces(), [0.0, -trim[1], -1.0 * trim[1]], atol=1e-12)
    _run((failed, healthy), trim, 50)
    assert failed.actuator_position[0] == 0.0          # commanded trim thrust, still reads 0
    assert failed.state[2] < -0.1 and failed.state[1] > 1.0     # pitching down and sinking
    np.testing.assert_allclose(healthy.state[:4], 0.0, atol=1e-9)
    failed.inject("thrust", "ok", 1)
    assert failed.failure_code.tolist() == [0, 0, 0, 0]
    failed.step(trim)
    assert 0.0 < failed.actuator_position[0] <= 4.0 * 0.01 + 1e-12   # spins up from 0 at <= the rate limit
    _run((failed,), trim, 300)
    assert failed.actuator_position[0] == pytest.approx(trim[0], abs=1e-6)


def test_thrust_off_all_instances() -> None:
    plant = Plant(SIX_FAN)
    assert plant.inject("thrust", "off", 0) == (0, 1, 2, 3, 4, 5)
    np.testing.assert_allclose(plant.forces(), 0.0, atol=0)
    plant.step(hover_trim(SIX_FAN)[1])
    assert plant.state_derivative()[1] == pytest.approx(9.81, abs=1e-12)   # free fall


def test_tilt_off_is_stuck_where_it_is() -> None:
    failed, healthy, trim = _twins()
    command = trim.copy()
    command[2] = 70.0 * DEG
    _run((failed, healthy), command, 20)
    held = failed.actuator_position[2]
    failed.inject("tilt", "off", 1)
    assert failed.failure_code.tolist() == [0, 0, 1, 0]
    _run((failed, healthy), command, 200)
    assert failed.actuator_position[2] == held and failed.actuator_velocity[2] == 0.0
    assert healthy.actuator_position[2] == pytest.approx(70.0 * DEG, abs=1e-6)
    np.testing.assert_array_equal(failed.actuator_position[[0, 1, 3]], healthy.actuator_position[[0, 1, 3]])


@pytest.mark.parametrize("index", [0, 3])
def test_stuck_holds_and_ok_resumes(index: int) -> None:
    failed, healthy, trim = _twins()
    unit = "thrust" if index < 2 else "tilt"
    instance = index % 2 + 1
    delta = np.zeros(4)
    delta[index] = 0.5 if index < 2 else -10.0 * DEG
    _run((failed, healthy), trim + delta, 10)            # moving when it sticks
    assert abs(failed.actuator_velocity[index]) > 0.0
    held = failed.actuator_position[index]
    failed.inject(unit, "stuck", instance)
    _run((failed, healthy), trim - delta, 100)
    assert failed.actuator_position[index] == held
    # the body feels the stuck value: forces equal a healthy body's with that actuator at `held`
    expected_actuators = healthy.actuator_position
    expected_actuators[index] = held
    np.testing.assert_allclose(failed.forces(), BODY.forces(expected_actuators), atol=1e-12)
    failed.inject(unit, FailureKind.OK, instance)
    _run((failed,), trim - delta, 400)
    assert failed.actuator_position[index] == pytest.approx((trim - delta)[index], abs=1e-6)


def test_wrong_thrust_scales_the_force_not_the_reading() -> None:
    failed, healthy, trim = _twins()
    failed.inject("thrust", "wrong", 2, 0.5)
    assert failed.failure_code.tolist() == [0, 4, 0, 0]
    command = trim + [0.2, 0.4, 0.0, 0.0]
    _run((failed, healthy), command, 30)
    np.testing.assert_array_equal(failed.actuator_position, healthy.actuator_position)   # reading unchanged
    physical = healthy.actuator_position
    physical[1] *= 0.5
    np.testing.assert_allclose(failed.actuator_physical, physical, atol=1e-15)
    np.testing.assert_allclose(failed.forces(), BODY.forces(physical), atol=1e-12)
    assert failed.state[2] > healthy.state[2] + 0.05    # less wing thrust: nose-up
    failed.inject("thrust", "ok", 2)
    np.testing.assert_allclose(failed.forces(), healthy.forces(), atol=1e-12)   # full effectiveness again


def test_wrong_tilt_scales_the_achieved_change_about_the_injection_point() -> None:
    failed, healthy, trim = _twins()
    failed.inject("tilt", "wrong", 1, 0.5)
    command = trim.copy()
    command[2] = 80.0 * DEG
    _run((failed, healthy), command, 150)
    np.testing.assert_array_equal(failed.actuator_position, healthy.actuator_position)
    assert failed.actuator_position[2] == pytest.approx(80.0 * DEG, abs=1e-6)
    assert failed.actuator_physical[2] == pytest.approx(85.0 * DEG, abs=1e-6)  # 90 + 0.5 (80 - 90)
    physical_before = failed.actuator_physical
    failed.inject("tilt", "ok", 1)
    # resumes from where it physically is: the physics is continuous, the reading jumps to the truth
    np.testing.assert_allclose(failed.actuator_physical, physical_before, atol=1e-15)
    assert failed.actuator_position[2] == pytest.approx(85.0 * DEG, abs=1e-6)
    _run((failed,), command, 150)
    assert failed.actuator_physical[2] == pytest.approx(80.0 * DEG, abs=1e-6)


def test_wrong_tilt_stays_inside_the_limits() -> None:
    plant = Plant(PAPER)
    plant.inject("tilt", "wrong", 2, 2.0)
    command = hover_trim(PAPER)[1]
    command[3] = 0.0
    _run((plant,), command, 400)
    assert plant.actuator_position[3] == pytest.approx(0.0, abs=1e-9)
    assert plant.actuator_physical[3] == PAPER.u_min[3]       # 90 + 2 (0 - 90) deg clipped to 0 deg


def test_slow_scales_the_rate_limit_and_ok_restores_it() -> None:
    failed, healthy, trim = _twins()
    failed.inject("tilt", "slow", 2, 0.25)
    assert failed.failure_code.tolist() == [0, 0, 0, 5]
    command = trim.copy()
    command[3] = 40.0 * DEG
    positions = [failed.actuator_position[3]]
    for _ in range(100):
        failed.step(command)
        healthy.step(command)
        positions.append(failed.actuator_position[3])
    moves = np.abs(np.diff(positions)) / 0.01
    slow_rate = 0.25 * PAPER.rate_limit[3]
    assert np.max(moves) <= slow_rate + 1e-12
    assert np.max(moves) == pytest.approx(slow_rate, rel=1e-9)                  # the slow limit binds
    assert healthy.actuator_position[3] < failed.actuator_position[3] - 20.0 * DEG
    failed.inject("tilt", "ok", 2)
    _run((failed,), command, 5)                          # accelerates to the full rate within a few ms
    before = failed.actuator_position[3]
    _run((failed,), command, 10)
    assert (before - failed.actuator_position[3]) / 0.1 == pytest.approx(PAPER.rate_limit[3], rel=1e-9)


def test_new_injection_replaces_the_previous_one() -> None:
    plant = Plant(PAPER)
    plant.inject("thrust", "slow", 1, 0.5)
    plant.inject("thrust", "stuck", 1)
    assert plant.failure_code.tolist() == [2, 0, 0, 0]
    np.testing.assert_array_equal(plant.failure_factor, np.ones(4))


def test_leaving_wrong_while_moving_keeps_the_physical_motion() -> None:
    plant = Plant(PAPER)
    plant.inject("tilt", "wrong", 1, 0.5)
    command = hover_trim(PAPER)[1]
    command[2] = 60.0 * DEG
    _run((plant,), command, 10)
    reading_rate = plant.actuator_velocity[2]
    physical = plant.actuator_physical
    assert reading_rate < -0.1
    plant.inject("tilt", "ok", 1)
    np.testing.assert_allclose(plant.actuator_physical, physical, atol=1e-15)
    assert plant.actuator_velocity[2] == pytest.approx(0.5 * reading_rate, rel=1e-15)  # the physical rate
