"""`vtol-gcs acm run` stops waiting when the FCS or the plant dies (SIGKILL mid-climb, both processes
``--mode realtime``) and exits 1 naming what was lost, within its --timeout. Bounded: every wait is a process wait with a timeout."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from tests.e2e.conftest import Launcher, start_realtime_climb

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

REPO = Path(__file__).resolve().parents[2]
GCS_TIMEOUT_S = 3.0
TIMEOUT_S = 60.0


@pytest.mark.parametrize(("victim", "named"), [("fcs", "lost the FCS: no packet from it for"),
                                               ("plant", "lost the plant")])
def test_acm_run_exits_1_naming_what_was_killed_mid_climb(launcher: Launcher, instance: int, victim: str,
                                                          named: str) -> None:
    plant, _, fcs, gcs = start_realtime_climb(launcher, instance, GCS_TIMEOUT_S, TIMEOUT_S)
    killed = fcs if victim == "fcs" else plant
    killed.send_signal(signal.SIGKILL)
    assert killed.wait(timeout=10.0) == -signal.SIGKILL
    assert launcher.wait_exit(gcs, timeout_s=GCS_TIMEOUT_S + 10.0) == 1, launcher.logs()
    log = (launcher.tmp / "gcs.log").read_text(errors="replace")
    assert named in log and "done at FCS time" not in log, log
