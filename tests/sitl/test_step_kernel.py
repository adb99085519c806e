"""The plant's period kernel (sitl.step_kernel) against the vectorised numpy references, bit for bit.

``Plant.step`` runs the actuators, the failures and the forces of a control period as one scalar kernel; it must
give exactly the numbers of ``ActuatorBank.step`` (repeated), ``FailureTable.physical`` and ``RigidBody.forces``
(what the plant computed before the kernel existed), compiled by numba and interpreted alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from plumbing import compiled
from sitl import step_kernel
from sitl.actuators import ActuatorBank
from sitl.config import load_vehicle
from sitl.failures import FailureTable, inject
from sitl.plant import Plant
from sitl.rigid_body import RigidBody
from tests.sitl.conftest import REPO

VEHICLES = [REPO / "configs" / "vehicles" / "paper.toml", REPO / "configs" / "vehicles" / "six_fan.toml"]
PATHS = ["compiled", "interpreted"]


@pytest.fixture(params=PATHS)
def path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test on the compiled kernel (skipped without numba) and on the interpreted one."""
    if request.param == "interpreted":
        monkeypatch.setenv("VTOL_NO_NUMBA", "1")
    elif not compiled.enabled():
        pytest.skip("numba is not installed")
    return str(request.param)


def _failure_table(vehicle, rng: np.random.Generator, position: np.ndarray) -> FailureTable:
    """A table with a random failure on a random actuator of each unit (or none)."""
    table = FailureTable.healthy(vehicle.n_thrusters)
    for unit in ("thrust", "tilt"):
        kind = rng.choice(["ok", "off", "stuck", "wrong", "slow"])
        factor = {"wrong": rng.uniform(0.0, 2.0), "slow": rng.uniform(0.1, 1.0)}.get(str(kind), 0.0)
        table, position, _, _ = inject(table, unit, str(kind), int(rng.integers(0, vehicle.n_thrusters + 1)),
                                       float(factor), position, np.zeros_like(position), vehicle.u_min, vehicle.u_max)
    return table


def _vectorised_advance(vehicle, bank: ActuatorBank, command: np.ndarray, count: int, rate_scale: np.ndarray,
                        hold: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ActuatorBank.advance as numpy computed it before the kernel: the closed form for all actuators and steps
    at once, the actuators a limit acts on redone by repeated ActuatorBank.step (a bank of that one actuator)."""
    bounds, _, powers, x0, v0 = (a.copy() for a in bank.period_arrays(count))
    p11, p12, g1, p21, p22, g2 = powers
    x = p11 * x0 + p12 * v0 + g1 * command
    v = p21 * x0 + p22 * v0 + g2 * command
    rate = bounds[2] * rate_scale
    free = ((np.abs(v) <= rate) & (x >= bounds[0]) & (x <= bounds[1])).all(axis=0)
    free &= (np.abs(x[1:] - x[:-1]) <= rate * bank.dt_s).all(axis=0)
    x[:, hold] = x0[hold]
    v[:, hold] = 0.0
    for j in np.flatnonzero(~(free | hold)):
        one = slice(j, j + 1)
        single = ActuatorBank(vehicle.omega_n_rad_per_s[one], vehicle.zeta[one], bounds[0, one], bounds[1, one],
                              rate[one], bank.dt_s, position=x0[one], velocity=v0[one])
        for k in range(count):
            single.step(command[one])
            x[k + 1, j], v[k + 1, j] = single.position[0], single.velocity[0]
    return np.stack([x[-1], v[-1]]), x


def _reference_period(vehicle, bank: ActuatorBank, table: FailureTable, body: RigidBody, command: np.ndarray,
                      count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numpy period: clip, the vectorised advance, FailureTable.physical, RigidBody.forces."""
    command = np.minimum(np.maximum(command, vehicle.u_min), vehicle.u_max)
    state, xs = _vectorised_advance(vehicle, bank, command, count, table.rate_scale(), table.hold_mask())
    physical = table.physical(xs, vehicle.u_min, vehicle.u_max)
    return state, physical, body.forces(np.concatenate([physical, 0.5 * (physical[:-1] + physical[1:])]))


@pytest.mark.parametrize("vehicle_path", VEHICLES, ids=lambda p: p.stem)
def test_period_kernel_equals_the_numpy_references(path: str, vehicle_path) -> None:
    vehicle = load_vehicle(vehicle_path)
    m, n = vehicle.n_actuators, vehicle.n_thrusters
    body = RigidBody(vehicle.mass_kg, vehicle.gravity_m_per_s2, vehicle.inertia_yy_kg_m2,
                     vehicle.position_x_m * np.linspace(0.7, 1.3, n), vehicle.thrust_scale * np.linspace(0.9, 1.1, n))
    rng = np.random.default_rng(11)
    kernel = step_kernel.period()
    assert (kernel is step_kernel.period_kernel) == (path == "interpreted")
    limited = 0
    for trial in range(60):
        count = int(rng.choice([1, 5, 10, 20]))
        start = rng.uniform(vehicle.u_min, vehicle.u_max)
        table = _failure_table(vehicle, rng, start)
        args = (vehicle.omega_n_rad_per_s, vehicle.zeta, vehicle.u_min, vehicle.u_max, vehicle.rate_limit, 0.001)
        velocity = rng.uniform(-1.0, 1.0, m) * vehicle.rate_limit
        bank = ActuatorBank(*args, position=start, velocity=velocity)
        command = rng.uniform(vehicle.u_min - 1.0, vehicle.u_max + 1.0) if trial % 2 else start + rng.normal(0, 0.01, m)
        state, physical, taus = _reference_period(vehicle, bank, table, body, command, count)

        bounds, coeffs, powers, position, velocity_now = bank.period_arrays(count)
        fail = np.ascontiguousarray(np.stack([table.code.astype(float), table.factor, table.anchor]))
        xs, vs = np.empty((count + 1, m)), np.empty((count + 1, m))
        nodes, out = np.empty((2 * count + 1, m)), np.empty((2 * count + 1, 3))
        lift, cosines = np.empty((2 * count + 1, n)), np.empty((2 * count + 1, n))
        applied = command.copy()
        assert kernel(applied, count, 0.001, bounds, coeffs, powers, fail, np.array(body.thrust_scale), position,
                      velocity_now, xs, vs, nodes, out, lift, cosines)
        out[:, 2] = lift @ body.position_x_m
        assert applied.tobytes() == np.minimum(np.maximum(command, vehicle.u_min), vehicle.u_max).tobytes()
        assert np.stack([bank.position, bank.velocity]).tobytes() == state.tobytes()
        assert nodes[: count + 1].tobytes() == physical.tobytes()
        assert out.tobytes() == taus.tobytes()
        limited += int(np.any(np.abs(xs[1:] - xs[:-1]) >= bounds[2] * 0.001 * (1 - 1e-12)))
    assert limited > 5  # the rate- and position-limited paths were exercised, not only the closed form


def test_non_finite_command_changes_nothing(path: str) -> None:
    vehicle = load_vehicle(VEHICLES[0])
    bank = ActuatorBank(vehicle.omega_n_rad_per_s, vehicle.zeta, vehicle.u_min, vehicle.u_max, vehicle.rate_limit,
                        0.001, position=vehicle.u_min + 0.5)
    bounds, coeffs, powers, position, velocity = bank.period_arrays(10)
    command = np.array([1.0, np.nan, 1.0, 1.0])
    nodes = np.full((21, 4), 7.0)
    assert not step_kernel.period()(command, 10, 0.001, bounds, coeffs, powers, np.zeros((3, 4)), np.ones(2),
                                    position, velocity, np.zeros((11, 4)), np.zeros((11, 4)), nodes,
                                    np.zeros((21, 3)), np.zeros((21, 2)), np.zeros((21, 2)))
    assert np.isnan(command[1]) and command[0] == 1.0
    assert bank.position.tolist() == (vehicle.u_min + 0.5).tolist() and np.all(nodes == 7.0)


@pytest.mark.parametrize("n_thrusters", range(1, 19))
def test_forces_equal_rigid_body_forces_for_any_thruster_count(path: str, n_thrusters: int) -> None:
    """numpy's sum order changes at 8 terms (pairwise): the kernel's row sum follows it, signed zeros included."""
    rng = np.random.default_rng(n_thrusters)
    body = RigidBody(1.0, 9.81, 2.0, rng.uniform(-1.5, 1.5, n_thrusters), rng.uniform(0.5, 1.5, n_thrusters))
    nodes = np.concatenate([rng.uniform(0.0, 6.0, (21, n_thrusters)) * rng.choice([1e-9, 1.0, 1e9], (21, n_thrusters)),
                            rng.uniform(-0.6, 1.8, (21, n_thrusters))], axis=1)
    nodes[0, :n_thrusters] = -0.0  # every lift and cosine a negative zero: numpy's sum gives +0.0
    nodes[0, n_thrusters:] = 0.5
    taus, lift, cosines = np.empty((21, 3)), np.empty((21, n_thrusters)), np.empty((21, n_thrusters))
    for row in range(21):
        step_kernel._forces_row(row, nodes, n_thrusters, np.array(body.thrust_scale), taus, lift, cosines)
    taus[:, 2] = lift @ body.position_x_m
    assert taus.tobytes() == body.forces(nodes).tobytes()


def test_the_plant_step_and_forces_are_the_same_on_both_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    """Plant.step and Plant.forces (RigidBody.forces of the physical values, bit for bit), compiled and interpreted."""
    if not compiled.enabled():
        pytest.skip("numba is not installed")
    vehicle = load_vehicle(VEHICLES[1])

    def fly() -> bytes:
        plant = Plant(vehicle)
        rng = np.random.default_rng(5)
        rows = []
        for k in range(60):
            if k == 20:
                plant.inject("tilt", "wrong", 2, 1.4)
            if k == 30:
                plant.inject("thrust", "slow", 0, 0.3)
            plant.step(rng.uniform(vehicle.u_min - 0.2, vehicle.u_max + 0.2))
            forces = plant.forces()
            assert forces.tobytes() == plant._body.forces(plant.actuator_physical).tobytes()
            rows.append(np.concatenate([plant.state, plant.actuator_position, plant.actuator_physical, forces]))
        return np.array(rows).tobytes()

    fast = fly()
    monkeypatch.setenv("VTOL_NO_NUMBA", "1")
    assert fly() == fast
