"""Actuator failure detection: model agreement with the plant's 1 ms actuators, no false alarms on saturated
manoeuvres, OFF / STUCK / SLOW declared within 0.3 s, probing recovery, ground declarations latched."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcs.config import VehicleConfig, load_vehicle
from fcs.detection import (
    ActuatorStatus,
    DetectionEvent,
    DetectionSettings,
    FailureDetector,
    OnboardActuatorModel,
)
from sitl import failures as plant_failures
from sitl.actuators import ActuatorBank

DT_S = 0.01
PAPER = "configs/vehicles/paper.toml"
SIX_FAN = "configs/vehicles/six_fan.toml"


class Bench:
    """The plant's own 1 ms actuators (sitl.actuators) with its failure rules, driven at 10 ms like the FCS."""

    def __init__(self, vehicle: VehicleConfig, u0: np.ndarray, delay_steps: int = 0) -> None:
        self.v = vehicle
        self.bank = ActuatorBank(vehicle.omega_n_rad_per_s, vehicle.zeta, vehicle.u_min, vehicle.u_max,
                                 vehicle.rate_limit, 0.001, position=u0)
        self.table = plant_failures.FailureTable.healthy(vehicle.n_thrusters)
        self.history = [u0.copy()] * delay_steps  # commands in flight (real-time timing slack)

    def inject(self, unit: str, kind: str, instance: int, factor: float = 0.0) -> None:
        pos, vel = self.bank.position, self.bank.velocity
        # the physical values are the readings: no WRONG tilt is injected here (the one failure they differ under)
        self.table, pos, vel, idx = plant_failures.inject(self.table, unit, kind, instance, factor, pos, vel, pos)
        for j in range(pos.size):
            self.bank.set_state(j, pos[j], vel[j])

    def step(self, command: np.ndarray) -> np.ndarray:
        self.history.append(command.copy())
        applied = self.history.pop(0)
        self.bank.advance(applied, 10, self.table.rate_scale(), self.table.hold_mask())  # 10 steps of 1 ms
        return self.bank.position


def ramp_towards(prev: np.ndarray, target: np.ndarray, v: VehicleConfig) -> np.ndarray:
    step = v.rate_limit * DT_S
    return np.clip(prev + np.clip(target - prev, -step, step), v.u_min, v.u_max)


def apply_locks(wanted: np.ndarray, prev: np.ndarray, locks: list[float | None], v: VehicleConfig) -> np.ndarray:
    """What the allocator does with the locks: a locked actuator's command ramps to its lock value."""
    target = wanted.copy()
    for j, lock in enumerate(locks):
        if lock is not None:
            target[j] = lock
    return ramp_towards(prev, target, v)


def fly(detector: FailureDetector, bench: Bench, targets: np.ndarray, t0_s: float = 0.0,
        events_at: dict[int, tuple] | None = None, armed: bool = True) -> tuple[list[DetectionEvent], np.ndarray]:
    """Run the detector in the loop: observe readings, apply its locks, send, advance."""
    events: list[DetectionEvent] = []
    measured = bench.bank.position
    command = measured.copy()
    commands = []
    for k, target in enumerate(targets):
        t_s = t0_s + k * DT_S
        if events_at and k in events_at:
            bench.inject(*events_at[k])
        events += detector.observe(measured, t_s, armed)
        command = apply_locks(target, command, detector.locks(t_s), bench.v)
        detector.advance(command)
        commands.append(command)
        measured = bench.step(command)
    return events, np.array(commands)


def saturating_manoeuvre(v: VehicleConfig, n_steps: int, seed: int) -> np.ndarray:
    """Rate-limited commands that bang between the position limits (and random targets): saturated flight."""
    rng = np.random.default_rng(seed)
    out = np.empty((n_steps, 2 * v.n_thrusters))
    prev = v.hover_trim()
    target = v.u_max.copy()
    for k in range(n_steps):
        if k % 1500 < 1000:  # bang-bang: reverse at each limit
            at_max = prev >= v.u_max - 1e-9
            at_min = prev <= v.u_min + 1e-9
            target = np.where(at_max, v.u_min, np.where(at_min, v.u_max, target))
        elif k % int(rng.integers(3, 30)) == 0:
            target = rng.uniform(v.u_min, v.u_max)
        prev = ramp_towards(prev, target, v)
        out[k] = prev
    return out


@pytest.fixture(scope="module", params=[PAPER, SIX_FAN], ids=["paper", "six_fan"])
def vehicle(request: pytest.FixtureRequest) -> VehicleConfig:
    return load_vehicle(request.param)


def test_model_matches_plant_actuators_within_small_fraction_of_thresholds(vehicle: VehicleConfig) -> None:
    """Numbers behind the thresholds: the 10 ms model vs the plant's 1 ms actuators on saturated manoeuvres."""
    cmds = saturating_manoeuvre(vehicle, 3000, seed=3)
    settings = DetectionSettings()
    n = vehicle.n_thrusters
    thrust_range = vehicle.u_max[:n] - vehicle.u_min[:n]
    for delay, fraction in ((0, 0.05), (1, 0.3)):
        bench = Bench(vehicle, cmds[0], delay_steps=delay)
        model = OnboardActuatorModel(vehicle, DT_S)
        model.seed(cmds[0])
        worst = np.zeros(2 * n)
        for c in cmds:
            model.step(c)
            worst = np.maximum(worst, np.abs(bench.step(c) - model.position))
        # lockstep: < 5 % of the STUCK threshold; one period of timing slack (real time): < 30 %
        assert np.all(worst[:n] < fraction * settings.stuck_residual_thrust_frac * thrust_range)
        assert np.all(worst[n:] < fraction * settings.stuck_residual_tilt_rad)


@pytest.mark.parametrize("delay", [0, 1])
def test_no_false_alarm_on_saturated_manoeuvres(vehicle: VehicleConfig, delay: int) -> None:
    cmds = saturating_manoeuvre(vehicle, 3000, seed=11 + delay)  # 30 s, limits and rate limits hit throughout
    bench = Bench(vehicle, cmds[0], delay_steps=delay)
    detector = FailureDetector(vehicle, DT_S)
    events, sent = fly(detector, bench, cmds)
    assert events == []
    assert detector.failed_indices() == []
    # the manoeuvre really was saturated: every actuator reached both position limits
    assert np.all(sent.max(axis=0) >= vehicle.u_max - 1e-9) and np.all(sent.min(axis=0) <= vehicle.u_min + 1e-9)


def hover(v: VehicleConfig, n_steps: int) -> np.ndarray:
    return np.tile(v.hover_trim(), (n_steps, 1))


def at_hover(path: str) -> tuple[VehicleConfig, Bench, FailureDetector]:
    """The vehicle of ``path``, its actuators resting at the hover trim and a fresh detector for them."""
    v = load_vehicle(path)
    return v, Bench(v, v.hover_trim()), FailureDetector(v, DT_S)


def test_fan_off_declared_within_300ms_and_reconfigured() -> None:
    v = load_vehicle(SIX_FAN)
    for fan in range(1, v.n_thrusters + 1):
        bench = Bench(v, v.hover_trim())
        detector = FailureDetector(v, DT_S)
        tilt_before = bench.bank.position[v.n_thrusters + fan - 1]
        events, sent = fly(detector, bench, hover(v, 100), events_at={50: ("thrust", "off", fan)})
        assert len(events) == 1
        e = events[0]
        assert (e.index, e.status, e.declared, e.source) == (fan - 1, ActuatorStatus.OFF, True, "detection")
        assert e.t_s - 0.50 <= 0.3
        locks = detector.locks(e.t_s)
        assert locks[fan - 1] == 0.0
        assert locks[v.n_thrusters + fan - 1] == pytest.approx(tilt_before, abs=1e-6)
        assert sent[-1][fan - 1] == 0.0  # the command ramped to the lock
        assert sum(lock is not None for lock in locks) == 2


def test_stuck_tilt_invisible_while_held_then_declared_within_300ms_of_the_manoeuvre() -> None:
    v = load_vehicle(PAPER)
    n = v.n_thrusters
    trim = v.hover_trim()
    bench = Bench(v, trim)
    detector = FailureDetector(v, DT_S)
    targets = hover(v, 300)
    targets[150:, n] = math.radians(60.0)  # at 1.5 s the canard tilt command moves away (at the rate limit)
    events, _ = fly(detector, bench, targets, events_at={20: ("tilt", "stuck", 1)})
    assert len(events) == 1
    e = events[0]
    assert (e.index, e.status, e.source) == (n, ActuatorStatus.STUCK, "detection")
    assert 1.5 < e.t_s <= 1.5 + 0.3
    assert detector.locks(e.t_s)[n] == pytest.approx(math.pi / 2, abs=1e-6)


def test_stuck_thrust_declared_and_lock_follows_measurement() -> None:
    v, bench, detector = at_hover(SIX_FAN)
    targets = hover(v, 200)
    targets[60:, 2] = 3.0  # ramp up at 4 N/s
    events, _ = fly(detector, bench, targets, events_at={50: ("thrust", "stuck", 3)})
    assert [(e.index, e.status) for e in events] == [(2, ActuatorStatus.STUCK)]
    assert events[0].t_s - 0.60 <= 0.3
    assert detector.locks(2.0)[2] == pytest.approx(bench.bank.position[2], abs=1e-9)


def test_slow_flagged_without_lock_then_cleared() -> None:
    v, bench, detector = at_hover(PAPER)
    n = v.n_thrusters
    targets = hover(v, 800)
    targets[100:250, n + 1] = math.radians(20.0)
    targets[250:, n + 1] = math.radians(90.0)
    events, _ = fly(detector, bench, targets, events_at={50: ("tilt", "slow", 2, 0.3)})
    declared = [e for e in events if e.declared]
    assert [(e.index, e.status) for e in declared][:1] == [(n + 1, ActuatorStatus.SLOW)]
    assert declared[0].t_s - 1.0 <= 0.3
    assert all(lock is None for lock in detector.locks(declared[0].t_s))
    # held still long enough: the slow servo catches up and the flag clears
    assert not events[-1].declared and events[-1].status is ActuatorStatus.SLOW


def test_off_fan_recovery_seen_by_probe_only_when_it_really_recovers() -> None:
    v, bench, detector = at_hover(SIX_FAN)
    s = DetectionSettings()
    # fan 1 off at 0.5 s; still off through two probes; physically recovered at 5.0 s
    events, sent = fly(detector, bench, hover(v, 900), events_at={50: ("thrust", "off", 1), 500: ("thrust", "ok", 1)})
    declared = [e for e in events if e.declared]
    cleared = [e for e in events if not e.declared]
    assert len(declared) == 1 and len(cleared) == 1
    t_declared = declared[0].t_s
    # the probes while dead moved the command by the small probe value only, and changed nothing
    probe_n = s.probe_thrust_frac * (v.u_max[0] - v.u_min[0])
    assert sent[int(round((t_declared + 0.5) / DT_S)): 500, 0].max() == pytest.approx(probe_n, abs=1e-9)
    # cleared during the first probe after the physical recovery, and unlocked
    assert 5.0 < cleared[0].t_s <= 5.0 + s.probe_period_s + s.probe_duration_s
    assert detector.locks(cleared[0].t_s) == [None] * (2 * v.n_thrusters)


def test_stuck_recovery_by_probe() -> None:
    v, bench, detector = at_hover(PAPER)
    n = v.n_thrusters
    targets = hover(v, 700)
    targets[100:, n] = math.radians(70.0)
    events, _ = fly(detector, bench, targets, events_at={50: ("tilt", "stuck", 1), 300: ("tilt", "ok", 1)})
    assert [(e.index, e.declared) for e in events] == [(n, True), (n, False)]
    assert events[1].t_s > 3.0


def test_ground_declaration_latched_and_cleared_by_ground() -> None:
    v, bench, detector = at_hover(SIX_FAN)
    fly(detector, bench, hover(v, 10))
    e = detector.declare(4, ActuatorStatus.OFF, 0.1)
    assert (e.source, e.status) == ("ground", ActuatorStatus.OFF)
    events, _ = fly(detector, bench, hover(v, 600), t0_s=0.1)  # healthy fan: no probe, no auto clear
    assert events == [] and detector.status(4) is ActuatorStatus.OFF
    assert detector.locks(6.0)[4] == 0.0
    cleared = detector.clear(4, 6.1)
    assert cleared is not None and not cleared.declared
    assert detector.clear(4, 6.2) is None
    with pytest.raises(ValueError):
        detector.declare(12, ActuatorStatus.STUCK, 6.3)
    assert detector.failed_indices() == []


def test_disarmed_suspends_detection() -> None:
    v, bench, detector = at_hover(SIX_FAN)
    events, _ = fly(detector, bench, hover(v, 100), events_at={10: ("thrust", "off", 2)}, armed=False)
    assert events == []
