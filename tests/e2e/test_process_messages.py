"""The plant's and the FCS's own messages for a user's mistakes, and quiet stops: a second process on a busy
instance is refused with the port named (exit 6, one line); a SIGINT while a process is still starting up (as
vtol-sim sends when a run ends early) leaves no KeyboardInterrupt traceback in its log."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.e2e.conftest import GCS_BASE, PAPER, REPO, SIM_BASE, STEP, Launcher

pytestmark = pytest.mark.e2e

START_TIMEOUT_S = 60.0


def wait_for(condition, timeout_s: float, what: str) -> None:
    """Poll ``condition()`` (bounded; an Event wait, not a sleep)."""
    deadline = time.monotonic() + timeout_s
    tick = threading.Event()
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        tick.wait(0.02)


def log_has(launcher: Launcher, name: str, text: str) -> bool:
    path = launcher.tmp / f"{name}.log"
    return path.exists() and text in path.read_text(errors="replace")


def run_second(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", module, *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=START_TIMEOUT_S, check=False)


def test_second_plant_and_second_fcs_on_one_instance_are_refused(launcher: Launcher, instance: int) -> None:
    launcher.sitl(instance, PAPER, None)
    launcher.fcs(instance, PAPER)
    wait_for(lambda: log_has(launcher, "sitl", "plant 'paper' on") and log_has(launcher, "fcs", "lockstep:"),
             START_TIMEOUT_S, "the plant and the FCS to start")
    port = SIM_BASE + STEP * instance
    second = run_second("sitl", "--instance", str(instance))
    assert second.returncode == 6  # as a busy port (docs/decisions/ground.md GND-14)
    assert second.stderr.strip().splitlines()[-1] == (
        f"vtol-sitl: error: another vtol-sitl already runs for the FCS at udpout:127.0.0.1:{port}"
        " (the same --instance): stop it first, or use another --instance")
    second = run_second("fcs", "--instance", str(instance))
    assert second.returncode == 6
    assert second.stderr.strip().splitlines()[-1] == f"vtol-fcs: error: simulation link udpin:127.0.0.1:{port}: port {port} is in use"
    assert GCS_BASE + STEP * instance != SIM_BASE + STEP * instance


def _mapped(pid: int, library: str) -> bool:
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc to see a process mid-import")
@pytest.mark.parametrize("module", ["fcs", "sitl"])
def test_sigint_during_start_up_leaves_no_traceback(launcher: Launcher, instance: int, module: str) -> None:
    proc = launcher.fcs(instance, PAPER) if module == "fcs" else launcher.sitl(instance, PAPER, None)[0]
    # numpy is among the first heavy imports: once it is mapped the process is importing, not yet running
    wait_for(lambda: _mapped(proc.pid, "numpy") or proc.poll() is not None, START_TIMEOUT_S, f"{module} importing")
    proc.send_signal(signal.SIGINT)
    code = launcher.wait_exit(proc, timeout_s=START_TIMEOUT_S)
    log = (launcher.tmp / f"{module}.log").read_text(errors="replace")
    assert "Traceback" not in log and "KeyboardInterrupt" not in log, log
    assert code in (0, -signal.SIGINT)  # a clean stop, or ended by the signal before the CLI took it over
