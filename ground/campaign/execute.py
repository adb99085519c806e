"""Running a campaign's runs on dask.distributed, writing each result as it arrives.

By default a ``LocalCluster`` in this process with one single-threaded worker per core (``--workers N`` to
change it): its workers are threads of the campaign's process, since a task only starts a ``vtol-sim run`` and
waits on it, and the runs' processes are forked by one warm start server that this process starts before it
imports dask (:func:`ground.campaign.task.start_warm_server`); a stopped campaign stops the runs they fly
(:func:`ground.campaign.task.stop_runs`). ``--scheduler tcp://HOST:PORT`` uses an existing cluster
(``dask scheduler`` / ``dask worker``, on one machine or several). Every port is chosen by the system (the
scheduler's, the workers'); the dashboard is off unless asked for, and then on a free port too. One task per run (:func:`ground.campaign.task.execute_run`);
a run that fails or times out is a row with its error, and a task lost with its worker is a failed row too.

``DIR/runs/RUN_ID/`` always holds ``command.txt`` (the ``vtol-sim run`` command that reproduces the run) and
``truth.toml`` (its truth override), written before anything flies, and ``row.json`` once it has ended, with the
files kept per ``--keep``; the table (results.csv, results.parquet) follows at most every ``TABLE_EVERY_S`` while
runs end (rewriting it after every run took CPU from the runs: docs/performance.md, "Campaigns") and always at the
end. ``--resume`` keeps the rows whose status is ``ok`` or ``check_failed`` and flies the
others again (``failed``, ``timeout``, and the runs that never ended).
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable, Iterator, TextIO

from ground.campaign.output import CampaignOutputError, output_errors, write_bytes, write_text
from ground.campaign.plan import PlannedRun
from ground.campaign.results import ROW_NAME, make_row, read_rows, write_row, write_table
from ground.campaign.task import RunResult, RunTask, accept_runs, execute_run, start_warm_server, stop_runs
from ground.cli import InterruptFlag, Interrupted, signals_interrupt

if TYPE_CHECKING:
    import distributed
    import tqdm

__all__ = ["ExecuteOptions", "CampaignOutcome", "execute", "connect", "prepare_run_dirs", "progress_counts",
           "advance", "run_task", "DONE_STATUSES", "ALWAYS_KEPT"]

LOG = logging.getLogger(__name__)
DONE_STATUSES = ("ok", "check_failed")
COMMAND_NAME = "command.txt"
TRUTH_NAME = "truth.toml"
ALWAYS_KEPT = (COMMAND_NAME, TRUTH_NAME, ROW_NAME)
WORKER_WAIT_S = 60.0
TABLE_EVERY_S = 5.0  # while runs end: the table rewritten at most this often (each run's row.json at once)
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,  # a task only waits on its `vtol-sim run`: nothing to profile
    "distributed.admin.tick.interval": "1s",  # the event loop's blocked-loop watch (20 ms by default)
    "distributed.worker.memory.monitor-interval": "1s",  # 100 ms by default; a task's result is one summary
}
"""dask's settings for the local cluster of a campaign (docs/decisions/campaigns.md CMP-10): its periodic work
spends the CPU the runs fly on."""
LOCAL_MONITOR_CONFIG = {"distributed.admin.system-monitor.interval": "5s"}
"""... and without a dashboard, which plots what the system monitor samples every 0.5 s by default."""


@dataclass(frozen=True)
class ExecuteOptions:
    """How to run: where, how many local workers, what to keep, resume or not, dashboard, progress bar."""

    scheduler: str | None = None
    workers: int | None = None
    keep: str = "failed"
    resume: bool = False
    dashboard: bool = False
    progress: bool = True
    instances: tuple[int, int] | None = None  # --instances A-B, passed to every vtol-sim run
    cold_start: bool = False  # --cold-start: every run's processes started afresh (task.py, "Warm start")


@dataclass(frozen=True)
class CampaignOutcome:
    """The rows (plan order, finished runs only), how many were kept from before, and whether it was stopped."""

    rows: tuple[dict[str, object], ...]
    n_planned: int
    n_resumed: int
    n_flown: int
    interrupted: bool


def local_workers() -> int:
    """One worker per core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def prepare_run_dirs(runs: list[PlannedRun], out_dir: Path) -> None:
    """``command.txt`` and ``truth.toml`` of every run (before anything flies)."""
    for run in runs:
        run_dir = out_dir / "runs" / run.run_id
        with output_errors(run_dir):
            run_dir.mkdir(parents=True, exist_ok=True)
        truth = run_dir / TRUTH_NAME
        write_text(truth, run.truth_toml if run.error is None else f"# no truth override: {run.error}\n")
        write_text(run_dir / COMMAND_NAME, run.command(truth, run_dir / "repro") + "\n")


def _store(out_dir: Path, run: PlannedRun, row: dict[str, object], result: RunResult | None) -> None:
    run_dir = out_dir / "runs" / run.run_id
    with output_errors(run_dir):
        for old in run_dir.iterdir():
            if old.name not in ALWAYS_KEPT:
                shutil.rmtree(old) if old.is_dir() else old.unlink()
    for name, data in result.files if result is not None else ():
        write_bytes(run_dir / Path(name).name, data)
    write_row(run_dir, row)


def execute(runs: list[PlannedRun], out_dir: Path, options: ExecuteOptions, *, label: str,
            stderr: TextIO, while_flying: Callable[[], None] | None = None) -> CampaignOutcome:
    """Fly the runs not yet done, writing rows and the table as each run ends; the rows of all finished runs.
    ``while_flying`` is called once dask is imported, before the cluster starts (the report's
    :func:`ground.campaign.report.preload`: it starts a thread that imports pandas and pyarrow first, and returns);
    the first table is written once the cluster is up, before the first run is submitted, so that its imports
    overlap the cluster's start."""
    from tqdm import tqdm

    with output_errors(out_dir):
        out_dir.mkdir(parents=True, exist_ok=True)
    prepare_run_dirs(runs, out_dir)
    by_id = {run.run_id: run for run in runs}
    rows: dict[str, dict[str, object]] = {}
    if options.resume:
        rows = {rid: row for rid, row in read_rows(out_dir / "runs", by_id).items() if row["status"] in DONE_STATUSES}
    n_resumed = len(rows)
    pending = [run for run in runs if run.run_id not in rows]
    for run in pending:
        if run.error is not None:
            rows[run.run_id] = make_row(run, None)
            _store(out_dir, run, rows[run.run_id], None)
    to_fly = [run for run in pending if run.error is None]

    def flush() -> None:
        write_table(out_dir, [rows[run.run_id] for run in runs if run.run_id in rows])

    if to_fly and options.scheduler is None and not options.cold_start:
        start_warm_server()  # the workers are threads of this process (connect): it imports while dask starts
    if to_fly:
        import distributed  # noqa: F401 - here, before while_flying's thread imports anything (connect's import)
    if while_flying is not None:
        while_flying()
    if not to_fly:
        flush()
    bar = tqdm(total=len(runs), initial=len(rows), unit="run", desc=label, file=stderr, disable=not options.progress,
               dynamic_ncols=True, postfix=progress_counts(rows.values()))
    interrupted = unwritable = False
    with signals_interrupt() as received:
        try:
            if to_fly:
                with connect(options, stderr) as client:
                    _fly(client, to_fly, out_dir, options, rows, flush, bar, received)
        except Interrupted as exc:
            interrupted = True
            print(f"\ncampaign interrupted ({exc}): runs stopped; the table holds the {len(rows)} finished runs",
                  file=stderr)
        except CampaignOutputError:
            unwritable = True  # stop at once: the table and the rows stay as they were before the failed write
            raise
        finally:
            bar.close()
            if not unwritable:
                flush()
    return CampaignOutcome(rows=tuple(rows[run.run_id] for run in runs if run.run_id in rows), n_planned=len(runs),
                           n_resumed=n_resumed, n_flown=sum(1 for run in to_fly if run.run_id in rows),
                           interrupted=interrupted)


def _fly(client: "distributed.Client", to_fly: list[PlannedRun], out_dir: Path, options: ExecuteOptions,
         rows: dict[str, dict[str, object]], flush: Callable[[], None], bar: "tqdm.tqdm",
         received: InterruptFlag) -> None:
    """Submit one task per run, then write the first table while they fly; store each result as it completes,
    the bar's counts following every row."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]  # task keys unique on a shared scheduler, also across resumes
    submitted = []
    run_of: dict[str, PlannedRun] = {}
    for run in to_fly:
        task = run_task(run, options)
        future = client.submit(execute_run, task, key=f"vtol-run-{run.run_id}-{token}", pure=False)
        submitted.append(future)
        run_of[future.key] = run
    flush()
    flushed = time.monotonic()
    try:
        for future in as_completed(submitted, loop=client.loop):
            received.check()  # a signal whose raise a callback swallowed stops the campaign here
            run = run_of[future.key]
            result: RunResult | None
            try:
                result, error = future.result(), None
            except Interrupted:  # the signal landed while this thread waited on the result: not the run's failure
                raise
            except Exception as exc:  # noqa: BLE001 - a lost worker or a task error is this run's failure
                result, error = None, f"the task failed on its worker: {type(exc).__name__}: {exc}"
            row = make_row(run, result, error=error)
            with received.deferred():  # the table never holds a row whose runs/RUN_ID/ files are not all written
                rows[run.run_id] = row
                _store(out_dir, run, row, result)
            if time.monotonic() - flushed >= TABLE_EVERY_S:  # the rows are on disk already; the table follows
                flush()
                flushed = time.monotonic()
            advance(bar, rows.values())
    finally:
        client.cancel([f for f in submitted if not f.done()])


def run_task(run: PlannedRun, options: ExecuteOptions) -> RunTask:
    """The worker's task of ``run``: its files and ``vtol-sim run`` arguments (with ``--instances`` when given)."""
    args = tuple(run.run_args())
    if options.instances is not None:
        args += ("--instances", f"{options.instances[0]}-{options.instances[1]}")
    return RunTask(run_id=run.run_id, files=run.files, args=args, keep=options.keep, timeout_s=run.timeout_s,
                   warm=not options.cold_start)


def progress_counts(rows: Iterable[dict[str, object]]) -> dict[str, int]:
    """The progress bar's counts of the rows so far: ``failed`` (failed or timed out) and ``check_failed``."""
    statuses = [row["status"] for row in rows]
    return {"failed": sum(s in ("failed", "timeout") for s in statuses),
            "check_failed": sum(s == "check_failed" for s in statuses)}


def advance(bar: "tqdm.tqdm", rows: Iterable[dict[str, object]]) -> None:
    """One more run ended: the bar's counts as they are now, and its step (drawn with them)."""
    bar.set_postfix(progress_counts(rows), refresh=False)
    bar.update(1)


@contextlib.contextmanager
def connect(options: ExecuteOptions, stderr: TextIO) -> Iterator["distributed.Client"]:
    """A dask Client on ``options.scheduler``, or on a LocalCluster started here; both always closed."""
    import dask
    from distributed import Client, LocalCluster

    # dask logs every connection and worker at INFO: keep the campaign's stderr for the progress bar.
    logging.getLogger("distributed").setLevel(max(logging.getLogger().getEffectiveLevel(), logging.ERROR))
    with contextlib.ExitStack() as stack:
        if options.scheduler is not None:
            client = stack.enter_context(Client(options.scheduler, timeout=f"{WORKER_WAIT_S}s", set_as_default=False))
            try:
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise ConnectionError(f"no worker joined scheduler {options.scheduler} within {WORKER_WAIT_S:g} s") \
                    from None
        else:
            # The workers are threads of this process: a task only waits on its `vtol-sim run` (task.py), and
            # no worker process has to start and import dask and the task's modules again.
            accept_runs()
            stack.enter_context(dask.config.set(
                {**LOCAL_CLUSTER_CONFIG, **({} if options.dashboard else LOCAL_MONITOR_CONFIG)}))
            cluster = stack.enter_context(LocalCluster(
                n_workers=options.workers or local_workers(), threads_per_worker=1, processes=False,  # campaigns.md CMP-4
                dashboard_address=":0" if options.dashboard else None, silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster, set_as_default=False))
            stack.callback(stop_runs)  # first on the way out: a stopped campaign's runs stop with it
        if options.dashboard:
            print(f"dashboard: {client.dashboard_link}", file=stderr)
        yield client


