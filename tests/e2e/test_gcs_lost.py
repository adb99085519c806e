"""`vtol-gcs acm run` stops waiting when the FCS or the plant dies (SIGKILL mid-climb, both processes
``--mode realtime``) and exits 1 naming what was lost, within its --timeout. Bounded: every wait is a process wait with a timeout."""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

import pytest

from tests.e2e.conftest import PAPER, Launcher, listen_until

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

REPO = Path(__file__).resolve().parents[2]
GCS_TIMEOUT_S = 3.0
TIMEOUT_S = 60.0


@pytest.mark.parametrize(("victim", "named"), [("fcs", "lost the FCS: no packet from it for"),
                                               ("plant", "lost the plant")])
def test_acm_run_exits_1_naming_what_was_killed_mid_climb(launcher: Launcher, instance: int, victim: str,
                                                          named: str) -> None:
    plant, _ = launcher.sitl(instance, PAPER, None, "--mode", "realtime", speed="1")
    fcs = launcher.fcs(instance, PAPER, "--mode", "realtime", "--method", "ca2")
    listen_until(instance, lambda m: m.get_type() == "ACTUATOR_OUTPUT_STATUS", TIMEOUT_S, "the FCS's telemetry")
    gcs = launcher.gcs("acm", "run", str(REPO / "configs/acm/climb_step.toml"), "--instance", str(instance),
                       "--timeout", str(GCS_TIMEOUT_S))
    for _ in range(int(TIMEOUT_S / 0.2)):         # until the station has armed (bounded waits on its process)
        if "armed" in (launcher.tmp / "gcs.log").read_text(errors="replace"):
            break
        with pytest.raises(subprocess.TimeoutExpired):
            gcs.wait(timeout=0.2)
    else:
        raise AssertionError(f"the ground station never armed\n{launcher.logs()}")
    killed = fcs if victim == "fcs" else plant
    killed.send_signal(signal.SIGKILL)
    assert killed.wait(timeout=10.0) == -signal.SIGKILL
    assert launcher.wait_exit(gcs, timeout_s=GCS_TIMEOUT_S + 10.0) == 1, launcher.logs()
    log = (launcher.tmp / "gcs.log").read_text(errors="replace")
    assert named in log and "done at FCS time" not in log, log
