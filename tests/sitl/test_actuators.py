"""sitl.actuators: exact ZOH second-order responses while unsaturated; limits never exceeded when driven past.

Ramp responses are compared with the analytic response to the input actually applied: the staircase that
holds the ramp's value at the start of each physics step (the plant is ZOH by design).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.actuators import ActuatorBank, discretise_second_order

DT_S = 0.001
# The paper's actuators (Table 3): [T_f, T_a, Gamma_f, Gamma_a].
OMEGA = np.array([25.0, 25.0, 20.0, 20.0])
ZETA = np.ones(4)
U_MIN = np.array([0.0, 0.0, math.radians(-30.0), 0.0])
U_MAX = np.array([5.7, 5.7, math.radians(100.0), math.radians(100.0)])
RATE = np.array([4.0, 4.0, math.radians(30.0), math.radians(30.0)])
LIMIT_SLACK = 1e-12


def _bank(position: np.ndarray | None = None, omega: np.ndarray = OMEGA, zeta: np.ndarray = ZETA) -> ActuatorBank:
    return ActuatorBank(omega, zeta, U_MIN, U_MAX, RATE, DT_S, position=position)


@pytest.fixture(scope="module")
def two_banks() -> tuple[ActuatorBank, ActuatorBank]:
    """Built once per module (discretising costs more than a hypothesis example); reset with :func:`_reset`."""
    return _bank(), _bank()


def _reset(banks: tuple[ActuatorBank, ...], position: np.ndarray) -> tuple[ActuatorBank, ...]:
    for bank in banks:
        for j, value in enumerate(position):
            bank.set_state(j, float(value), 0.0)
    return banks


def _critical_step(t: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit step response of x'' = w^2 (1 - x) - 2 w x' from rest (zeta = 1): position and rate."""
    wt = np.multiply.outer(t, omega)
    return 1.0 - (1.0 + wt) * np.exp(-wt), omega * wt * np.exp(-wt)


def test_discretisation_is_the_exact_zoh() -> None:
    for omega, zeta in ((25.0, 1.0), (20.0, 0.7), (3.0, 2.0)):
        a_d, b_d = discretise_second_order(omega, zeta, DT_S)
        augmented = np.zeros((3, 3))
        augmented[:2, :2] = [[0.0, 1.0], [-omega**2, -2.0 * zeta * omega]]
        augmented[1, 2] = omega**2
        exact = scipy.linalg.expm(augmented * DT_S)
        np.testing.assert_allclose(a_d, exact[:2, :2], rtol=0, atol=1e-13)
        np.testing.assert_allclose(b_d, exact[:2, 2], rtol=0, atol=1e-13)


def test_discretisation_matches_python_control() -> None:
    # the plant used python-control's c2d(ss(A, B, I, 0), dt, "zoh") before; the closed form must match it
    control = pytest.importorskip("control")
    for omega, zeta in ((25.0, 1.0), (20.0, 0.7), (3.0, 2.0), (60.0, 0.3), (25.0, 0.999999), (25.0, 1.000001)):
        a = np.array([[0.0, 1.0], [-omega**2, -2.0 * zeta * omega]])
        b = np.array([[0.0], [omega**2]])
        reference = control.c2d(control.ss(a, b, np.eye(2), np.zeros((2, 1))), DT_S, method="zoh")
        a_d, b_d = discretise_second_order(omega, zeta, DT_S)
        np.testing.assert_allclose(a_d, reference.A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b_d, np.asarray(reference.B)[:, 0], rtol=0, atol=1e-12)


def test_matrices_are_precomputed_per_actuator() -> None:
    bank = _bank()
    assert bank.discrete_a.shape == (4, 2, 2) and bank.discrete_b.shape == (4, 2)
    assert not bank.discrete_a.flags.writeable
    # thrusts and tilts differ (25 vs 20 rad/s)
    assert not np.allclose(bank.discrete_a[0], bank.discrete_a[2])


def test_step_response_is_the_critically_damped_closed_form() -> None:
    start = np.array([1.0, 2.0, math.radians(10.0), math.radians(80.0)])
    amplitude = np.array([0.1, -0.1, math.radians(1.0), math.radians(-1.0)])  # peak rates well inside the limits
    bank = _bank(start)
    steps = 1000
    positions = np.empty((steps + 1, 4))
    velocities = np.empty((steps + 1, 4))
    positions[0], velocities[0] = bank.position, bank.velocity
    for k in range(steps):
        bank.advance(start + amplitude, 1)
        positions[k + 1], velocities[k + 1] = bank.position, bank.velocity
    unit_x, unit_v = _critical_step(np.arange(steps + 1) * DT_S, OMEGA)
    error_x = np.max(np.abs(positions - (start + amplitude * unit_x)))
    error_v = np.max(np.abs(velocities - amplitude * unit_v))
    assert error_x <= 1e-6 and error_v <= 1e-6
    assert error_x <= 1e-13  # measured: 1.4e-14 (rate: 1.3e-13)
    # the rate stayed inside the limits, so no limit could have acted
    assert np.all(np.abs(velocities) < 0.5 * RATE)


def test_underdamped_step_response() -> None:
    omega, zeta = np.array([20.0]), np.array([0.5])
    bank = ActuatorBank(omega, zeta, [-1.0], [1.0], [10.0], DT_S, position=[0.0])
    steps = 800
    t = np.arange(1, steps + 1) * DT_S
    positions = np.empty(steps)
    for k in range(steps):
        bank.advance(np.array([0.1]), 1)
        positions[k] = bank.position[0]
    wd = omega[0] * math.sqrt(1.0 - zeta[0] ** 2)
    sigma = zeta[0] * omega[0]
    exact = 0.1 * (1.0 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t)))
    assert np.max(np.abs(positions - exact)) <= 1e-12


def test_ramp_response_matches_the_held_staircase() -> None:
    """A ramp sampled and held at each physics step: exact superposition of step responses."""
    start = np.array([1.0, 3.0, math.radians(20.0), math.radians(90.0)])
    slope = np.array([2.0, -2.0, math.radians(15.0), math.radians(-15.0)])  # half the rate limits
    steps = 1500
    bank = _bank(start)
    positions = np.empty((steps + 1, 4))
    positions[0] = bank.position
    for k in range(steps):
        bank.advance(start + slope * (k * DT_S), 1)
        positions[k + 1] = bank.position
    # u_j = start + slope j dt on [t_j, t_j+1): increments slope dt at t_1, t_2, ...; x(t_K) = start + sum
    unit_x, _ = _critical_step(np.arange(steps + 1) * DT_S, OMEGA)
    expected = np.empty_like(positions)
    for k in range(steps + 1):
        # increments at t_1 .. t_{k-1} contribute slope dt * s(t_k - t_j)
        expected[k] = start + slope * DT_S * unit_x[k - 1:0:-1].sum(axis=0) if k > 1 else start
    error = np.max(np.abs(positions - expected))
    assert error <= 1e-6
    assert error <= 1e-12  # measured: 5e-15
    # against the continuous ramp the held staircase lags by half a step (sanity of the comparison itself)
    t = steps * DT_S
    continuous = start + slope * (t - 2.0 / OMEGA + (2.0 / OMEGA + t) * np.exp(-OMEGA * t))
    lag = (continuous - positions[-1]) / slope
    np.testing.assert_allclose(lag, 0.5 * DT_S, rtol=0, atol=1e-3 * DT_S)  # measured: 0.5 dt + 4e-11 s


def test_advance_equals_repeated_steps(two_banks) -> None:
    rng = np.random.default_rng(1)
    for count in (1, 10):
        for case in range(6):
            start = rng.uniform(U_MIN, U_MAX)
            command = rng.uniform(U_MIN, U_MAX) if case % 2 else start + rng.normal(0.0, 0.01, 4)
            single, batch = _reset(two_banks, start)
            for _ in range(5):
                expected = [single.position]
                for _ in range(count):
                    single.advance(command, 1)
                    expected.append(single.position)
                trajectory = batch.advance(command, count)
                np.testing.assert_allclose(trajectory, np.array(expected), rtol=0, atol=1e-12)
                np.testing.assert_allclose(batch.velocity, single.velocity, rtol=0, atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
       st.lists(st.lists(st.floats(-3.0, 8.0), min_size=4, max_size=4), min_size=1, max_size=8),
       st.lists(st.floats(0.05, 1.0), min_size=4, max_size=4), st.lists(st.booleans(), min_size=4, max_size=4),
       st.sampled_from([1, 3, 10]))
def test_advance_equals_repeated_steps_when_saturating(two_banks, start: list[float], commands: list[list[float]],
                                                       scale: list[float], hold: list[bool], count: int) -> None:
    """The per-actuator saturated path of advance(u, K) gives the numbers of K calls of advance(u, 1).

    Starts anywhere in the range (often near a limit), so position and rate limits both act.
    """
    rate_scale, hold_mask = np.array(scale), np.array(hold)
    single, batch = _reset(two_banks, U_MIN + np.array(start) * (U_MAX - U_MIN))
    for command in commands:
        u = np.array(command)
        expected = [single.position]
        for _ in range(count):
            single.advance(u, 1, rate_scale, hold_mask)
            expected.append(single.position)
        trajectory = batch.advance(u, count, rate_scale, hold_mask)
        np.testing.assert_allclose(trajectory, np.array(expected), rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.velocity, single.velocity, rtol=0, atol=1e-10)


def _assert_within_limits(previous: np.ndarray, position: np.ndarray, velocity: np.ndarray,
                          rate: np.ndarray = RATE, dt_s: float = DT_S) -> None:
    assert np.all(position >= U_MIN - LIMIT_SLACK) and np.all(position <= U_MAX + LIMIT_SLACK)
    assert np.all(np.abs(velocity) <= rate + LIMIT_SLACK)
    assert np.all(np.abs(position - previous) <= rate * dt_s + LIMIT_SLACK)


def test_big_steps_are_rate_limited_and_stay_in_range() -> None:
    bank = _bank(U_MIN.copy())
    positions, velocities = [bank.position], [bank.velocity]
    for command in (U_MAX + 10.0, U_MIN - 10.0, U_MAX, U_MIN):
        for _ in range(5000):
            bank.advance(command, 1)
            positions.append(bank.position)
            velocities.append(bank.velocity)
    history = np.array(positions)
    rates = np.array(velocities)
    # every physics step: inside the position limits, |rate| and |position change| within the rate limit
    assert np.all(history >= U_MIN - LIMIT_SLACK) and np.all(history <= U_MAX + LIMIT_SLACK)
    assert np.all(np.abs(rates) <= RATE + LIMIT_SLACK)
    assert np.all(np.abs(np.diff(history, axis=0)) <= RATE * DT_S + LIMIT_SLACK)
    # the limits bind: the thrust travels 0 -> 5.7 N at exactly 4 N/s in the middle of the transition
    slope = (history[500] - history[300]) / (200 * DT_S)
    np.testing.assert_allclose(slope, RATE, rtol=1e-9)
    # commanded far beyond the range: it sits exactly on the limit with zero rate
    np.testing.assert_array_equal(history[5000], U_MAX)
    np.testing.assert_array_equal(rates[5000], np.zeros(4))


def test_clamp_zeroes_the_rate() -> None:
    bank = _bank(U_MAX - 1e-3)
    velocities = []
    for _ in range(20):
        bank.advance(U_MAX + 1.0, 1)
        velocities.append(bank.velocity)
    np.testing.assert_array_equal(bank.position, U_MAX)
    np.testing.assert_array_equal(bank.velocity, np.zeros(4))
    assert np.all(np.array(velocities[-15:]) == 0.0)   # zeroed at every clamped step, not only the last


@pytest.mark.parametrize("frequency_hz", [0.5, 5.0, 40.0])
def test_fast_sinusoids_never_exceed_the_limits(frequency_hz: float) -> None:
    centre = 0.5 * (U_MIN + U_MAX)
    amplitude = 0.8 * (U_MAX - U_MIN)  # beyond the range on purpose
    bank = _bank(centre)
    max_rate = np.zeros(4)
    for k in range(3000):
        previous = bank.position
        t = k * DT_S
        bank.advance(centre + amplitude * np.sin(2.0 * math.pi * frequency_hz * t + np.arange(4)), 1)
        _assert_within_limits(previous, bank.position, bank.velocity)
        max_rate = np.maximum(max_rate, np.abs(bank.velocity))
    if frequency_hz >= 5.0:
        np.testing.assert_allclose(max_rate, RATE, rtol=1e-12)  # rate saturation is active


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.floats(-20.0, 20.0), min_size=4, max_size=4), min_size=1, max_size=30),
       st.sampled_from([1, 10]))
def test_random_commands_never_exceed_the_limits(two_banks, commands: list[list[float]], count: int) -> None:
    bank, _ = _reset(two_banks, 0.5 * (U_MIN + U_MAX))
    for command in commands:
        previous = bank.position
        trajectory = bank.advance(np.array(command), count)
        np.testing.assert_array_equal(trajectory[0], previous)
        for k in range(count):
            assert np.all(trajectory[k + 1] >= U_MIN - LIMIT_SLACK) and np.all(trajectory[k + 1] <= U_MAX + LIMIT_SLACK)
            assert np.all(np.abs(trajectory[k + 1] - trajectory[k]) <= RATE * DT_S + LIMIT_SLACK)
        assert np.all(np.abs(bank.velocity) <= RATE + LIMIT_SLACK)


def test_rate_scale_and_hold() -> None:
    scale = np.array([0.25, 1.0, 0.5, 1.0])
    hold = np.array([False, True, False, False])
    start = np.array([1.0, 2.0, 0.0, 0.5])
    bank = _bank(start)
    positions = [bank.position]
    for _ in range(400):
        previous = bank.position
        bank.advance(U_MAX, 1, rate_scale=scale, hold=hold)
        _assert_within_limits(previous, bank.position, bank.velocity, rate=RATE * scale)
        positions.append(bank.position)
    history = np.array(positions)
    slope = (history[300] - history[200]) / (100 * DT_S)
    np.testing.assert_allclose(slope[[0, 2]], (RATE * scale)[[0, 2]], rtol=1e-9)
    assert np.all(history[:, 1] == 2.0) and bank.velocity[1] == 0.0


def test_bad_construction_is_refused() -> None:
    with pytest.raises(ValueError, match="u_min must be < u_max"):
        ActuatorBank(OMEGA, ZETA, U_MAX, U_MIN, RATE, DT_S)
    with pytest.raises(ValueError, match="rate_limit"):
        ActuatorBank(OMEGA, ZETA, U_MIN, U_MAX, -RATE, DT_S)
    with pytest.raises(ValueError, match="shape"):
        ActuatorBank(OMEGA, ZETA[:3], U_MIN, U_MAX, RATE, DT_S)
    with pytest.raises(ValueError, match="dt_s"):
        ActuatorBank(OMEGA, ZETA, U_MIN, U_MAX, RATE, 0.0)
    with pytest.raises(ValueError, match="omega_n"):
        ActuatorBank(-OMEGA, ZETA, U_MIN, U_MAX, RATE, DT_S)
    with pytest.raises(ValueError, match="finite"):
        ActuatorBank(OMEGA, ZETA, U_MIN, U_MAX, RATE, DT_S, position=[np.nan, 0, 0, 0])
    bank = _bank()
    with pytest.raises(ValueError):
        bank.set_state(4, 0.0, 0.0)
    with pytest.raises(ValueError):
        bank.advance(U_MIN, 0)
