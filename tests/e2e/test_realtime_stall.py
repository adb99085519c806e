"""Real time re-synchronises after a stall: plant and FCS both ``--mode realtime``, the ground station flies
climb_step (``acm run``), and the FCS is stopped (SIGSTOP) for 3 s mid-climb, long enough for the simulation
socket's buffer to overflow. Once continued it takes the plant's newest state again (``resyncs``), flies the climb
to its end and the ground station reports done. Bounded: every wait is a process wait with a timeout."""

from __future__ import annotations

import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ground.truthlog import load_truth, truth_channels
from tests.e2e.conftest import Launcher, start_realtime_climb

pytestmark = [pytest.mark.e2e, pytest.mark.realtime]

REPO = Path(__file__).resolve().parents[2]
STALL_S = 3.0
TIMEOUT_S = 60.0


def test_a_3_s_sigstop_of_a_realtime_fcs_re_synchronises_and_the_climb_ends_at_its_target(
        launcher: Launcher, instance: int) -> None:
    plant, truth_path, fcs, gcs = start_realtime_climb(launcher, instance, 20.0, TIMEOUT_S)
    with pytest.raises(subprocess.TimeoutExpired):
        gcs.wait(timeout=1.5)                     # into the climb (it starts 1 s after the upload)
    fcs.send_signal(signal.SIGSTOP)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            gcs.wait(timeout=STALL_S)             # the stall (a bounded process wait, the station still waits)
    finally:
        fcs.send_signal(signal.SIGCONT)
    assert launcher.wait_exit(gcs, timeout_s=TIMEOUT_S) == 0, launcher.logs()
    gcs_log = (launcher.tmp / "gcs.log").read_text(errors="replace")
    assert re.search(r"climb_step: done at FCS time", gcs_log), gcs_log
    plant.terminate()
    assert plant.wait(timeout=10.0) == 0
    fcs.terminate()
    assert fcs.wait(timeout=10.0) == 0
    fcs_log = (launcher.tmp / "fcs.log").read_text(errors="replace")
    resyncs = re.findall(r"resyncs=(\d+)", fcs_log)
    assert resyncs and int(resyncs[-1]) >= 1, fcs_log[-3000:]
    assert "real time re-synchronised" in fcs_log
    flown = truth_channels(load_truth(truth_path))
    assert abs(flown.h[-1] - 1005.0) < 1.0, flown.h[-1]   # climb_step's final altitude, held after the stall
    assert np.max(flown.h) < 1005.0 + 3.0
