"""The README's three-terminal flow in real time: plant and FCS both ``--mode realtime``, then the ground station
(``python -m ground.gcs acm run FILE``, a process of its own) uploads a short ACM to the running FCS, arms and
watches it to its end; then the by-hand steps in flight: the ground-loss failsafe holds once no ground station is
heard (real time), a plain disarm is refused, `disarm --force` ramps the thrusts down and disarms. The final
targets are checked on the plant's truth log, in the hold before the forced disarm.

Real time is not lockstep: the numbers asserted are tolerances a 10 ms wall-clock loop meets on a loaded machine,
not timing. Every wait is bounded (process exit with a timeout).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ground.acm_file import load_acm
from ground.metrics import final_checks
from ground.truthlog import load_truth, truth_channels
from tests.e2e.conftest import PAPER, Launcher, listen_until

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

ACM_DURATION_S = 8.0
GCS_TIMEOUT_S = 60.0
STATUS_TRIES = 10
FAILSAFE_HOLD_BIT = 1 << 10  # fcs/faults.py, in the FAULTS report
MAV_MODE_FLAG_SAFETY_ARMED = 128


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


def forced_disarm_start(truth) -> int:  # noqa: ANN001 - ground.truthlog.TruthLog
    """The row where the trailing forced-disarm ramp begins: the last row whose total thrust command is still
    within 3 % of the flight's typical (median) total; the ramp then falls to 0 at 4 N/s per fan."""
    n = truth.u_min.size // 2
    total = truth.actuator_command[:, :n].sum(axis=1)
    typical = float(np.median(total[total > 1.0]))
    return int(np.flatnonzero(total >= 0.97 * typical)[-1])


def gcs_ok(launcher: Launcher, *args: str) -> bool:
    """Run one vtol-gcs command (bounded); True when it exits 0."""
    return launcher.wait_exit(launcher.gcs(*args), timeout_s=GCS_TIMEOUT_S) == 0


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
    # The README's other by-hand steps, in flight: no ground station for > 1 s -> the ground-loss failsafe holds
    # (real time); a plain disarm is refused in flight; `disarm --force` ramps the thrusts down and disarms.
    assert gcs_ok(launcher, "param", "set", "FS_GCS_TIMEOUT_S", "1", "--instance", str(instance))  # failsafe soon
    # no ground station now (a silent listener; each `status` is a ground station the FCS hears, which would hold
    # the failsafe off for as long as it runs) until the FCS reports the hold, then `status` shows it
    listen_until(instance, lambda m: m.get_type() == "NAMED_VALUE_INT" and m.name == "FAULTS"
                 and m.value & FAILSAFE_HOLD_BIT, GCS_TIMEOUT_S, "the FAILSAFE_HOLD fault")
    for _ in range(STATUS_TRIES):
        status = launcher.gcs("status", "--once", "--instance", str(instance), "--timeout", "20")
        assert launcher.wait_exit(status, timeout_s=GCS_TIMEOUT_S) == 0, launcher.logs()
        if "FAILSAFE_HOLD" in (launcher.tmp / "gcs.log").read_text(errors="replace"):
            break
    assert "FAILSAFE_HOLD" in (launcher.tmp / "gcs.log").read_text(errors="replace"), launcher.logs()
    refused = launcher.gcs("disarm", "--instance", str(instance))
    assert launcher.wait_exit(refused, timeout_s=GCS_TIMEOUT_S) == 1
    assert "MAV_RESULT_DENIED" in (launcher.tmp / "gcs.log").read_text(errors="replace")
    assert gcs_ok(launcher, "disarm", "--force", "--instance", str(instance))
    # the thrusts ramp to 0 at 4 N/s, then the FCS's HEARTBEAT says disarmed, and so does `status`
    listen_until(instance, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                 and not m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED, GCS_TIMEOUT_S, "a disarmed HEARTBEAT")
    for _ in range(STATUS_TRIES):
        assert gcs_ok(launcher, "status", "--once", "--instance", str(instance), "--timeout", "20")
        if "armed: no" in (launcher.tmp / "gcs.log").read_text(errors="replace"):
            break
    assert "armed: no" in (launcher.tmp / "gcs.log").read_text(errors="replace"), launcher.logs()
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
    assert np.all(truth.actuator_command >= truth.u_min - 1e-9) and np.all(truth.actuator_command <= truth.u_max + 1e-9)
    k = forced_disarm_start(truth)
    assert np.all(truth.actuator_command[-1, :2] == 0.0) and k < truth.time_s.size - 10  # the ramp to 0 N is there
    flown = truth_channels(truth)
    channels = type(flown)(**{name: flown[name][:k] for name in ("x", "h", "vx", "vz", "theta", "q")})
    for check in final_checks(acm.final, channels):  # the hold before the forced disarm: the ACM's final state
        assert check.ok, f"{check.channel}: {check.actual:.4f} not within {check.tolerance} of {check.target}"
    # the vehicle held its hover until armed (no fall while the ground uploaded)
    h = channels.h
    climb = int(np.argmax(h > 1000.1))
    assert climb > 0 and np.min(h[:climb]) > 1000.0 - 0.1 and np.max(h) < 1003.0 + 1.0  # overshoot < 1 m
