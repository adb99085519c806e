"""The warm start server (plumbing/warm_start.py) on a tiny program of its own: a forked child gets the command line,
environment, working directory, descriptors and exit code of a ``python -m`` process, is signalled and waited on as
a ``subprocess.Popen``, and a child that is killed leaves the server serving fresh children."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Iterator

import pytest

from plumbing import warm_start

PROGRAM = '''
import os, sys, time
what = sys.argv[1]
print("argv", sys.argv[1:], "cwd", os.getcwd(), "env", os.environ.get("WARM_TEST"), flush=True)
print("preloaded", "warm_probe_preloaded" in sys.modules, flush=True)
if what == "exit":
    sys.exit(int(sys.argv[2]))
if what == "raise":
    raise RuntimeError("boom in the child")
if what == "fd":
    os.write(int(sys.argv[2]), b"through the passed descriptor")
if what == "block":
    os.read(0, 1)  # until stdin's writer is gone, or a signal
if what == "affinity":
    print("affinity", sorted(os.sched_getaffinity(0)), flush=True)
'''


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[warm_start.WarmServer]:
    root = tmp_path_factory.mktemp("warm")
    (root / "warm_probe.py").write_text(PROGRAM)
    (root / "warm_probe_preloaded.py").write_text("LOADED = True\n")
    (root / "warm_probe_pkg").mkdir()
    (root / "warm_probe_pkg" / "__init__.py").write_text("")
    (root / "warm_probe_pkg" / "tool.py").write_text(
        "import sys\nif __name__ == '__main__':\n    print('tool ran as main', flush=True)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), str(Path(__file__).resolve().parents[1])]))
    with warm_start.WarmServer(["warm_probe_preloaded", "warm_probe_pkg.tool"], env=env, cwd=root,
                               ready_timeout_s=60.0) as srv:
        yield srv


def _launch(server: warm_start.WarmServer, tmp_path: Path, *args: str, **options: object) -> tuple[
        warm_start.WarmChild, Path]:
    log = tmp_path / f"{args[0]}.log"
    with open(log, "wb") as handle:
        child = server.launch([sys.executable, "-m", "warm_probe", *args], cwd=tmp_path,
                              env=dict(os.environ, WARM_TEST="seen"), stdout=handle.fileno(),
                              stderr=subprocess.STDOUT, **options)
    return child, log


@contextlib.contextmanager
def _blocked(server: warm_start.WarmServer, tmp_path: Path, **options: object) -> Iterator[warm_start.WarmChild]:
    """A child of ``server`` blocked reading its stdin, a pipe whose writer stays open until the block ends."""
    read, write = os.pipe()
    try:
        with open(tmp_path / "block.log", "wb") as handle:
            child = server.launch([sys.executable, "-m", "warm_probe", "block"], cwd=tmp_path, stdin=read,
                                  stdout=handle.fileno(), **options)
        yield child
    finally:
        os.close(read)
        os.close(write)


def test_exit_code_argv_env_cwd_and_output(server: warm_start.WarmServer, tmp_path: Path) -> None:
    child, log = _launch(server, tmp_path, "exit", "7")
    assert child.wait(timeout=30) == 7 and child.returncode == 7 and child.poll() == 7
    text = log.read_text()
    assert f"argv ['exit', '7'] cwd {tmp_path} env seen" in text
    assert "preloaded True" in text  # imported by the server, not by the child
    assert child.pid != server.pid


def test_a_preloaded_submodule_runs_as_main_without_runpys_warning(server: warm_start.WarmServer,
                                                                   tmp_path: Path) -> None:
    """``-m package.module`` of a module the server preloaded (ground.sim in a campaign's server): it runs as
    ``__main__`` as ``python -m`` would, and runpy's "found in sys.modules" warning, which says only that the server
    imported it, is not printed into every run's log."""
    log = tmp_path / "tool.log"
    with open(log, "wb") as handle:
        child = server.launch([sys.executable, "-m", "warm_probe_pkg.tool"], cwd=tmp_path, stdout=handle.fileno(),
                              stderr=subprocess.STDOUT)
    assert child.wait(timeout=30) == 0
    text = log.read_text()
    assert "tool ran as main" in text and "RuntimeWarning" not in text, text


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two usable cores")
def test_a_child_runs_on_its_launchers_cores_as_a_fresh_process_would(server: warm_start.WarmServer,
                                                                       tmp_path: Path) -> None:
    """The child's CPU affinity is the launching thread's (a fork and exec of it inherits that), not the server's:
    the lockstep pinning rule reads it (docs/decisions/timing.md TIM-4), so a warm and a cold run decide alike."""
    one = min(os.sched_getaffinity(0))
    found: dict[str, str] = {}

    def launch_pinned() -> None:  # a thread of its own: the pin is the thread's, this process keeps its cores
        os.sched_setaffinity(0, {one})
        child, log = _launch(server, tmp_path, "affinity")
        child.wait(timeout=30)
        found["pinned"] = log.read_text()

    thread = threading.Thread(target=launch_pinned)
    thread.start()
    thread.join(60)
    assert f"affinity [{one}]" in found["pinned"], found
    child, log = _launch(server, tmp_path, "affinity")
    assert child.wait(timeout=30) == 0
    assert f"affinity {sorted(os.sched_getaffinity(0))}" in log.read_text()


def test_uncaught_exception_is_exit_1_with_its_traceback(server: warm_start.WarmServer, tmp_path: Path) -> None:
    child, log = _launch(server, tmp_path, "raise")
    assert child.wait(timeout=30) == 1
    assert "RuntimeError: boom in the child" in log.read_text()


def test_passed_descriptor_keeps_its_number(server: warm_start.WarmServer, tmp_path: Path) -> None:
    read, write = os.pipe()
    target = 37
    os.dup2(write, target)
    os.close(write)
    try:
        child, _ = _launch(server, tmp_path, "fd", str(target), pass_fds=(target,))
        os.close(target)
        assert child.wait(timeout=30) == 0
        assert os.read(read, 100) == b"through the passed descriptor"
    finally:
        os.close(read)


def test_signals_and_timeouts_as_popen(server: warm_start.WarmServer, tmp_path: Path) -> None:
    with _blocked(server, tmp_path) as child:
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.2)
        assert child.poll() is None
        assert os.getsid(child.pid) == child.pid  # its own session, as start_new_session=True
        child.terminate()
        assert child.wait(timeout=30) == -signal.SIGTERM
        child.kill()  # after the exit: nothing happens, as Popen
        assert child.returncode == -signal.SIGTERM


def test_sigint_ends_the_child_by_sigint(server: warm_start.WarmServer, tmp_path: Path) -> None:
    with _blocked(server, tmp_path, stderr=subprocess.STDOUT) as child:
        # SIGINT before the program's own handlers would be a race; the interpreter's default raises
        # KeyboardInterrupt in the read, which the child turns into death by SIGINT, as python does.
        child.send_signal(signal.SIGINT)
        assert child.wait(timeout=30) == -signal.SIGINT


def test_a_killed_child_does_not_touch_the_next(server: warm_start.WarmServer, tmp_path: Path) -> None:
    with _blocked(server, tmp_path) as victim:
        victim.kill()
        assert victim.wait(timeout=30) == -signal.SIGKILL
    assert server.alive()
    child, log = _launch(server, tmp_path, "exit", "0")
    assert child.wait(timeout=30) == 0 and "env seen" in log.read_text()


def test_refusals_are_clear(server: warm_start.WarmServer, tmp_path: Path) -> None:
    with pytest.raises(warm_start.WarmStartError, match="-m MODULE"):
        server.launch([sys.executable, "warm_probe.py"])
    with pytest.raises(warm_start.WarmStartError, match="warm start server"):
        warm_start.launch(tmp_path / "no-such.sock", [sys.executable, "-m", "warm_probe", "exit", "0"])


def test_children_stop_when_the_server_ends(tmp_path: Path) -> None:
    (tmp_path / "warm_probe.py").write_text(PROGRAM)
    (tmp_path / "warm_probe_preloaded.py").write_text("")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    srv = warm_start.WarmServer([], env=env, cwd=tmp_path, ready_timeout_s=60.0)
    with _blocked(srv, tmp_path) as child:
        srv.close()
        assert not srv.alive() and not Path(srv.socket_path).parent.exists()
        assert child.wait(timeout=30) == -signal.SIGTERM


def test_a_server_not_waited_for_is_ready_at_its_first_launch(tmp_path: Path) -> None:
    """``wait=False``: the constructor returns at once, the server imports meanwhile, ``launch`` waits for it."""
    (tmp_path / "warm_probe.py").write_text(PROGRAM)
    gate = tmp_path / "gate"
    os.mkfifo(gate)  # the preload's import blocks reading it until the test has opened and closed its write end
    (tmp_path / "warm_probe_preloaded.py").write_text(f"open({str(gate)!r}).read()\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    with warm_start.WarmServer(["warm_probe_preloaded"], env=env, cwd=tmp_path, ready_timeout_s=60.0,
                               wait=False) as srv:  # returns with the preload still blocked on the gate
        opener = threading.Thread(target=lambda: open(gate, "w").close(), daemon=True)
        opener.start()  # the open returns once the preload reads the gate; its close lets the import end
        child, log = _launch(srv, tmp_path, "exit", "3")
        assert child.wait(timeout=30) == 3 and "preloaded True" in log.read_text()
        srv.wait_ready()  # ready once: a second wait returns at once
        opener.join(timeout=30)
        assert not opener.is_alive()


def test_a_server_that_cannot_preload_is_refused_when_waited_for(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    srv = warm_start.WarmServer(["no_such_module_here"], env=env, cwd=tmp_path, ready_timeout_s=60.0, wait=False)
    with pytest.raises(warm_start.WarmStartError, match="did not become ready"):
        srv.wait_ready()
    assert not srv.alive() and not Path(srv.socket_path).parent.exists()
