"""Plant and FCS in lockstep over loopback: hover holds h = 1000 m within 0.01 m for 60 s (truth log)."""

from __future__ import annotations

import re
import socket
from typing import Callable

import numpy as np
import pytest

from sitl.truthlog import load_truth_log
from tests.e2e.conftest import PAPER, SHORT_REALTIME, SIM_BASE, STEP, GroundClient, Launcher, fly

pytestmark = pytest.mark.e2e


def hostile_traffic(instance: int) -> Callable[[GroundClient], None]:
    """Malformed datagrams to both FCS ports while flying: they must be dropped (counted), never fatal."""

    def send(ground: GroundClient) -> None:
        junk = [b"", b"\xfd", b"\xfd\x09\x00\x00\x00\xff\xbe\x00\x00\x00" + b"\x00" * 9 + b"\x00\x00",
                bytes(range(256)), b"\xfe" * 300]
        ground.wait(lambda rx: bool(rx.faults) and rx.faults[-1][0] >= 1000, 30.0, "FCS time 1 s")
        assert ground.fcs_addr is not None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data in junk:
                s.sendto(data, ground.fcs_addr)  # the FCS's ground-link socket
                s.sendto(data, ("127.0.0.1", SIM_BASE + STEP * instance))  # its simulation-link socket

    return send


def test_lockstep_hover_60s(launcher: Launcher, instance: int) -> None:
    run = fly(launcher, instance, PAPER, 60.0, during=hostile_traffic(instance))
    t = run.truth["time_s"]
    h = -run.truth["state"][:, 5]
    assert t.size == 6000 and t[0] == 0.0 and t[-1] == pytest.approx(59.99)
    assert np.max(np.abs(h - 1000.0)) < 0.01
    faults = run.ground.snapshot(lambda rx: rx.faults)
    assert len(faults) >= 5900  # FAULTS streamed at 100 Hz of FCS time
    times_ms = np.array([f[0] for f in faults])
    assert times_ms[0] == 0 and times_ms[-1] == 59990
    assert all(f[1] & 0xFFFF0000 == 0 for f in faults)  # no actuator declared failed
    assert all(f[1] & (1 << 5) == 0 for f in faults)  # the ground client's HEARTBEATs kept the link up
    # SIGTERM: clean exit, the junk was counted, nothing else dropped
    fcs = next(p for name, p, _ in launcher.procs if name == "fcs")
    fcs.terminate()
    assert fcs.wait(timeout=10.0) == 0
    log = (launcher.tmp / "fcs.log").read_text()
    stopped = re.search(r"stopped: states=(\d+) .*? answers=(\d+) duplicates=(\d+) .*?time_jumps=(\d+)", log)
    assert stopped is not None, log
    states, answers, duplicates, jumps = (int(g) for g in stopped.groups())
    # every step answered once fresh; a re-send the plant made while waiting (its timeout follows the round
    # trip, so a busy machine causes a few) is answered again from the cache, and nothing jumps
    assert answers - duplicates == 6000 and jumps == 0 and states >= answers
    bad = re.search(r"bad packets sim=(\d+) ground=(\d+)", log)
    assert bad is not None and int(bad.group(1)) >= 4 and int(bad.group(2)) >= 4


@pytest.mark.realtime
@SHORT_REALTIME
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
    log = load_truth_log(truth_path)
    state, command, u_min, u_max = log.state, log.actuator_command, log.u_min, log.u_max
    assert state.shape[0] == 300
    assert np.max(np.abs(-state[:, 5] - 1000.0)) < 0.01
    assert np.all(command[:, :2] > 0.5 * 4.9)  # armed thrust, not the disarmed 0 N
    assert np.all(command >= u_min - 1e-6) and np.all(command <= u_max + 1e-6)
    ground.wait(lambda rx: rx.other.get("ATTITUDE", 0) > 50, 10.0, "ATTITUDE telemetry")
