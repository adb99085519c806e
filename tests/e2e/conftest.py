"""End-to-end fixtures: start the plant (``python -m sitl``) and the FCS (``python -m fcs``) as processes, a
test-side ground client on the ground port, and ALWAYS stop every process (terminate, wait, kill), also when
the test fails. Instances come from a free-port probe so parallel runs do not collide; everything is on
127.0.0.1. Waiting is on conditions with timeouts (process exit, a message arriving), never a sleep.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pytest

from ground.launch import find_free_instance
from plumbing.dialect import mavlink2
from plumbing.ports import MAX_INSTANCE
from sitl.truthlog import load_truth_log

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "vehicles" / "paper.toml"
SIX_FAN = REPO / "configs" / "vehicles" / "six_fan.toml"
SIM_BASE, GCS_BASE, STEP = 14560, 14550, 20
STOP_TIMEOUT_S = 5.0

# `make test` runs the flights paced by the wall clock (marker realtime) two at a time after the rest: the short ones
# one after another on one worker (this group), beside the three-terminal flight of test_realtime.py, which takes
# about as long alone. (As units of their own, xdist's two units per worker put a short one behind the long one.)
SHORT_REALTIME = pytest.mark.xdist_group("short-realtime-flights")

# Streams the ground client does not need in a run (cheaper runs); see GroundClient.quiet().
NOISY_STREAMS = (
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET,
)


def free_instance() -> int:
    """An instance N whose simulation and ground ports are both free right now (above vtol-sim's own range)."""
    return find_free_instance(low=100, high=MAX_INSTANCE)


@dataclass
class Received:
    """What the ground client has heard, by kind (kept compact)."""

    faults: list[tuple[int, int]] = field(default_factory=list)  # (time_boot_ms, FAULTS as uint32)
    actuators: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (time_usec, commanded u)
    tau: list[tuple[str, int, tuple[float, float, float]]] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    params: list[tuple[str, float, int, int]] = field(default_factory=list)
    acks: list[tuple[int, int]] = field(default_factory=list)
    heartbeats: int = 0
    named: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    other: dict[str, int] = field(default_factory=dict)


class GroundClient:
    """A minimal ground station on the ground port: udpin, sysid 255 / compid 190, HEARTBEAT at 1 Hz.

    A background thread receives and records; the test thread waits on conditions with timeouts.
    """

    def __init__(self, instance: int, n_actuators: int) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self._sock.bind(("127.0.0.1", GCS_BASE + STEP * instance))
        self._sock.settimeout(0.05)
        self._m = n_actuators
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.fcs_addr: tuple[str, int] | None = None
        self.rx = Received()
        self._chunks: dict[int, list[str]] = {}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ground-client", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- receiving

    def _run(self) -> None:
        last_hb = -1.0
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except socket.timeout:
                data = b""
            except OSError:
                data = b""
            if data:
                parser = mavlink2.MAVLink(None)
                parser.robust_parsing = True
                try:
                    messages = parser.parse_buffer(data) or []
                except Exception:
                    messages = []
                with self._cond:
                    self.fcs_addr = addr
                    for msg in messages:
                        self._record(msg)
                    self._cond.notify_all()
            now = time.monotonic()
            if self.fcs_addr is not None and now - last_hb >= 1.0:
                self.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0))
                last_hb = now

    def _record(self, msg: Any) -> None:
        kind = msg.get_type()
        rx = self.rx
        if kind == "NAMED_VALUE_INT":
            if msg.name == "FAULTS":
                rx.faults.append((msg.time_boot_ms, msg.value & 0xFFFFFFFF))
            else:
                rx.named.setdefault(msg.name, []).append((msg.time_boot_ms, msg.value))
        elif kind == "ACTUATOR_OUTPUT_STATUS":
            rx.actuators.append((msg.time_usec, np.array(msg.actuator[: self._m], dtype=float)))
        elif kind == "DEBUG_VECT":
            rx.tau.append((msg.name, msg.time_usec, (msg.x, msg.y, msg.z)))
        elif kind == "STATUSTEXT":
            if msg.id == 0:
                rx.texts.append(msg.text)
            else:  # chunked (MAVLink 2): a chunk shorter than 50 characters ends the text
                self._chunks.setdefault(msg.id, []).append(msg.text)
                if len(msg.text) < 50:
                    rx.texts.append("".join(self._chunks.pop(msg.id)))
        elif kind == "PARAM_VALUE":
            rx.params.append((msg.param_id, msg.param_value, msg.param_index, msg.param_count))
        elif kind == "COMMAND_ACK":
            rx.acks.append((msg.command, msg.result))
        elif kind == "HEARTBEAT":
            rx.heartbeats += 1
        else:
            rx.other[kind] = rx.other.get(kind, 0) + 1

    def wait(self, predicate: Callable[[Received], bool], timeout_s: float, what: str) -> None:
        """Wait until ``predicate(rx)`` holds (checked under the lock); fail the test after ``timeout_s``."""
        with self._cond:
            if not self._cond.wait_for(lambda: predicate(self.rx), timeout=timeout_s):
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    def snapshot(self, getter: Callable[[Received], Any]) -> Any:
        """Read something from the records under the lock (a copy)."""
        with self._cond:
            value = getter(self.rx)
            return list(value) if isinstance(value, list) else value

    # ---------------------------------------------------------------- sending

    def send(self, msg: Any) -> None:
        if self.fcs_addr is not None:
            self._sock.sendto(msg.pack(self.mav), self.fcs_addr)

    def wait_for_fcs(self, timeout_s: float = 20.0) -> None:
        """Wait for the FCS's first HEARTBEAT (it tells us where to send)."""
        self.wait(lambda rx: rx.heartbeats > 0, timeout_s, "the FCS HEARTBEAT")

    def command(self, command: int, *params: float, timeout_s: float = 10.0) -> int:
        """COMMAND_LONG to the FCS; returns the COMMAND_ACK result."""
        p = (list(params) + [0.0] * 7)[:7]
        with self._cond:
            seen = len(self.rx.acks)
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))
        self.wait(lambda rx: any(c == command for c, _ in rx.acks[seen:]), timeout_s, f"COMMAND_ACK {command}")
        with self._cond:
            return next(r for c, r in self.rx.acks[seen:] if c == command)

    def arm(self, timeout_s: float = 10.0) -> None:
        """Arm, as a ground station does: the FCS refuses for now (TEMPORARILY_REJECTED) until it has heard the
        plant, so that answer is asked again until ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        result = self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        while result == mavlink2.MAV_RESULT_TEMPORARILY_REJECTED and time.monotonic() < deadline:
            with self._cond:  # until the next message arrives (or 0.05 s): the plant is heard within a period
                self._cond.wait(timeout=0.05)
            result = self.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert result == mavlink2.MAV_RESULT_ACCEPTED

    def param_set(self, name: str, value: float, timeout_s: float = 10.0) -> float:
        """PARAM_SET; returns the value of the PARAM_VALUE that answers it."""
        with self._cond:
            seen = len(self.rx.params)
        self.send(self.mav.param_set_encode(1, 1, name.encode(), float(value), mavlink2.MAV_PARAM_TYPE_REAL32))
        self.wait(lambda rx: any(p[0] == name for p in rx.params[seen:]), timeout_s, f"PARAM_VALUE {name}")
        with self._cond:
            return next(p[1] for p in self.rx.params[seen:] if p[0] == name)

    def set_interval(self, msg_id: int, interval_us: float) -> None:
        assert self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us) == 0

    def quiet(self) -> None:
        """Stop the streams a test does not read (keeps runs cheap); FAULTS etc. stay at 100 Hz."""
        for msg_id in NOISY_STREAMS:
            self.set_interval(msg_id, -1)

    def position_target(self, effect_s: float, *, x: float | None = None, h: float | None = None,
                        vx: float | None = None, vz: float | None = None) -> None:
        mask = 0b110111111111
        for bit, value in ((1, x), (4, h), (8, vx), (32, vz)):
            if value is not None:
                mask &= ~bit
        self.send(self.mav.set_position_target_local_ned_encode(
            int(round(effect_s * 1000)), 1, 1, mavlink2.MAV_FRAME_LOCAL_NED, mask,
            x or 0.0, 0.0, -(h or 0.0), vx or 0.0, 0.0, vz or 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()


def listen_until(instance: int, predicate: Callable[[Any], bool], timeout_s: float, what: str) -> None:
    """Listen on the ground port of ``instance``, sending nothing, until a MAVLink message from the FCS satisfies
    ``predicate``; fail after ``timeout_s``. Unlike a ground station (``vtol-gcs status``, GroundClient), a silent
    listener lets the FCS's ground-link-loss failsafe run out."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", GCS_BASE + STEP * instance))
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            sock.settimeout(remaining)
            try:
                data = sock.recv(65535)
            except socket.timeout:
                break
            if any(predicate(msg) for msg in parser.parse_buffer(data) or []):
                return
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
    finally:
        sock.close()


class Launcher:
    """Starts the processes of one test and stops them all at the end (see the ``launcher`` fixture)."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.procs: list[tuple[str, subprocess.Popen[bytes], Path]] = []
        self.grounds: list[GroundClient] = []

    def ground(self, instance: int, n_actuators: int) -> GroundClient:
        """A ground client, closed at teardown."""
        client = GroundClient(instance, n_actuators)
        self.grounds.append(client)
        return client

    def _start(self, name: str, module: str, args: list[str]) -> subprocess.Popen[bytes]:
        log = self.tmp / f"{name}.log"
        handle = open(log, "wb")
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        proc = subprocess.Popen([sys.executable, "-m", module, *args], cwd=REPO, stdout=handle,
                                stderr=subprocess.STDOUT, env=env)
        handle.close()
        self.procs.append((name, proc, log))
        return proc

    def fcs(self, instance: int, vehicle: Path, *extra: str) -> subprocess.Popen[bytes]:
        return self._start("fcs", "fcs", ["--instance", str(instance), "--vehicle", str(vehicle),
                                          "--log-level", "info", *extra])

    def gcs(self, *args: str) -> subprocess.Popen[bytes]:
        """The ground station ``python -m ground.gcs ARGS`` (output in gcs.log)."""
        return self._start("gcs", "ground.gcs", list(args))

    def sitl(self, instance: int, vehicle: Path, duration_s: float | None, *extra: str,
             speed: str = "max") -> tuple[subprocess.Popen[bytes], Path]:
        truth = self.tmp / f"truth_{len(self.procs)}.npy"
        duration = [] if duration_s is None else ["--duration", str(duration_s)]
        proc = self._start("sitl", "sitl", ["--instance", str(instance), "--vehicle", str(vehicle), "--speed", speed,
                                            *duration, "--log", str(truth), "--log-level", "info", *extra])
        return proc, truth

    def wait_exit(self, proc: subprocess.Popen[bytes], timeout_s: float) -> int:
        """Wait for ``proc`` to end by itself (e.g. the plant after --duration); fail after ``timeout_s``."""
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"process did not finish within {timeout_s} s\n{self.logs()}") from None

    def logs(self, tail: int = 30) -> str:
        out = []
        for name, _, log in self.procs:
            try:
                lines = log.read_text(errors="replace").splitlines()[-tail:]
            except OSError:
                lines = []
            out.append(f"--- {name} ({log}) ---\n" + "\n".join(lines))
        return "\n".join(out)

    def stop_all(self) -> None:
        for client in self.grounds:
            client.close()
        for _, proc, _ in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
        for _, proc, _ in reversed(self.procs):
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=STOP_TIMEOUT_S)


def start_realtime_climb(launcher: Launcher, instance: int, gcs_timeout_s: float,
                         timeout_s: float) -> tuple[subprocess.Popen, Path, subprocess.Popen, subprocess.Popen]:
    """Plant and FCS both ``--mode realtime`` on the paper vehicle, then ``vtol-gcs acm run climb_step``, returned
    once the ground station has armed: (plant, its truth log, FCS, ground station). Every wait is bounded."""
    plant, truth_path = launcher.sitl(instance, PAPER, None, "--mode", "realtime", speed="1")
    fcs = launcher.fcs(instance, PAPER, "--mode", "realtime", "--method", "ca2")
    listen_until(instance, lambda m: m.get_type() == "ACTUATOR_OUTPUT_STATUS", timeout_s, "the FCS's telemetry")
    gcs = launcher.gcs("acm", "run", str(REPO / "configs/acm/climb_step.toml"), "--instance", str(instance),
                       "--timeout", f"{gcs_timeout_s:g}")
    for _ in range(int(timeout_s / 0.2)):         # until the station has armed (bounded waits on its process)
        if "armed" in (launcher.tmp / "gcs.log").read_text(errors="replace"):
            return plant, truth_path, fcs, gcs
        with pytest.raises(subprocess.TimeoutExpired):
            gcs.wait(timeout=0.2)
    raise AssertionError(f"the ground station never armed\n{launcher.logs()}")


@pytest.fixture
def launcher(tmp_path: Path) -> Iterator[Launcher]:
    """Process launcher; every process it started is stopped at teardown, pass or fail."""
    launch = Launcher(tmp_path)
    try:
        yield launch
    finally:
        launch.stop_all()


@pytest.fixture
def instance() -> int:
    return free_instance()


@dataclass
class Run:
    """One lockstep flight: what the ground heard and the plant's truth log."""

    ground: GroundClient
    truth: dict[str, np.ndarray]
    fcs_log: str


def fly(launcher: Launcher, instance: int, vehicle: Path, duration_s: float, *, fcs_args: tuple[str, ...] = (),
        sitl_args: tuple[str, ...] = (), before_arm: Callable[[GroundClient], None] | None = None,
        during: Callable[[GroundClient], None] | None = None, n_actuators: int = 4,
        quiet: bool = True, speed: str = "max") -> Run:
    """FCS up (disarmed) -> ground configures -> plant up -> arm -> ``during`` -> plant ends -> truth log.

    Simulation time starts at arming (the FCS gates its answers), so timed setpoints and plant-side failures
    (``--fail``) happen at exact simulation times whatever the speed; what ``during`` sends untimed lands at a
    simulation time that its wall time sets (``speed``: the plant's lockstep pacing, ``max`` or a factor).
    """
    ground = launcher.ground(instance, n_actuators)
    fcs = launcher.fcs(instance, vehicle, *fcs_args)
    ground.wait_for_fcs()
    if quiet:
        ground.quiet()
    if before_arm is not None:
        before_arm(ground)
    plant, truth_path = launcher.sitl(instance, vehicle, duration_s, *sitl_args, speed=speed)
    ground.arm()
    if during is not None:
        during(ground)
    launcher.wait_exit(plant, timeout_s=60.0 + 2.0 * duration_s)
    assert fcs.poll() is None, f"FCS died\n{launcher.logs()}"
    # let the last telemetry of the run arrive: wait for the FAULTS of the final step
    final_ms = int(round((duration_s - 0.01) * 1000))
    ground.wait(lambda rx: bool(rx.faults) and rx.faults[-1][0] >= final_ms - 10, 10.0, "the last telemetry")
    log = load_truth_log(truth_path)
    truth = {f.name: getattr(log, f.name) for f in dataclasses.fields(log)}
    fcs_log = (launcher.tmp / "fcs.log").read_text(errors="replace")
    return Run(ground, truth, fcs_log)
