"""FlightControlApp in-process (no I/O): guards, timed setpoints, parameters, commands, allocator switches,
detection wiring. The plant is the project's own physics (sitl.plant), stepped in the same process."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fcs.app import (
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_INJECT_FAILURE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    CommandLong,
    FlightControlApp,
    PlantState,
)
from fcs.config import load_fcs, load_vehicle
from fcs.control import ControlMode
from fcs.faults import Fault, actuator_fault
from fcs.mavlink.commander import MAX_AWAITING_PLANT
from plumbing.dialect import ParamValue
from fcs.setpoints import ModeRequest, PitchSetpoint, PositionSetpoint, VelocitySetpoint
from fcs.step.guidance import PositionHold
from fcs.mavlink.telemetry import CommandAck, StatusText
from sitl.config import load_vehicle as load_plant_vehicle
from sitl.plant import Plant

PAPER = "configs/vehicles/paper.toml"
SIX_FAN = "configs/vehicles/six_fan.toml"
DT = 0.01


class Loop:
    """App + plant in one process, lockstep by hand."""

    def __init__(self, vehicle_path: str = PAPER, method: str | None = None, armed: bool = True) -> None:
        self.vehicle = load_vehicle(vehicle_path)
        self.config = load_fcs("configs/fcs.toml")
        self.app = FlightControlApp(self.vehicle, self.config, method=method, armed=armed)
        self.plant = Plant(load_plant_vehicle(vehicle_path))
        self.k = 0
        self.commands: list[np.ndarray] = []
        self.texts: list[str] = []

    def state(self) -> PlantState:
        return PlantState(self.k * 10_000, self.plant.state.copy(), self.plant.actuator_position.copy())

    def step(self, state: PlantState | None = None) -> np.ndarray:
        out = self.app.step(state if state is not None else self.state(), self.k * DT)
        assert out is not None
        self.plant.step(np.array(out.command_u), DT)
        self.commands.append(np.array(out.command_u))
        self.texts += [m.text for m in self.app.drain_ground_messages() if isinstance(m, StatusText)]
        self.k += 1
        return np.array(out.command_u)

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / DT))):
            self.step()

    def max_rate_ratio(self) -> float:
        c = np.array(self.commands)
        return float(np.max(np.abs(np.diff(c, axis=0)) / (self.vehicle.rate_limit * DT)))


def cmd(command: int, *params: float) -> CommandLong:
    p = (list(params) + [0.0] * 7)[:7]
    return CommandLong(command, tuple(p), 255, 190)  # type: ignore[arg-type]


def acks(messages: list) -> list[int]:
    return [m.result for m in messages if isinstance(m, CommandAck)]


def texts(messages: list) -> str:
    return "\n".join(m.text for m in messages if isinstance(m, StatusText))


def test_nan_state_holds_last_command_and_raises_flag() -> None:
    loop = Loop()
    loop.run(0.5)
    before = loop.commands[-1]
    bad = loop.state()
    bad = dataclasses.replace(bad, x=np.array([np.nan, 0, 0, 0, 0, -1000.0]))
    held = loop.step(bad)
    assert np.array_equal(held, before)
    assert loop.app.faults.is_set(Fault.NONFINITE_GUARDED)
    assert any("NONFINITE_GUARDED" in t for t in loop.texts)
    loop.step()
    assert not loop.app.faults.is_set(Fault.NONFINITE_GUARDED)


class NanController:
    """Wraps the real controller; its tau_c turns NaN on demand."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.poison = False

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def update(self, state, dt_s, *, hold_integrators=False):
        out = self.inner.update(state, dt_s, hold_integrators=hold_integrators)
        if self.poison:
            tau = np.array([0.0, np.nan, 0.0])
            tau.flags.writeable = False
            out = dataclasses.replace(out, tau_c=tau)
        return out


class SpyAllocator:
    def __init__(self, inner) -> None:
        self.inner = inner
        self.seen: list[np.ndarray] = []

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def allocate(self, tau_c):
        self.seen.append(np.array(tau_c, dtype=float))
        return self.inner.allocate(tau_c)


def test_nan_tau_never_reaches_allocator() -> None:
    loop = Loop()
    loop.run(0.2)
    nan_ctl = NanController(loop.app.controller)
    spy = SpyAllocator(loop.app.allocator)
    loop.app.control.controller = nan_ctl  # type: ignore[assignment]
    loop.app.control.allocator = spy  # type: ignore[assignment]
    loop.step()
    calls_before = len(spy.seen)
    before = loop.commands[-1]
    nan_ctl.poison = True
    for _ in range(5):
        assert np.array_equal(loop.step(), before)
    assert len(spy.seen) == calls_before
    assert all(np.all(np.isfinite(t)) for t in spy.seen)
    assert loop.app.faults.is_set(Fault.NONFINITE_GUARDED)
    nan_ctl.poison = False
    loop.step()
    assert len(spy.seen) == calls_before + 1 and not loop.app.faults.is_set(Fault.NONFINITE_GUARDED)


def test_stale_state_after_three_periods_holds_command() -> None:
    loop = Loop()
    loop.run(0.2)
    last = loop.commands[-1]
    for i in range(3):
        out = loop.app.step(None, (loop.k + i) * DT)
        assert out is not None and np.array_equal(out.command_u, last) and not out.fresh
        assert loop.app.faults.is_set(Fault.STATE_STALE) == (i == 2)
    loop.k += 3
    loop.step()
    assert not loop.app.faults.is_set(Fault.STATE_STALE)


def test_no_command_before_first_state() -> None:
    app = FlightControlApp(load_vehicle(PAPER), load_fcs("configs/fcs.toml"), armed=True)
    assert app.step(None, 0.0) is None


def test_hover_holds_and_timed_climb_applied_at_effect_time() -> None:
    loop = Loop()
    assert loop.app.submit(2.0, PositionSetpoint(h_m=1002.0, h_rate_m_per_s=1.0)) == []
    assert loop.app.params.value("SP_QUEUED") == 1
    loop.run(1.99)
    assert abs(-loop.plant.state[5] - 1000.0) < 1e-6
    assert loop.app.params.value("SP_QUEUED") == 1
    loop.run(8.0)
    assert loop.app.params.value("SP_QUEUED") == 0
    assert abs(-loop.plant.state[5] - 1002.0) < 0.2
    assert loop.max_rate_ratio() <= 1.0 + 1e-6


def test_rejected_setpoint_flags_and_changes_nothing() -> None:
    loop = Loop()
    loop.run(0.1)
    # beyond altitude_max_m: with a state known, rejected on receipt (and never queued)
    out = loop.app.submit(0.0, PositionSetpoint(h_m=1.0e6))
    assert len(loop.app.queue) == 0
    assert any(isinstance(m, StatusText) and "rejected on receipt" in m.text for m in out)
    loop.step()
    assert loop.app.faults.is_set(Fault.SETPOINT_REJECTED)
    assert loop.app.last_control.h_ref_m == pytest.approx(1000.0, abs=1e-9)
    loop.run(1.1)
    assert not loop.app.faults.is_set(Fault.SETPOINT_REJECTED)  # latched 1 s, then cleared
    out = loop.app.submit(math.nan, PitchSetpoint(0.01))
    assert any(isinstance(m, StatusText) for m in out) and len(loop.app.queue) == 0


def test_out_of_range_setpoint_queued_before_any_state_is_rejected_when_due() -> None:
    loop = Loop()
    loop.app.submit(0.0, PositionSetpoint(h_m=1.0e6))  # no state yet: judged when it applies
    assert len(loop.app.queue) == 1
    loop.step()
    assert loop.app.faults.is_set(Fault.SETPOINT_REJECTED)
    assert any("SETPOINT_REJECTED" in t for t in loop.texts)
    assert loop.app.last_control.h_ref_m == pytest.approx(1000.0, abs=1e-9)


def test_limited_pitch_rate_raises_command_limited() -> None:
    loop = Loop()
    loop.app.submit(0.0, PitchSetpoint(theta_rad=0.05, rate_rad_per_s=0.01))  # above Table 2's 0.4 deg/s
    loop.step()
    assert loop.app.faults.is_set(Fault.COMMAND_LIMITED)


def test_allocator_switch_in_flight_respects_rate_limits() -> None:
    loop = Loop(method="ca1")
    loop.app.submit(0.0, VelocitySetpoint(vx_m_per_s=4.0, vz_m_per_s=0.0))
    loop.app.submit(0.5, PitchSetpoint(theta_rad=math.radians(5.0)))
    methods = []
    for code in (2, 3, 0, 1):
        loop.run(1.5)
        answer = loop.app.param_set("CA_METHOD", float(code))
        assert isinstance(answer[-1], ParamValue) and answer[-1].value == code
        methods.append(loop.app.method)
    loop.run(1.5)
    assert methods == ["ca2", "ca3", "pinv", "ca1"]
    assert loop.max_rate_ratio() <= 1.0 + 1e-6
    c = np.array(loop.commands)
    assert np.all(c >= loop.vehicle.u_min - 1e-9) and np.all(c <= loop.vehicle.u_max + 1e-9)


@pytest.mark.parametrize("method", ["ca1", "ca2", "ca3"])
def test_priority_switch_in_flight_is_bumpless(method: str) -> None:
    """CA_PRIORITY 0 -> 1 -> 0 during a thrust-saturating climb: the rate limits hold across both switches, the
    commanded moment moves by no more than the rate-limited actuators allow in one step, strict answers carry the
    iterations per level (summing to the total, within i_max) and meet the moment; weighted ones carry none."""
    loop = Loop(method=method)
    loop.app.submit(0.0, PositionSetpoint(h_m=1050.0, h_rate_m_per_s=4.0))
    loop.app.submit(0.0, PitchSetpoint(theta_rad=math.radians(5.0)))
    loop.run(1.0)
    assert loop.app.last_allocation.position_bound[:2].tolist() == [1, 1]  # both thrusts at their limit
    levels = {}
    for code in (1, 0):
        assert loop.app.param_set("CA_PRIORITY", float(code))[-1].value == code
        assert loop.app.config.allocation.priority == ("strict" if code else "weighted")
        results = []
        for _ in range(50):
            loop.step()
            results.append(loop.app.last_allocation)
        levels[code] = [r.level_iterations for r in results]
        if code:
            assert all(len(li) == 3 and sum(li) == r.iterations <= 10 for li, r in zip(levels[code], results))
            assert max(abs(r.tau_c[2] - r.tau_achieved[2]) for r in results[10:]) <= 1e-6
    assert all(li == () for li in levels[0])
    assert loop.max_rate_ratio() <= 1.0 + 1e-6


def test_rebuild_params_keep_locks_and_limits() -> None:
    loop = Loop(SIX_FAN)
    loop.run(0.3)
    loop.plant.inject("thrust", "off", 3)
    loop.run(0.3)
    assert loop.app.faults.is_set(actuator_fault(2))
    for name, value in (("CA_GAMMA", 1.0e5), ("CA_WV_M", 20.0), ("CA_CF_GAIN", 0.9), ("CA_IMAX", 5)):
        assert loop.app.param_set(name, value)[-1].value == pytest.approx(value)
        loop.run(0.2)
    assert loop.app.allocator.locks[2] == 0.0
    assert loop.app.config.allocation.gamma == 1.0e5 and loop.app.config.allocation.i_max == 5
    assert loop.max_rate_ratio() <= 1.0 + 1e-6


def test_param_set_rejections_answer_unchanged_value() -> None:
    loop = Loop()
    for name, value in (("CA_METHOD", 999.0), ("CA_GAMMA", math.inf), ("SP_QUEUED", 2.0), ("NDI_K_Q", -1.0),
                        ("LIM_ALT_MAX_M", 99999.0)):
        before = loop.app.params.value(name)
        out = loop.app.param_set(name, value)
        assert isinstance(out[0], StatusText) and name in out[0].text
        assert isinstance(out[1], ParamValue) and out[1].value == before
    out = loop.app.param_set("NO_SUCH", 1.0)
    assert len(out) == 1 and isinstance(out[0], StatusText)
    assert loop.app.param_set("OUT_K_HP", 2.0)[0].value == 2.0
    assert loop.app.controller.gains()["OUT_K_HP"] == 2.0
    names = [p.name for p in loop.app.param_list()]
    assert len(names) == 25 and names[0] == "CA_METHOD" and {"FS_GCS_TIMEOUT_S", "CA_PRIORITY"} <= set(names)
    assert loop.app.param_read(None, 1)[0].name == "CA_IMAX"
    assert isinstance(loop.app.param_read("NOPE", -1)[0], StatusText)
    # the published limits are the ones judged: config's altitude range, pitch 10 deg
    assert loop.app.params.value("LIM_ALT_MAX_M") == loop.config.pilot_limits.altitude_max_m == 3000.0
    assert loop.app.params.value("LIM_PITCH_DEG") == pytest.approx(10.0, abs=1e-12)


def test_iteration_limit_flagged_and_answer_used() -> None:
    loop = Loop(method="ca2")
    loop.app.param_set("CA_IMAX", 1)
    loop.app.submit(0.0, VelocitySetpoint(vx_m_per_s=-5.0, vz_m_per_s=0.0))
    loop.app.submit(0.0, PitchSetpoint(theta_rad=math.radians(8.0), rate_rad_per_s=math.radians(0.4)))
    seen = False
    for _ in range(300):
        loop.step()
        seen |= loop.app.faults.is_set(Fault.CA_ITER_LIMIT)
    assert seen
    assert loop.max_rate_ratio() <= 1.0 + 1e-6


def test_disarmed_commands_zero_thrust_and_arm_by_command() -> None:
    loop = Loop(armed=False)
    out = loop.app.step(loop.state(), 0.0)
    assert out is not None and not out.armed and np.all(out.command_u[:2] == 0.0)
    assert not loop.app.armed_once
    # a pre-arm check: no plant heard on the simulation link yet (e.g. a plant with another key): refused for now
    refused = loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 1.0), plant_reachable=False)
    assert acks(refused) == [1] and not loop.app.armed and not loop.app.armed_once
    assert any(isinstance(m, StatusText) and "no plant heard" in m.text for m in refused)
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 1.0), plant_reachable=True)) == [0]
    assert loop.app.armed and loop.app.armed_once
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 3.0), plant_reachable=True)) == [2]
    loop.k = 1
    # Before the first arm no command reaches the plant (the answer is gated): the allocator starts from the
    # measured positions (the plant's hover trim), not from the 0 N never sent.
    measured = loop.plant.actuator_position.copy()
    loop.step()
    rate_step = loop.vehicle.rate_limit * DT
    assert np.all(np.abs(loop.commands[-1] - measured) <= rate_step + 1e-12)
    assert np.all(loop.commands[-1][:2] > 4.0)
    # In flight a plain disarm is refused; a forced one (param2 = 21196) ramps the thrusts to 0 N, then disarms;
    # re-arming ramps up from 0 N at the rate limit.
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 0.0), plant_reachable=True)) == [2]
    assert loop.app.armed
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0), plant_reachable=True)) == [0]
    while loop.app.armed:
        loop.step()
    assert np.all(loop.commands[-1][:2] == 0.0) and loop.max_rate_ratio() <= 1.0 + 1e-9
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 1.0), plant_reachable=True)) == [0]
    loop.step()
    assert np.all(loop.commands[-1][:2] <= rate_step[:2] + 1e-12)


def test_a_disarm_drops_the_flights_queue_so_a_re_arm_flies_nothing_of_it() -> None:
    """GDN-5: a timeline uploaded for a flight (here a climb at 30 s and a mode at 40 s) is dropped when a forced
    disarm ends that flight; the next arm starts from the state with nothing of it queued. A timeline uploaded
    while disarmed, before the first arm, is kept (GDN-1)."""
    loop = Loop(armed=False)
    assert loop.app.submit(30.0, PositionSetpoint(h_m=1010.0, h_rate_m_per_s=1.0)) == []
    assert loop.app.submit(40.0, ModeRequest(ControlMode.VELOCITY)) == []
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 1.0), plant_reachable=True)) == [0]
    loop.run(0.5)
    assert len(loop.app.queue) == 2  # kept through the arm: the flight's timeline
    hold = loop.app.queue.push(100.0, PositionHold("test"), own=True)  # the failsafe's own item: it stays
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0), plant_reachable=True)) == [0]
    while loop.app.armed:
        loop.step()
    assert loop.app.queue.pop_due(math.inf) == [hold]
    assert "disarmed: thrust 0; the flight's 2 queued setpoint(s)/mode(s)/failure(s) dropped" in loop.texts
    assert acks(loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 1.0), plant_reachable=True)) == [0]
    loop.run(0.2)
    assert not any(text.startswith("at arm:") for text in loop.texts), loop.texts
    loop.app.command(cmd(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0), plant_reachable=True)
    while loop.app.armed:
        loop.step()
    assert loop.texts[-1] == "disarmed: thrust 0"  # nothing queued: nothing said dropped


def test_forwarded_injections_are_answered_from_the_plant_and_bounded() -> None:
    loop = Loop(SIX_FAN)
    loop.run(0.1)
    app = loop.app
    for _ in range(MAX_AWAITING_PLANT):
        assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 4, 1, 5.0, 2.0), plant_reachable=True)) == [5]
    full = app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 4, 1, 5.0, 2.0), plant_reachable=True)
    assert acks(full) == [1] and "8 injections still wait for the plant's answer" in texts(full)
    assert len(app.drain_plant_commands()) == MAX_AWAITING_PLANT  # the refused one was not forwarded
    refused = app.plant_verdict(MAV_CMD_INJECT_FAILURE, 2, "factor must be finite (got inf)")
    assert acks(refused) == [2]
    assert "INJECT_FAILURE refused by the plant (result 2): factor must be finite (got inf)" in texts(refused)
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 4, 1, 5.0, 2.0), plant_reachable=True)) == [5]


@pytest.mark.parametrize("params,result,reason", [
    ((7, 1, 1), 3, "unit 7 type 1 unsupported"),
    ((101, 3, 1), 3, "unit 101 type 3 unsupported"),
    ((101, 4, 9), 2, "instance must be 0..2 (got 9)"),
    ((102, 2, 1, 0.0, 0.0, 2.0), 2, "param6 must be 0 or 1 (got 2)"),
    ((101, 4, 1, 0.5, 0.0, 1.0), 3, "type 4 cannot be declared in the FCS"),
    ((4, 1, 0), 3, "GPS type 1 unsupported (the FCS flies on the plant's true state, without sensors)"),
])
def test_every_refused_injection_says_refused_and_why(params: tuple[float, ...], result: int, reason: str) -> None:
    """The ground station relays the STATUSTEXT that says "refused" with a refused command's answer
    (ground/link.py require_accepted): each of the FCS's own refusals of an injection says it, with the reason."""
    loop = Loop()
    loop.run(0.1)
    answer = loop.app.command(cmd(MAV_CMD_INJECT_FAILURE, *params), plant_reachable=True)
    assert acks(answer) == [result]
    assert texts(answer) == f"INJECT_FAILURE refused: {reason}"
    assert loop.app.drain_plant_commands() == []  # nothing forwarded


@pytest.mark.parametrize("t_s", [math.inf, -math.inf])
def test_a_non_finite_failure_time_is_refused(t_s: float) -> None:
    loop = Loop(SIX_FAN)
    loop.run(0.1)
    app = loop.app
    queued = len(app.control.queue)
    for fcs_only in (0, 1):  # forwarded to the plant, or declared in the FCS: +inf used to mean "at once"
        refused = app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 1, 2, 0, t_s, fcs_only), plant_reachable=True)
        assert acks(refused) == [2] and f"non-finite time (param5 = {t_s:g})" in texts(refused)
    assert app.drain_plant_commands() == [] and len(app.control.queue) == queued
    loop.step()
    assert not app.faults.is_set(actuator_fault(1))


def test_commands_acked() -> None:
    loop = Loop(SIX_FAN)
    loop.run(0.1)
    app = loop.app
    assert acks(app.command(cmd(MAV_CMD_DO_SET_MODE, 1.0, 1.0), plant_reachable=True)) == [0]
    loop.step()
    assert app.mode is ControlMode.VELOCITY
    assert acks(app.command(cmd(MAV_CMD_DO_SET_MODE, 1.0, 5.0), plant_reachable=True)) == [2]
    # INJECT_FAILURE: forwarded unchanged, only when the plant is known
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 1, 2), plant_reachable=False)) == [1]
    assert app.drain_plant_commands() == []
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 1, 2, 0, 3.5), plant_reachable=True)) == [5]  # IN_PROGRESS
    forwarded = app.drain_plant_commands()
    assert len(forwarded) == 1 and forwarded[0].params[:5] == (101.0, 1.0, 2.0, 0.0, 3.5)
    assert acks(app.plant_verdict(MAV_CMD_INJECT_FAILURE, 0)) == [0]  # the plant's verdict is the final answer
    assert app.plant_verdict(MAV_CMD_INJECT_FAILURE, 0) == []  # one nobody awaits is dropped
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 103, 1, 1), plant_reachable=True)) == [3]
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 3, 1), plant_reachable=True)) == [3]
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 1, 7), plant_reachable=True)) == [2]
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 4, 1, 0.5, 0, 1), plant_reachable=True)) == [3]
    # FCS-only declaration and clearing (param6 = 1): never forwarded
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 1, 5, 0, 0, 1), plant_reachable=True)) == [0]
    loop.step()
    assert app.faults.is_set(actuator_fault(4)) and app.allocator.locks[4] == 0.0
    assert acks(app.command(cmd(MAV_CMD_INJECT_FAILURE, 101, 0, 5, 0, 0, 1), plant_reachable=True)) == [0]
    loop.step()
    assert not app.faults.is_set(actuator_fault(4)) and np.all(np.isnan(app.allocator.locks))
    assert app.drain_plant_commands() == []
    # SET_MESSAGE_INTERVAL
    assert acks(app.command(cmd(MAV_CMD_SET_MESSAGE_INTERVAL, 30, 100_000), plant_reachable=True)) == [0]
    assert app.rates.interval_s(30) == pytest.approx(0.1)
    assert acks(app.command(cmd(MAV_CMD_SET_MESSAGE_INTERVAL, 24, 100_000), plant_reachable=True)) == [3]
    assert acks(app.command(cmd(12345), plant_reachable=True)) == [3]


def test_fan_off_detected_and_hover_kept_on_six_fan() -> None:
    loop = Loop(SIX_FAN)
    loop.run(0.5)
    loop.plant.inject("thrust", "off", 4)
    t_fail = loop.k * DT
    declared_at = None
    for _ in range(300):
        loop.step()
        if declared_at is None and loop.app.faults.is_set(actuator_fault(3)):
            declared_at = loop.k * DT
    assert declared_at is not None and declared_at - t_fail <= 0.3
    assert abs(-loop.plant.state[5] - 1000.0) < 1.0 and abs(loop.plant.state[3]) < math.radians(2.0)
    assert loop.max_rate_ratio() <= 1.0 + 1e-6


def test_cli_config_error_is_one_line_naming_file_and_key(tmp_path, capsys) -> None:
    from fcs.cli import main

    bad = tmp_path / "fcs.toml"
    text = open("configs/fcs.toml").read().replace("i_max = 10", "i_max = -3")
    bad.write_text(text)
    assert main(["--config", str(bad), "--instance", "2321"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "i_max" in err[0]
    assert main(["--method", "ca9"]) == 2
    assert main(["--instance", "-1"]) == 2


def test_links_ground_watchdog_and_addressing() -> None:
    """FcsLinks in-process on loopback, with a fake monotonic clock: no GROUND_LINK_LOST before a ground HEARTBEAT
    was heard; after one, GROUND_LINK_LOST once FS_GCS_TIMEOUT_S (5 s) passes without another, cleared by the next
    (lockstep app: flag only); messages for another system are ignored and counted."""
    import socket

    from fcs.clock import FakeClock
    from fcs.mavlink.endpoint import MavSocket
    from fcs.mavlink.link import FcsLinks
    from plumbing.dialect import mavlink2

    def free_port() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(5.0)
    app = FlightControlApp(load_vehicle(PAPER), load_fcs("configs/fcs.toml"))
    sim = MavSocket(f"udpin:127.0.0.1:{free_port()}")
    gcs = MavSocket(f"udpout:127.0.0.1:{listener.getsockname()[1]}")
    wall = FakeClock(100.0)
    try:
        links = FcsLinks(app, sim, gcs, wall=wall.now_s)
        links.housekeeping()
        data, _ = listener.recvfrom(65535)  # the idle HEARTBEAT reached the ground port
        parser = mavlink2.MAVLink(None)
        assert parser.parse_buffer(data)[0].get_type() == "HEARTBEAT"
        assert not app.faults.is_set(Fault.GROUND_LINK_LOST)
        wall.advance(60.0)
        links.housekeeping()
        assert not app.faults.is_set(Fault.GROUND_LINK_LOST)  # never heard: nothing to lose
        ground = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        heartbeat = ground.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        links.dispatch_ground(heartbeat)
        wall.advance(4.9)
        links.housekeeping()
        assert not app.faults.is_set(Fault.GROUND_LINK_LOST)
        wall.advance(0.2)
        links.housekeeping()
        assert app.faults.is_set(Fault.GROUND_LINK_LOST) and not app.faults.is_set(Fault.FAILSAFE_HOLD)
        links.dispatch_ground(heartbeat)
        assert not app.faults.is_set(Fault.GROUND_LINK_LOST)
        links.dispatch_ground(ground.param_set_encode(7, 1, b"CA_METHOD", 3.0, mavlink2.MAV_PARAM_TYPE_REAL32))
        assert links.counters.ignored_not_for_us == 1 and app.method == "ca2"
        links.dispatch_ground(ground.param_set_encode(1, 1, b"CA_METHOD", 3.0, mavlink2.MAV_PARAM_TYPE_REAL32))
        assert app.method == "ca3"
    finally:
        sim.close()
        gcs.close()
        listener.close()


def test_setpoint_before_arming_in_real_time_is_judged_not_crashing() -> None:
    """Real time steps disarmed before arming: a setpoint then is queued (or refused), never a RuntimeError."""
    loop = Loop(armed=False)
    loop.run(0.2)  # disarmed steps: a valid state is known, the controller has not started
    state = loop.plant.state.copy()
    h_m = float(-state[5])
    assert loop.app.submit(1.0, PositionSetpoint(x_m=0.0, h_m=h_m + 10.0, x_rate_m_per_s=None,
                                                 h_rate_m_per_s=2.0)) == []
    assert loop.app.params.read("SP_QUEUED").value == 1.0
    refused = loop.app.submit(1.0, PositionSetpoint(x_m=0.0, h_m=99999.0))
    assert any("rejected on receipt" in m.text for m in refused if isinstance(m, StatusText))
    assert loop.app.params.read("SP_QUEUED").value == 1.0


def test_the_apps_views_of_the_step_are_read_only_and_follow_it() -> None:
    loop = Loop(armed=False)
    app = loop.app
    assert (app.armed, app.disarming, app.method, app.last_command) == (False, False, "ca2", None)
    assert type(app).detector.__doc__ == type(app.control).detector.__doc__ == "The actuator failure detector."
    with pytest.raises(AttributeError):
        app.armed = True  # type: ignore[misc]
    loop.app.control.set_armed(True)
    loop.run(0.05)
    assert app.armed and app.last_command is not None and app.last_command.shape == (4,)
    np.testing.assert_array_equal(app.last_command, loop.commands[-1])
    assert app.last_command is not app.control.last_command  # each read is its own copy
    stand_in = object()
    app.control.allocator = stand_in  # type: ignore[assignment]  # the step's swappable stages take a stand-in ...
    assert app.allocator is stand_in is app.control._allocation.allocator  # ... and the app reads it
    app.control.controller = stand_in  # type: ignore[assignment]
    assert app.controller is stand_in is app.control._guidance.controller


def test_a_late_tick_is_a_deadline_overrun_only_while_its_command_flies_the_vehicle() -> None:
    """The real-time scheduler on a fake clock: a tick that ends after its deadline raises DEADLINE_OVERRUN only
    while armed; disarmed (idle, no command due: the flag showed on an idle FCS whose ticks the OS ran late) it
    is counted in the loop statistics but raises nothing."""
    from fcs.clock import FakeClock
    from fcs.scheduler import RealTimeScheduler

    loop = Loop(armed=False)
    clock = FakeClock(0.0)
    sched = RealTimeScheduler(clock, period_s=DT)
    sched.start()

    def tick(compute_s: float) -> None:
        t = sched.wait_next_tick()
        loop.app.step(loop.state(), t.index * DT)
        clock.advance(compute_s)
        loop.app.report_overrun(t.index * DT, sched.finish_tick(t))

    tick(0.001)
    tick(0.012)  # ends 2 ms after its deadline
    assert sched.stats.overruns == 1 and not loop.app.faults.is_set(Fault.DEADLINE_OVERRUN)
    loop.app.arm(True)
    tick(0.001)
    tick(0.012)
    assert sched.stats.overruns == 2 and loop.app.faults.is_set(Fault.DEADLINE_OVERRUN)
    for _ in range(101):
        tick(0.001)
    assert not loop.app.faults.is_set(Fault.DEADLINE_OVERRUN)  # cleared after 1 s without one
