"""Failsafes (fcs.failsafe): forced disarm only, its ramp at the rate limits, and the ground-link watchdog with
its real-time position hold, on a fake monotonic clock (the times are passed in; nothing sleeps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fcs.app import MAV_CMD_COMPONENT_ARM_DISARM, FlightControlApp
from fcs.control import ControlMode
from fcs.failsafe import FORCE_DISARM_MAGIC, GroundLinkWatchdog, LinkChange
from fcs.faults import Fault
from fcs.setpoints import PositionSetpoint
from tests.fcs.test_app import DT, SIX_FAN, Loop, acks, cmd

DISARM = MAV_CMD_COMPONENT_ARM_DISARM


def test_watchdog_needs_a_heartbeat_then_times_out_once_and_comes_back() -> None:
    dog = GroundLinkWatchdog(5.0)
    assert dog.check(1e6) is None and not dog.lost and not dog.heard  # never heard: never lost
    assert dog.heartbeat(100.0) is None and dog.heard
    assert dog.check(105.0) is None                                   # exactly the timeout: not yet
    assert dog.check(105.01) is LinkChange.LOST and dog.lost
    assert dog.check(200.0) is None                                   # reported once
    assert dog.silence_s(200.0) == pytest.approx(100.0)
    assert dog.heartbeat(201.0) is LinkChange.BACK and not dog.lost
    dog.timeout_s = 0.5
    assert dog.check(201.6) is LinkChange.LOST
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            dog.timeout_s = bad
    assert dog.timeout_s == 0.5


@pytest.mark.parametrize("vehicle", ["configs/vehicles/paper.toml", SIX_FAN])
def test_disarm_refused_in_flight_and_forced_disarm_ramps_at_the_rate_limits(vehicle: str) -> None:
    loop = Loop(vehicle)
    loop.run(0.5)
    before = loop.commands[-1].copy()
    answer = loop.app.command(cmd(DISARM, 0.0), plant_reachable=True)
    assert acks(answer) == [2] and loop.app.armed  # MAV_RESULT_DENIED, nothing changed
    assert any("disarm refused: armed in flight" in getattr(m, "text", "") for m in answer)
    assert acks(loop.app.command(cmd(DISARM, 0.0, FORCE_DISARM_MAGIC), plant_reachable=True)) == [0]
    assert loop.app.disarming and loop.app.faults.is_set(Fault.DISARMING)
    n = loop.vehicle.n_thrusters
    rate_step = loop.vehicle.rate_limit[:n] * DT
    armed_bits = []
    start = len(loop.commands)
    while loop.app.armed:
        out = loop.app.step(loop.state(), loop.k * DT)
        assert out is not None
        armed_bits.append(out.armed)
        loop.plant.step(np.array(out.command_u), DT)
        loop.commands.append(np.array(out.command_u))
        loop.k += 1
        assert len(armed_bits) < 1000
    ramp = np.array(loop.commands[start:])
    # Each step lowers every thrust by exactly its rate x dt (or to 0), tilts never move, bit set until all 0.
    expected = np.maximum(before[:n] - rate_step * np.arange(1, ramp.shape[0] + 1)[:, None], 0.0)
    np.testing.assert_allclose(ramp[:, :n], expected, rtol=0, atol=1e-9 * ramp.shape[0])
    np.testing.assert_array_equal(ramp[:, n:], np.tile(before[n:], (ramp.shape[0], 1)))
    assert armed_bits[:-1] == [True] * (len(armed_bits) - 1) and armed_bits[-1] is False
    assert np.all(ramp[-1, :n] == 0.0) and np.any(ramp[-2, :n] > 0.0)
    assert ramp.shape[0] == math.ceil(float(np.max(before[:n] / rate_step)) - 1e-9)
    assert loop.max_rate_ratio() <= 1.0 + 1e-9
    assert not loop.app.faults.is_set(Fault.DISARMING) and not loop.app.disarming
    loop.step()                                   # disarmed: 0 N, bit clear
    assert np.all(loop.commands[-1][:n] == 0.0)
    assert acks(loop.app.command(cmd(DISARM, 0.0), plant_reachable=True)) == [0]  # disarmed: a no-op, accepted


def test_arming_during_the_ramp_resumes_control_without_a_jump() -> None:
    loop = Loop()
    loop.run(0.5)
    assert acks(loop.app.command(cmd(DISARM, 0.0, FORCE_DISARM_MAGIC), plant_reachable=True)) == [0]
    loop.run(0.2)                                 # 20 steps down at 0.04 N per step
    assert loop.app.disarming and loop.commands[-1][0] < loop.commands[-21][0] - 0.7
    assert acks(loop.app.command(cmd(DISARM, 1.0), plant_reachable=True)) == [0]
    assert not loop.app.disarming and loop.app.armed and not loop.app.faults.is_set(Fault.DISARMING)
    loop.run(3.0)
    assert loop.max_rate_ratio() <= 1.0 + 1e-6
    assert abs(-loop.plant.state[5] - 1000.0) < 1.0  # flying again (it sank while the thrust was low)


def _realtime_loop() -> Loop:
    loop = Loop()
    loop.app = FlightControlApp(loop.vehicle, loop.config, armed=True, realtime=True)
    return loop


def test_realtime_ground_link_loss_holds_position_until_a_new_setpoint() -> None:
    loop = _realtime_loop()
    app = loop.app
    wall = 1000.0                                 # the FCS's monotonic clock, faked
    app.ground_heartbeat(wall)
    # Climb to 1030 m at 4 m/s, then lose the link in the middle of it (the climb setpoint already applied).
    app.submit(0.0, PositionSetpoint(x_m=None, h_m=1030.0, x_rate_m_per_s=None, h_rate_m_per_s=4.0))
    loop.run(3.0)
    wall += 3.0
    app.watch_ground_link(wall)
    assert not app.faults.is_set(Fault.GROUND_LINK_LOST)
    wall += 2.5                                   # 5.5 s without a HEARTBEAT > FS_GCS_TIMEOUT_S = 5 s
    loop.run(2.5)
    app.watch_ground_link(wall)
    assert app.faults.is_set(Fault.GROUND_LINK_LOST) and app.faults.is_set(Fault.FAILSAFE_HOLD)
    h_at_hold = -loop.plant.state[5]
    loop.step()                                   # the hold applies at this step's state
    texts = " ".join(loop.texts)
    assert "FAULT SET GROUND_LINK_LOST" in texts and "FAULT SET FAILSAFE_HOLD" in texts
    assert 1005.0 < h_at_hold < 1025.0            # mid-climb
    loop.run(15.0)
    assert abs(-loop.plant.state[5] - h_at_hold) < 2.0   # held there, not at 1030 m
    assert app.mode is ControlMode.POSITION and loop.max_rate_ratio() <= 1.0 + 1e-6
    # The link comes back: the flag clears, the hold stays until the ground sends a setpoint.
    app.ground_heartbeat(wall + 20.0)
    assert not app.faults.is_set(Fault.GROUND_LINK_LOST) and app.faults.is_set(Fault.FAILSAFE_HOLD)
    loop.run(2.0)
    assert abs(-loop.plant.state[5] - h_at_hold) < 2.0
    app.submit(0.0, PositionSetpoint(x_m=None, h_m=1030.0, x_rate_m_per_s=None, h_rate_m_per_s=4.0))
    assert not app.faults.is_set(Fault.FAILSAFE_HOLD)
    loop.run(15.0)
    assert abs(-loop.plant.state[5] - 1030.0) < 1.0


def test_realtime_hold_waits_for_queued_setpoints_and_needs_a_heard_ground() -> None:
    loop = _realtime_loop()
    app = loop.app
    app.watch_ground_link(1e6)                    # never heard: nothing happens
    assert not app.faults.is_set(Fault.GROUND_LINK_LOST)
    app.ground_heartbeat(0.0)
    app.submit(3.0, PositionSetpoint(x_m=None, h_m=1010.0, x_rate_m_per_s=None, h_rate_m_per_s=4.0))
    loop.run(1.0)
    app.watch_ground_link(6.0)                    # lost while the uploaded setpoint still waits: flag only
    assert app.faults.is_set(Fault.GROUND_LINK_LOST) and not app.faults.is_set(Fault.FAILSAFE_HOLD)
    loop.run(2.5)                                 # the setpoint falls due at 3 s
    app.watch_ground_link(8.5)
    assert app.faults.is_set(Fault.FAILSAFE_HOLD)  # nothing queued any more: hold now


def test_lockstep_ground_link_loss_only_raises_the_flag_commands_unchanged() -> None:
    runs = []
    for lose_link in (False, True):
        loop = Loop()
        loop.app.ground_heartbeat(0.0)
        loop.app.submit(0.0, PositionSetpoint(x_m=None, h_m=1020.0, x_rate_m_per_s=None, h_rate_m_per_s=4.0))
        loop.run(2.0)
        loop.app.watch_ground_link(100.0 if lose_link else 1.0)
        assert loop.app.faults.is_set(Fault.GROUND_LINK_LOST) is lose_link
        assert not loop.app.faults.is_set(Fault.FAILSAFE_HOLD)
        loop.run(6.0)
        runs.append(np.array(loop.commands))
    np.testing.assert_array_equal(runs[0], runs[1])  # bit-identical: lockstep never depends on the wall clock


def test_forced_disarm_before_any_command_ramps_from_the_measured_actuators() -> None:
    loop = Loop(armed=False)
    assert acks(loop.app.command(cmd(DISARM, 1.0), plant_reachable=True)) == [0]
    assert acks(loop.app.command(cmd(DISARM, 0.0, FORCE_DISARM_MAGIC), plant_reachable=True)) == [0]
    assert loop.app.armed and loop.app.disarming  # nothing sent yet, yet the plant holds its hover trim
    trim = loop.plant.actuator_position.copy()
    first = loop.step()
    np.testing.assert_allclose(first[:2], trim[:2] - loop.vehicle.rate_limit[:2] * DT, rtol=0, atol=1e-12)
    while loop.app.armed:
        loop.step()
    assert loop.max_rate_ratio() <= 1.0 + 1e-9 and np.all(loop.commands[-1][:2] == 0.0)
