"""Plant and FCS in lockstep over loopback: hover holds h = 1000 m within 0.01 m for 60 s (truth log)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.e2e.conftest import PAPER, Launcher, fly

pytestmark = pytest.mark.e2e


def test_lockstep_hover_60s(launcher: Launcher, instance: int) -> None:
    run = fly(launcher, instance, PAPER, 60.0)
    t = run.truth["time_s"]
    h = -run.truth["state"][:, 5]
    assert t.size == 6000 and t[0] == 0.0 and t[-1] == pytest.approx(59.99)
    assert np.max(np.abs(h - 1000.0)) < 0.01
    faults = run.ground.snapshot(lambda rx: rx.faults)
    assert len(faults) >= 5900  # FAULTS streamed at 100 Hz of FCS time
    times_ms = np.array([f[0] for f in faults])
    assert times_ms[0] == 0 and times_ms[-1] == 59990
    assert all(f[1] & 0xFFFF0000 == 0 for f in faults)  # no actuator declared failed


def test_realtime_hover_smoke(launcher: Launcher, instance: int) -> None:
    """Both processes on their own 10 ms wall-clock deadlines: the FCS uses the newest state and the hover holds.

    Timing itself is not asserted (it depends on the machine); only behaviour.
    """
    ground = launcher.ground(instance, 4)
    fcs = launcher.fcs(instance, PAPER, "--mode", "realtime", "--armed")
    ground.wait_for_fcs()
    plant, truth_path = launcher.sitl(instance, PAPER, 3.0, "--mode", "realtime", speed="1")
    assert launcher.wait_exit(plant, timeout_s=30.0) == 0, launcher.logs()
    assert fcs.poll() is None
    with np.load(truth_path) as data:
        state = np.array(data["state"])
        command = np.array(data["actuator_command"])
        u_min, u_max = np.array(data["u_min"]), np.array(data["u_max"])
    assert state.shape[0] == 300
    assert np.max(np.abs(-state[:, 5] - 1000.0)) < 0.01
    assert np.all(command[:, :2] > 0.5 * 4.9)  # armed thrust, not the disarmed 0 N
    assert np.all(command >= u_min - 1e-6) and np.all(command <= u_max + 1e-6)
    ground.wait(lambda rx: rx.other.get("ATTITUDE", 0) > 50, 10.0, "ATTITUDE telemetry")
