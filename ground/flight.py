"""One flight of ``vtol-sim``: launch the plant and the FCS (:mod:`ground.launch`), wait for the FCS it started,
upload the ACM timeline, arm, record the tlog while showing the progress, and stop both processes."""

from __future__ import annotations

import json
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from plumbing.control_period import CONTROL_PERIOD_S
from ground.acm import Acm, REPO_ROOT, plant_failures
from ground.gcs import METHOD_CODES, check_method
from ground.operations import FlightWatch, arm, state_stale, upload_timeline, wait_plant
from ground.launch import (
    METHODS,
    OUTPUT_ERRNOS,
    OutputError,
    PortBusy,
    SimError,
    SimSettings,
    _output_errors,
    busy_ports,
    fcs_argv,
    find_free_instance,
    plant_argv,
    run_key,
)
from ground.link import GroundLink
from ground.link_messages import LinkError, LinkStats
from ground.outdir import OutDirLock
from ground.ports import sim_port
from ground.procs import ProcessCrashed, Supervisor, child_env
from plumbing.keys import load_key

LOG = logging.getLogger(__name__)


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
    out_dir = Path(out_dir).resolve()  # the plant and the FCS run from the repository root, not from our directory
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
    instance = settings.instance if settings.instance is not None else find_free_instance(
        low=settings.instances[0], high=settings.instances[1])
    busy = busy_ports(instance)
    if busy:
        raise PortBusy(f"{', '.join(busy)} in use: another run or a hand-started FCS holds instance {instance}")
    progress = Progress(f"{acm.name}/{method}", acm.duration_s, stderr, settings.progress)
    env = child_env()
    start_wall = time.monotonic()
    stats = {"sitl": out_dir / "sitl_stats.json", "fcs": out_dir / "fcs_stats.json"}
    for path in stats.values():
        path.unlink(missing_ok=True)
    with run_key(settings.key_file, out_dir) as key_file, Supervisor(out_dir) as procs:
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
            if settings.spin_us > 0:  # busy-polling: the plant has pinned itself by now (TIM-4), the receiver joins it
                link.drain_beside_plant(sim_port(instance))
            arm(link)
            armed_wall = time.monotonic()
            progress.restart()
            _watch(link, procs, acm, progress, settings.stall_timeout_s)
            # The plant ended after --duration: collect the telemetry of the last steps, then stop the FCS.
            last_step_s = acm.duration_s - CONTROL_PERIOD_S
            link.wait_until(lambda: link.fcs_time_s >= last_step_s - 1e-6, 3.0)
            flight_wall_s = time.monotonic() - armed_wall
            LOG.info("launch to arm %.3f s; %d steps in %.3f s from arm (%.0f steps/s)", armed_wall - start_wall,
                     round(link.fcs_time_s / CONTROL_PERIOD_S) + 1, flight_wall_s,
                     (round(link.fcs_time_s / CONTROL_PERIOD_S) + 1) / max(flight_wall_s, 1e-9))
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
    (:func:`ground.operations.wait_plant`), so that every run uploads them the same way (accepted at the first attempt).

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


def _watch(link: GroundLink, procs: Supervisor, acm: Acm, progress: Progress, timeout_s: float) -> None:
    """Until the plant exits: crash checks, progress, and what was lost (:class:`ground.operations.FlightWatch`,
    as ``vtol-gcs acm run`` watches): the FCS silent, its clock standing still while it is heard (no plant), or
    STATE_STALE, each for ``timeout_s``.

    Raises
    ------
    SimError
        Something was lost (the message names it, then the processes' last output lines).
    ProcessCrashed
        The plant or the FCS exited on its own.
    """
    watch = FlightWatch(timeout_s, time.monotonic())
    while True:
        code = procs.poll("sitl")
        if code is not None:
            if code != 0:
                raise ProcessCrashed("sitl", code, procs.tail("sitl"))
            return
        procs.check_running("fcs")
        link.raise_if_failed()
        now_sim = link.fcs_time_s
        lost = watch.check(time.monotonic(), link.fcs_silent_s, now_sim, state_stale(link))
        if lost is not None:
            raise SimError(f"{lost}, at t = {now_sim:.2f} s (sitl output:\n{procs.tail('sitl')}\nfcs output:\n"
                           f"{procs.tail('fcs')})")
        progress.update(now_sim)
        procs.wait("sitl", 0.1)
