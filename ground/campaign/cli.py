"""``vtol-sim campaign FILE --out DIR [--scheduler ADDRESS] [--workers N] [--resume] [--keep all|failed|none]
[--instances A-B]`` (every run on a free instance in A..B of its host).

Reads and checks the campaign file (:mod:`ground.campaign.spec`), plans its runs (:mod:`ground.campaign.plan`),
flies those not yet done on dask.distributed (:mod:`ground.campaign.execute`), and writes ``DIR/results.parquet``,
``DIR/results.csv``, ``DIR/runs/RUN_ID/`` and ``DIR/report.md`` with its figures (:mod:`ground.campaign.report`),
the table and the report also when runs failed or the campaign was interrupted.

Exit codes: 0 every run ok; 1 a run failed or timed out (its row says why); 2 bad arguments or campaign file
(nothing flown); 3 every run ended but one or more failed ``--check`` (a constraint violation, a missed final
target or a rejected setpoint); 4 ``--out`` cannot be created or written (disk full, ...: one line naming the
file, every file as it was before the failed write, :mod:`ground.campaign.output`); 5 another campaign holds
``--out`` (its lock, :mod:`ground.outdir`); 130 interrupted (the finished runs are in the table: ``--resume``
goes on).

This module imports nothing heavy at import time: ``vtol-sim run`` builds its parser from it.
"""

from __future__ import annotations

import argparse
import gc
import shutil
import sys
from pathlib import Path
from typing import TextIO

from ground.campaign.task import KEEP_CHOICES
from ground.cli import integer_option
from ground.launch import MAX_INSTANCE, instances_argument
from plumbing.exits import EXIT_CHECK

STARTED_NAME = "campaign.toml"  # in --out: a copy of the campaign file that started it

__all__ = ["add_parser", "main", "EXIT_CHECK"]


_workers = integer_option("--workers", 1)


def _scheduler(text: str) -> str:
    if "://" not in text:
        raise argparse.ArgumentTypeError(f"--scheduler must be an address like tcp://HOST:PORT (got {text!r})")
    return text


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``campaign`` subcommand of ``vtol-sim``."""
    p = sub.add_parser("campaign", help="fly a campaign (allocators x ACMs x failures x seeds) on dask.distributed")
    p.add_argument("file", type=Path, help="campaign file (configs/campaigns/*.toml)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--scheduler", type=_scheduler, default=None,
                   help="an existing dask scheduler, tcp://HOST:PORT (default: a local cluster)")
    p.add_argument("--workers", type=_workers, default=None,
                   help="local cluster: single-threaded workers, threads of this process (default: one per core)")
    p.add_argument("--resume", action="store_true",
                   help="keep the runs of DIR whose status is ok or check_failed; fly the others")
    p.add_argument("--keep", choices=KEEP_CHOICES, default="failed",
                   help="logs, tlogs, truth logs and figures to keep per run (default: failed)")
    p.add_argument("--instances", type=instances_argument, default=None, metavar="A-B",
                   help=f"fly every run on a free instance in A..B of its host (default 1..{MAX_INSTANCE})")
    p.add_argument("--dashboard", action="store_true", help="serve the dask dashboard (on a free port)")
    p.add_argument("--cold-start", action="store_true",
                   help="start every run's processes afresh instead of forking them from each worker's warm start "
                        "server (the same flights, slower; for comparison)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))


def main(args: argparse.Namespace, stderr: TextIO | None = None) -> int:
    """Run ``vtol-sim campaign``; returns the exit code."""
    stderr = sys.stderr if stderr is None else stderr  # the stream of the call, not of the import
    try:
        return _main(args, stderr)
    finally:
        # What is left of a campaign is its process's end: Python's finalization would run its garbage collections
        # over the ~180 000 objects dask, pandas, matplotlib and scipy hold (3.2-4.0 s on the shared 2-core
        # machine, 0.4 s frozen). They are alive until the end anyway; frozen, the system takes them back
        # (docs/decisions/campaigns.md CMP-5).
        gc.freeze()


def _main(args: argparse.Namespace, stderr: TextIO) -> int:
    from ground.acm import AcmError
    from ground.campaign.execute import ExecuteOptions, execute
    from ground.campaign.output import CampaignOutputError, atomic_write
    from ground.campaign.plan import plan_runs
    from ground.campaign.report import preload, write_report
    from ground.campaign.results import CSV_NAME, PARQUET_NAME
    from ground.campaign.spec import CampaignError, load_campaign
    from plumbing.exits import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_LOCKED, EXIT_OK, EXIT_OUTPUT, EXIT_USAGE
    from ground.outdir import OutDirError, OutDirLock, OutDirLocked

    out_dir: Path = args.out.resolve()
    try:
        if args.scheduler is not None and args.workers is not None:
            raise CampaignError("vtol-sim campaign", "--workers", "applies to the local cluster, not to --scheduler")
        campaign = load_campaign(args.file)
        runs = plan_runs(campaign)
    except (CampaignError, AcmError) as exc:
        print(f"error: {exc}", file=stderr)
        return EXIT_USAGE
    # One campaign per --out at a time; the kernel drops the lock with the process, so --resume after a kill
    # never meets a stale one (ground/outdir.py).
    lock = OutDirLock(out_dir)
    try:
        lock.acquire()
    except (OutDirError, OutDirLocked) as exc:
        print(f"vtol-sim campaign: error: {exc}", file=stderr)
        return EXIT_OUTPUT if isinstance(exc, OutDirError) else EXIT_LOCKED
    try:
        with lock:
            try:  # under the lock: no other campaign writes there between this check and the flights
                _check_out(out_dir, args.file, args.resume)
            except CampaignError as exc:
                print(f"error: {exc}", file=stderr)
                return EXIT_USAGE
            unreadable = _unreadable_acms(runs)  # not a campaign-file error (GND-19), but said at once
            rest = "the others fly" if sum(unreadable.values()) < len(runs) else "no run can fly"
            for error, n in unreadable.items():
                runs_fail = "its run is a failed row" if n == 1 else f"its {n} runs are failed rows"
                print(f"vtol-sim campaign: warning: {error}: {runs_fail}, {rest}", file=stderr)
            atomic_write(out_dir / STARTED_NAME, lambda tmp: shutil.copyfile(args.file, tmp))
            options = ExecuteOptions(scheduler=args.scheduler, workers=args.workers, keep=args.keep,
                                     resume=args.resume, dashboard=args.dashboard, progress=not args.no_progress,
                                     instances=args.instances,
                                     cold_start=args.cold_start)
            try:
                outcome = execute(runs, out_dir, options, label=campaign.name, stderr=stderr,
                                  while_flying=preload)
            except (ConnectionError, OSError) as exc:
                print(f"vtol-sim campaign: error: {exc}", file=stderr)
                return EXIT_FAILED
        report = write_report(campaign, runs, list(outcome.rows), out_dir)
    except CampaignOutputError as exc:  # disk full, ...: one line naming the file; what was written before stays
        print(f"vtol-sim campaign: error: {exc}", file=stderr)
        return EXIT_OUTPUT
    counts = {status: sum(1 for row in outcome.rows if row["status"] == status)
              for status in ("ok", "check_failed", "failed", "timeout")}
    print(f"{campaign.name}: {len(outcome.rows)} of {outcome.n_planned} runs ended ({outcome.n_resumed} kept from "
          f"before, {outcome.n_flown} flown now): " + ", ".join(f"{k} {v}" for k, v in counts.items()), file=stderr)
    print(f"table: {out_dir / PARQUET_NAME} ({out_dir / CSV_NAME})\nreport: {report}")
    if outcome.interrupted:
        return EXIT_INTERRUPTED
    if counts["failed"] or counts["timeout"]:
        return EXIT_FAILED
    if counts["check_failed"]:
        return EXIT_CHECK
    return EXIT_OK


def _unreadable_acms(runs: list) -> dict[str, int]:
    """Each unreadable ACM's reason (PlannedRun.error) and how many runs it fails, in the campaign's order."""
    counts: dict[str, int] = {}
    for run in runs:
        if run.error is not None:
            counts[run.error] = counts.get(run.error, 0) + 1
    return counts


def _check_out(out_dir: Path, campaign_file: Path, resume: bool) -> None:
    """What ``out_dir`` may be flown into: anything without results; with results, only ``--resume`` with the
    campaign that started it, whose copy there must be the given file byte for byte (another campaign's, or an
    edited one, would replace its table and report with rows of two specifications). Raises CampaignError; nothing
    is written."""
    from ground.campaign.results import PARQUET_NAME, ROW_NAME
    from ground.campaign.spec import CampaignError

    if not ((out_dir / PARQUET_NAME).exists() or any((out_dir / "runs").glob(f"*/{ROW_NAME}"))):
        return  # nothing to keep (a first attempt that ended before any row is flown afresh)
    if not resume:
        raise CampaignError(out_dir, "--out", "holds a campaign's results: give --resume to go on with it, "
                                              "or choose another directory")
    started = out_dir / STARTED_NAME
    try:
        same = started.read_bytes() == campaign_file.read_bytes()
    except FileNotFoundError:
        raise CampaignError(out_dir, "--resume", f"holds a campaign's results without {started}, the copy of the "
                                                 "file that started it, so which campaign they are cannot be told: "
                                                 "choose another --out") from None
    except OSError as exc:
        raise CampaignError(started, "--resume", f"cannot be read to compare with {campaign_file}: "
                                                 f"{exc.strerror or exc}") from None
    if not same:
        raise CampaignError(out_dir, "--resume", f"holds the results of the campaign in {started}, which differs "
                                                 f"from {campaign_file}: resume with that file, or choose another "
                                                 "--out for this one")
