"""Process supervision: crash reports name the process, its code and its last lines; stopping escalates to
SIGKILL for a process that ignores SIGINT and SIGTERM; leaving the block stops everything."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from ground.procs import ProcessCrashed, Supervisor
from tests.ground.test_fake_fcs import wait_for

# Child processes that just hang until stopped (a blocked wait, not a sleep the test relies on).
SLEEPER = "import threading; print('ready', flush=True); threading.Event().wait(120)"
STUBBORN = (
    "import signal, threading; signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN);"
    " print('ready', flush=True); threading.Event().wait(120)"
)
CRASHER = "import sys; [print(f'line {i}') for i in range(30)]; sys.exit(4)"


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purposes (it will be reaped by its parent).
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_crash_is_reported_with_code_and_tail(tmp_path: Path) -> None:
    with Supervisor(tmp_path) as procs:
        procs.start("plant", [sys.executable, "-c", CRASHER])
        assert procs.wait("plant", 20.0) == 4
        with pytest.raises(ProcessCrashed) as info:
            procs.check_running()
    message = str(info.value)
    assert message.startswith("plant exited with code 4; last output lines:")
    assert "line 29" in message and "line 17" not in message  # the last 12 lines only
    assert (tmp_path / "plant.log").read_text().count("line") == 30


def test_stop_escalates_and_block_exit_stops_all(tmp_path: Path) -> None:
    procs = Supervisor(tmp_path, stop_timeout_s=0.3)
    with procs:
        procs.start("polite", [sys.executable, "-c", SLEEPER])
        procs.start("stubborn", [sys.executable, "-c", STUBBORN])
        pids = [procs.pid("polite"), procs.pid("stubborn")]
        assert wait_for(lambda: "ready" in procs.tail("stubborn") and "ready" in procs.tail("polite"), 20.0)
        procs.check_running()  # both alive: no exception
    assert not any(alive(pid) for pid in pids)
    assert procs.poll("stubborn") == -9  # SIGINT and SIGTERM ignored: killed
    procs.check_running()  # stopped by us: not a crash


def test_names_are_unique(tmp_path: Path) -> None:
    with Supervisor(tmp_path) as procs:
        procs.start("a", [sys.executable, "-c", "pass"])
        with pytest.raises(ValueError, match="already supervised"):
            procs.start("a", [sys.executable, "-c", "pass"])
        with pytest.raises(KeyError):
            procs.poll("b")
