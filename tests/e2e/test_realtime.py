"""The README's three-terminal flow in real time: plant and FCS both ``--mode realtime``, then the ground station
(``python -m ground.gcs acm run FILE``, a process of its own) uploads a short ACM to the running FCS, arms and
watches it to its end. The final targets are checked on the plant's truth log.

Real time is not lockstep: the numbers asserted are tolerances a 10 ms wall-clock loop meets on a loaded machine,
not timing. Every wait is bounded (process exit with a timeout).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ground.acm import load_acm
from ground.analysis import final_checks, load_truth, truth_channels
from tests.e2e.conftest import PAPER, Launcher

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

ACM_DURATION_S = 8.0
GCS_TIMEOUT_S = 60.0
STATUS_TRIES = 10


def short_realtime_acm(path: Path) -> Path:
    """Hover at 1000 m; at 1 s climb 3 m at 2 m/s and pitch to 1 deg at the 0.4 deg/s limit; 8 s in all."""
    path.write_text(f"""
[acm]
name = "rt_short"
vehicle_file = "{PAPER}"
duration_s = {ACM_DURATION_S}
[[event]]
t_s = 1.0
kind = "position"
h_m = 1003.0
h_rate_m_per_s = 2.0
[[event]]
t_s = 1.0
kind = "pitch"
theta_deg = 1.0
rate_deg_per_s = 0.4
[final]
h_m = 1003.0
h_tol_m = 0.3
theta_deg = 1.0
theta_tol_deg = 0.2
vz_m_per_s = 0.0
vz_tol_m_per_s = 0.2
""")
    return path


def test_realtime_three_terminal_acm(launcher: Launcher, instance: int, tmp_path: Path) -> None:
    acm_path = short_realtime_acm(tmp_path / "rt_short.toml")
    acm = load_acm(acm_path)
    plant, truth_path = launcher.sitl(instance, PAPER, None, "--mode", "realtime", speed="1")
    fcs = launcher.fcs(instance, PAPER, "--mode", "realtime", "--method", "ca2")
    # terminal 3 first looks at the FCS (`status`): its clock runs and states arrive while disarmed
    # (repeated, at most STATUS_TRIES times, until the plant's states show: the plant may still be starting)
    for _ in range(STATUS_TRIES):
        status = launcher.gcs("status", "--once", "--instance", str(instance), "--timeout", "20")
        assert launcher.wait_exit(status, timeout_s=GCS_TIMEOUT_S) == 0, launcher.logs()
        status_log = (launcher.tmp / "gcs.log").read_text(errors="replace")
        if "actuators: T [N]" in status_log:
            break
    assert "armed: no" in status_log and "actuators: T [N]" in status_log, status_log
    gcs = launcher.gcs("acm", "run", str(acm_path), "--instance", str(instance), "--timeout", "20")
    code = launcher.wait_exit(gcs, timeout_s=GCS_TIMEOUT_S)
    gcs_log = (launcher.tmp / "gcs.log").read_text(errors="replace")
    assert code == 0, launcher.logs()
    assert fcs.poll() is None, f"FCS died\n{launcher.logs()}"
    done = re.search(r"rt_short: done at FCS time ([0-9.]+) s", gcs_log)
    shift = re.search(r"timeline shifted by ([0-9.]+) s", gcs_log)
    assert done is not None and shift is not None, gcs_log  # the FCS clock ran before the upload: shifted
    assert float(done.group(1)) >= float(shift.group(1)) + ACM_DURATION_S - 0.01
    plant.terminate()
    assert plant.wait(timeout=10.0) == 0
    fcs.terminate()
    assert fcs.wait(timeout=10.0) == 0
    fcs_log = (launcher.tmp / "fcs.log").read_text(errors="replace")
    assert "Traceback" not in fcs_log and "RuntimeError" not in fcs_log
    truth = load_truth(truth_path)
    channels = truth_channels(truth)
    for check in final_checks(acm.final, channels):
        assert check.ok, f"{check.channel}: {check.actual:.4f} not within {check.tolerance} of {check.target}"
    # the vehicle held its hover until armed (no fall while the ground uploaded), and no command left its limits
    h = channels.h
    assert np.min(h) > 1000.0 - 0.1 and np.max(h) < 1003.0 + 1.0  # overshoot of the 3 m step < 1 m
    assert np.all(truth.actuator_command >= truth.u_min - 1e-9) and np.all(truth.actuator_command <= truth.u_max + 1e-9)
