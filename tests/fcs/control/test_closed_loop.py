"""Closed-loop tracking with ideal actuators (tau = tau_c exactly, held for each 10 ms step).

The plant is eqs (6)-(11), written here independently of fcs.control, integrated with RK4 at 2 ms.
Manoeuvres: hover, ACM 1 (paper §6.1), ACM 2 (§6.2, velocity mode), bumpless mode switches, determinism.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
import numpy as np
import pytest

from fcs.config import FcsConfig, VehicleConfig
from fcs.control import ControlMode, ControlOutput, FlightController

DT = 0.01
DEG = math.pi / 180.0


@dataclass
class IdealPlant:
    """Eqs (6)-(11) with the virtual controls applied exactly (no actuator dynamics or limits)."""

    mass_kg: float
    gravity: float
    inertia: float
    x: np.ndarray
    substeps: int = 5

    def _f(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        u, w, q, th = x[0], x[1], x[2], x[3]
        c, s = math.cos(th), math.sin(th)
        return np.array(
            [
                tau[0] / self.mass_kg - self.gravity * s - q * w,
                tau[1] / self.mass_kg + self.gravity * c + q * u,
                tau[2] / self.inertia,
                q,
                u * c + w * s,
                w * c - u * s,
            ]
        )

    def step(self, tau: np.ndarray, dt: float = DT) -> None:
        h = dt / self.substeps
        x = self.x
        for _ in range(self.substeps):
            k1 = self._f(x, tau)
            k2 = self._f(x + 0.5 * h * k1, tau)
            k3 = self._f(x + 0.5 * h * k2, tau)
            k4 = self._f(x + h * k3, tau)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.x = x

    @property
    def h_m(self) -> float:
        return -float(self.x[5])

    @property
    def velocity_ned(self) -> tuple[float, float]:
        u, w, th = self.x[0], self.x[1], self.x[3]
        return u * math.cos(th) + w * math.sin(th), w * math.cos(th) - u * math.sin(th)


@dataclass
class Log:
    t: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    out: list[ControlOutput] = field(default_factory=list)

    def array(self, name: str) -> np.ndarray:
        return np.array([getattr(o, name) for o in self.out])

    def index(self, t_s: float) -> int:
        return int(round(t_s / DT))


def hover_plant(vehicle: VehicleConfig, mass_kg: float | None = None) -> IdealPlant:
    return IdealPlant(
        mass_kg=vehicle.mass_kg if mass_kg is None else mass_kg,
        gravity=vehicle.gravity_m_per_s2,
        inertia=vehicle.inertia_yy_kg_m2,
        x=np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1000.0]),
    )


def fly(fc: FlightController, plant: IdealPlant, duration_s: float, events: dict[int, object], log: Log) -> None:
    """Run ``duration_s``; ``events[k](fc, state)`` is called before the update of step k (relative)."""
    start = len(log.t)
    for k in range(int(round(duration_s / DT))):
        action = events.get(k)
        if action is not None:
            action(fc, plant.x)  # type: ignore[operator]
        out = fc.update(plant.x, DT)
        log.t.append((start + k) * DT)
        log.x.append(plant.x.copy())
        log.out.append(out)
        plant.step(out.tau_c)


def test_hover_holds_position_exactly(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    plant = hover_plant(vehicle)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    x0 = plant.x.copy()
    log = Log()
    fly(fc, plant, 10.0, {}, log)
    assert np.max(np.abs(np.array(log.x) - x0)) <= 1e-12
    np.testing.assert_array_equal(log.out[-1].tau_c, [0.0, -vehicle.mass_kg * vehicle.gravity_m_per_s2, 0.0])


def acm1_events(notes: list[list[str]]) -> dict[int, object]:
    """Paper §6.1: climb to 1050 m at 4 m/s and pitch to 5 deg at 0.01 rad/s from t = 5 s; back down at
    2 m/s (and pitch 0) from t = 45 s."""

    def climb(fc: FlightController, x: np.ndarray) -> None:
        notes.append(fc.command_position(h_m=1050.0, h_rate_m_per_s=4.0, state=x))
        notes.append(fc.command_pitch(theta_rad=5.0 * DEG, rate_rad_per_s=0.01))

    def descend(fc: FlightController, x: np.ndarray) -> None:
        notes.append(fc.command_position(h_m=1000.0, h_rate_m_per_s=2.0, state=x))
        notes.append(fc.command_pitch(theta_rad=0.0, rate_rad_per_s=0.01))

    return {500: climb, 4500: descend}


@pytest.fixture(scope="module")
def acm1(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> tuple[Log, list[list[str]]]:
    plant = hover_plant(vehicle)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    notes: list[list[str]] = []
    log = Log()
    fly(fc, plant, 100.0, acm1_events(notes), log)
    return log, notes


def test_acm1_notes(acm1: tuple[Log, list[list[str]]]) -> None:
    _, notes = acm1
    climb_notes, pitch_up_notes, descent_notes, pitch_down_notes = notes
    assert climb_notes == [] and descent_notes == []  # 4 and 2 m/s are inside the 5 / 4 m/s limits
    assert pitch_up_notes == ["pitch rate 0.573 deg/s exceeds the 0.4 deg/s limit: limited"]
    assert pitch_down_notes == pitch_up_notes


def test_acm1_shaped_references(acm1: tuple[Log, list[list[str]]]) -> None:
    """h_ref: 1000 until 5 s, +4 m/s to 1050 at 17.5 s, hold, -2 m/s from 45 s to 1000 at 70 s.
    theta_ref: +0.4 deg/s from 5 s to 5 deg at 17.5 s, hold, -0.4 deg/s from 45 s to 0 at 57.5 s."""
    log, _ = acm1
    t = np.array(log.t)
    h_ref = log.array("h_ref_m")
    theta_ref = log.array("theta_ref_rad")
    h_expected = np.clip(
        1000.0 + 4.0 * np.clip(t - 5.0, 0.0, None), None, 1050.0
    ) - np.where(t > 45.0, np.clip(2.0 * (t - 45.0), 0.0, 50.0), 0.0)
    np.testing.assert_allclose(h_ref, h_expected, rtol=0, atol=1e-9)
    rate = 0.4 * DEG
    th_expected = np.clip(rate * np.clip(t - 5.0, 0.0, None), None, 5.0 * DEG) - np.where(
        t > 45.0, np.clip(rate * (t - 45.0), 0.0, 5.0 * DEG), 0.0
    )
    np.testing.assert_allclose(theta_ref, th_expected, rtol=0, atol=1e-12)
    # Limits and rate limits never exceeded, and the targets reached exactly.
    assert np.max(np.abs(np.diff(theta_ref))) / DT <= rate * (1 + 1e-9)
    assert np.max(np.diff(h_ref)) / DT <= 4.0 + 1e-9
    assert np.min(np.diff(h_ref)) / DT >= -2.0 - 1e-9
    assert h_ref.max() == 1050.0 and theta_ref.max() == 5.0 * DEG
    assert h_ref[log.index(44.0)] == 1050.0 and h_ref[-1] == 1000.0 and theta_ref[-1] == 0.0


def test_acm1_tracking(acm1: tuple[Log, list[list[str]]]) -> None:
    """The climb settles within 0.1 m of 1050 m, pitch reaches 5 deg, the descent settles at 1000 m."""
    log, _ = acm1
    x = np.array(log.x)
    h = -x[:, 5]
    theta = x[:, 3]
    # Measured: within 0.1 m from 26.0 s (climb ramp ends at 17.5 s; the altitude loop's climb-rate demand is
    # held inside Table 2's 5 m/s, so it catches up on the ramp's lag at 1 m/s) and from 74.6 s (descent ends at 70 s).
    assert np.max(np.abs(h[log.index(27.0) : log.index(45.0)] - 1050.0)) < 0.1
    assert np.max(np.abs(h[log.index(77.0) :] - 1000.0)) < 0.1
    assert abs(h[log.index(45.0)] - 1050.0) < 0.01
    assert abs(theta[log.index(30.0)] - 5.0 * DEG) < 1e-3 * DEG
    assert abs(theta[-1]) < 1e-6 * DEG
    # Pitch follows the 0.4 deg/s ramp without steady error (the ramp rate is fed forward); the
    # only error is the cascade's transient when the ramp rate steps on or off (measured 0.148 deg).
    theta_error = np.abs(theta - log.array("theta_ref_rad"))
    assert np.max(theta_error) < 0.2 * DEG
    assert np.max(theta) < 5.0 * DEG + 0.2 * DEG
    assert np.max(theta_error[log.index(12.0) : log.index(17.5)]) < 1e-3 * DEG  # start transient decayed
    # Position held horizontally while pitching (x loop), within 1 cm.
    assert np.max(np.abs(x[:, 4])) < 0.01


def test_acm2_velocity_mode_reverse(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    """Paper §6.2: from hover, reverse at -5 m/s and pitch to 5 deg at t = 5 s, pitch back at 20 s."""
    plant = hover_plant(vehicle)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)

    def reverse(fc: FlightController, x: np.ndarray) -> None:
        assert fc.command_velocity(vx_m_per_s=-5.0, vz_m_per_s=0.0, state=x) == []
        fc.command_pitch(theta_rad=5.0 * DEG, rate_rad_per_s=0.01)

    def pitch_back(fc: FlightController, x: np.ndarray) -> None:
        fc.command_pitch(theta_rad=0.0, rate_rad_per_s=0.01)

    log = Log()
    fly(fc, plant, 40.0, {500: reverse, 2000: pitch_back}, log)
    assert fc.mode == ControlMode.VELOCITY
    vx_ref = log.array("vx_ref_m_per_s")
    # V ramps at the 4 m/s^2 limit: -5 m/s reached 1.25 s after the command, never beyond.
    assert np.min(vx_ref) == -5.0
    assert np.max(np.abs(np.diff(vx_ref))) / DT <= 4.0 + 1e-9
    assert vx_ref[log.index(6.25)] == -5.0 and vx_ref[log.index(6.2)] > -5.0
    np.testing.assert_array_equal(log.array("vz_ref_m_per_s")[log.index(5.0) :], 0.0)
    v = np.array([IdealPlant(1, 9.81, 2, xi).velocity_ned for xi in log.x])
    # With the shaped acceleration fed forward (y_ref_dot), velocity tracks within 1e-3 m/s.
    assert np.max(np.abs(v[:, 0] - vx_ref)) < 1e-3
    assert np.max(np.abs(v[:, 1])) < 1e-3
    h = -np.array(log.x)[:, 5]
    assert np.max(np.abs(h - 1000.0)) < 1e-3


def _steady_switch_bump(fc: FlightController, state: np.ndarray, mode: ControlMode) -> tuple[float, float]:
    """(max |tau_c jump|, max |y_ref jump|) between switching to ``mode`` now and not switching."""
    reference = copy.deepcopy(fc)
    notes = fc.set_mode(mode, state)
    assert notes == []
    assert fc.mode == mode
    a = reference.update(state, DT)
    b = fc.update(state, DT)
    return float(np.max(np.abs(a.tau_c - b.tau_c))), float(np.max(np.abs(a.y_ref - b.y_ref)))


BUMP_BOUND_N = 1e-9
"""Bound on the tau_c jump of a mode switch at a steady state (rounding only)."""


def test_bumpless_switch_position_to_velocity_at_hover(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    plant = hover_plant(vehicle)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    fly(fc, plant, 2.0, {}, Log())
    bump_tau, bump_y = _steady_switch_bump(fc, plant.x, ControlMode.VELOCITY)
    assert bump_tau <= BUMP_BOUND_N and bump_y <= 1e-12


@pytest.mark.parametrize("plant_mass_kg", [1.0, 1.2])
def test_bumpless_switch_velocity_to_position_in_cruise(
    vehicle: VehicleConfig, fcs_settings: FcsConfig, plant_mass_kg: float
) -> None:
    """Steady backwards cruise at -5 m/s, then POSITION: x, h held from here, the integral terms take the
    velocity demand. With a 20 % heavier plant the velocity mode (no integrator) tracks with an error, so
    an initialisation from the measured velocity would jump tau_c by m K |error|; the demand-based one
    does not."""
    plant = hover_plant(vehicle, mass_kg=plant_mass_kg)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    log = Log()
    fly(fc, plant, 30.0, {0: lambda fc, x: fc.command_velocity(vx_m_per_s=-5.0, vz_m_per_s=0.0, state=x)}, log)
    vz_error = abs(plant.velocity_ned[1] - log.out[-1].vz_ref_m_per_s)
    if plant_mass_kg != vehicle.mass_kg:
        assert vz_error > 0.5  # the mismatch is real: a measured-state init would bump tau by > 0.75 N
    bump_tau, bump_y = _steady_switch_bump(fc, plant.x, ControlMode.POSITION)
    assert bump_tau <= BUMP_BOUND_N and bump_y <= 1e-12
    # And then it holds that position: it decelerates and stops within a few metres.
    x_switch = float(plant.x[4])
    fly(fc, plant, 30.0, {}, log)
    assert abs(plant.velocity_ned[0]) < 0.1
    assert abs(float(plant.x[4]) - x_switch) < 10.0


@pytest.mark.parametrize("plant_mass_kg", [1.0, 1.2])
def test_a_position_command_after_a_cruise_is_met_within_seconds(
    vehicle: VehicleConfig, fcs_settings: FcsConfig, plant_mass_kg: float
) -> None:
    """GDN-6: cruise at 3 m/s, then a position command 5 m ahead at 1 m/s (the switch it makes is bumpless). The
    velocity carried over decays at the x loop's own gain instead of sitting in the x integrator (k_xi = 0.005
    /s^2: ~200 s), so the vehicle stops at the target: within 0.5 m and 0.1 m/s 15 s after the command (it stood
    ~2.5 m past it for minutes before), overshooting it by less than 2 m on the way."""
    plant = hover_plant(vehicle, mass_kg=plant_mass_kg)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    log = Log()
    fly(fc, plant, 10.0, {0: lambda fc, x: fc.command_velocity(vx_m_per_s=3.0, vz_m_per_s=0.0, state=x)}, log)
    target_m = float(plant.x[4]) + 5.0
    start = len(log.x)
    fly(fc, plant, 15.0, {0: lambda fc, x: fc.command_position(x_m=target_m, x_rate_m_per_s=1.0, state=x)}, log)
    after = np.array(log.x[start:])
    assert fc.mode == ControlMode.POSITION
    assert np.max(after[:, 4]) - target_m < 2.0, np.max(after[:, 4]) - target_m
    assert abs(float(plant.x[4]) - target_m) < 0.5, float(plant.x[4]) - target_m
    assert abs(plant.velocity_ned[0]) < 0.1


def test_switch_during_a_ramp_jumps_only_by_the_lost_feedforward(
    vehicle: VehicleConfig, fcs_settings: FcsConfig
) -> None:
    """Switching while V still ramps (at 4 m/s^2) loses only the shaped acceleration feed-forward:
    |delta tau_c| <= m * 4 m/s^2 (plus rounding), and y_ref does not jump at all."""
    plant = hover_plant(vehicle)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    fly(fc, plant, 0.5, {0: lambda fc, x: fc.command_velocity(vx_m_per_s=-5.0, vz_m_per_s=0.0, state=x)}, Log())
    reference = copy.deepcopy(fc)
    fc.set_mode(ControlMode.POSITION, plant.x)
    a = reference.update(plant.x, DT)
    b = fc.update(plant.x, DT)
    assert np.max(np.abs(a.y_ref - b.y_ref)) <= 1e-12
    assert np.max(np.abs(a.tau_c - b.tau_c)) <= vehicle.mass_kg * 4.0 + 1e-9


def _scripted_run(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> list[ControlOutput]:
    plant = hover_plant(vehicle)
    fc = FlightController(vehicle, fcs_settings)
    fc.reset(plant.x, 0.0)
    log = Log()
    events = acm1_events([])
    events[1500] = lambda fc, x: fc.command_velocity(vx_m_per_s=3.0, vz_m_per_s=-0.1, state=x)
    events[2200] = lambda fc, x: fc.set_mode(ControlMode.POSITION, x)
    events[2300] = lambda fc, x: fc.command_position(x_m=0.0, x_rate_m_per_s=9.0, state=x)
    fly(fc, plant, 30.0, events, log)
    return log.out


def test_determinism_bitwise(vehicle: VehicleConfig, fcs_settings: FcsConfig) -> None:
    first = _scripted_run(vehicle, fcs_settings)
    second = _scripted_run(vehicle, fcs_settings)
    assert len(first) == len(second) == 3000
    for a, b in zip(first, second):
        for name in ("tau_c", "y_ref", "y_ref_dot"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes()
        for name in ("x_ref_m", "h_ref_m", "vx_ref_m_per_s", "vz_ref_m_per_s", "theta_ref_rad", "q_ref_rad_per_s"):
            assert np.float64(getattr(a, name)).tobytes() == np.float64(getattr(b, name)).tobytes()
        assert a.mode == b.mode
