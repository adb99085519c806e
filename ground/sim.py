"""``vtol-sim`` (also ``python -m ground.sim``): fly an ACM in SITL, record it, analyse it, draw it.

::

    vtol-sim run ACM --allocator METHOD [--vehicle FILE] [--speed max|F] [--truth FILE] [--seed N]
                 [--sensors FILE|default] [--fail T:UNIT:TYPE:INSTANCE[:FACTOR]]... --out DIR
    vtol-sim compare ACM [--methods pinv,ca1,ca2,ca3] [--vehicle FILE] [--speed max|F] [--sensors FILE|default]
                 --out DIR
    vtol-sim campaign FILE --out DIR [--scheduler ADDRESS] [--workers N] [--resume] [--keep all|failed|none]

``run`` locks ``DIR`` (:mod:`ground.outdir`), checks that every port of the instance is free, launches the plant
(``python -m sitl``, lockstep, ``--log DIR/truth.npy``, ``--duration`` of the ACM) and the FCS
(``python -m fcs --method METHOD``) on a free instance number, waits for the HEARTBEAT of the FCS it started
(its source port must be a socket of that process) before it sends anything, uploads the ACM timeline through the
ground link before arming (timed setpoints confirmed by SP_QUEUED, failures acknowledged), arms (simulation time
starts), shows the progress on stderr, records ``DIR/flight.tlog``, stops both processes, and writes the figures
(:mod:`ground.figures`), ``DIR/summary.json`` and a Table 5 style table (:mod:`ground.analysis`).
``--truth FILE`` gives the plant a truth override (model mismatch, ``configs/plant/*.toml``; the FCS never reads it);
``--fail`` adds a physical failure to the ACM's timeline, exactly as a ``fail`` event of the file would (injected
through the FCS at simulation time T); ``--seed N`` is the seed of the run's random draws, recorded in
``summary.json`` (``run.seed``). A campaign run (:mod:`ground.campaign`) is reproduced alone with these three.
``--sensors FILE`` (``default``: ``configs/plant/sensors_default.toml``) gives the plant its sensor models (it then
sends HIL_SENSOR / HIL_GPS, seeded by ``--seed`` when given) and starts the FCS with ``--estimator ekf``; the
summary then has an ``estimation`` section and the figures an ``estimation.png``.
``compare`` flies each method into ``DIR/<method>/`` and adds ``DIR/compare_*.png`` and ``DIR/summary.json`` with
all of them. ``campaign`` flies many runs on dask.distributed (:mod:`ground.campaign.cli`).

The processes are always stopped (also on Ctrl-C, SIGTERM, or when one crashes: the exit code is then non-zero
and the message names the process, its exit code and its last output lines; the full output is in
``DIR/sitl.log`` and ``DIR/fcs.log``); if ``vtol-sim`` itself is killed, they stop by themselves (their lifeline,
:mod:`ground.procs`). Exit codes (:mod:`ground.cli`): 0 done, 1 failed run, 2 bad arguments or ACM file, 3 run
done but ``--check`` found a violation, a missed final target or a rejected setpoint, 4 an output cannot be
written (bad ``--out``, disk full; the message names the path, the files written so far are kept), 5 another run
holds ``--out``, 6 a port of the instance is in use (the message names it), 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import logging
import math
import os
import random
import secrets
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence, TextIO

from ground.acm import (
    ACM_DIR,
    FAILURE_TYPES,
    FAILURE_UNITS,
    Acm,
    AcmError,
    REPO_ROOT,
    VehicleLimits,
    failure_event,
    load_acm,
    load_vehicle_limits,
    plant_failures,
    resolve_acm,
    with_events,
)
from ground.analysis import (
    AnalysisError,
    RunSummary,
    format_table,
    load_truth,
    mask_untracked_references,
    read_flight_log,
    summarise,
    write_summary_json,
)
from ground.campaign import cli as campaign_cli
from ground.cli import (
    EXIT_CHECK,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_LOCKED,
    EXIT_OK,
    EXIT_OUTPUT,
    EXIT_PORT_BUSY,
    EXIT_USAGE,
    Interrupted,
    Parser,
    UsageError,
    integer_option,
    parse_args,
    signals_interrupt,
)
from ground.figures import FigurePool, RunData, event_markers, write_figures
from ground.gcs import METHOD_CODES, arm, check_method, upload_timeline, wait_plant
from ground.limits import LimitsError, first_problem, from_fcs_config
from ground.link import GroundLink, LinkError, LinkStats, ground_port, sim_port
from ground.outdir import OutDirError, OutDirLock, OutDirLocked
from ground.procs import ProcessCrashed, Supervisor, child_env, udp_port_free
from ground.wire import KeyFileError, load_key

LOG = logging.getLogger(__name__)
PROG = "vtol-sim"
FCS_CONFIG = REPO_ROOT / "configs" / "fcs.toml"
DEFAULT_SENSORS = REPO_ROOT / "configs" / "plant" / "sensors_default.toml"
METHODS = tuple(METHOD_CODES)
STEP_S = 0.01
MAX_INSTANCE = 500


class SimError(RuntimeError):
    """A run could not be completed (the message says why)."""


class PortBusy(SimError):
    """A port of the instance is in use, or a process we did not start answers there (exit 6)."""


class OutputError(SimError):
    """An output file cannot be written (exit 4); the message names it."""


# Child exit codes that mean the same as ours (sitl/cli.py, fcs/cli.py): reported with that code, in one line.
CHILD_EXIT_CODES = {EXIT_OUTPUT: OutputError, EXIT_PORT_BUSY: PortBusy}
# errno values of a failed write that are the output's fault (not a bug): reported as exit 4.
OUTPUT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG, errno.EIO, errno.EACCES,
                           errno.EPERM, errno.ENOTDIR, errno.ENOENT})


@dataclass(frozen=True)
class SimSettings:
    """How to fly: pacing, instance, timeouts."""

    speed: str = "max"                 # "max" or a real-time factor as text ("1", "3", ...)
    instance: int | None = None        # None: the first free one from a random start
    fcs_config: Path = FCS_CONFIG
    startup_timeout_s: float = 60.0    # process start-up until the FCS's first heartbeat (BOOT comes in < 1 s)
    boot_timeout_s: float = 300.0      # ... until its ready heartbeat, while BOOT ones come (a cold kernel cache)
    stall_timeout_s: float = 30.0      # wall seconds without simulation progress
    progress: bool = True
    truth_override: Path | None = None  # the plant's truth override file (model mismatch), None: the vehicle file
    seed: int | None = None            # seed of the run's random draws (recorded in summary.json)
    sensors: Path | None = None        # the plant's sensor file: the FCS then flies on its EKF
    key_file: Path | None = None       # signing key file; None: a fresh random key for each run
    sim_loss: float = 0.0              # fraction of simulation-link datagrams the plant drops (each direction)
    spin_us: int = 0                   # lockstep busy-poll window of the plant and the FCS (0: they block)
    loss_seed: int = 0


@dataclass(frozen=True)
class FlightRecord:
    """What a flight left behind."""

    out_dir: Path
    tlog: Path
    truth: Path
    instance: int
    link: LinkStats
    wall_s: float
    sim_s: float
    arm_wall_s: float = 0.0
    """Wall seconds from launching the processes to the arm command being accepted."""
    flight_wall_s: float = 0.0
    """Wall seconds from arming to the last step's telemetry."""
    process_links: dict = field(default_factory=dict)  # the plant's and the FCS's --stats (link counters)


@dataclass(frozen=True)
class RunOutcome:
    """One run: its record and its summary."""

    method: str
    record: FlightRecord
    summary: RunSummary
    data: RunData


# ---------------------------------------------------------------------------------------------- processes
def parse_speed(text: str) -> str:
    """``max`` or a finite factor > 0, returned as the plant's ``--speed`` text."""
    if text.strip().lower() == "max":
        return "max"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed must be 'max' or a number > 0 (got {text!r})") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"--speed must be 'max' or a number > 0 (got {text!r})")
    return repr(value)


def instance_ports(instance: int) -> dict[str, int]:
    """Every UDP port instance N uses, by what uses it (the ground station binds the first, the FCS the second)."""
    return {"ground link": ground_port(instance), "simulation link": sim_port(instance)}


def busy_ports(instance: int) -> list[str]:
    """The ports of ``instance`` in use now, described ("port 14560 (simulation link of instance 0)")."""
    return [f"port {port} ({what} of instance {instance})" for what, port in instance_ports(instance).items()
            if not udp_port_free(port)]


def find_free_instance(rng: random.Random | None = None, *, low: int = 1, high: int = MAX_INSTANCE) -> int:
    """An instance number N in ``low..high`` whose ports (:func:`instance_ports`) are all free now: the search
    starts at a random N and steps through the range. The default range is the one ``vtol-sim`` picks from; tests
    and tools that start processes themselves pass their own.

    Raises
    ------
    PortBusy
        When none is free.
    """
    rng = rng or random.Random()
    count = high - low + 1
    start = rng.randrange(count)
    for offset in range(count):
        n = low + (start + offset) % count
        if not busy_ports(n):
            return n
    raise PortBusy(f"no free instance in {low}..{high} (ports 14550 + 10 N and 14560 + 10 N all in use)")


def plant_argv(acm: Acm, vehicle_file: Path, instance: int, speed: str, truth: Path,
               truth_override: Path | None = None, lifeline_fd: int | None = None, sensors: Path | None = None,
               seed: int | None = None, key_file: Path | None = None, stats: Path | None = None,
               spin_us: int = 0) -> list[str]:
    """Command line of the plant (``python -m sitl``) for one run (``truth`` is its truth log; ``seed`` seeds
    the sensor noise and is passed only with ``sensors``; ``key_file`` signs the link, ``stats`` gets the plant's
    link counters at exit)."""
    argv = [sys.executable, "-m", "sitl", "--vehicle", str(vehicle_file), "--instance", str(instance),
            "--mode", "lockstep", "--speed", speed, "--duration", repr(acm.duration_s), "--log", str(truth)]
    if truth_override is not None:
        argv += ["--truth", str(truth_override)]
    if lifeline_fd is not None:
        argv += ["--lifeline-fd", str(lifeline_fd)]
    if sensors is not None:
        argv += ["--sensors", str(sensors)]
        if seed is not None:
            argv += ["--seed", str(seed)]
    argv += _link_options(key_file, stats, spin_us)
    if acm.initial is not None:
        s = acm.initial
        argv += ["--initial", ",".join(repr(v) for v in (s.u_m_per_s, s.w_m_per_s, s.q_rad_per_s,
                                                          math.degrees(s.theta_rad), s.x_m, s.h_m))]
    return argv


def fcs_argv(vehicle_file: Path, instance: int, method: str, fcs_config: Path,
             lifeline_fd: int | None = None, estimator: str | None = None, key_file: Path | None = None,
             stats: Path | None = None, spin_us: int = 0) -> list[str]:
    """Command line of the FCS (``python -m fcs``) for one run (``estimator`` overrides the config's)."""
    argv = [sys.executable, "-m", "fcs", "--config", str(fcs_config), "--vehicle", str(vehicle_file),
            "--instance", str(instance), "--mode", "lockstep", "--method", method]
    if lifeline_fd is not None:
        argv += ["--lifeline-fd", str(lifeline_fd)]
    argv += ["--estimator", estimator] if estimator is not None else []
    return argv + _link_options(key_file, stats, spin_us)


def _link_options(key_file: Path | None, stats: Path | None, spin_us: int) -> list[str]:
    return (["--key", str(key_file)] if key_file is not None else []) + (
        ["--stats", str(stats)] if stats is not None else []) + (["--spin-us", str(spin_us)] if spin_us else [])


@contextlib.contextmanager
def run_key(key_file: Path | None) -> Iterator[Path]:
    """The signing key file of one run: ``key_file`` when given, else a fresh random passphrase in a new
    0600 file (never printed), deleted when the run ends."""
    if key_file is not None:
        load_key(key_file)  # refused now (mode, content) rather than by both children
        yield key_file
        return
    fd, name = tempfile.mkstemp(prefix="vtol-sim-key-")  # mode 0600
    path = Path(name)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(secrets.token_urlsafe(32) + "\n")
        yield path
    finally:
        path.unlink(missing_ok=True)


def _read_stats(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


class Progress:
    """A one-line progress bar on stderr: simulated time and real-time factor."""

    def __init__(self, label: str, duration_s: float, stream: TextIO, enabled: bool) -> None:
        self._label = label
        self._duration_s = duration_s
        self._stream = stream
        self._enabled = enabled
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._start = time.monotonic()
        self._last_print = -math.inf
        self._last_decile = -1

    def restart(self) -> None:
        """Start the wall clock (at arm)."""
        self._start = time.monotonic()

    def update(self, sim_s: float) -> None:
        """Show ``sim_s`` of ``duration_s`` (at most 5 times a second on a terminal, every 10 % otherwise)."""
        if not self._enabled:
            return
        now = time.monotonic()
        fraction = min(max(sim_s / self._duration_s, 0.0), 1.0)
        if self._tty:
            if now - self._last_print < 0.2:
                return
            self._last_print = now
            self._stream.write("\r" + self._line(sim_s, fraction, now))
        else:
            decile = int(fraction * 10)
            if decile <= self._last_decile:
                return
            self._last_decile = decile
            self._stream.write(self._line(sim_s, fraction, now) + "\n")
        self._stream.flush()

    def finish(self, sim_s: float) -> None:
        """Final line."""
        if not self._enabled:
            return
        now = time.monotonic()
        self._stream.write(("\r" if self._tty else "") + self._line(sim_s, 1.0, now) + "\n")
        self._stream.flush()

    def _line(self, sim_s: float, fraction: float, now: float) -> str:
        wall = max(now - self._start, 1e-9)
        width = 30
        filled = int(round(fraction * width))
        bar = "#" * filled + "." * (width - filled)
        return f"{self._label} [{bar}] {sim_s:7.2f}/{self._duration_s:.2f} s sim  {sim_s / wall:6.1f}x real time"


# ---------------------------------------------------------------------------------------------- flying
def fly(acm: Acm, method: str, out_dir: Path, *, vehicle_file: Path | None = None,
        settings: SimSettings = SimSettings(), stderr: TextIO | None = None) -> FlightRecord:
    """Lock ``out_dir``, launch plant and FCS, fly ``acm`` with allocator ``method``, record, stop both processes.

    Raises
    ------
    OutDirError, OutDirLocked
        ``out_dir`` cannot be written, or another run holds it.
    PortBusy
        A port of the instance is in use, or a process we did not start answers on it.
    OutputError
        An output file could not be written (the files written before are kept).
    ProcessCrashed
        The plant or the FCS exited on its own (name, exit code, last output lines).
    LinkError
        The FCS did not answer or refused part of the timeline.
    SimError
        The simulation stalled.
    """
    if method not in METHOD_CODES:
        raise ValueError(f"unknown allocator {method!r} (known: {', '.join(METHODS)})")
    vehicle_file = Path(vehicle_file) if vehicle_file is not None else acm.vehicle_file
    with OutDirLock(out_dir):
        try:
            return _fly_locked(acm, method, out_dir, vehicle_file, settings, sys.stderr if stderr is None else stderr)
        except LinkError as exc:
            cause = exc.__cause__
            if isinstance(cause, OSError) and cause.errno in OUTPUT_ERRNOS:
                raise OutputError(f"cannot write {out_dir / 'flight.tlog'}: {cause.strerror}") from exc
            raise


def _fly_locked(acm: Acm, method: str, out_dir: Path, vehicle_file: Path, settings: SimSettings,
                stderr: TextIO) -> FlightRecord:
    tlog = out_dir / "flight.tlog"
    truth = out_dir / "truth.npy"
    for stale in (truth, truth.with_suffix(".json"), out_dir / "truth.npz"):
        stale.unlink(missing_ok=True)
    instance = settings.instance if settings.instance is not None else find_free_instance()
    busy = busy_ports(instance)
    if busy:
        raise PortBusy(f"{', '.join(busy)} in use: another run or a hand-started FCS holds instance {instance}")
    progress = Progress(f"{acm.name}/{method}", acm.duration_s, stderr, settings.progress)
    env = child_env()
    start_wall = time.monotonic()
    stats = {"sitl": out_dir / "sitl_stats.json", "fcs": out_dir / "fcs_stats.json"}
    for path in stats.values():
        path.unlink(missing_ok=True)
    with run_key(settings.key_file) as key_file, Supervisor(out_dir) as procs:
        link = GroundLink(instance=instance, tlog_path=tlog, key=load_key(key_file))
        try:
            link.start()
        except LinkError as exc:
            raise PortBusy(str(exc)) from None
        try:
            plant = plant_argv(acm, vehicle_file, instance, settings.speed, truth, settings.truth_override,
                               procs.lifeline_fd, settings.sensors, settings.seed, key_file, stats["sitl"],
                               settings.spin_us)
            if settings.sim_loss > 0.0:
                plant += ["--sim-loss", repr(settings.sim_loss), "--loss-seed", str(settings.loss_seed)]
            procs.start("sitl", plant, cwd=REPO_ROOT, env=env)
            estimator = "ekf" if settings.sensors is not None else None
            procs.start("fcs", fcs_argv(vehicle_file, instance, method, settings.fcs_config, procs.lifeline_fd,
                                        estimator, key_file, stats["fcs"], settings.spin_us),
                        cwd=REPO_ROOT, env=env)
            _wait_heartbeat(link, procs, settings.startup_timeout_s, settings.boot_timeout_s, stderr)
            _check_own_fcs(link, procs, instance)
            check_method(link, method)
            if plant_failures(acm):
                _wait_plant(link, procs, settings.startup_timeout_s)
            upload_timeline(link, acm, say=LOG.info)
            arm(link)
            armed_wall = time.monotonic()
            progress.restart()
            _watch(link, procs, acm, progress, settings.stall_timeout_s)
            # The plant ended after --duration: collect the telemetry of the last steps, then stop the FCS.
            last_step_s = acm.duration_s - STEP_S
            link.wait_until(lambda: link.fcs_time_s >= last_step_s - 1e-6, 3.0)
            flight_wall_s = time.monotonic() - armed_wall
            LOG.info("launch to arm %.3f s; %d steps in %.3f s from arm (%.0f steps/s)", armed_wall - start_wall,
                     round(link.fcs_time_s / STEP_S) + 1, flight_wall_s,
                     (round(link.fcs_time_s / STEP_S) + 1) / max(flight_wall_s, 1e-9))
            procs.check_running("fcs")
            progress.finish(link.fcs_time_s)
            exit_fcs = procs.stop("fcs")
            if exit_fcs.returncode not in (0, -signal.SIGINT, -signal.SIGTERM):
                LOG.warning("fcs exited with code %d when stopped; see %s", exit_fcs.returncode,
                            out_dir / "fcs.log")
            sim_s = link.fcs_time_s
        except BaseException:
            try:
                link.close()
            except OSError as exc:  # the first error is the one to report
                LOG.info("closing %s failed too: %s", tlog, exc)
            raise
        with _output_errors(tlog):
            link.close()
        link_stats = link.stats
    if not truth.is_file():
        raise SimError(f"the plant wrote no truth log {truth}; see {out_dir / 'sitl.log'}")
    return FlightRecord(out_dir=out_dir, tlog=tlog, truth=truth, instance=instance, link=link_stats,
                        wall_s=time.monotonic() - start_wall, sim_s=sim_s, arm_wall_s=armed_wall - start_wall,
                        flight_wall_s=flight_wall_s,
                        process_links={name: _read_stats(path) for name, path in stats.items()})


def _check_own_fcs(link: GroundLink, procs: Supervisor, instance: int) -> None:
    """The FCS that answered must be the one we started: its HEARTBEAT came from one of that process's sockets.

    Raises
    ------
    PortBusy
        It came from elsewhere (e.g. an FCS started by hand with another ground address).
    """
    procs.check_running("fcs")
    address = link.fcs_address
    ports = procs.udp_ports("fcs")
    if address is None or ports is None:  # no /proc: the port check before start is all we have
        return
    if address[1] not in ports:
        raise PortBusy(f"the FCS heartbeat on {link.address} (instance {instance}) comes from {address[0]}:"
                       f"{address[1]}, not from the FCS this run started: refusing to send it anything")


def _wait_plant(link: GroundLink, procs: Supervisor, timeout_s: float) -> None:
    """Before a timeline with failures the FCS forwards to the plant: until the FCS hears the plant
    (:func:`ground.gcs.wait_plant`), so that every run uploads them the same way (accepted at the first attempt).

    Raises
    ------
    LinkError
        Not within ``timeout_s`` (the message ends with the plant's last output lines).
    ProcessCrashed
        The plant or the FCS exited meanwhile.
    """
    start = time.monotonic()
    try:
        requests = wait_plant(link, timeout_s, alive=procs.check_running)
    except LinkError as exc:
        raise LinkError(f"{exc} (sitl output:\n{procs.tail('sitl')})") from None
    LOG.info("the FCS hears the plant (%d SYS_STATUS requests, %.3f s)", requests, time.monotonic() - start)


BOOT_NOTICE_S = 10.0  # a still-starting FCS is mentioned once after this long (compiling its kernels?)


def _wait_heartbeat(link: GroundLink, procs: Supervisor, timeout_s: float, boot_timeout_s: float,
                    stderr: TextIO) -> None:
    """Until the FCS's ready HEARTBEAT: ``timeout_s`` for a first one; while it announces MAV_STATE_BOOT (alive,
    still loading: a cold numba cache compiles for a minute or more), up to ``boot_timeout_s`` in all."""
    start = time.monotonic()
    noticed = False
    while True:
        procs.check_running()
        try:
            link.wait_fcs(0.25)
            return
        except LinkError:
            waited = time.monotonic() - start
            booting = link.fcs_heartbeat is not None
            if booting and not noticed and waited >= BOOT_NOTICE_S:
                noticed = True
                print(f"vtol-sim: the FCS is still starting after {waited:.0f} s (MAV_STATE_BOOT; compiling its "
                      f"kernels on a cold cache takes a minute or more: `make kernels` does it once); waiting up to "
                      f"{boot_timeout_s:g} s", file=stderr)
            limit = boot_timeout_s if booting else timeout_s
            if waited >= limit:
                still = " (the FCS is still starting: its HEARTBEATs say MAV_STATE_BOOT)" if booting else ""
                raise LinkError(f"no FCS heartbeat on {link.address} within {limit:g} s{still} "
                                f"(fcs output:\n{procs.tail('fcs')})") from None


def _watch(link: GroundLink, procs: Supervisor, acm: Acm, progress: Progress, stall_timeout_s: float) -> None:
    """Until the plant exits: crash checks, stall detection, progress."""
    last_time = -1.0
    last_change = time.monotonic()
    while True:
        code = procs.poll("sitl")
        if code is not None:
            if code != 0:
                raise ProcessCrashed("sitl", code, procs.tail("sitl"))
            return
        procs.check_running("fcs")
        link.raise_if_failed()
        now_sim = link.fcs_time_s
        now = time.monotonic()
        if now_sim != last_time:
            last_time = now_sim
            last_change = now
        elif now - last_change > stall_timeout_s:
            raise SimError(f"simulation stalled at t = {now_sim:.2f} s: no progress for {stall_timeout_s:g} s "
                           f"(sitl output:\n{procs.tail('sitl')}\nfcs output:\n{procs.tail('fcs')})")
        progress.update(now_sim)
        procs.wait("sitl", 0.1)


# ---------------------------------------------------------------------------------------------- analysis
def analyse(acm: Acm, method: str, vehicle: VehicleLimits, record: FlightRecord,
            settings: SimSettings = SimSettings()) -> tuple[RunSummary, RunData]:
    """Summary and figure data of one recorded flight (summary.json written into its directory)."""
    flight = mask_untracked_references(read_flight_log(record.tlog, 2 * vehicle.n_thrusters), acm)
    truth = load_truth(record.truth)
    summary = summarise(acm=acm, method=method, vehicle=vehicle, flight=flight, truth=truth)
    payload = summary.to_json()
    payload["run"] = {"instance": record.instance, "wall_s": record.wall_s, "sim_s": record.sim_s,
                      "real_time_factor": record.sim_s / record.wall_s if record.wall_s > 0 else None,
                      "seed": settings.seed,
                      "truth_override": str(settings.truth_override) if settings.truth_override else None,
                      "sensors": str(settings.sensors) if settings.sensors else None,
                      "link": {"datagrams_received": record.link.datagrams_received,
                               "packets_received": record.link.packets_received,
                               "packets_sent": record.link.packets_sent,
                               "lost_packets": record.link.lost_packets,
                               "bad_datagrams": record.link.bad_datagrams,
                               "tlog_records": record.link.tlog_records,
                               "foreign_packets": record.link.foreign_packets,
                               "unsigned_packets": record.link.unsigned_packets,
                               "bad_signature_packets": record.link.bad_signature_packets,
                               "replayed_packets": record.link.replayed_packets,
                               "rejected_packets": record.link.rejected_packets},
                      "fcs_links": record.process_links.get("fcs", {}),
                      "plant_link": record.process_links.get("sitl", {})}
    write_summary_json(record.out_dir / "summary.json", payload)
    return summary, RunData(label=method, flight=flight, truth=truth)


def run_one(acm: Acm, method: str, out_dir: Path, *, vehicle_file: Path | None = None,
            settings: SimSettings = SimSettings(), figures: bool = True,
            stderr: TextIO | None = None, figure_pool: FigurePool | None = None) -> RunOutcome:
    """Fly, analyse and (optionally) draw one run into ``out_dir`` (on ``figure_pool``'s kept figures: a compare
    draws its runs' and its own figures on one pool; by default the run's own)."""
    vehicle_path = Path(vehicle_file) if vehicle_file is not None else acm.vehicle_file
    vehicle = load_vehicle_limits(vehicle_path)
    record = fly(acm, method, out_dir, vehicle_file=vehicle_path, settings=settings, stderr=stderr)
    with _output_errors(out_dir / "summary.json"):
        summary, data = analyse(acm, method, vehicle, record, settings)
        if figures:
            write_figures([data], vehicle, out_dir, title=f"{acm.name} {method}", events=event_markers(acm),
                          pool=figure_pool if figure_pool is not None else FigurePool())
    return RunOutcome(method=method, record=record, summary=summary, data=data)


@contextlib.contextmanager
def _output_errors(path: Path) -> Iterator[None]:
    """A write that fails for the output's sake (disk full, ...) becomes an OutputError naming the file (the
    error's own file name if it has one, else ``path``)."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in OUTPUT_ERRNOS:
            raise
        where = exc.filename if exc.filename is not None else path
        raise OutputError(f"cannot write {where}: {exc.strerror}") from exc


def compare(acm: Acm, methods: Sequence[str], out_dir: Path, *, vehicle_file: Path | None = None,
            settings: SimSettings = SimSettings(), figures: bool = True,
            stderr: TextIO | None = None) -> tuple[list[RunOutcome], dict[str, str]]:
    """Fly each method into ``out_dir/<method>``; shared-axes figures and one summary.json for all.

    A run that fails is reported (method -> reason) and the others still fly; Ctrl-C stops everything, and so do
    the failures that would fail every later run too (``out_dir`` locked or not writable, a busy port, an output
    that cannot be written, a process that says so: :func:`as_run_error`). ``out_dir`` is locked throughout.
    """
    vehicle_path = Path(vehicle_file) if vehicle_file is not None else acm.vehicle_file
    vehicle = load_vehicle_limits(vehicle_path)
    outcomes: list[RunOutcome] = []
    failures: dict[str, str] = {}
    pool = FigurePool()
    with OutDirLock(out_dir):
        for method in methods:
            try:
                outcomes.append(run_one(acm, method, out_dir / method, vehicle_file=vehicle_path,
                                        settings=settings, figures=figures, stderr=stderr, figure_pool=pool))
            except (ProcessCrashed, LinkError, SimError, AnalysisError) as exc:
                fatal = as_run_error(exc)
                if isinstance(fatal, (OutputError, PortBusy)):
                    raise fatal from exc
                failures[method] = str(exc)
                LOG.error("%s/%s failed: %s", acm.name, method, exc)
        with _output_errors(out_dir / "summary.json"):
            if figures and outcomes:
                write_figures([o.data for o in outcomes], vehicle, out_dir, title=f"{acm.name} compare",
                              prefix="compare_", events=event_markers(acm), pool=pool)
            payload = {
                "acm": acm.name,
                "vehicle": vehicle.name,
                "methods": list(methods),
                "runs": {o.method: o.summary.to_json() for o in outcomes},
                "failed": failures,
            }
            write_summary_json(out_dir / "summary.json", payload)
    return outcomes, failures


def as_run_error(exc: Exception) -> Exception:
    """A crash whose exit code means "output not writable" (4) or "port busy" (6) in the child (sitl/cli.py,
    fcs/cli.py) as our OutputError / PortBusy carrying the child's one error line; anything else unchanged."""
    if isinstance(exc, ProcessCrashed) and exc.returncode in CHILD_EXIT_CODES:
        lines = [line for line in exc.tail.splitlines() if "error:" in line] or [f"exit code {exc.returncode}"]
        return CHILD_EXIT_CODES[exc.returncode](f"{exc.name}: {lines[-1].strip()}")
    return exc


def exit_code_of(exc: Exception) -> int:
    """The documented exit code for a failed run (module docstring)."""
    if isinstance(exc, (OutputError, OutDirError)):
        return EXIT_OUTPUT
    if isinstance(exc, OutDirLocked):
        return EXIT_LOCKED
    if isinstance(exc, PortBusy):
        return EXIT_PORT_BUSY
    return EXIT_FAILED


# ---------------------------------------------------------------------------------------------- CLI
def _methods(text: str) -> tuple[str, ...]:
    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in methods if m not in METHOD_CODES]
    if not methods or unknown:
        raise argparse.ArgumentTypeError(f"--methods must be a comma list of {', '.join(METHODS)} (got {text!r})")
    if len(set(methods)) != len(methods):
        raise argparse.ArgumentTypeError(f"--methods lists a method twice (got {text!r})")
    return methods


def _loss(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sim-loss must be a fraction in [0, 1) (got {text!r})") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"--sim-loss must be a fraction in [0, 1) (got {text!r})")
    return value


_instance = integer_option("--instance", 0, MAX_INSTANCE)


def parse_fail(text: str) -> dict[str, object]:
    """``T:UNIT:TYPE:INSTANCE[:FACTOR]`` -> the keys of an ACM ``fail`` event (checked against the ACM later).

    T in simulation seconds, UNIT thrust|tilt, TYPE off|stuck|wrong|slow, INSTANCE the 1-based thruster number
    (0 = all), FACTOR for wrong / slow.
    """
    parts = text.split(":")
    usage = f"--fail must be T:UNIT:TYPE:INSTANCE[:FACTOR] (got {text!r})"
    if len(parts) not in (4, 5):
        raise argparse.ArgumentTypeError(usage)
    unit, kind = parts[1].strip().lower(), parts[2].strip().lower()
    if unit not in FAILURE_UNITS:
        raise argparse.ArgumentTypeError(f"--fail unit must be one of {', '.join(FAILURE_UNITS)} (got {parts[1]!r})")
    if kind not in FAILURE_TYPES or kind == "ok":
        known = ", ".join(k for k in FAILURE_TYPES if k != "ok")
        raise argparse.ArgumentTypeError(f"--fail type must be one of {known} (got {parts[2]!r})")
    try:
        keys: dict[str, object] = {"t_s": float(parts[0]), "unit": unit, "type": kind, "instance": int(parts[3])}
        if len(parts) == 5:
            keys["factor"] = float(parts[4])
    except ValueError:
        raise argparse.ArgumentTypeError(usage) from None
    return keys


_seed = integer_option("--seed", 0)
_spin_us = integer_option("--spin-us", 0, 10_000)
DEFAULT_SPIN_US = 1000  # vtol-sim run / compare: one run on the machine (campaigns pass 0, docs/decisions/wire.md WIR-15)


def _sensors(text: str) -> Path:
    path = DEFAULT_SENSORS if text == "default" else Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"--sensors: no such file {text!r} (or 'default')")
    return path.resolve()


def build_parser() -> argparse.ArgumentParser:
    """The ``vtol-sim`` argument parser."""
    parser = Parser(prog=PROG, description="Fly an ACM in SITL (plant + FCS in lockstep), record and analyse it.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name in ("run", "compare"):
        p = sub.add_parser(name, help="fly one allocator" if name == "run" else "fly several on shared axes")
        p.add_argument("acm", help=f"ACM name (in {ACM_DIR}) or file")
        if name == "run":
            p.add_argument("--allocator", choices=METHODS, required=True)
            p.add_argument("--truth", type=Path, default=None,
                           help="the plant's truth override file (model mismatch, configs/plant/*.toml)")
            p.add_argument("--fail", type=parse_fail, action="append", default=[],
                           metavar="T:UNIT:TYPE:INSTANCE[:FACTOR]",
                           help="add a physical failure at simulation time T to the ACM (repeatable)")
            p.add_argument("--seed", type=_seed, default=None, help="seed of the run's random draws (recorded)")
        else:
            p.add_argument("--methods", type=_methods, default=METHODS, help="comma list (default: all four)")
        p.add_argument("--sensors", type=_sensors, default=None, metavar="FILE|default",
                       help="the plant's sensor file (default = configs/plant/sensors_default.toml): fly on the EKF")
        p.add_argument("--vehicle", type=Path, default=None, help="vehicle file (default: the ACM's)")
        p.add_argument("--speed", type=parse_speed, default="max", help="lockstep pacing: max or a factor")
        p.add_argument("--spin-us", type=_spin_us, default=DEFAULT_SPIN_US,
                       help="lockstep: the plant and the FCS busy-poll this many microseconds before blocking "
                            f"(default {DEFAULT_SPIN_US}; 0 = block at once, for runs sharing the cores)")
        p.add_argument("--out", type=Path, required=True, help="output directory")
        p.add_argument("--instance", type=_instance, default=None, help="instance N (default: a free one)")
        p.add_argument("--fcs-config", type=Path, default=FCS_CONFIG)
        p.add_argument("--no-figures", action="store_true")
        p.add_argument("--no-progress", action="store_true")
        p.add_argument("--check", action="store_true",
                       help="exit 3 on a constraint violation, a missed final target or a rejected setpoint")
        p.add_argument("--sim-loss", type=_loss, default=0.0,
                       help="drop this fraction of the simulation-link datagrams in both directions (lockstep re-sends)")
        p.add_argument("--loss-seed", type=int, default=0, help="seed of the --sim-loss draws")
        p.add_argument("--key", type=Path, default=None,
                       help="signing key file (passphrase line, mode 0600); default: a fresh random key per run")
        p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    campaign_cli.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``vtol-sim``; returns the exit code."""
    args = parse_args(build_parser(), argv)
    if isinstance(args, int):
        return args
    if args.command == "campaign":
        return campaign_cli.main(args)
    try:
        acm = load_acm(resolve_acm(args.acm, ACM_DIR))
        vehicle = load_vehicle_limits(args.vehicle if args.vehicle is not None else acm.vehicle_file)
        if not args.fcs_config.is_file():
            raise UsageError(f"--fcs-config: no such file {args.fcs_config}")
        # The FCS's own loader judges --fcs-config, and the ACM against its limits, before any process starts.
        limits = from_fcs_config(args.fcs_config, args.vehicle if args.vehicle is not None else acm.vehicle_file)
        truth_override = getattr(args, "truth", None)
        if truth_override is not None and not truth_override.is_file():
            raise UsageError(f"--truth: no such file {truth_override}")
        fails = getattr(args, "fail", [])
        acm = with_events(acm, [failure_event(f"--fail #{i + 1}", "fail", keys, acm, vehicle)
                                for i, keys in enumerate(fails)])
        problem = first_problem(acm, limits)
        if problem is not None:
            raise UsageError(f"{problem}: the FCS would refuse it")
        key_file = getattr(args, "key", None)
        if key_file is not None:
            load_key(key_file)
    except (AcmError, UsageError, LimitsError, KeyFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    settings = SimSettings(speed=args.speed, instance=args.instance, fcs_config=args.fcs_config.resolve(),
                           progress=not args.no_progress,
                           truth_override=truth_override.resolve() if truth_override is not None else None,
                           seed=getattr(args, "seed", None), sensors=args.sensors,
                           key_file=key_file.resolve() if key_file is not None else None,
                           sim_loss=getattr(args, "sim_loss", 0.0), loss_seed=getattr(args, "loss_seed", 0),
                           spin_us=args.spin_us)
    with signals_interrupt():
        try:
            if args.command == "run":
                outcome = run_one(acm, args.allocator, args.out, vehicle_file=args.vehicle, settings=settings,
                                  figures=not args.no_figures)
                summaries = [outcome.summary]
                failures: dict[str, str] = {}
            else:
                outcomes, failures = compare(acm, args.methods, args.out, vehicle_file=args.vehicle, settings=settings,
                                             figures=not args.no_figures)
                summaries = [o.summary for o in outcomes]
        except Interrupted as exc:
            print(f"{PROG}: interrupted ({exc}); plant and FCS stopped", file=sys.stderr)
            return EXIT_INTERRUPTED
        except (ProcessCrashed, LinkError, SimError, AnalysisError, OutDirError, OutDirLocked) as exc:
            error = as_run_error(exc)
            print(f"{PROG}: error: {error}", file=sys.stderr)
            return exit_code_of(error)
        except OSError as exc:  # an output that could not be opened or written outside a run (e.g. the tlog)
            if exc.errno not in OUTPUT_ERRNOS:
                raise
            print(f"{PROG}: error: cannot write {exc.filename or args.out}: {exc.strerror}", file=sys.stderr)
            return EXIT_OUTPUT
    if summaries:
        print(format_table(summaries))
        print(f"summary: {args.out / 'summary.json'}")
    for method, reason in failures.items():
        print(f"{PROG}: error: {acm.name}/{method}: {reason}", file=sys.stderr)
    if failures:
        return EXIT_FAILED
    for s in summaries:
        if s.setpoints_rejected:
            print(f"{PROG}: warning: {s.acm}/{s.method}: the FCS rejected {s.setpoints_rejected} setpoint(s) when they "
                  "fell due (see summary.json statustexts)", file=sys.stderr)
    if args.check and any(s.violations_total > 0 or not s.final_ok or s.setpoints_rejected for s in summaries):
        return EXIT_CHECK
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
