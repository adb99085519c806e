"""What one ``vtol-sim`` run starts: its settings, the ports of an instance, the plant's and the FCS's command
lines, the run's signing key, and the run errors with their exit codes (:mod:`ground.sim` documents them)."""

from __future__ import annotations

import contextlib
import errno
import math
import os
import random
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ground.acm import Acm, REPO_ROOT
from plumbing.exits import EXIT_FAILED, EXIT_LOCKED, EXIT_OUTPUT, EXIT_PORT_BUSY, EXIT_USAGE
from plumbing.methods import METHOD_CODES
from ground.outdir import OutDirError, OutDirLocked
from ground.ports import ground_port, sim_port
from ground.procs import ProcessCrashed, udp_port_free
from plumbing.keys import load_key

FCS_CONFIG = REPO_ROOT / "configs" / "fcs.toml"
DEFAULT_SENSORS = REPO_ROOT / "configs" / "plant" / "sensors_default.toml"
METHODS = tuple(METHOD_CODES)
MAX_INSTANCE = 500


class SimError(RuntimeError):
    """A run could not be completed (the message says why)."""


class PortBusy(SimError):
    """A port of the instance is in use, or a process we did not start answers there (exit 6)."""


class OutputError(SimError):
    """An output file cannot be written (exit 4); the message names it."""


class ChildUsageError(SimError):
    """The plant or the FCS refused its configuration before it armed (exit 2), e.g. an allocator plug-in that
    fails to import or to build; the message is its one error line."""


# Child exit codes that mean the same as ours (sitl/cli.py, fcs/cli.py): reported with that code, in one line.
CHILD_EXIT_CODES = {EXIT_OUTPUT: OutputError, EXIT_PORT_BUSY: PortBusy, EXIT_USAGE: ChildUsageError}
# errno values of a failed write that are the output's fault (not a bug): reported as exit 4.
OUTPUT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG, errno.EIO, errno.EACCES,
                           errno.EPERM, errno.ENOTDIR, errno.ENOENT})


@dataclass(frozen=True)
class SimSettings:
    """How to fly: pacing, instance, timeouts."""

    speed: str = "max"                 # "max" or a real-time factor as text ("1", "3", ...)
    instance: int | None = None        # None: the first free one from a random start
    instances: tuple[int, int] = (1, MAX_INSTANCE)  # where a free one is looked for (--instances A-B)
    fcs_config: Path = FCS_CONFIG
    startup_timeout_s: float = 60.0    # process start-up until the FCS's first heartbeat (BOOT comes in < 1 s)
    boot_timeout_s: float = 300.0      # ... until its ready heartbeat, while BOOT ones come (a cold kernel cache)
    stall_timeout_s: float = 30.0      # wall seconds the FCS may be silent, its clock still or its state stale
    progress: bool = True
    truth_override: Path | None = None  # the plant's truth override file (model mismatch), None: the vehicle file
    seed: int | None = None            # seed of the run's random draws (recorded in summary.json)
    sensors: Path | None = None        # the plant's sensor file: the FCS then flies on its EKF
    key_file: Path | None = None       # signing key file; None: a fresh random key for each run
    sim_loss: float = 0.0              # fraction of simulation-link datagrams the plant drops (each direction)
    spin_us: int = 0                   # lockstep busy-poll window of the plant and the FCS (0: they block)
    loss_seed: int = 0


def instance_ports(instance: int) -> dict[str, int]:
    """Every UDP port instance N uses, by what uses it (the ground station binds the first, the FCS the second)."""
    return {"ground link": ground_port(instance), "simulation link": sim_port(instance)}


def busy_ports(instance: int) -> list[str]:
    """The ports of ``instance`` in use now, described ("port 14560 (simulation link of instance 0)")."""
    return [f"port {port} ({what} of instance {instance})" for what, port in instance_ports(instance).items()
            if not udp_port_free(port)]


def instance_range(text: str) -> tuple[int, int]:
    """``A-B`` (or ``N``) -> (A, B), 0 <= A <= B <= MAX_INSTANCE: the instance numbers a run may take.

    Raises
    ------
    ValueError
        Naming the expected form and the text.
    """
    low, sep, high = text.partition("-")
    try:
        bounds = (int(low), int(high if sep else low))
    except ValueError:
        bounds = None
    if bounds is None or not 0 <= bounds[0] <= bounds[1] <= MAX_INSTANCE:
        raise ValueError(f"--instances must be A-B with 0 <= A <= B <= {MAX_INSTANCE} (got {text!r})")
    return bounds


def instances_argument(text: str) -> tuple[int, int]:
    """The argparse ``type`` of ``--instances`` (vtol-sim run, compare, campaign): :func:`instance_range`."""
    import argparse

    try:
        return instance_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
    raise PortBusy(f"no free instance in {low}..{high} (ports 14550 + 20 N and 14560 + 20 N all in use)")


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


RUN_KEY_NAME = ".run.key"


@contextlib.contextmanager
def run_key(key_file: Path | None, out_dir: Path) -> Iterator[Path]:
    """The signing key file of one run: ``key_file`` when given, else a fresh random passphrase (never printed)
    in ``out_dir/.run.key`` (mode 0600), deleted when the run ends. In the run's locked ``--out``, not in the
    temporary directory: a SIGKILLed run leaves it there, and the next run into that ``--out`` replaces it."""
    if key_file is not None:
        load_key(key_file)  # refused now (mode, content) rather than by both children
        yield key_file
        return
    path = out_dir / RUN_KEY_NAME
    path.unlink(missing_ok=True)  # a killed run's: its FCS and plant are gone with it (the lock says so)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
    try:
        with os.fdopen(fd, "w") as handle:
            handle.write(secrets.token_urlsafe(32) + "\n")
        yield path
    finally:
        path.unlink(missing_ok=True)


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


def as_run_error(exc: Exception) -> Exception:
    """A crash whose exit code means "output not writable" (4), "port busy" (6) or "configuration refused" (2) in
    the child (sitl/cli.py, fcs/cli.py) as our OutputError / PortBusy / ChildUsageError carrying the child's one
    error line, led by the child's program (``vtol-sitl: error: X`` becomes ``vtol-sitl: X``, so that ``vtol-sim:
    error:`` is said once); anything else unchanged."""
    if isinstance(exc, ProcessCrashed) and exc.returncode in CHILD_EXIT_CODES:
        lines = [line for line in exc.tail.splitlines() if "error:" in line] or [f"exit code {exc.returncode}"]
        line = lines[-1].strip()
        program, said, reason = line.partition(": error: ")
        text = f"{program}: {reason}" if said and program and " " not in program else f"{exc.name}: {line}"
        return CHILD_EXIT_CODES[exc.returncode](text)
    return exc


def exit_code_of(exc: Exception) -> int:
    """The documented exit code for a failed run (module docstring)."""
    if isinstance(exc, (OutputError, OutDirError)):
        return EXIT_OUTPUT
    if isinstance(exc, OutDirLocked):
        return EXIT_LOCKED
    if isinstance(exc, PortBusy):
        return EXIT_PORT_BUSY
    if isinstance(exc, ChildUsageError):
        return EXIT_USAGE
    return EXIT_FAILED


#: What a warm start server (plumbing/warm_start.py) imports and loads before its first fork: ``vtol-sim`` itself,
#: the plant and the FCS with every compiled kernel (each module's ``warm_up``: a kernel left out is loaded again
#: by every forked FCS, in every run; docs/performance.md, "Campaigns") and the links' codecs, by name (ground imports
#: neither fcs nor sitl).
WARM_PRELOAD = ("ground.sim", "ground.flight", "ground.analysis", "sitl.cli", "sitl.rigid_body:warm_up",
                "sitl.step_kernel:warm_up", "fcs.mavlink.heartbeat", "fcs.cli", "fcs.allocation.kernels:warm_up",
                "fcs.allocation.wls:warm_up", "fcs.allocation.fused:warm_up", "fcs.control.kernels:warm_up",
                "fcs.estimation:warm_up", "fcs.allocation.linearised:warm_up", "fcs.allocation.seqdesat:warm_up",
                "fcs.mavlink.endpoint:warm_up", "sitl.link:warm_up", "plumbing.frame_kernel:warm_up",
                "fcs.detection_kernel:warm_up")
