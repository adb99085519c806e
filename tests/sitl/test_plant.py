"""sitl.plant: construction, hover trim, free fall, moment sign, command hygiene and limits through the plant."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.config import load_vehicle
from sitl.plant import Plant, hover_trim

ROOT = Path(__file__).resolve().parents[2]
PAPER_PATH = ROOT / "configs" / "vehicles" / "paper.toml"
PAPER = load_vehicle(PAPER_PATH)
SIX_FAN = load_vehicle(ROOT / "configs" / "vehicles" / "six_fan.toml")
MISMATCH = load_vehicle(PAPER_PATH, ROOT / "configs" / "plant" / "mismatch_example.toml")
G = 9.81


def _snapshot(plant: Plant) -> tuple[np.ndarray, ...]:
    return (plant.state, plant.actuator_position, plant.actuator_velocity, plant.actuator_command,
            plant.failure_code, np.array([plant.time_s]))


def _assert_unchanged(before: tuple[np.ndarray, ...], plant: Plant) -> None:
    for a, b in zip(before, _snapshot(plant)):
        np.testing.assert_array_equal(a, b)


# --------------------------------------------------------------------------------------------- trim


def test_hover_trim_of_the_paper_vehicle() -> None:
    state, u = hover_trim(PAPER)
    np.testing.assert_array_equal(state, [0.0, 0.0, 0.0, 0.0, 0.0, -1000.0])
    np.testing.assert_allclose(u, [G / 2, G / 2, math.pi / 2, math.pi / 2], rtol=0, atol=1e-14)


def test_hover_trim_of_six_fan_is_min_norm() -> None:
    _, u = hover_trim(SIX_FAN)
    np.testing.assert_allclose(u[:6], 1.635, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u[6:], math.pi / 2, rtol=0, atol=0)


def test_hover_trim_uses_the_truth() -> None:
    _, u = hover_trim(MISMATCH)
    # s_i T_i = m g / 2 each (symmetric arms): the weak wing fan needs T = 4.905 / 0.95
    np.testing.assert_allclose(u[:2], [G / 2, G / 2 / 0.95], rtol=1e-14)


@pytest.mark.parametrize("vehicle", [PAPER, SIX_FAN, MISMATCH], ids=["paper", "six_fan", "mismatch"])
def test_trim_command_gives_zero_acceleration(vehicle) -> None:
    state, u = hover_trim(vehicle)
    plant = Plant(vehicle)
    np.testing.assert_array_equal(plant.state, state)
    np.testing.assert_array_equal(plant.actuator_position, u)
    worst = np.max(np.abs(plant.state_derivative()[:3]))
    for _ in range(200):
        plant.step(u)
        worst = max(worst, np.max(np.abs(plant.state_derivative()[:3])))
    assert worst <= 1e-12      # measured: 6e-14
    np.testing.assert_allclose(plant.state, state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plant.actuator_position, u, rtol=0, atol=1e-12)


def test_infeasible_trim_is_refused(tmp_path: Path) -> None:
    weak = tmp_path / "weak.toml"
    weak.write_text("[truth]\nthrust_scale = [0.5, 0.5]\n")        # would need 9.81 N per fan (max 5.7)
    vehicle = load_vehicle(PAPER_PATH, weak)
    with pytest.raises(ValueError, match="outside the actuator limits"):
        hover_trim(vehicle)
    with pytest.raises(ValueError):
        Plant(vehicle)
    Plant(vehicle, initial_state=np.zeros(6), initial_u=np.zeros(4))   # explicit initial values still work
    same_place = tmp_path / "same.toml"
    same_place.write_text("[truth]\nposition_x_m = [1.0, 1.0]\n")       # no zero-moment trim exists
    with pytest.raises(ValueError, match="no hover trim"):
        hover_trim(load_vehicle(PAPER_PATH, same_place))


# ----------------------------------------------------------------------------------------- physics


def test_free_fall_through_the_plant() -> None:
    u0, w0, q0, theta0, x0, z0 = 1.5, 0.5, -0.2, 0.1, 0.0, -1000.0
    plant = Plant(PAPER, initial_state=[u0, w0, q0, theta0, x0, z0], initial_u=[0.0, 0.0, 1.0, 0.3])
    for _ in range(300):
        plant.step([0.0, 0.0, 0.4, 1.2])               # tilts move, thrust stays 0
    t = plant.time_s
    assert t == pytest.approx(3.0, abs=1e-12)
    vx = u0 * math.cos(theta0) + w0 * math.sin(theta0)
    vz0 = w0 * math.cos(theta0) - u0 * math.sin(theta0)
    theta = theta0 + q0 * t
    vz = vz0 + G * t
    expected = [vx * math.cos(theta) - vz * math.sin(theta), vx * math.sin(theta) + vz * math.cos(theta),
                q0, theta, x0 + vx * t, z0 + vz0 * t + 0.5 * G * t * t]
    assert np.max(np.abs(plant.state - expected)) <= 1e-9       # measured: 3e-13


def test_more_canard_thrust_pitches_nose_up() -> None:
    _, trim = hover_trim(PAPER)
    plant = Plant(PAPER)
    command = trim + [0.5, 0.0, 0.0, 0.0]
    plant.step(command)
    assert plant.state_derivative()[2] > 0.0
    for _ in range(49):
        plant.step(command)
    assert plant.state[2] > 0.0 and plant.state[3] > 0.0
    reverse = Plant(PAPER)
    for _ in range(50):
        reverse.step(trim + [0.0, 0.5, 0.0, 0.0])
    assert reverse.state[2] < 0.0
    np.testing.assert_allclose(reverse.state[2], -plant.state[2], rtol=1e-12)   # symmetric vehicle


def test_tilting_forward_accelerates_forward() -> None:
    _, trim = hover_trim(PAPER)
    plant = Plant(PAPER)
    for _ in range(50):
        plant.step(trim - [0.0, 0.0, 10 * math.pi / 180, 10 * math.pi / 180])
    assert plant.state[0] > 0.0 and plant.state[4] > 0.0


def test_physics_step_refinement_converges() -> None:
    _, trim = hover_trim(PAPER)
    commands = [trim + [0.5 * math.sin(0.1 * k), -0.3 * math.sin(0.07 * k), 0.2 * math.sin(0.05 * k), 0.0]
                for k in range(200)]
    results = []
    for dt in (0.001, 0.0005):
        plant = Plant(PAPER, physics_dt_s=dt)
        for command in commands:
            plant.step(command)
        results.append(plant.state)
    assert np.max(np.abs(results[0] - results[1])) <= 1e-5   # measured: 2.4e-6


# ---------------------------------------------------------------------------------- command hygiene


def test_commands_are_clipped_into_the_position_limits() -> None:
    plant = Plant(PAPER)
    plant.step([100.0, -100.0, 10.0, -10.0])
    np.testing.assert_array_equal(plant.actuator_command, [5.7, 0.0, PAPER.u_max[2], 0.0])
    for _ in range(600):
        plant.step([100.0, -100.0, 10.0, -10.0])
    np.testing.assert_allclose(plant.actuator_position, plant.actuator_command, atol=1e-12)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0], [0, np.inf, 0, 0], [0, 0, 0], [0, 0, 0, 0, 0], "abcd",
                                 [[1, 2], [3, 4]], None])
def test_bad_commands_are_refused_and_change_nothing(bad) -> None:
    plant = Plant(PAPER)
    plant.step(hover_trim(PAPER)[1] + [0.3, 0.0, 0.0, 0.0])
    before = _snapshot(plant)
    with pytest.raises(ValueError):
        plant.step(bad)
    _assert_unchanged(before, plant)


@pytest.mark.parametrize("dt_s", [0.0, -0.01, 0.0105, math.nan, math.inf])
def test_bad_period_is_refused_and_changes_nothing(dt_s: float) -> None:
    plant = Plant(PAPER)
    before = _snapshot(plant)
    with pytest.raises(ValueError):
        plant.step(hover_trim(PAPER)[1], dt_s=dt_s)
    _assert_unchanged(before, plant)


def test_other_periods_and_time() -> None:
    plant = Plant(PAPER, physics_dt_s=0.002)
    _, u = hover_trim(PAPER)
    plant.step(u, dt_s=0.002)
    plant.step(u, dt_s=0.02)
    assert plant.time_s == pytest.approx(0.022, abs=1e-15)
    plant = Plant(PAPER)
    for _ in range(1000):
        plant.step(u)
    assert plant.time_s == 10.0     # counted in physics steps: no accumulated rounding


@pytest.mark.parametrize("physics_dt_s", [0.003, 0.0, -0.001, 0.02, math.nan])
def test_physics_step_must_divide_ten_ms(physics_dt_s: float) -> None:
    with pytest.raises(ValueError):
        Plant(PAPER, physics_dt_s=physics_dt_s)


@pytest.mark.parametrize("physics_dt_s", [0.01, 0.005, 0.0025, 0.002, 0.001, 0.0005])
def test_good_physics_steps(physics_dt_s: float) -> None:
    assert Plant(PAPER, physics_dt_s=physics_dt_s).physics_dt_s == physics_dt_s


def test_bad_initial_values_are_refused() -> None:
    for kwargs in ({"initial_state": np.zeros(5)}, {"initial_state": [0, 0, 0, np.nan, 0, 0]},
                   {"initial_u": np.zeros(3)}, {"initial_u": [0, 0, np.inf, 0]},
                   {"initial_u": [6.0, 0.0, 0.0, 0.0]}, {"initial_u": [1.0, 1.0, -1.0, 0.0]}):
        with pytest.raises(ValueError):
            Plant(PAPER, **kwargs)


def test_initial_values_are_used() -> None:
    plant = Plant(SIX_FAN, initial_state=[1, 2, 3, 0.5, 5, -6], initial_u=np.full(12, 0.5))
    np.testing.assert_array_equal(plant.state, [1, 2, 3, 0.5, 5, -6])
    np.testing.assert_array_equal(plant.actuator_position, np.full(12, 0.5))
    np.testing.assert_array_equal(plant.actuator_command, np.full(12, 0.5))
    np.testing.assert_array_equal(plant.failure_code, np.zeros(12, dtype=np.int8))
    assert plant.time_s == 0.0


def test_accessors_return_copies() -> None:
    plant = Plant(PAPER)
    plant.state[0] = 99.0
    plant.actuator_position[0] = 99.0
    plant.actuator_command[0] = 99.0
    assert plant.state[0] == 0.0 and plant.actuator_position[0] != 99.0 and plant.actuator_command[0] != 99.0


@settings(max_examples=25, deadline=None)
@given(st.lists(st.lists(st.floats(-50.0, 50.0), min_size=4, max_size=4), min_size=1, max_size=40))
def test_limits_never_exceeded_through_the_plant(commands: list[list[float]]) -> None:
    plant = Plant(PAPER)
    for command in commands:
        previous = plant.actuator_position
        plant.step(command)
        position = plant.actuator_position
        assert np.all(position >= PAPER.u_min) and np.all(position <= PAPER.u_max)
        assert np.all(np.abs(position - previous) <= PAPER.rate_limit * 0.01 + 1e-12)
        assert np.all(np.abs(plant.actuator_velocity) <= PAPER.rate_limit + 1e-12)
        assert np.all(np.isfinite(plant.state))


def test_an_eight_fan_plant_trims_and_holds_like_any_other(tmp_path: Path) -> None:
    """8 fans, 16 actuators (all the wire carries), built from the six-fan vehicle's shapes: the hover trim gives no
    acceleration over 200 periods, and a fan switched off costs exactly its lift and moment."""
    text = (ROOT / "configs" / "vehicles" / "six_fan.toml").read_text()
    header, *fans = text.split("[[thruster]]")
    body = [fans[0].replace('"canard_left"', f'"canard_{i}"') for i in (1, 2)]
    body += [fans[2].replace('"wing_1"', f'"wing_{i}"').replace("position_x_m = -0.6", "position_x_m = -0.4")
             for i in range(1, 7)]
    path = tmp_path / "eight_fan.toml"
    path.write_text(header + "".join(f"[[thruster]]{b}" for b in body))
    vehicle = load_vehicle(path)
    assert vehicle.n_thrusters == 8 and vehicle.n_actuators == 16
    state, u = hover_trim(vehicle)
    plant = Plant(vehicle)
    for _ in range(200):
        plant.step(u)
    assert np.max(np.abs(plant.state_derivative()[:3])) <= 1e-12
    np.testing.assert_allclose(plant.state, state, rtol=0, atol=1e-12)
    before = plant.forces()
    plant.inject("thrust", "off", 8, 0.0)
    lost = u[7] * math.sin(u[15])
    np.testing.assert_allclose(plant.forces() - before, [0.0, lost, 0.4 * lost], rtol=0, atol=1e-12)  # x = -0.4 m
