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


# A child that blocks reading the lifeline fd given as argv[1] and reports what it saw.
LIFELINE_READER = "import os, sys; print('ready', flush=True); data = os.read(int(sys.argv[1]), 1); print('eof' if data == b'' else 'data', flush=True)"


def test_children_get_the_lifeline_and_see_eof_when_it_closes(tmp_path: Path) -> None:
    procs = Supervisor(tmp_path)
    with procs:
        procs.start("child", [sys.executable, "-c", LIFELINE_READER, str(procs.lifeline_fd)])
        assert wait_for(lambda: "ready" in procs.tail("child"), 20.0)
        assert procs.poll("child") is None   # blocked: the supervisor holds the write end
        procs.close_lifeline()               # what the kernel does when the supervisor dies
        assert procs.wait("child", 20.0) == 0
    assert procs.tail("child").splitlines() == ["ready", "eof"]
    with pytest.raises(RuntimeError, match="closed"):
        procs.start("late", [sys.executable, "-c", "pass"])


def test_udp_ports_of_a_process(tmp_path: Path) -> None:
    import socket

    from ground.procs import udp_ports_of_pid

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        ports = udp_ports_of_pid(os.getpid())
        if ports is None:
            pytest.skip("no /proc")
        assert port in ports
    assert port not in (udp_ports_of_pid(os.getpid()) or set())
    assert udp_ports_of_pid(2 ** 22 + 12345) is None  # no such process


def test_a_signal_during_the_stops_stops_every_process_then_is_raised(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """SIGINT landing while stop_all waits on a process (Interrupted raised in that wait): every process is still
    stopped and the lifeline closed, and the interruption reaches the caller (it was logged as 'could not stop'
    and lost, the interrupted process's stop abandoned)."""
    import subprocess

    from ground.cli import Interrupted

    procs = Supervisor(tmp_path, stop_timeout_s=5.0)
    procs.start("plant", [sys.executable, "-c", SLEEPER])
    procs.start("fcs", [sys.executable, "-c", SLEEPER])
    pids = [procs.pid("plant"), procs.pid("fcs")]
    assert wait_for(lambda: "ready" in procs.tail("plant") and "ready" in procs.tail("fcs"), 20.0)
    wait = subprocess.Popen.wait
    raised = []

    def interrupted_once(self: subprocess.Popen, timeout: float | None = None) -> int:
        if not raised:
            raised.append(self.pid)
            raise Interrupted("SIGINT")
        return wait(self, timeout=timeout)

    monkeypatch.setattr(subprocess.Popen, "wait", interrupted_once)
    with pytest.raises(Interrupted):
        procs.close()
    monkeypatch.undo()
    assert raised == [pids[1]]  # the FCS, stopped first, was the one interrupted
    assert not any(alive(pid) for pid in pids)
    assert procs.lifeline_fd < 0


def test_wait_exit_waits_on_the_pidfd_and_times_out_as_wait_does(monkeypatch: pytest.MonkeyPatch) -> None:
    """A running process: TimeoutExpired after the timeout; once it has exited: its code, from a select on its
    pidfd (no polling sleeps), then reaped."""
    import select
    import subprocess

    import ground.procs as procs_module
    from ground.procs import wait_exit

    waited: list[list[int]] = []
    real_poll = select.poll

    class Recording:
        def __init__(self) -> None:
            self.poller, self.fds = real_poll(), []

        def register(self, fd: int, events: int) -> None:
            self.fds.append(fd)
            self.poller.register(fd, events)

        def poll(self, timeout_ms: float) -> list:
            waited.append(self.fds)
            return self.poller.poll(timeout_ms)

    monkeypatch.setattr(procs_module.select, "poll", Recording)
    child = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read(); sys.exit(5)"],
                             stdin=subprocess.PIPE)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            wait_exit(child, 0.05)
        assert child.returncode is None and len(waited) == 1 and len(waited[0]) == 1
        child.stdin.close()
        assert wait_exit(child, 60.0) == 5 and child.returncode == 5
        assert len(waited) == 2 and not alive(child.pid)
        assert wait_exit(child, 0.0) == 5  # reaped already: wait's answer, no pidfd
        assert len(waited) == 2
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
