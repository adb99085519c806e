"""One campaign run on a worker: ``vtol-sim run`` as a subprocess, from file contents, its kept files sent back.

The task carries the contents of the ACM (its vehicle file renamed ``vehicle.toml``), the vehicle, the FCS config
and the truth override, never paths: the worker writes them into a fresh temporary directory of its own host,
so no shared file system is assumed; the folder is named after the worker's pid, and a task removes those of
workers that are gone (a SIGKILLed campaign leaves them behind). ``vtol-sim run`` picks a free instance of this
host itself (a probe of both ports; docs/decisions/ground.md GND-23); when a port is still found taken (another
run took it between the probe and the bind: ``vtol-sim run`` exits 6, or a process's log says EADDRINUSE), the run is flown again on another instance, up to
``CLASH_ATTEMPTS`` times. With message signing each ``vtol-sim run`` makes its own key, so runs that share a host
are isolated by key and instance.

The subprocess runs in its own session and is sent SIGTERM when the worker thread that started it dies
(``PR_SET_PDEATHSIG`` on Linux): ``vtol-sim`` then stops its plant and FCS. A run over its time budget is stopped
the same way (SIGTERM, then SIGKILL) and reported as ``timeout``.

Warm start: each worker process keeps one warm start server (:mod:`plumbing.warm_start`, started on its first
run as a fresh process, never a fork of the multithreaded worker; a local campaign, whose workers are threads of
its own process, starts it before its cluster: :func:`start_warm_server`) that has imported ``vtol-sim``, the plant and
the FCS and loaded their kernels (``ground.launch.WARM_PRELOAD``). A run's ``vtol-sim run`` is a fresh fork of it,
and so are its plant and FCS (``VTOL_WARM_START`` in its environment; ``ground.procs.Supervisor``): the same
command lines, files, keys and instances as the cold path, without their start-ups. The server ends with its
worker and sends its running children SIGTERM; a child it forked is sent SIGTERM if the server is killed. A task
with ``warm=False`` (``vtol-sim campaign --cold-start``; ``VTOL_COLD_START=1`` on the worker), or a worker whose server cannot start (logged), runs
the cold path: fresh processes.
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import json
import logging
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from plumbing import warm_start
from plumbing.exits import EXIT_CHECK, EXIT_PORT_BUSY
from ground.launch import WARM_PRELOAD
from ground.procs import child_env

__all__ = ["RunTask", "RunResult", "execute_run", "remove_stale_work", "start_warm_server", "stop_runs",
           "accept_runs", "STATUSES", "KEEP_CHOICES", "CLASH_ATTEMPTS",
           "WORK_PREFIX"]

STATUSES = ("ok", "check_failed", "failed", "timeout")
KEEP_CHOICES = ("all", "failed", "none")
CLASH_ATTEMPTS = 3
STOP_TIMEOUT_S = 20.0    # after SIGTERM, before SIGKILL (vtol-sim stops two processes, each in <= 3 x 5 s)
ERROR_LINES = 15
LOG_NAME = "vtol-sim.log"
SUMMARY_NAME = "summary.json"
_CLASH_MARKERS = ("Address already in use", "EADDRINUSE", "[Errno 98]")
#: The files a task may carry besides the ACM, and the ``vtol-sim run`` option each is given to.
FILE_OPTIONS = (("fcs.toml", "--fcs-config"), ("truth.toml", "--truth"), ("sensors.toml", "--sensors"))
ACM_FILE = "acm.toml"
WORK_PREFIX = "vtol-campaign-"  # + the worker's pid: a task folder whose worker is gone is removed by the next task
_PR_SET_PDEATHSIG = 1
_REPO_ROOT = Path(__file__).resolve().parents[2]
LOG = logging.getLogger(__name__)
_warm_lock = threading.Lock()
_warm_server: warm_start.WarmServer | None = None
_runs_lock = threading.Lock()
_runs: dict[int, "subprocess.Popen | warm_start.WarmChild"] = {}  # pid -> the vtol-sim run a task waits on
_stopping = threading.Event()  # set by stop_runs: no further run starts in this process until accept_runs


@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run: ``files`` (name, contents: ``acm.toml``, its ``vehicle.toml``, and those
    of FILE_OPTIONS) and the other ``vtol-sim run`` arguments (``--allocator METHOD`` first)."""

    run_id: str
    files: tuple[tuple[str, bytes], ...]
    args: tuple[str, ...]
    keep: str
    timeout_s: float
    warm: bool = True  # fork the run's processes from this worker's warm start server (module docstring)


@dataclass(frozen=True)
class RunResult:
    """How a run ended: its status, its error (empty when ok), its summary.json text and the files kept."""

    run_id: str
    status: str
    exit_code: int | None
    error: str
    summary_json: str | None
    attempts: int
    task_wall_s: float
    host: str
    files: tuple[tuple[str, bytes], ...]


def execute_run(task: RunTask) -> RunResult:
    """Fly one run (the function a dask worker executes)."""
    start = time.monotonic()
    remove_stale_work()
    work = Path(tempfile.mkdtemp(prefix=f"{WORK_PREFIX}{os.getpid()}-{task.run_id}-"))
    try:
        for name, data in task.files:
            (work / name).write_bytes(data)
        out = work / "out"
        carried = {name for name, _ in task.files}
        file_args = [arg for name, option in FILE_OPTIONS if name in carried for arg in (option, str(work / name))]
        argv = [sys.executable, "-m", "ground.sim", "run", str(work / ACM_FILE), *task.args[:2], *file_args,
                *task.args[2:], "--no-progress", "--spin-us", "0", "--out", str(out)]  # runs share the cores
        if task.keep != "all":
            argv.append("--no-figures")
        attempts = 0
        while True:
            attempts += 1
            shutil.rmtree(out, ignore_errors=True)
            code, timed_out = _run(argv, work / LOG_NAME, task.timeout_s, task.warm)
            if timed_out or code == 0 or attempts >= CLASH_ATTEMPTS or not _port_clash(code, work, out):
                break
        status = _status(code, timed_out)
        summary_path = out / SUMMARY_NAME
        summary_json = summary_path.read_text() if summary_path.is_file() and status in ("ok", "check_failed") else None
        error = _error(status, code, task.timeout_s, work / LOG_NAME, summary_json)
        keep_all = task.keep == "all" or (task.keep == "failed" and status != "ok")
        files = []
        if summary_json is not None:
            files.append((SUMMARY_NAME, summary_json.encode()))
        if keep_all:
            files.append((LOG_NAME, (work / LOG_NAME).read_bytes()))
            if out.is_dir():
                files += [(p.name, p.read_bytes()) for p in sorted(out.iterdir())
                          if p.is_file() and p.name != SUMMARY_NAME and not p.name.startswith(".")]
        return RunResult(run_id=task.run_id, status=status, exit_code=code, error=error, summary_json=summary_json,
                         attempts=attempts, task_wall_s=time.monotonic() - start, host=socket.gethostname(),
                         files=tuple(files))
    finally:
        shutil.rmtree(work, ignore_errors=True)


def remove_stale_work(root: Path | None = None) -> list[Path]:
    """Remove the task folders (``vtol-campaign-PID-RUN_ID-*`` in the temporary directory, or ``root``) of our
    own workers that are gone, such as a SIGKILLed campaign's (its ``finally`` never ran); the ones removed."""
    root = Path(tempfile.gettempdir()) if root is None else root
    removed = []
    for entry in root.glob(f"{WORK_PREFIX}*"):
        pid = entry.name[len(WORK_PREFIX):].split("-", 1)[0]
        try:
            info = entry.lstat()
        except OSError:
            continue
        if not pid.isdigit() or not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid() or _alive(int(pid)):
            continue
        shutil.rmtree(entry, ignore_errors=True)
        removed.append(entry)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def _status(code: int | None, timed_out: bool) -> str:
    if timed_out:
        return "timeout"
    if code == 0:
        return "ok"
    if code == EXIT_CHECK:
        return "check_failed"
    return "failed"


def _error(status: str, code: int | None, timeout_s: float, log: Path, summary_json: str | None) -> str:
    if status == "ok":
        return ""
    lines = _tail(log, 200)
    if status == "timeout":
        return f"timed out after {timeout_s:g} s (stopped); last output:\n" + "\n".join(lines[-ERROR_LINES:])
    if status == "check_failed":
        return "--check failed: " + (_check_reasons(summary_json) or "see the run's summary.json")
    first = next((i for i, line in enumerate(lines) if "error:" in line), None)
    body = lines[first:first + 40] if first is not None else lines[-ERROR_LINES:]
    return f"vtol-sim run exited with code {code}:\n" + "\n".join(body)


def _check_reasons(summary_json: str | None) -> str:
    """What ``--check`` found, from the run's summary.json: violations, missed final targets, rejected setpoints."""
    if summary_json is None:
        return ""
    from ground.flightlog import CHANNEL_SCALE, CHANNEL_UNITS  # the units users read (degrees for angles)

    summary = json.loads(summary_json)
    reasons = []
    violations = summary["violations"]["total"]
    if violations:
        reasons.append(f"{violations} constraint violation(s)")
    for check in summary["final"]["checks"]:
        if not check["ok"]:
            scale, unit = CHANNEL_SCALE.get(check["channel"], 1.0), CHANNEL_UNITS.get(check["channel"], "(SI)")
            actual = "NaN" if check["actual"] is None else f"{check['actual'] * scale:.6g}"
            reasons.append(f"final {check['channel']} = {actual} {unit}, target {check['target'] * scale:.6g} "
                           f"+- {check['tolerance'] * scale:.6g} {unit}")
    rejected = summary["setpoints_rejected"]
    if rejected:
        reasons.append(f"{rejected} setpoint(s) rejected when they fell due")
    return "; ".join(reasons)


def _tail(path: Path, n: int) -> list[str]:
    try:
        with open(path, "rb") as handle:
            return [line.decode("utf-8", errors="replace").rstrip() for line in deque(handle, maxlen=n)]
    except FileNotFoundError:
        return []


def _port_clash(code: int | None, work: Path, out: Path) -> bool:
    """Whether the run failed because a port of its instance was taken (by a run started meanwhile)."""
    if code == EXIT_PORT_BUSY:
        return True
    for log in (work / LOG_NAME, out / "sitl.log", out / "fcs.log"):
        text = "\n".join(_tail(log, 60))
        if any(marker in text for marker in _CLASH_MARKERS):
            return True
    return False


def _child_env() -> dict[str, str]:
    env = child_env()
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO_ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def _die_with_parent() -> Callable[[], None] | None:
    """A pre-exec hook that has the child sent SIGTERM when the thread that started it dies (Linux only)."""
    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    prctl = libc.prctl

    def hook() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)

    return hook


def start_warm_server() -> None:
    """Start this process's warm start server now without waiting for it (it imports while the caller goes on:
    a local campaign calls this before it imports dask and starts its cluster, whose workers run in this process);
    nothing if one runs already, or when :data:`warm_start.COLD_ENV` asks for fresh processes."""
    if not warm_start.cold_start_requested():
        _server(wait=False)


def _server(wait: bool = True) -> warm_start.WarmServer | None:
    """This process's warm start server, started on first use (again if it died), ready unless ``not wait``;
    None if it cannot start."""
    global _warm_server
    with _warm_lock:
        if _warm_server is not None and not _warm_server.alive():
            _warm_server.close()
            _warm_server = None
        try:
            if _warm_server is None:
                _warm_server = warm_start.WarmServer(WARM_PRELOAD, env=_child_env(), cwd=_REPO_ROOT, wait=False)
                atexit.register(_warm_server.close)  # its socket's directory too (its stdin's EOF ends it anyway)
            if wait:
                _warm_server.wait_ready()
        except OSError as exc:
            LOG.warning("no warm start on this worker (%s): its runs start their processes afresh", exc)
            _warm_server = None
        return _warm_server


def accept_runs() -> None:
    """Let tasks of this process start runs again (after :func:`stop_runs`)."""
    _stopping.clear()


def stop_runs() -> None:
    """SIGTERM to every ``vtol-sim run`` the tasks of this process fly (each stops its plant and FCS, and its task
    ends as it does), and no further run starts until :func:`accept_runs`: what ends the runs of workers that are
    threads of this process (a local campaign's, ground/campaign/execute.py) when the campaign stops."""
    with _runs_lock:
        _stopping.set()
        pids = list(_runs)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass


def _run(argv: list[str], log_path: Path, timeout_s: float, warm: bool = False) -> tuple[int | None, bool]:
    """Run ``argv`` (output to ``log_path``), forked by this process's warm start server if ``warm``; its exit
    code and whether it was stopped for its time budget (a run not started after :func:`stop_runs`: exit code
    None)."""
    server = _server() if warm and not warm_start.cold_start_requested() else None
    with _runs_lock:
        if _stopping.is_set():
            return None, False
        proc = _start(argv, log_path, server)
        _runs[proc.pid] = proc
    try:
        return _wait(proc, timeout_s)
    finally:
        with _runs_lock:
            _runs.pop(proc.pid, None)


def _start(argv: list[str], log_path: Path, server: warm_start.WarmServer | None,
           ) -> "subprocess.Popen | warm_start.WarmChild":
    """``argv`` started, output to ``log_path``: forked by ``server``, or afresh (no server, or it refused)."""
    with open(log_path, "wb") as log:
        proc: subprocess.Popen | warm_start.WarmChild | None = None
        if server is not None:
            env = _child_env()
            env[warm_start.ENV] = server.socket_path
            try:
                proc = server.launch(argv, cwd=_REPO_ROOT, env=env, stdout=log.fileno(), stderr=subprocess.STDOUT,
                                     die_with_server=True)
            except warm_start.WarmStartError as exc:
                LOG.warning("%s: this run starts its processes afresh", exc)
        if proc is None:
            proc = subprocess.Popen(argv, cwd=_REPO_ROOT, env=_child_env(), stdin=subprocess.DEVNULL, stdout=log,
                                    stderr=subprocess.STDOUT, start_new_session=True,
                                    preexec_fn=_die_with_parent())
    return proc


def _wait(proc: "subprocess.Popen | warm_start.WarmChild", timeout_s: float) -> tuple[int | None, bool]:
    """Its exit code and whether it was stopped for its time budget (``timeout_s``)."""
    try:
        return proc.wait(timeout=timeout_s), False
    except subprocess.TimeoutExpired:
        _stop(proc)
        return proc.returncode, True
    except BaseException:
        _stop(proc)
        raise


def _stop(proc: "subprocess.Popen | warm_start.WarmChild") -> None:
    """SIGTERM (vtol-sim stops its plant and FCS), then SIGKILL of its process group."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
