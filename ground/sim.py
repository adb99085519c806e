"""``vtol-sim`` (also ``python -m ground.sim``): fly an ACM in SITL, record it, analyse it, draw it.

::

    vtol-sim run ACM --allocator METHOD [--vehicle NAME|FILE] [--speed max|F] [--truth FILE] [--seed N]
                 [--sensors FILE|default] [--fail T:UNIT:TYPE:INSTANCE[:FACTOR]]... [--instances A-B] --out DIR
    vtol-sim compare ACM [--methods pinv,ca1,ca2,ca3] [--vehicle NAME|FILE] [--speed max|F] [--sensors FILE|default]
                 [--instances A-B] --out DIR
    vtol-sim campaign FILE --out DIR [--scheduler ADDRESS] [--workers N] [--resume] [--keep all|failed|none]
                 [--instances A-B]
    vtol-sim allocators

``allocators`` lists the registered allocators (:mod:`plumbing.methods`, docs/allocators.md): name, ``CA_METHOD``
code, source (built-in, or the distribution and its version) and the one-line description, then any entry
refused (a name clash, a code collision), read from the installed distributions' metadata without importing them.

``--instances A-B`` keeps the runs inside instance numbers A..B (ports 14550 + 20 N, 14560 + 20 N), e.g. beside
other users of the host's ports; ``--instance N`` takes exactly N.

``run`` locks ``DIR`` (:mod:`ground.outdir`), checks that every port of the instance is free, launches the plant
(``python -m sitl``, lockstep, ``--log DIR/truth.npy``, ``--duration`` of the ACM) and the FCS
(``python -m fcs --method METHOD``) on a free instance number, waits for the HEARTBEAT of the FCS it started
(its source port must be a socket of that process) before it sends anything, uploads the ACM timeline through the
ground link before arming (timed setpoints confirmed by SP_QUEUED, failures acknowledged), arms (simulation time
starts), shows the progress on stderr, records ``DIR/flight.tlog``, stops both processes, and writes the figures
(:mod:`ground.figures`), ``DIR/summary.json`` (:mod:`ground.analysis`) and ``DIR/details.txt`` (the bounds held and
when, the tracking peaks: :mod:`ground.table`); it prints a Table 5 style table last (at most 120 columns).
``--truth FILE`` gives the plant a truth override (model mismatch, ``configs/plant/*.toml``; the FCS never reads it);
``--fail`` adds a physical failure to the ACM's timeline, exactly as a ``fail`` event of the file would (injected
through the FCS at simulation time T); ``--seed N`` is the seed of the run's random draws, recorded in
``summary.json`` (``run.seed``). A campaign run (:mod:`ground.campaign`) is reproduced alone with these three.
``--sensors FILE`` (``default``: ``configs/plant/sensors_default.toml``) gives the plant its sensor models (it then
sends HIL_SENSOR / HIL_GPS, seeded by ``--seed`` when given) and starts the FCS with ``--estimator ekf``; the
summary then has an ``estimation`` section and the figures an ``estimation.png``.
``compare`` flies each method into ``DIR/<method>/`` and adds ``DIR/compare_*.png``, ``DIR/summary.json`` and
``DIR/details.txt`` with all of them. ``campaign`` flies many runs on dask.distributed (:mod:`ground.campaign.cli`).

The processes are always stopped (also on Ctrl-C, SIGTERM, or when one crashes: the exit code is then non-zero
and the message names the process, its exit code and its last output lines; the full output is in
``DIR/sitl.log`` and ``DIR/fcs.log``); if ``vtol-sim`` itself is killed, they stop by themselves (their lifeline,
:mod:`ground.procs`). Exit codes (:mod:`ground.cli`): 0 done, 1 failed run, 2 bad arguments or ACM file, 3 run
done but ``--check`` found a violation, a missed final target or a rejected setpoint (each reason on a line of its
own on stderr: value, target and tolerance, angles in degrees), 4 an output cannot be
written (bad ``--out``, disk full; the message names the path, the files written so far are kept), 5 another run
holds ``--out``, 6 a port of the instance is in use (the message names it), 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import NoReturn, Sequence

from ground.acm import (ACM_DIR, AcmError, FAILURE_TYPES, FAILURE_UNITS, gps_without_sensors,
                        load_vehicle_limits, with_events)
from ground.acm_file import failure_event, load_acm, resolve_acm, resolve_vehicle
from ground.analysis import RunSummary
from ground.filekeys import not_a_file
from ground.campaign import cli as campaign_cli
from ground.flightlog import AnalysisError
from ground.cli import (
    Interrupted,
    Parser,
    UsageError,
    integer_option,
    parse_args,
    signals_interrupt,
)
from plumbing.exits import EXIT_CHECK, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_OUTPUT, EXIT_USAGE
from plumbing.fast_exit import exit_without_teardown
from plumbing.methods import METHOD_CODES, REGISTRY, format_registry
from ground.launch import (
    DEFAULT_SENSORS,
    FCS_CONFIG,
    MAX_INSTANCE,
    METHODS,
    OUTPUT_ERRNOS,
    SimError,
    SimSettings,
    as_run_error,
    exit_code_of,
    instances_argument,
)
from ground.limits import LimitsError, first_problem, from_fcs_config
from ground.link_messages import LinkError
from ground.outdir import OutDirError, OutDirLocked
from ground.procs import ProcessCrashed
from ground.runs import compare, run_one
from ground.table import DETAILS_FILE, check_reasons, format_table
from plumbing.keys import KeyFileError, load_key, private_outputs
from plumbing.plant_files import PlantConfigError, check_truth_override, load_sensors, load_truth_override
from plumbing.vehicle import VehicleFile

PROG = "vtol-sim"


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
    problem = not_a_file(path)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{problem} (a sensor file, or 'default')")
    return path.resolve()


def _check_plant_files(truth: Path | None, sensors: Path | None, vehicle: VehicleFile) -> None:
    """Read ``--truth`` and ``--sensors`` as the plant will (plumbing/plant_files.py), the override against the
    vehicle it is flown on, so that a bad file is refused before any process starts (docs/decisions/build.md
    BLD-17); UsageError naming the option, the file, the key and the reason."""
    try:
        if truth is not None:
            check_truth_override(load_truth_override(truth), vehicle)
    except PlantConfigError as exc:
        raise UsageError(f"--truth: {exc}") from None
    try:
        if sensors is not None:
            load_sensors(sensors)
    except PlantConfigError as exc:
        raise UsageError(f"--sensors: {exc}") from None


def _vehicle_option(text: str) -> Path:
    """``--vehicle NAME|FILE`` -> the vehicle file (a relative path from the current directory)."""
    try:
        return resolve_vehicle(text, Path.cwd()).resolve()
    except ValueError as exc:
        raise UsageError(f"--vehicle: {exc}") from None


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
            p.add_argument("--methods", type=_methods, default=METHODS, help="comma list (default: every registered allocator)")
        p.add_argument("--sensors", type=_sensors, default=None, metavar="FILE|default",
                       help="the plant's sensor file (default = configs/plant/sensors_default.toml): fly on the EKF")
        p.add_argument("--vehicle", default=None, metavar="NAME|FILE",
                       help="vehicle name (configs/vehicles/NAME.toml) or file (default: the ACM's)")
        p.add_argument("--speed", type=parse_speed, default="max", help="lockstep pacing: max or a factor")
        p.add_argument("--spin-us", type=_spin_us, default=DEFAULT_SPIN_US,
                       help="lockstep: the plant and the FCS busy-poll this many microseconds before blocking "
                            f"(default {DEFAULT_SPIN_US}; 0 = block at once, for runs sharing the cores)")
        p.add_argument("--out", type=Path, required=True, help="output directory")
        where = p.add_mutually_exclusive_group()
        where.add_argument("--instance", type=_instance, default=None, help="instance N (default: a free one)")
        where.add_argument("--instances", type=instances_argument, default=None, metavar="A-B",
                           help=f"a free instance in A..B (default 1..{MAX_INSTANCE})")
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
    listing = sub.add_parser("allocators", help="list the registered allocators (name, code, source, description)")
    listing.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``vtol-sim``; returns the exit code."""
    args = parse_args(build_parser(), argv)
    if isinstance(args, int):
        return args
    if args.command == "campaign":
        return campaign_cli.main(args)
    if args.command == "allocators":
        print(format_registry(REGISTRY))
        return EXIT_OK
    try:
        acm = load_acm(resolve_acm(args.acm, ACM_DIR))
        vehicle_file = acm.vehicle_file if args.vehicle is None else _vehicle_option(args.vehicle)
        vehicle = load_vehicle_limits(vehicle_file)
        if (problem := not_a_file(args.fcs_config)) is not None:
            raise UsageError(f"--fcs-config: {problem}")
        # --fcs-config's pilot limits (read as the FCS reads them) judge the ACM before any process starts.
        limits = from_fcs_config(args.fcs_config)
        truth_override = getattr(args, "truth", None)
        if truth_override is not None and (problem := not_a_file(truth_override)) is not None:
            raise UsageError(f"--truth: {problem}")
        _check_plant_files(truth_override, getattr(args, "sensors", None), vehicle)
        fails = getattr(args, "fail", [])
        acm = with_events(acm, [failure_event(f"--fail #{i + 1}", "fail", keys, acm, vehicle)
                                for i, keys in enumerate(fails)])
        problem = first_problem(acm, limits)
        if problem is not None:
            raise UsageError(f"{problem}: the FCS would refuse it")
        if args.sensors is None and (problem := gps_without_sensors(acm)) is not None:
            raise UsageError(f"{problem}: give --sensors default or a sensor file")
        key_file = getattr(args, "key", None)
        if key_file is not None:
            load_key(key_file)
        private_outputs()  # every run is signed (a fresh key when none is given): its outputs are the owner's only
    except (AcmError, UsageError, LimitsError, KeyFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    settings = SimSettings(speed=args.speed, instance=args.instance, fcs_config=args.fcs_config.resolve(),
                           instances=args.instances or SimSettings.instances,
                           progress=not args.no_progress,
                           truth_override=truth_override.resolve() if truth_override is not None else None,
                           seed=getattr(args, "seed", None), sensors=args.sensors,
                           key_file=key_file.resolve() if key_file is not None else None,
                           sim_loss=getattr(args, "sim_loss", 0.0), loss_seed=getattr(args, "loss_seed", 0),
                           spin_us=args.spin_us)
    with signals_interrupt():
        try:
            if args.command == "run":
                outcome = run_one(acm, args.allocator, args.out, vehicle_file=vehicle_file, settings=settings,
                                  figures=not args.no_figures)
                summaries = [outcome.summary]
                failures: dict[str, str] = {}
            else:
                outcomes, failures = compare(acm, args.methods, args.out, vehicle_file=vehicle_file, settings=settings,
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
    return _report(args, acm.name, summaries, failures)


def _report(args: argparse.Namespace, acm_name: str, summaries: Sequence[RunSummary], failures: dict[str, str]) -> int:
    """Where the outputs are, the failures, warnings and ``--check``'s reasons (stderr), then the table last; the
    exit code."""
    if summaries:
        print(f"summary: {args.out / 'summary.json'}; details (peaks, bounds held and when): {args.out / DETAILS_FILE}",
              flush=True)
    for method, reason in failures.items():
        print(f"{PROG}: error: {acm_name}/{method}: {reason}", file=sys.stderr)
    for s in summaries:
        if s.setpoints_rejected:
            print(f"{PROG}: warning: {s.acm}/{s.method}: the FCS rejected {s.setpoints_rejected} setpoint(s) when they "
                  "fell due (see summary.json statustexts)", file=sys.stderr)
    reasons = [reason for s in summaries for reason in check_reasons(s)] if args.check else []
    for reason in reasons:
        print(f"{PROG}: check failed: {reason}", file=sys.stderr)
    sys.stderr.flush()
    if summaries:
        print(format_table(summaries), flush=True)
    if failures:
        return EXIT_FAILED
    if reasons:
        return EXIT_CHECK
    return EXIT_OK


def console() -> NoReturn:
    """The ``vtol-sim`` command: :func:`main`, then the process ends without the interpreter's teardown (its files
    are closed by then: plumbing/fast_exit.py)."""
    exit_without_teardown(main())


if __name__ == "__main__":
    console()
