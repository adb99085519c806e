"""A ``vtol-sim run`` as an attacker sees it: start it, find its four UDP endpoints, watch it, always stop it.

Used by the link-attack tests (``tests/e2e/test_link_attacks.py``) and ``tools/fuzz_links.py``. The run is started
as a user starts it (``python -m ground.sim run ACM --allocator METHOD --key FILE --out DIR``), on an instance
whose ports are free. Its endpoints are found from outside, as any local process could find them, in ``/proc``
(Linux): the FCS's simulation port (14560 + 20 N) and the ground station's port (14550 + 20 N) are fixed; the
plant's socket and the FCS's ground socket are ephemeral and read from the processes' open sockets. The same
``/proc/net/udp`` rows give each socket's receive queue and the datagrams the kernel dropped on it (a full
receive buffer), so what an endpoint was sent can be told apart from what it was given.

Progress comes from ``vtol-sim``'s own progress lines on stderr (one per 10 % of the simulated duration when
stderr is not a terminal): waiting is on those lines or on the process, with timeouts, never on a fixed delay.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ground.ports import ground_port, sim_port
from ground.procs import socket_inodes

REPO = Path(__file__).resolve().parents[1]
STOP_TIMEOUT_S = 10.0
_PROGRESS = re.compile(r"\]\s+(-?\d+(?:\.\d+)?)/(\d+(?:\.\d+)?) s sim")


@dataclass(frozen=True)
class SocketRow:
    """One row of ``/proc/net/udp``."""

    inode: int
    port: int
    rx_queue_bytes: int
    drops: int


def udp_rows() -> dict[int, SocketRow]:
    """Every IPv4 UDP socket of this network namespace, by inode."""
    rows: dict[int, SocketRow] = {}
    with open("/proc/net/udp") as handle:
        next(handle)
        for line in handle:
            parts = line.split()
            port = int(parts[1].split(":")[1], 16)
            rx_queue = int(parts[4].split(":")[1], 16)
            inode = int(parts[9])
            rows[inode] = SocketRow(inode, port, rx_queue, int(parts[12]))
    return rows


def children(pid: int) -> dict[str, int]:
    """The live plant (``sitl``) and FCS (``fcs``) children of process ``pid``, by name."""
    found: dict[str, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as handle:
                stat = handle.read()
            with open(f"/proc/{entry}/cmdline", "rb") as handle:
                argv = handle.read().split(b"\0")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] == "Z" or int(fields[1]) != pid:
            continue
        for name in ("sitl", "fcs"):
            if b"-m" in argv and name.encode() in argv:
                found[name] = int(entry)
    return found


@dataclass(frozen=True)
class Endpoints:
    """The four UDP ports of a run, and the socket inode behind each (for its /proc/net/udp row)."""

    fcs_sim: int
    fcs_ground: int
    plant: int
    gcs: int
    inodes: dict[str, int]

    def port(self, role: str) -> int:
        """The port of a role (``fcs_sim``, ``fcs_ground``, ``plant``, ``gcs``)."""
        return int(getattr(self, role))

    def rows(self) -> dict[str, SocketRow | None]:
        """Each role's socket row now (None once its socket is closed)."""
        table = udp_rows()
        return {role: table.get(inode) for role, inode in self.inodes.items()}


class SimRun:
    """One ``vtol-sim run`` in a subprocess; a context manager that always stops it (and its children).

    Parameters
    ----------
    acm
        ACM name or file.
    out_dir
        ``--out`` directory.
    key_file
        ``--key`` file (None: no ``--key`` argument).
    instance
        ``--instance`` N (its ports must be free).
    speed
        ``--speed``: ``max`` or a real-time factor.
    allocator
        ``--allocator``.
    python
        The interpreter (the caller's, so its own checkout runs).
    """

    def __init__(self, acm: str | Path, out_dir: Path, *, key_file: Path | None, instance: int, speed: str = "max",
                 allocator: str = "ca2", python: str = sys.executable, extra: Sequence[str] = ()) -> None:
        self.out_dir = Path(out_dir)
        self.instance = instance
        self.argv = [python, "-m", "ground.sim", "run", str(acm), "--allocator", allocator, "--out", str(out_dir),
                     "--instance", str(instance), "--speed", speed, "--no-figures", *extra]
        if key_file is not None:
            self.argv += ["--key", str(key_file)]
        self.proc: subprocess.Popen[str] | None = None
        self.stderr_lines: list[str] = []
        self.stdout = ""
        self.sim_s = -1.0
        self.duration_s = float("nan")
        self._cond = threading.Condition()
        self._reader: threading.Thread | None = None

    # ------------------------------------------------------------------ life cycle

    def start(self) -> "SimRun":
        """Start ``vtol-sim`` (output: stdout to ``out_dir/../<name>.stdout``, stderr read line by line)."""
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen(self.argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read_stderr, name="vtol-sim-stderr", daemon=True)
        self._reader.start()
        self._out_reader = threading.Thread(target=self._read_stdout, name="vtol-sim-stdout", daemon=True)
        self._out_reader.start()
        return self

    def _read_stderr(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for line in self.proc.stderr:
            match = _PROGRESS.search(line)
            with self._cond:
                self.stderr_lines.append(line.rstrip("\n"))
                if match:
                    self.sim_s = float(match.group(1))
                    self.duration_s = float(match.group(2))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def _read_stdout(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        self.stdout = self.proc.stdout.read()

    def __enter__(self) -> "SimRun":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> int | None:
        """Stop ``vtol-sim`` if it still runs (SIGINT, then SIGTERM, then SIGKILL); its children too."""
        if self.proc is None:
            return None
        kids = children(self.proc.pid)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                continue
        for pid in kids.values():  # vtol-sim stops its children; this is only for a vtol-sim that was killed
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        if self._reader is not None:
            self._reader.join(timeout=STOP_TIMEOUT_S)
        self._out_reader.join(timeout=STOP_TIMEOUT_S)
        return self.proc.returncode

    def wait(self, timeout_s: float) -> int:
        """Wait for ``vtol-sim`` to end by itself; its exit code (raises TimeoutError after ``timeout_s``)."""
        assert self.proc is not None
        try:
            code = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"vtol-sim did not finish within {timeout_s:g} s\n{self.stderr_text()}") from None
        if self._reader is not None:
            self._reader.join(timeout=STOP_TIMEOUT_S)
        self._out_reader.join(timeout=STOP_TIMEOUT_S)
        return code

    @property
    def running(self) -> bool:
        """Whether ``vtol-sim`` is still running."""
        return self.proc is not None and self.proc.poll() is None

    def stderr_text(self) -> str:
        """Everything ``vtol-sim`` wrote on stderr so far."""
        with self._cond:
            return "\n".join(self.stderr_lines)

    # ------------------------------------------------------------------ watching

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait (on the stderr reader's notifications, re-checked every 50 ms) until ``predicate()``;
        raises TimeoutError after ``timeout_s`` or RuntimeError when ``vtol-sim`` ends first."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                if not self.running:
                    raise RuntimeError(f"vtol-sim ended (code {self.proc.returncode if self.proc else None}) "
                                       f"before {what}\n" + "\n".join(self.stderr_lines[-20:]))
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
                self._cond.wait(timeout=min(left, 0.05))

    def wait_flying(self, timeout_s: float = 90.0) -> None:
        """Wait until the vehicle is armed and simulation time runs (the first progress line)."""
        self.wait_until(lambda: self.sim_s >= 0.0, timeout_s, "the first progress line (armed)")

    def endpoints(self, timeout_s: float = 30.0) -> Endpoints:
        """The four endpoints, once both children hold their sockets."""
        assert self.proc is not None
        fcs_sim = sim_port(self.instance)
        gcs = ground_port(self.instance)
        found: Endpoints | None = None

        def look() -> bool:
            nonlocal found
            kids = children(self.proc.pid) if self.proc is not None else {}
            if "sitl" not in kids or "fcs" not in kids:
                return False
            table = udp_rows()
            fcs_rows = [table[i] for i in socket_inodes(kids["fcs"]) or () if i in table]
            plant_rows = [table[i] for i in socket_inodes(kids["sitl"]) or () if i in table]
            gcs_rows = [table[i] for i in socket_inodes(self.proc.pid) or () if i in table and table[i].port == gcs]
            sim_rows = [r for r in fcs_rows if r.port == fcs_sim]
            ground_rows = [r for r in fcs_rows if r.port not in (0, fcs_sim, gcs)]
            plant = [r for r in plant_rows if r.port not in (0, fcs_sim, gcs)]
            if len(sim_rows) != 1 or len(ground_rows) != 1 or len(plant) != 1 or len(gcs_rows) != 1:
                return False
            found = Endpoints(fcs_sim=fcs_sim, fcs_ground=ground_rows[0].port, plant=plant[0].port, gcs=gcs,
                              inodes={"fcs_sim": sim_rows[0].inode, "fcs_ground": ground_rows[0].inode,
                                      "plant": plant[0].inode, "gcs": gcs_rows[0].inode})
            return True

        self.wait_until(look, timeout_s, "the plant's and the FCS's sockets")
        assert found is not None
        return found
