"""``vtol-sitl`` (also ``python -m sitl``): run the plant as a MAVLink SITL process.

Lockstep (default): the plant owns time and integrates step k only after the FCS has answered the state of
step k; ``--speed`` paces it against the wall clock. Real time: the plant integrates on the wall clock and
uses the newest command. See ``sitl.link`` and docs/architecture.md §4-§5. With ``--sensors FILE`` the plant
sends noisy IMU, barometer and GPS readings (``sitl.sensors``) instead of its true state; ``--seed`` overrides
the file's seed.

Exit codes: 0 after ``--duration`` or on SIGINT/SIGTERM (the truth log is complete), 2 for bad arguments or
configuration, 4 when the truth log cannot be written (bad directory, disk full: the rows written before stay
readable, see ``sitl.truthlog``), 6 when the socket's port is in use, 1 for other fatal errors. A fatal error
prints one line, ``vtol-sitl: error: <reason>`` (naming the file for exit 4, the URL for exit 6), on stderr.
The plant also stops cleanly when the supervisor that passed ``--lifeline-fd`` dies (``plumbing.lifeline``).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import logging
import math
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import numpy as np

from sitl.clock import LockstepPacer, MonotonicClock, RealTimeTicker
from sitl.config import PlantVehicle, load_vehicle
from sitl.failures import KIND_NAMES, UNIT_NAMES, failure_label
from plumbing import startup
from plumbing.plant_files import PlantConfigError, SensorConfig, load_sensors
from plumbing.lifeline import watch_lifeline
from plumbing.dialect import mavlink2
from sitl.sensors import SensorSuite
from sitl.steps import CONTROL_PERIOD_S, step_count
from sitl.failure_requests import FailureQueue, FailureRequest, FailureRequestError, make_failure_request
from sitl.link import LinkCounters, PlantEndpoint, sim_url_for_instance
from sitl.loops import DEFAULT_RESEND_MIN_S, DEFAULT_RESEND_TIMEOUT_S, LoopSettings, run_lockstep, run_realtime
from sitl.transport import LossyTransport, UdpTransport
from plumbing.affinity import pin_lockstep
from plumbing.exits import EXIT_FAILED, EXIT_OK, EXIT_OUTPUT, EXIT_PORT_BUSY, EXIT_USAGE
from plumbing.keys import KeyFileError, load_key, private_outputs
from plumbing.ports import MAX_INSTANCE
from plumbing.stop_event import StopEvent
from plumbing.tables import ConfigError
from sitl.truthlog import TruthLog, TruthLogError

BOOT_HEARTBEAT = (mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_BOOT, 3)
"""The plant's start-up HEARTBEAT (type, autopilot, base_mode, custom_mode, system_status, mavlink_version): a
simulator, not an autopilot, booting."""

LOGGER = logging.getLogger("sitl.cli")
PROG = "vtol-sitl"
DEFAULT_VEHICLE = Path(__file__).resolve().parent.parent / "configs" / "vehicles" / "paper.toml"


class UsageError(ValueError):
    """A bad command-line value (exit code 2)."""


class OutputError(RuntimeError):
    """The truth log cannot be written (exit code 4); the message names the file."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


@dataclass(frozen=True)
class FailureSpec:
    """One ``--fail T:UNIT:TYPE:INSTANCE[:FACTOR]`` as parsed, before it is checked against the vehicle."""

    time_s: float
    unit: int
    failure_type: int
    instance: int
    factor: float


def parse_speed(text: str) -> float | None:
    """``max`` -> None (no pacing); otherwise a finite real-time factor > 0."""
    if text.strip().lower() == "max":
        return None
    return _checked(text, float, lambda v: v > 0.0, "--speed must be 'max' or a number > 0")


def _checked(text: str, convert: type, ok: Callable[[float], bool], expected: str) -> float:
    """``convert(text)`` if it is finite and ``ok``; otherwise an ArgumentTypeError saying what was ``expected``."""
    try:
        value = convert(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{expected} (got {text!r})") from exc
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"{expected} (got {text!r})")
    return value


def _nonnegative_seconds(text: str) -> float:
    return _checked(text, float, lambda v: v >= 0.0, "expected seconds >= 0")


def _instance(text: str) -> int:
    return int(_checked(text, int, lambda v: 0 <= v <= MAX_INSTANCE, f"--instance must be an integer 0..{MAX_INSTANCE}"))


def _seed(text: str) -> int:
    return int(_checked(text, int, lambda v: 0 <= v < 2**63, "--seed must be an integer >= 0"))


def _log_path(text: str) -> Path:
    path = Path(text)
    if path.suffix != ".npy":
        raise argparse.ArgumentTypeError(f"--log must name a .npy file (got {text!r}); the constants go beside it, "
                                         "in the same name with .json")
    return path


def _loss(text: str) -> float:
    return _checked(text, float, lambda v: 0.0 <= v < 1.0, "--sim-loss must be a fraction in [0, 1)")


MAX_SPIN_US = 10_000


def _spin_us(text: str) -> int:
    return int(_checked(text, int, lambda v: 0 <= v <= MAX_SPIN_US, f"--spin-us must be an integer 0..{MAX_SPIN_US}"))


def _positive(text: str) -> float:
    return _checked(text, float, lambda v: v > 0.0, "expected a number > 0")


def parse_initial(text: str) -> np.ndarray:
    """``"u,w,q,theta_deg,x,h"`` (m/s, m/s, rad/s, deg, m, m) -> state [u, w, q, theta, x, z] (z = -h)."""
    parts = text.split(",")
    if len(parts) != 6:
        raise argparse.ArgumentTypeError(f"--initial needs 6 comma-separated values u,w,q,theta_deg,x,h (got {text!r})")
    try:
        u, w, q, theta_deg, x, h = (float(p) for p in parts)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--initial values must be numbers (got {text!r})") from exc
    state = np.array([u, w, q, math.radians(theta_deg), x, -h])
    if not np.all(np.isfinite(state)):
        raise argparse.ArgumentTypeError(f"--initial values must be finite (got {text!r})")
    return state


def _physics_dt_ms(text: str) -> float:
    """A physics step in ms that divides the control period (checked before anything starts)."""
    value = _positive(text)
    try:
        step_count(CONTROL_PERIOD_S, value * 1e-3, "the control period")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (got {text!r})") from None
    return value


def parse_failure(text: str) -> FailureSpec:
    """``T:UNIT:TYPE:INSTANCE[:FACTOR]``: T sim seconds >= 0, UNIT thrust|tilt|101|102,
    TYPE ok|off|stuck|wrong|slow or its MAVLink number, INSTANCE 1-based (0 = all), FACTOR for WRONG/SLOW."""
    parts = text.split(":")
    if len(parts) not in (4, 5):
        raise argparse.ArgumentTypeError(f"--fail must be T:UNIT:TYPE:INSTANCE[:FACTOR] (got {text!r})")
    try:
        time_s = float(parts[0])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--fail time must be a number of seconds (got {parts[0]!r})") from exc
    if not (math.isfinite(time_s) and time_s >= 0.0):
        raise argparse.ArgumentTypeError(f"--fail time must be >= 0 s (got {parts[0]!r})")
    unit_text = parts[1].strip().lower()
    if unit_text in UNIT_NAMES:
        unit = int(UNIT_NAMES[unit_text])
    elif unit_text.isdigit():
        unit = int(unit_text)
    else:
        raise argparse.ArgumentTypeError(f"--fail unit must be thrust, tilt, 101 or 102 (got {parts[1]!r})")
    type_text = parts[2].strip()
    if type_text.isdigit():
        failure_type = int(type_text)
    elif type_text.lower() in KIND_NAMES:
        failure_type = int(KIND_NAMES[type_text.lower()])
    else:
        raise argparse.ArgumentTypeError(f"--fail type must be ok, off, stuck, wrong, slow or a number (got {parts[2]!r})")
    try:
        instance = int(parts[3])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--fail instance must be an integer (got {parts[3]!r})") from exc
    factor = 0.0
    if len(parts) == 5:
        try:
            factor = float(parts[4])
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"--fail factor must be a number (got {parts[4]!r})") from exc
    return FailureSpec(time_s, unit, failure_type, instance, factor)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``vtol-sitl``."""
    parser = _Parser(prog=PROG, description="Plant process of the VTOL SITL stack (MAVLink 2, lockstep or real time).")
    parser.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE, help="vehicle file (configs/vehicles/*.toml)")
    parser.add_argument("--truth", type=Path, default=None, help="plant-only truth override file (configs/plant/*.toml)")
    parser.add_argument("--instance", type=_instance, default=0, help=f"instance N (0..{MAX_INSTANCE}): FCS port 14560 + 20 N")
    parser.add_argument("--connect", default=None, help="pymavlink URL, overrides the instance default (udpout:127.0.0.1:14560)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    parser.add_argument("--speed", type=parse_speed, default=1.0, help="lockstep pacing: 1 = real time, max, or a factor")
    parser.add_argument("--duration", type=_nonnegative_seconds, default=None, help="simulated seconds (default: until stopped)")
    parser.add_argument("--initial", type=parse_initial, default=None,
                        help="initial state u,w,q,theta_deg,x,h (default: trimmed hover at h = 1000 m)")
    parser.add_argument("--log", type=_log_path, default=None,
                        help="truth log to stream (.npy, plus its .json of constants; see sitl.truthlog)")
    parser.add_argument("--fail", type=parse_failure, action="append", default=[],
                        help="T:UNIT:TYPE:INSTANCE[:FACTOR], repeatable (T in sim seconds)")
    parser.add_argument("--physics-dt-ms", type=_physics_dt_ms, default=1.0, help="physics step in ms (divides 10 ms)")
    parser.add_argument("--resend-timeout", type=_positive, default=DEFAULT_RESEND_TIMEOUT_S,
                        help="lockstep: the longest wait in seconds before the state is re-sent (the timeout "
                             "follows the measured round trip, doubling per re-send up to this)")
    parser.add_argument("--spin-us", type=_spin_us, default=0,
                        help="lockstep: busy-poll for the FCS's answer this many microseconds before blocking "
                             "(0 = block at once; docs/decisions/wire.md WIR-15)")
    parser.add_argument("--resend-min", type=_positive, default=DEFAULT_RESEND_MIN_S,
                        help="lockstep: the shortest re-send timeout in seconds")
    parser.add_argument("--key", type=Path, default=None,
                        help="MAVLink 2 signing key file (first line the passphrase, mode 0600): sign everything, "
                             "accept only frames signed with it")
    parser.add_argument("--allow-inject", action="store_true",
                        help="take MAV_CMD_INJECT_FAILURE from any sender, not only the FCS (tests)")
    parser.add_argument("--sim-loss", type=_loss, default=0.0,
                        help="drop this fraction of the simulation-link datagrams in both directions (tests)")
    parser.add_argument("--loss-seed", type=int, default=0, help="seed of the --sim-loss draws")
    parser.add_argument("--stats", type=Path, default=None, help="write the link counters to this JSON file at exit")
    parser.add_argument("--sensors", type=Path, default=None,
                        help="sensor file (configs/plant/sensors_default.toml): send HIL_SENSOR/HIL_GPS, not ODOMETRY")
    parser.add_argument("--seed", type=_seed, default=None, help="sensor noise seed (overrides the sensor file's)")
    parser.add_argument("--lifeline-fd", type=int, default=None,
                        help="end when this pipe reads EOF (the supervisor died; see plumbing.lifeline)")
    parser.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    return parser


def failure_requests(specs: list[FailureSpec], vehicle: PlantVehicle,
                     gps_available: bool = False) -> list[FailureRequest]:
    """Check ``--fail`` specs against the vehicle, exactly as MAV_CMD_INJECT_FAILURE would be.

    Raises
    ------
    UsageError
        A spec the plant would not accept.
    """
    requests = []
    for spec in specs:
        try:
            requests.append(
                make_failure_request(
                    spec.unit, spec.failure_type, spec.instance, spec.factor, spec.time_s, vehicle.u_min, vehicle.u_max,
                    gps_available,
                )
            )
        except FailureRequestError as exc:
            raise UsageError(f"--fail {spec.time_s:g}:{failure_label(spec.unit, spec.failure_type)}:{spec.instance}: "
                             f"{exc}") from exc
    return requests


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM set ``stop`` (the loop then ends cleanly); the previous handlers are
    restored on the way out."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        LOGGER.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    previous = {signum: signal.signal(signum, handler) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


class InstanceBusy(OSError):
    """Another vtol-sitl already serves this FCS address (two plants would answer one FCS)."""


@contextlib.contextmanager
def instance_claim(url: str) -> Iterator[None]:
    """Hold the plant's claim on the FCS address ``url`` while inside: a second ``vtol-sitl`` for the same
    address refuses to start (an abstract-namespace Unix socket: released by the kernel when the process ends,
    however it ends; where the platform has none, nothing is claimed).

    Raises
    ------
    InstanceBusy
        When another process holds the claim.
    """
    claim = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) if hasattr(socket, "AF_UNIX") else None
    try:
        if claim is not None and sys.platform.startswith("linux"):
            try:
                claim.bind("\0vtol-sitl " + url)
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:
                    raise
                raise InstanceBusy(f"another vtol-sitl already runs for the FCS at {url} (the same --instance): "
                                   "stop it first, or use another --instance") from None
        yield
    finally:
        if claim is not None:
            claim.close()


def run(args: argparse.Namespace, stop: threading.Event) -> LinkCounters:
    """Build the plant and the endpoint from parsed arguments and run until done, ``stop`` is set, or
    SIGINT/SIGTERM arrives (the truth log is written in every case)."""
    if args.mode == "realtime" and args.speed != 1.0:
        raise UsageError("--speed applies to lockstep only (real time runs at 1x)")
    url = args.connect if args.connect is not None else sim_url_for_instance(args.instance)
    if args.log is not None and not args.log.parent.is_dir():
        raise OutputError(f"cannot write the truth log {args.log}: no such directory {args.log.parent}")
    if args.resend_min > args.resend_timeout:
        raise UsageError(f"--resend-min {args.resend_min:g} exceeds --resend-timeout {args.resend_timeout:g}")
    key = load_key(args.key) if args.key is not None else None
    vehicle = load_vehicle(args.vehicle, args.truth)  # a bad file is reported whether the instance is free or not
    sensor_config = None
    if args.sensors is not None:
        sensor_config = load_sensors(args.sensors)
        if args.seed is not None:
            sensor_config = sensor_config.with_seed(args.seed)
    elif args.seed is not None:
        raise UsageError("--seed needs --sensors (it seeds the sensor noise)")
    with instance_claim(url):
        return _run(args, stop, url, key, vehicle, sensor_config)


def _run(args: argparse.Namespace, stop: threading.Event, url: str, key: bytes | None, vehicle: PlantVehicle,
         sensor_config: SensorConfig | None) -> LinkCounters:
    if key is not None:
        private_outputs()  # a signed run's truth log and stats are the owner's only
    counters = LinkCounters()
    queue = FailureQueue()
    if key is None:
        LOGGER.warning("no --key: the simulation link is not signed (any local process can talk to the plant)")
    udp = UdpTransport(url, spin_s=args.spin_us * 1e-6 if args.mode == "lockstep" else 0.0,
                       wake=stop if isinstance(stop, StopEvent) else None)  # a stop ends a wait on the socket
    transport: UdpTransport | LossyTransport = udp
    if args.sim_loss > 0.0:
        transport = LossyTransport(udp, args.sim_loss, args.loss_seed)
    endpoint = PlantEndpoint(url, np.array(vehicle.u_min), np.array(vehicle.u_max), queue, counters,
                             transport=transport, key=key, allow_inject=args.allow_inject,
                             gps_available=sensor_config is not None)
    try:
        # The first HEARTBEAT (MAV_STATE_BOOT) before the physics is imported (docs/decisions/wire.md
        # WIR-9); past the loss model, whose seeded draws stay those of the step traffic.
        udp.send(endpoint.codec.encode_values(mavlink2.MAVLink_heartbeat_message, BOOT_HEARTBEAT))
        return _fly(args, stop, url, vehicle, sensor_config, endpoint, queue, counters)
    finally:
        endpoint.close()


def _fly(args: argparse.Namespace, stop: threading.Event, url: str, vehicle: PlantVehicle,
         sensor_config: SensorConfig | None, endpoint: PlantEndpoint, queue: FailureQueue,
         counters: LinkCounters) -> LinkCounters:
    # The physics imports scipy and numba and loads its compiled kernels (docs/performance.md, "Start-up"): only once
    # the configuration is known to be good, so that a bad file is reported at once.
    from sitl.plant import Plant, hover_trim

    trim_state, trim_u = hover_trim(vehicle)
    initial_state = trim_state if args.initial is None else args.initial
    plant = Plant(vehicle, physics_dt_s=args.physics_dt_ms * 1e-3, initial_state=initial_state, initial_u=trim_u)
    for request in failure_requests(args.fail, vehicle, sensor_config is not None):
        queue.push(request)
    sensors = None if sensor_config is None else SensorSuite(sensor_config, vehicle.gravity_m_per_s2)
    settings = LoopSettings(
        u_min=np.array(vehicle.u_min),
        u_max=np.array(vehicle.u_max),
        initial_u=np.array(trim_u),
        duration_s=args.duration,
        resend_timeout_s=args.resend_timeout,
        resend_min_s=args.resend_min,
    )
    try:
        recorder = TruthLog(args.log, vehicle, private=args.key is not None) if args.log is not None else None
    except TruthLogError as exc:
        raise OutputError(exc.strerror) from exc
    started = startup.finish()  # everything built: start-up objects frozen out of the collector (plumbing/startup.py)
    try:
        LOGGER.info("plant %r on %s, %s mode, speed %s, %s", vehicle.name, url, args.mode,
                    "max" if args.speed is None else f"{args.speed:g}",
                    "true state (ODOMETRY)" if sensor_config is None
                    else f"sensors {sensor_config.path} seed {sensor_config.seed}")
        LOGGER.info("start-up: %.2f s CPU, %d objects frozen, %d collections", started.cpu_s,
                    started.frozen_objects, started.collections)
        clock = MonotonicClock()
        with stop_on_signals(stop):
            if args.mode == "lockstep":
                if args.spin_us > 0:  # busy-polling: one run on the machine, the FCS on another core (plumbing/affinity.py)
                    pin_lockstep("plant", int(url.rsplit(":", 1)[1]))
                pacer = LockstepPacer(args.speed, clock)
                run_lockstep(plant, endpoint, queue, settings, pacer, clock, stop, recorder, sensors)
            else:
                run_realtime(plant, endpoint, queue, settings, RealTimeTicker(clock), stop, recorder, sensors)
    except TruthLogError as exc:
        raise OutputError(exc.strerror) from exc
    finally:
        try:
            if recorder is not None:
                recorder.close()
        except TruthLogError as exc:
            raise OutputError(exc.strerror) from exc
        finally:
            LOGGER.info("counters: %s", counters.summary())
            if args.stats is not None:
                busy = getattr(endpoint.transport, "busy", None)  # a UDP transport's busy-poll window
                write_stats(args.stats, counters, started, None if busy is None else busy.report())
    return counters


def write_stats(path: Path, counters: LinkCounters, started: startup.StartUp | None = None,
                busy_poll: dict[str, float] | None = None) -> None:
    """The link counters, what the start-up cost (:mod:`plumbing.startup`) and the busy-poll counters
    (:mod:`plumbing.busy_poll`), as JSON (``--stats``); a write error is logged, never fatal at exit."""
    report: dict[str, object] = {"sim_link": counters.as_dict()}
    if started is not None:
        report["start_up"] = started.as_dict()
    if busy_poll is not None:
        report["busy_poll"] = busy_poll
    try:
        path.write_text(json.dumps(report, indent=1) + "\n")
    except OSError as exc:
        LOGGER.error("cannot write %s: %s", path, exc.strerror or exc)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``vtol-sitl``; returns the exit code. No garbage collection until the loop starts
    (:mod:`plumbing.startup`; ``python -m sitl`` pauses it from its first line)."""
    with startup.paused():
        return _main(argv)


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    logging.basicConfig(
        level=getattr(logging, args.log_level.upper()),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
        stream=sys.stderr,
    )
    if args.lifeline_fd is not None:
        try:
            watch_lifeline(args.lifeline_fd)
        except ValueError as exc:
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
    stop = StopEvent()
    try:
        with stop_on_signals(stop):  # from here on a signal only ends the loop (no traceback during start-up)
            run(args, stop)
    except (ConfigError, PlantConfigError, UsageError, KeyFileError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OutputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_OUTPUT
    except InstanceBusy as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_PORT_BUSY
    except (OSError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        cause = exc if isinstance(exc, OSError) and exc.errno is not None else exc.__cause__
        return EXIT_PORT_BUSY if isinstance(cause, OSError) and cause.errno == errno.EADDRINUSE else EXIT_FAILED
    return EXIT_OK
