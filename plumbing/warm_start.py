"""Warm process start: a fork server that has imported a program's modules and loaded its compiled kernels, and
forks a fresh child for every launch (``python -m plumbing.warm_start``; docs/performance.md, "Campaigns").

A cold launch of ``python -m sitl`` or ``python -m fcs`` spends about 1.5 s of CPU before its loop: the interpreter,
numpy, scipy, numba and the kernels' cache loads. The server pays for them once. It is started as a fresh
process (fork and exec, never a fork of its starter: the starter may be a multithreaded dask worker), imports
the modules it is given by name (``"sitl.cli"``; ``"sitl.plant:warm_up"`` also calls that function, the
kernels' own warm-up), freezes what it holds out of the garbage collector and then waits, single-threaded, on a
Unix socket. This module imports none of the programs it serves: fcs, sitl and ground stay apart.

A launch (:func:`launch`) sends a command line ``[python, "-m", MODULE, ARGS...]`` (a ``MODULE:FUNCTION`` entry
point may stand for ``-m MODULE``), its working directory and environment, and its descriptors (stdin, stdout,
stderr, and ``pass_fds`` at their own numbers, such as a lifeline's read end) over the socket
(``SCM_RIGHTS``). The server forks; the child closes every descriptor of the server's, puts the received ones in
place, takes the environment, directory, a new session, the signal dispositions and the random seeds of a fresh
interpreter, and runs the module as ``python -m`` does (``runpy``), then exits the way the interpreter would
(threads joined, ``atexit``, flushed output; an uncaught SIGINT ends it by SIGINT). The server reaps it and
sends its exit status back; :class:`WarmChild` is what the launcher holds instead of a ``subprocess.Popen``
(``pid``, ``returncode``, ``poll``, ``wait``, ``send_signal``, ``terminate``, ``kill``). One child per launch:
a child that crashes or is killed takes nothing with it, the next launch is a fresh fork of the same server.

The server ends when its ``stdin`` reads end-of-file (its starter is gone, however it ended): it sends SIGTERM to
the children still running (SIGKILL :data:`STOP_GRACE_S` later), reports their ends and exits. A child launched with ``die_with_server`` is also sent SIGTERM by the
kernel if the server is killed (``PR_SET_PDEATHSIG``). :data:`ENV` names the socket of the server a process's
own launches go through (``ground.procs.Supervisor``); without it every launch is the ordinary cold one.
:data:`COLD_ENV` (``VTOL_COLD_START=1``) tells the launchers that would start a server (a campaign's workers,
``vtol-sim compare``) not to: every process then starts afresh, for comparison.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import fcntl
import gc
import importlib
import json
import os
import random
import runpy
import select
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import traceback
import warnings
from pathlib import Path
from typing import Sequence

from plumbing.fast_exit import finish_interpreter

__all__ = ["COLD_ENV", "ENV", "WarmChild", "WarmServer", "cold_start_requested", "launch", "module_of", "serve"]

ENV = "VTOL_WARM_START"
COLD_ENV = "VTOL_COLD_START"  # set (not "" or "0"): launchers that would start a server start processes afresh
READY = "warm start ready"
MAX_MESSAGE = 1 << 20
MAX_FDS = 64
_BLOCKED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
STOP_GRACE_S = 20.0  # after the SIGTERM of the server's end (vtol-sim stops its plant and FCS within it)
_PR_SET_PDEATHSIG = 1


class WarmStartError(OSError):
    """The server cannot be reached or refused the launch (the message says why)."""


def cold_start_requested() -> bool:
    """Whether :data:`COLD_ENV` asks for fresh processes instead of a warm start."""
    return os.environ.get(COLD_ENV, "") not in ("", "0")


def module_of(argv: Sequence[str]) -> str | None:
    """The module a ``[python, "-m", MODULE, ...]`` command line runs, or None for any other command line."""
    if len(argv) >= 3 and argv[1] == "-m" and argv[0] == sys.executable:
        return argv[2]
    return None


# ---------------------------------------------------------------------------------------------------- client side


class WarmChild:
    """A process forked by the server for one launch, with the ``subprocess.Popen`` methods a launcher uses."""

    def __init__(self, conn: socket.socket, pid: int, args: list[str]) -> None:
        self._conn = conn
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def _read_status(self, timeout_s: float | None) -> None:
        if self.returncode is not None:
            return
        ready, _, _ = select.select([self._conn], [], [], timeout_s)
        if not ready:
            return
        data = self._conn.recv(MAX_MESSAGE)
        if data:
            self.returncode = int(json.loads(data)["returncode"])
        else:  # the server is gone without a status: the child is no longer supervised, so it is ended
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.returncode = -signal.SIGKILL
        self._conn.close()

    def poll(self) -> int | None:
        """Its exit code (negative: the signal that ended it), None while it runs."""
        self._read_status(0.0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for it to exit; raises ``subprocess.TimeoutExpired`` after ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.returncode is None:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0.0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._read_status(remaining)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` unless it is known to have exited (as ``Popen.send_signal``)."""
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def launch(socket_path: str | Path, argv: Sequence[str], *, cwd: str | Path | None = None,
           env: dict[str, str] | None = None, stdin: int | None = None, stdout: int | None = None,
           stderr: int | None = None, pass_fds: Sequence[int] = (), die_with_server: bool = False) -> WarmChild:
    """Have the server at ``socket_path`` fork ``argv`` (``[python, "-m", MODULE, ...]``); the child's handle.

    ``stdin``/``stdout``/``stderr`` are descriptors (None: /dev/null for stdin, this process's own for the
    others); ``stderr == subprocess.STDOUT`` shares stdout's. ``pass_fds`` keep their numbers in the child.
    The child always runs in a new session (``start_new_session=True``).

    Raises
    ------
    WarmStartError
        The command line is not ``python -m MODULE``, the server is not there, or it refused.
    """
    module = module_of(argv)
    if module is None:
        raise WarmStartError(f"a warm start runs `{sys.executable} -m MODULE ...`, not {list(argv)!r}")
    opened = []
    if stdin is None:
        stdin = os.open(os.devnull, os.O_RDONLY)
        opened.append(stdin)
    stdout = 1 if stdout is None else stdout
    stderr = stdout if stderr == subprocess.STDOUT else (2 if stderr is None else stderr)
    request = {"module": module, "argv": list(argv[3:]), "cwd": str(cwd) if cwd is not None else os.getcwd(),
               "env": dict(os.environ if env is None else env), "targets": [0, 1, 2, *pass_fds],
               "die_with_server": die_with_server, "affinity": sorted(os.sched_getaffinity(0))}
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        try:
            conn.connect(str(socket_path))
            socket.send_fds(conn, [json.dumps(request).encode()], [stdin, stdout, stderr, *pass_fds])
            reply = conn.recv(MAX_MESSAGE)
        except OSError as exc:
            raise WarmStartError(f"warm start server {socket_path}: {exc.strerror or exc}") from None
        if not reply:
            raise WarmStartError(f"warm start server {socket_path} closed the connection without an answer")
        answer = json.loads(reply)
        if "error" in answer:
            raise WarmStartError(f"warm start server {socket_path} refused {module}: {answer['error']}")
    except BaseException:
        conn.close()
        raise
    finally:
        for fd in opened:
            os.close(fd)
    return WarmChild(conn, int(answer["pid"]), list(argv))


class WarmServer:
    """A server started here (a fresh ``python -m plumbing.warm_start``), ended with :meth:`close` or when this
    process dies (the server's stdin is a pipe only this process writes).

    The constructor waits until the server is ready unless ``wait=False``: the server then imports its modules
    while its starter goes on, and :meth:`wait_ready` (which :meth:`launch` calls) waits for it."""

    def __init__(self, preload: Sequence[str], *, env: dict[str, str] | None = None, cwd: str | Path | None = None,
                 ready_timeout_s: float = 300.0, log: str | Path | None = None, wait: bool = True) -> None:
        self._dir = tempfile.mkdtemp(prefix="vtol-warm-")  # mode 0700: only this user reaches the socket
        self.socket_path = os.path.join(self._dir, "server.sock")
        self._preload = list(preload)
        self._ready_deadline = time.monotonic() + ready_timeout_s
        self._ready_timeout_s = ready_timeout_s
        self._ready = False
        log_file = open(log if log is not None else os.devnull, "ab")
        with log_file:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "plumbing.warm_start", "--socket", self.socket_path, "--remove-dir", *preload],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log_file, cwd=cwd, env=env,
                start_new_session=True)
        if wait:
            self.wait_ready()

    def wait_ready(self) -> None:
        """Wait until the server says it is ready (within ``ready_timeout_s`` of its start); raises
        :class:`WarmStartError` (the server closed) when it does not."""
        if self._ready:
            return
        remaining = max(0.0, self._ready_deadline - time.monotonic())
        line = ""
        if self._proc.stdout is not None and not self._proc.stdout.closed:
            ready, _, _ = select.select([self._proc.stdout], [], [], remaining)
            line = self._proc.stdout.readline().decode(errors="replace").strip() if ready else ""
        if line != READY:
            self.close()
            raise WarmStartError(f"the warm start server did not become ready within {self._ready_timeout_s:g} s "
                                 f"(preload {self._preload!r}; said {line!r})")
        self._ready = True

    @property
    def pid(self) -> int:
        return self._proc.pid

    def alive(self) -> bool:
        return self._proc.poll() is None

    def launch(self, argv: Sequence[str], **options: object) -> WarmChild:
        """:func:`launch` through this server (once it is ready)."""
        self.wait_ready()
        return launch(self.socket_path, argv, **options)  # type: ignore[arg-type]

    def close(self, timeout_s: float = STOP_GRACE_S + 10.0) -> None:
        """End the server (its children still running get SIGTERM) and remove its socket."""
        if self._proc.poll() is None:
            self._proc.stdin.close()
            try:
                self._proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for stream in (self._proc.stdin, self._proc.stdout):
            if stream is not None and not stream.closed:
                stream.close()
        for name in (self.socket_path, self._dir):
            try:
                os.rmdir(name) if name == self._dir else os.unlink(name)
            except OSError:
                pass

    def __enter__(self) -> "WarmServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------------- server side


def preload(names: Sequence[str]) -> None:
    """Import each ``MODULE`` and call each ``MODULE:FUNCTION`` (no arguments), in order."""
    for name in names:
        module_name, _, function = name.partition(":")
        module = importlib.import_module(module_name)
        if function:
            getattr(module, function)()


def serve(socket_path: str, names: Sequence[str], remove_dir: bool = False) -> int:
    """The server's loop: preload, say :data:`READY` on stdout, then fork a child per request until stdin closes;
    then the socket is removed (and its directory, if ``remove_dir`` and empty)."""
    preload(names)
    gc.collect()
    gc.freeze()  # what every child inherits is never traversed by a child's collections
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(socket_path)
    listener.listen(64)
    sys.stdout.write(READY + "\n")
    sys.stdout.flush()
    selector = selectors.DefaultSelector()
    selector.register(listener, selectors.EVENT_READ, "listen")
    selector.register(sys.stdin.fileno(), selectors.EVENT_READ, "control")
    server_pid = os.getpid()
    try:
        return _loop(listener, selector, server_pid)
    finally:
        if os.getpid() == server_pid:
            os.unlink(socket_path)
            if remove_dir:
                try:
                    os.rmdir(os.path.dirname(socket_path))
                except OSError:
                    pass  # not empty: not ours alone


def _loop(listener: socket.socket, selector: selectors.BaseSelector, server_pid: int) -> int:
    children: dict[int, tuple[int, socket.socket]] = {}  # pidfd -> (pid, connection)
    while True:
        for key, _ in selector.select():
            if key.data == "control":
                if not os.read(key.fd, 4096):
                    _stop_children(children)
                    return 0
            elif key.data == "listen":
                conn, _ = listener.accept()
                selector.register(conn, selectors.EVENT_READ, "request")
            elif key.data == "request":
                conn = key.fileobj
                selector.unregister(conn)
                started = _start(conn, server_pid)
                if started is None:
                    conn.close()
                else:
                    pidfd = os.pidfd_open(started)
                    children[pidfd] = (started, conn)
                    selector.register(pidfd, selectors.EVENT_READ, "child")
            else:  # a child ended
                selector.unregister(key.fd)
                _reap(key.fd, *children.pop(key.fd))


def _reap(pidfd: int, pid: int, conn: socket.socket) -> None:
    """Collect an ended child and send its exit status to its launcher."""
    os.close(pidfd)
    _, status = os.waitpid(pid, 0)
    try:
        conn.send(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}).encode())
    except OSError:
        pass  # the launcher is gone
    conn.close()


def _stop_children(children: dict[int, tuple[int, socket.socket]]) -> None:
    """SIGTERM to every child still running, SIGKILL to those still there :data:`STOP_GRACE_S` later; each
    one's status sent to its launcher."""
    for pid, _ in children.values():
        _signal(pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    for pidfd, (pid, conn) in children.items():
        ended, _, _ = select.select([pidfd], [], [], max(0.0, deadline - time.monotonic()))
        if not ended:
            _signal(pid, signal.SIGKILL)
        _reap(pidfd, pid, conn)


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def _start(conn: socket.socket, server_pid: int) -> int | None:
    """Fork the child of one request (None when the request is unreadable or refused, the launcher told why)."""
    try:
        data, fds, _, _ = socket.recv_fds(conn, MAX_MESSAGE, MAX_FDS)
    except OSError:
        return None
    try:
        request = json.loads(data)
        targets = [int(t) for t in request["targets"]]
        if not data or len(fds) != len(targets) or targets[:3] != [0, 1, 2]:
            raise ValueError(f"{len(fds)} descriptors for targets {targets}")
        if threading.active_count() != 1:
            raise RuntimeError(f"the server has {threading.active_count()} threads: it forks only with one")
    except (ValueError, KeyError, TypeError, RuntimeError) as exc:
        for fd in fds:
            os.close(fd)
        try:
            conn.send(json.dumps({"error": f"bad request: {exc}"}).encode())
        except OSError:
            pass
        return None
    sys.stdout.flush()
    sys.stderr.flush()
    # Signals sent to the child before it has a fresh interpreter's handlers wait (blocked) until it has them.
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _BLOCKED)
    pid = os.fork()
    if pid == 0:
        _child(request, fds, targets, server_pid)  # never returns
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    for fd in fds:
        os.close(fd)
    print(f"forked {pid}: python -m {request['module']}", file=sys.stderr, flush=True)  # the server's log
    try:
        conn.send(json.dumps({"pid": pid}).encode())
    except OSError:
        _signal(pid, signal.SIGTERM)  # nobody supervises it: it must not run on
    return pid


def _child(request: dict, fds: list[int], targets: list[int], server_pid: int) -> None:
    """In the forked child: become the launched process, run it, exit with its code."""
    code = 1
    try:
        os.setsid()
        if request.get("die_with_server"):
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
            if os.getppid() != server_pid:  # the server died before the prctl
                os._exit(128 + signal.SIGTERM)
        _take_descriptors(fds, targets)
        _inherit_affinity(request.get("affinity"))
        _fresh_interpreter_state()
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        sys.argv = [request["module"], *request["argv"]]
        code = _run_module(request["module"])
    except BaseException:  # noqa: BLE001 - whatever it is, the child must end here, never return to the server
        try:
            traceback.print_exc()
        finally:
            os._exit(1)
    os._exit(code)


def _inherit_affinity(cores: list[int] | None) -> None:
    """The launcher's CPU affinity (the calling thread's, as a fork and exec of it would have), not the server's;
    a mask the kernel refuses (cores gone since) leaves the server's."""
    if cores is None or set(cores) == os.sched_getaffinity(0):
        return
    try:
        os.sched_setaffinity(0, [int(c) for c in cores])
    except (OSError, ValueError):
        pass


def _take_descriptors(fds: list[int], targets: list[int]) -> None:
    """Close every descriptor but the received ones, then put those at their target numbers (inheritable)."""
    keep = set(fds)
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        if fd not in keep:
            try:
                os.close(fd)
            except OSError:
                pass  # the listing's own descriptor, already closed
    base = max([*fds, *targets]) + 1
    high = [fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, base) for fd in fds]
    for fd in fds:
        os.close(fd)
    for source, target in zip(high, targets):
        os.dup2(source, target, inheritable=True)
    for source in high:
        os.close(source)


def _fresh_interpreter_state() -> None:
    """What a fresh interpreter has and the server's state does not give a child: default signal dispositions
    (SIGINT raising KeyboardInterrupt, SIGPIPE and SIGXFSZ ignored), fresh random seeds."""
    for sig in (signal.SIGTERM, signal.SIGCHLD, signal.SIGHUP, signal.SIGQUIT, signal.SIGUSR1, signal.SIGUSR2):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for sig in (signal.SIGPIPE, signal.SIGXFSZ):
        signal.signal(sig, signal.SIG_IGN)
    random.seed()
    if "numpy.random" in sys.modules:
        sys.modules["numpy.random"].seed()


def _run_module(module: str) -> int:
    """Run ``module`` as ``python -m`` does; the exit code the interpreter would give."""
    code = 0
    try:
        signal.pthread_sigmask(signal.SIG_SETMASK, [])  # a signal that came meanwhile is delivered here
        with warnings.catch_warnings():
            # runpy warns when the module is in sys.modules already: here it is because the server preloaded it
            # (ground.sim, for a campaign's runs), and it runs as __main__ all the same, as `python -m` runs it
            warnings.filterwarnings("ignore", message=r".*found in sys\.modules after import of package",
                                    category=RuntimeWarning)
            runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = _exit_code(exc.code)
    except KeyboardInterrupt:
        traceback.print_exc()
        finish_interpreter()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)  # as the interpreter: an uncaught SIGINT ends the process by SIGINT
        code = 128 + signal.SIGINT
    except BaseException:  # noqa: BLE001 - the interpreter's report of an uncaught exception
        traceback.print_exc()
        code = 1
    finish_interpreter()
    return code


def _exit_code(value: object) -> int:
    if value is None:
        return 0
    if isinstance(value, int):
        return value & 0xFF
    print(value, file=sys.stderr)
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plumbing.warm_start", description=__doc__.split("\n\n")[0])
    parser.add_argument("--socket", required=True, help="path of the Unix socket to serve on (must not exist)")
    parser.add_argument("--remove-dir", action="store_true", help="remove the socket's directory at the end")
    parser.add_argument("preload", nargs="*", help="MODULE or MODULE:FUNCTION to import (and call) before serving")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # stopped by its stdin's end-of-file, or SIGTERM
    return serve(args.socket, args.preload, args.remove_dir)


if __name__ == "__main__":
    sys.exit(main())
