"""Supervision of the processes a run launches (the plant and the FCS): start, watch, always stop.

Each process runs in its own session (so a terminal Ctrl-C reaches only the supervisor, which then stops them
in order), with stdout and stderr written to ``<log_dir>/<name>.log``; a crash is reported with its exit code and
the last lines of that log. :meth:`Supervisor.stop_all` (also on leaving the ``with`` block, whatever the
reason) sends SIGINT, then SIGTERM, then SIGKILL, waiting a bounded time after each.

If the supervisor itself dies, even by SIGKILL, its processes still end: every one of them inherits the read
end of the supervisor's *lifeline* pipe (:attr:`Supervisor.lifeline_fd`, passed on their command line as
``--lifeline-fd``), whose write end only the supervisor holds; they stop when it reads end-of-file
(``plumbing/lifeline.py``; docs/decisions/ground.md GND-11).

When the environment names a warm start server (``VTOL_WARM_START``, :mod:`plumbing.warm_start`), a
``python -m MODULE`` process is forked by that server instead (same command line, log, session and lifeline).
"""

from __future__ import annotations

import logging
import os
import select
import signal
import socket
import subprocess
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ground.cli import Interrupted
from ground.closing import Closing
from plumbing import warm_start

LOG = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
TAIL_LINES = 12


class ProcessCrashed(RuntimeError):
    """A supervised process exited on its own (with a non-zero code, or when it should have kept running)."""

    def __init__(self, name: str, returncode: int, tail: str) -> None:
        detail = f"; last output lines:\n{tail}" if tail else " (no output)"
        super().__init__(f"{name} exited with code {returncode}{detail}")
        self.name = name
        self.returncode = returncode
        self.tail = tail


@dataclass(frozen=True)
class ProcessExit:
    """How a supervised process ended."""

    name: str
    returncode: int
    stopped_by_us: bool


def wait_exit(popen: "subprocess.Popen | warm_start.WarmChild", timeout_s: float) -> int:
    """``popen.wait(timeout=timeout_s)`` that returns as soon as the process has exited: ``subprocess`` looks with
    sleeps of up to 50 ms between them, while a Linux pidfd is readable from the exit on (a warm start child reports
    its exit on its own socket already). Raises ``subprocess.TimeoutExpired`` as ``wait`` does."""
    if isinstance(popen, subprocess.Popen) and popen.returncode is None:
        try:
            pidfd = os.pidfd_open(popen.pid)
        except (AttributeError, OSError):  # no pidfd here (not Linux 5.3+), or the process already reaped
            pidfd = None
        if pidfd is not None:
            poller = select.poll()  # not select(): a descriptor past 1023 is fine
            poller.register(pidfd, select.POLLIN)
            try:
                ready = poller.poll(max(timeout_s, 0.0) * 1000.0)
            finally:
                os.close(pidfd)
            if not ready:
                try:  # it may have ended meanwhile, unseen by a pidfd of a recycled pid: wait's own answer
                    return popen.wait(timeout=0)
                except subprocess.TimeoutExpired:
                    raise subprocess.TimeoutExpired(popen.args, timeout_s) from None
    return popen.wait(timeout=timeout_s)


class _Child:
    def __init__(self, name: str, popen: "subprocess.Popen | warm_start.WarmChild", log_path: Path) -> None:
        self.name = name
        self.popen = popen
        self.log_path = log_path
        self.stopped_by_us = False


class Supervisor(Closing):
    """Starts named processes and guarantees they are stopped.

    Parameters
    ----------
    log_dir
        Directory for ``<name>.log`` (created if needed).
    stop_timeout_s
        How long to wait after each stop signal before escalating.
    """

    def __init__(self, log_dir: str | Path, *, stop_timeout_s: float = 5.0) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._stop_timeout_s = stop_timeout_s
        self._children: dict[str, _Child] = {}
        self._order: list[str] = []
        # Both ends are close-on-exec: a child gets the read end only through pass_fds, nobody the write end.
        self._lifeline_read, self._lifeline_write = os.pipe()

    @property
    def lifeline_fd(self) -> int:
        """The read end of the lifeline pipe, as the started processes see it (same number: pass_fds)."""
        return self._lifeline_read

    def start(self, name: str, argv: Sequence[str], *, cwd: str | Path | None = None,
              env: dict[str, str] | None = None) -> None:
        """Start ``argv`` as process ``name`` (output to ``<log_dir>/<name>.log``).

        Raises
        ------
        ValueError
            A name already in use.
        OSError
            The program cannot be started.
        """
        if name in self._children:
            raise ValueError(f"a process named {name!r} is already supervised")
        if self._lifeline_read < 0:
            raise RuntimeError("the supervisor is closed")
        log_path = self.log_dir / f"{name}.log"
        warm = os.environ.get(warm_start.ENV)
        with open(log_path, "wb") as log_file:
            if warm and warm_start.module_of(argv) is not None:  # forked by the warm start server (its docstring)
                popen = warm_start.launch(warm, argv, cwd=cwd, env=env, stdout=log_file.fileno(),
                                          stderr=subprocess.STDOUT, pass_fds=(self._lifeline_read,))
            else:
                popen = subprocess.Popen(
                    list(argv),
                    cwd=cwd,
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=log_file,
                    stderr=subprocess.STDOUT,
                    start_new_session=True,
                    pass_fds=(self._lifeline_read,),
                )
        LOG.debug("started %s (pid %d): %s", name, popen.pid, " ".join(argv))
        self._children[name] = _Child(name, popen, log_path)
        self._order.append(name)

    def pid(self, name: str) -> int:
        """Process id of ``name``."""
        return self._child(name).popen.pid

    def udp_ports(self, name: str) -> set[int] | None:
        """Local UDP ports of the sockets ``name`` has open now (Linux ``/proc``); None where that is unknown."""
        return udp_ports_of_pid(self.pid(name))

    def poll(self, name: str) -> int | None:
        """Exit code of ``name``, None while it runs."""
        return self._child(name).popen.poll()

    def tail(self, name: str, lines: int = TAIL_LINES) -> str:
        """The last ``lines`` lines of ``name``'s output."""
        path = self._child(name).log_path
        try:
            with open(path, "rb") as handle:
                last = deque(handle, maxlen=lines)
        except FileNotFoundError:
            return ""
        return b"".join(last).decode("utf-8", errors="replace").rstrip()

    def check_running(self, *names: str) -> None:
        """Raise :class:`ProcessCrashed` for the first of ``names`` (default: all) that is no longer running."""
        for name in names or tuple(self._order):
            child = self._child(name)
            code = child.popen.poll()
            if code is not None and not child.stopped_by_us:
                raise ProcessCrashed(name, code, self.tail(name))

    def wait(self, name: str, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s`` for ``name`` to exit; its exit code, or None if it still runs."""
        try:
            return wait_exit(self._child(name).popen, timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, name: str) -> ProcessExit:
        """Stop ``name``: SIGINT, then SIGTERM, then SIGKILL, each followed by a bounded wait."""
        child = self._child(name)
        popen = child.popen
        if popen.poll() is None:
            child.stopped_by_us = True
            for sig in STOP_SIGNALS:
                try:
                    popen.send_signal(sig)
                except ProcessLookupError:
                    break
                try:
                    wait_exit(popen, self._stop_timeout_s)
                    break
                except subprocess.TimeoutExpired:
                    LOG.warning("%s (pid %d) still running after %s", name, popen.pid, sig.name)
            if popen.poll() is None:  # SIGKILL cannot be ignored; this is a last resort wait
                popen.wait()
        return ProcessExit(name=name, returncode=int(popen.returncode), stopped_by_us=child.stopped_by_us)

    def stop_all(self) -> list[ProcessExit]:
        """Stop every process, the most recently started first.

        A SIGINT or SIGTERM that lands meanwhile (:class:`ground.cli.Interrupted`, raised while a stop waits) does
        not abandon the stops: the interrupted one is done again and the others follow, then it is raised."""
        exits = []
        interrupted: Interrupted | None = None
        for name in reversed(self._order):
            for _ in range(2):  # a second attempt only after an interruption
                try:
                    exits.append(self.stop(name))
                except Interrupted as exc:
                    interrupted = interrupted or exc
                    continue
                except Exception:  # noqa: BLE001 - keep stopping the others whatever happens
                    LOG.exception("could not stop %s", name)
                break
        if interrupted is not None:
            raise interrupted
        return exits

    def close(self) -> None:
        """Stop every process (:meth:`stop_all`) and close the lifeline: what leaving the ``with`` block does."""
        try:
            self.stop_all()
        finally:
            self.close_lifeline()

    def close_lifeline(self) -> None:
        """Close both ends of the lifeline (after :meth:`stop_all`; a process still running then stops)."""
        for fd in (self._lifeline_write, self._lifeline_read):
            if fd >= 0:
                os.close(fd)
        self._lifeline_read = self._lifeline_write = -1

    def _child(self, name: str) -> _Child:
        if name not in self._children:
            raise KeyError(f"no supervised process named {name!r}")
        return self._children[name]


def child_env() -> dict[str, str]:
    """The environment for launched Python processes: ours, with unbuffered output (each package fixes its
    MAVLink dialect itself, in its ``mav.py``)."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def udp_port_free(port: int) -> bool:
    """Whether UDP ``port`` on 127.0.0.1 can be bound now (no SO_REUSEADDR: anyone holding it makes it busy)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def socket_inodes(pid: int) -> set[int] | None:
    """Inodes of the sockets process ``pid`` holds open, from ``/proc/PID/fd`` (the ``socket:[INODE]`` links).

    None when ``/proc`` does not tell (not Linux, or the process is gone).
    """
    try:
        names = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return None
    inodes = set()
    for fd in names:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[len("socket:["):-1]))
    return inodes


def udp_ports_of_pid(pid: int) -> set[int] | None:
    """Local ports of the UDP sockets process ``pid`` holds, from ``/proc/PID/fd`` and ``/proc/net/udp{,6}``.

    None when ``/proc`` does not tell (not Linux, or the process is gone).
    """
    inodes = socket_inodes(pid)
    if inodes is None:
        return None
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table) as handle:
                next(handle)  # column titles
                for line in handle:
                    fields = line.split()
                    if len(fields) > 9 and fields[9].isdigit() and int(fields[9]) in inodes:
                        ports.add(int(fields[1].rsplit(":", 1)[1], 16))
        except (OSError, StopIteration):
            continue
    return ports
