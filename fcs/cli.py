"""``vtol-fcs`` (``python -m fcs``): the flight-control process.

With no flags it pairs with ``vtol-sitl`` started with no flags: paper vehicle, instance 0, lockstep.
Configuration errors print one line naming the file, the key and the reason, and exit with status 2; a port
that is already in use prints one line naming it and exits with status 6; other fatal errors exit with 1.
SIGINT / SIGTERM end the loop cleanly (sockets closed, counters logged), and so does the death of the
supervisor that passed ``--lifeline-fd`` (``plumbing.lifeline``).
"""

from __future__ import annotations

import argparse
import dataclasses
import errno
import json
import logging
import signal
import sys
import threading
from pathlib import Path
from types import FrameType
from typing import Callable

from fcs.app import FlightControlApp
from fcs.clock import MonotonicClock
from fcs.config import ESTIMATORS, load_fcs, load_vehicle
from fcs.mavlink.heartbeat import BootHeartbeat, OpenedLink
from fcs.mavlink.addresses import LinkError, gcs_url, parse_url, sim_url
from fcs.mavlink.endpoint import PLANT_COMPID, PLANT_SYSID, MavSocket
from fcs.mavlink.link import FcsLinks
from fcs.mavlink.runtime import FcsRuntime
from plumbing import startup
from plumbing.exits import EXIT_FAILED, EXIT_OK, EXIT_PORT_BUSY, EXIT_USAGE
from plumbing.keys import KeyFileError, load_key, private_outputs
from plumbing.lifeline import watch_lifeline
from plumbing.methods import METHOD_NAMES
from plumbing.ports import MAX_INSTANCE
from plumbing.stop_event import StopEvent
from plumbing.tables import ConfigError

__all__ = ["main", "build_parser"]

PROG = "vtol-fcs"
_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = _ROOT / "configs" / "fcs.toml"
DEFAULT_VEHICLE = _ROOT / "configs" / "vehicles" / "paper.toml"

LOGGER = logging.getLogger(PROG)


class UsageError(Exception):
    """A command-line error (exit status 2)."""


class PortBusy(Exception):
    """A link's port is in use (exit status 6); the message names it."""


def _open(what: str, url: str, key: bytes | None = None,
          accept_ids: frozenset[tuple[int, int]] | None = None, opened: OpenedLink | None = None) -> MavSocket:
    try:
        return MavSocket(url, key=key, accept_ids=accept_ids, opened=opened)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise PortBusy(f"{what} {url}: port {parse_url(url).port} is in use") from None
        raise


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


MAX_SPIN_US = 10_000


def _bounded_int(name: str, high: int) -> Callable[[str], int]:
    """An argparse ``type``: an integer in 0..``high``, refused as "NAME must be an integer / in 0..HIGH"."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer (got {text!r})") from None
        if not 0 <= value <= high:
            raise argparse.ArgumentTypeError(f"{name} must be in 0..{high} (got {value})")
        return value
    return parse


_spin_us = _bounded_int("--spin-us", MAX_SPIN_US)
_instance = _bounded_int("instance", MAX_INSTANCE)


def _url(text: str) -> str:
    try:
        parse_url(text)
    except LinkError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``vtol-fcs``."""
    p = _Parser(prog=PROG, description="Flight-control process of the VTOL SITL stack (MAVLink 2).")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="FCS settings (configs/fcs.toml)")
    p.add_argument("--vehicle", type=Path, default=DEFAULT_VEHICLE, help="vehicle file (configs/vehicles/*.toml)")
    p.add_argument("--instance", type=_instance, default=0,
                   help="instance N: simulation udpin 14560 + 20 N, ground udpout 14550 + 20 N")
    p.add_argument("--sim", type=_url, default=None, help="simulation link URL (overrides --instance)")
    p.add_argument("--gcs", type=_url, default=None, help="ground link URL (overrides --instance)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--spin-us", type=_spin_us, default=0,
                   help="lockstep: busy-poll the links this many microseconds before blocking (0 = block at once; "
                        "docs/decisions/wire.md WIR-15)")
    p.add_argument("--method", choices=METHOD_NAMES, default=None, help="allocator (overrides the config)")
    p.add_argument("--estimator", choices=ESTIMATORS, default=None,
                   help="truth: fly on the plant's ODOMETRY; ekf: on the estimate from HIL_SENSOR/HIL_GPS "
                        "(overrides [estimation] estimator)")
    p.add_argument("--armed", action="store_true", help="arm at start (lockstep: simulation time starts at once)")
    p.add_argument("--lifeline-fd", type=int, default=None,
                   help="end when this pipe reads EOF (the supervisor died; see plumbing.lifeline)")
    p.add_argument("--key", type=Path, default=None,
                   help="MAVLink 2 signing key file (first line the passphrase, mode 0600): sign everything, accept "
                        "only frames signed with it on both links")
    p.add_argument("--stats", type=Path, default=None,
                   help="write the link counters and the whole-run loop statistics to this JSON file at exit")
    p.add_argument("--log-level", default="info", choices=("debug", "info", "warning", "error"))
    return p


def _install_stop_handlers(stop: threading.Event) -> None:
    def handler(signum: int, frame: FrameType | None) -> None:
        del frame
        LOGGER.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run(args: argparse.Namespace, stop: threading.Event, boot: BootHeartbeat | None = None) -> None:
    """Load the configuration, open both links (the ground link taken over from ``boot`` when it sent the
    start-up HEARTBEATs there) and run the loop until ``stop`` is set."""
    vehicle = load_vehicle(args.vehicle)
    config = load_fcs(args.config)
    key = load_key(args.key) if args.key is not None else None
    if key is not None:
        private_outputs()  # a signed run's stats are the owner's only
    app = FlightControlApp(vehicle, config, method=args.method, armed=args.armed, estimator=args.estimator,
                           realtime=args.mode == "realtime")
    if key is None:
        LOGGER.warning("no --key: the links are not signed (any local process can command this FCS)")
    sim = _open("simulation link", args.sim or sim_url(args.instance), key=key,
                accept_ids=frozenset({(PLANT_SYSID, PLANT_COMPID)}))
    url = args.gcs or gcs_url(args.instance)
    try:
        gcs = _open("ground link", url, key=key, opened=boot.take(url, key) if boot is not None else None)
    except (OSError, PortBusy):
        sim.close()
        raise
    links = FcsLinks(app, sim, gcs)
    runtime = FcsRuntime(links, stop, spin_s=args.spin_us * 1e-6)
    started = startup.finish()  # everything built: start-up objects frozen out of the collector (plumbing/startup.py)
    LOGGER.info("vehicle %s, allocator %s, mode %s, estimator %s, %s", vehicle.name, app.method, args.mode,
                app.control.estimator_kind, "armed" if args.armed else "disarmed (arm to start)")
    LOGGER.info("start-up: %.2f s CPU, %d objects frozen, %d collections", started.cpu_s, started.frozen_objects,
                started.collections)
    try:
        if args.mode == "lockstep":
            runtime.run_lockstep()
        else:
            runtime.run_realtime(MonotonicClock())
    finally:
        s = runtime.stats.summary()
        report = links.report()
        LOGGER.info("stopped: %s; bad packets sim=%d ground=%d; steps=%d overruns=%d skipped=%d "
                    "compute median %.0f us p99 %.0f us max %.0f us, period error median %.0f us p99 %.0f us "
                    "max %.0f us (whole run)", links.counters.summary(), sim.bad_packets, gcs.bad_packets, s.steps,
                    s.overruns, s.skipped_ticks, s.compute_median_s * 1e6, s.compute_p99_s * 1e6,
                    s.compute_max_s * 1e6, s.period_error_median_s * 1e6, s.period_error_p99_s * 1e6,
                    s.period_error_max_s * 1e6)
        LOGGER.info("links: sim %s; ground %s; rejected %d",
                    " ".join(f"{k}={v}" for k, v in report["sim_link"].items()),
                    " ".join(f"{k}={v}" for k, v in report["ground_link"].items()), report["rejected"])
        if args.stats is not None:
            report["loop"] = dataclasses.asdict(s)  # the whole-run scheduler statistics (seconds)
            report["busy_poll"] = runtime.busy.report()  # lockstep's spins, the time others took (WIR-25)
            report["start_up"] = started.as_dict()
            try:
                args.stats.write_text(json.dumps(report, indent=1) + "\n")
            except OSError as exc:
                LOGGER.error("cannot write %s: %s", args.stats, exc.strerror or exc)
        sim.close()
        gcs.close()


def main(argv: list[str] | None = None, boot: BootHeartbeat | None = None) -> int:
    """Entry point of ``vtol-fcs``; returns the exit status. ``boot``: the start-up HEARTBEAT already sending on
    the ground link (``python -m fcs``), stopped here whatever happens."""
    try:
        return _main(argv, boot)
    finally:
        if boot is not None:
            boot.stop()


def _error(exc: BaseException, code: int) -> int:
    """Print ``exc`` as the one-line error on stderr; ``code``, the exit code it gives."""
    print(f"{PROG}: error: {exc}", file=sys.stderr)
    return code


def _main(argv: list[str] | None, boot: BootHeartbeat | None) -> int:
    stop = StopEvent()  # a signal's stop wakes the lockstep loop's wait at once (plumbing/stop_event.py)
    _install_stop_handlers(stop)  # first: a signal during start-up then ends the process cleanly, no traceback
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        return _error(exc, EXIT_USAGE)
    logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s", stream=sys.stderr)
    if args.lifeline_fd is not None:
        try:
            watch_lifeline(args.lifeline_fd)
        except ValueError as exc:
            return _error(exc, EXIT_USAGE)
    try:
        run(args, stop, boot)
    except (ConfigError, KeyFileError, LinkError, ValueError) as exc:
        return _error(exc, EXIT_USAGE)
    except PortBusy as exc:
        return _error(exc, EXIT_PORT_BUSY)
    except OSError as exc:
        return _error(exc, EXIT_FAILED)
    return EXIT_OK
