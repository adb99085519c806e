"""``vtol-sim campaign`` as a user runs it, on the 12-run campaign beside this file (6 runs of a 2.5 s ACM, 6 of
a missing ACM that fail at once): on a LocalCluster (flown once per session, whichever xdist worker asks first:
tests/shared.py), killed half-way on a LocalCluster and resumed on a separately started ``dask scheduler`` with
two ``dask worker`` processes (the rows then equal the uninterrupted campaign's, whichever cluster flew them), and
one run reproduced alone from its ``command.txt``; its verdict.json is recomputed from its results.csv by the
documented recipe (docs/campaign-verdict.md) with numpy and scipy alone. Every process started here is stopped,
also on failure; each carries a marker in its environment so the test can check that none outlives its campaign."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import select
import shlex
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from ground.campaign.plan import plan_runs
from ground.campaign.results import comparable
from ground.campaign.spec import load_campaign
from ground.flightlog import CHANNELS
from tests.shared import session_value

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGN = Path(__file__).resolve().parent / "campaign_small.toml"
MARK = "VTOL_CAMPAIGN_TEST_MARK"
EXIT_FAILED, EXIT_INTERRUPTED = 1, 130
RUN_TIMEOUT_S = 600.0
STOP_TIMEOUT_S = 30.0
INSTANCES = (200, 499)  # --instances of the local campaign: every run must fly on one of these


def env(mark: str) -> dict[str, str]:
    environ = dict(os.environ)
    environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), environ.get("PYTHONPATH", "")) if p)
    environ[MARK] = mark
    return environ


def campaign_argv(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "ground.sim", "campaign", str(CAMPAIGN), "--out", str(out), "--no-progress", *extra]


def marked_pids(mark: str) -> list[int]:
    """Live processes whose environment carries ``mark`` (zombies excluded)."""
    needle = f"{MARK}={mark}".encode()
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            environ = (entry / "environ").read_bytes()
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError, PermissionError, IndexError):
            continue
        if needle in environ.split(b"\0") and state != "Z":
            pids.append(int(entry.name))
    return pids


def wait_gone(mark: str, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """Wait (on each process's exit, through a pidfd) until no marked process is left."""
    deadline = time.monotonic() + timeout_s
    for pid in marked_pids(mark):
        try:
            fd = os.pidfd_open(pid)
        except ProcessLookupError:
            continue
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
        finally:
            os.close(fd)
        assert ready, f"process {pid} outlived its campaign: {Path(f'/proc/{pid}/cmdline').read_bytes()!r}"


def wait_for(proc: subprocess.Popen, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``condition`` while ``proc`` runs (each poll waits on the process's exit for 0.25 s)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        try:
            code = proc.wait(timeout=0.25)
        except subprocess.TimeoutExpired:
            continue
        assert condition(), f"process exited ({code}) before {what}"


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in reversed(procs):
        if proc.poll() is None:
            proc.terminate()
    for proc in reversed(procs):
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=STOP_TIMEOUT_S)


@dataclass(frozen=True)
class Flown:
    """A finished campaign: its exit, output directory and table."""

    result: subprocess.CompletedProcess
    out: Path
    frame: pd.DataFrame


def fly(out: Path, *extra: str) -> Flown:
    mark = uuid.uuid4().hex
    try:
        result = subprocess.run(campaign_argv(out, *extra), cwd=ROOT, env=env(mark), capture_output=True, text=True,
                                timeout=RUN_TIMEOUT_S)
    finally:
        wait_gone(mark)
    return Flown(result, out, pd.read_parquet(out / "results.parquet"))


@pytest.fixture(scope="session")
def local_campaign(tmp_path_factory: pytest.TempPathFactory) -> Flown:
    """The campaign on a LocalCluster of two single-threaded workers, flown once in the session, inside INSTANCES."""
    return session_value(tmp_path_factory, "campaign-local",
                         lambda: fly(tmp_path_factory.mktemp("campaign") / "local", "--workers", "2",
                                     "--instances", f"{INSTANCES[0]}-{INSTANCES[1]}"))


def flown_rows(out: Path) -> list[Path]:
    return sorted((out / "runs").glob("campaign_acm-*/row.json"))


def test_local_campaign_writes_every_row_and_the_report(local_campaign: Flown) -> None:
    result, out, frame = local_campaign.result, local_campaign.out, local_campaign.frame
    assert result.returncode == EXIT_FAILED, result.stderr  # the missing ACM's runs failed; the others flew
    assert "12 of 12 runs ended (0 kept from before, 6 flown now): ok 6, check_failed 0, failed 6" in result.stderr
    assert "warning: ACM 'no_such_acm.toml' cannot be read: " in result.stderr.splitlines()[0]
    runs = plan_runs(load_campaign(CAMPAIGN))
    assert list(frame["run_id"]) == [r.run_id for r in runs] and len(frame) == 12
    columns = {"run_id", "acm", "allocator", "seed", "failure", "failure.t_s", "draw_seed", "mismatch.mass_scale",
               "mismatch.arm_scale", "mismatch.thrust_scale.1", "mismatch.thrust_scale.2", "status", "error",
               "summary.max_ca_iterations", "summary.violations.tlog_commands.total",
               "summary.violations.truth_positions.total", "summary.final.ok",
               "summary.moment_priority.max_error_saturated_nm", "summary.run.real_time_factor", "summary.run.wall_s",
               "summary.run.launch_to_arm_s", "summary.run.flight_wall_s", "summary.run.steps_per_s"}
    columns |= {f"summary.tracking_error_si.{c}.{s}" for c in CHANNELS for s in ("rms", "peak")}
    assert columns <= set(frame.columns), columns - set(frame.columns)
    csv = pd.read_csv(out / "results.csv")
    assert list(csv.columns) == list(frame.columns) and list(csv["run_id"]) == list(frame["run_id"])

    flown = frame[frame["acm"] == "campaign_acm.toml"]
    assert list(flown["status"]) == ["ok"] * 6 and set(flown["allocator"]) == {"ca1", "ca2", "ca3"}
    assert (flown["summary.samples"] == 250).all() and (flown["summary.violations.total"] == 0).all()
    assert flown["summary.max_ca_iterations"].between(1, 10).all()
    for c in CHANNELS:
        assert (flown[f"summary.tracking_error_si.{c}.peak"] >= flown[f"summary.tracking_error_si.{c}.rms"]).all()
    failing = flown[flown["failure"] == "tilt:stuck:2"]
    assert len(failing) == 3 and failing["failure.t_s"].between(0.8, 1.5).all()
    draws = ["failure.t_s", "draw_seed", "mismatch.mass_scale", "mismatch.arm_scale", "mismatch.thrust_scale.1"]
    for _, group in flown.groupby("failure"):  # every allocator flew the same draws
        assert len(group.drop_duplicates(draws)) == 1
    assert (flown["summary.run.seed"] == flown["draw_seed"]).all()
    assert flown["summary.run.instance"].between(*INSTANCES).all(), list(flown["summary.run.instance"])

    broken = frame[frame["acm"] == "no_such_acm.toml"]
    assert list(broken["status"]) == ["failed"] * 6
    assert broken["error"].str.contains("no_such_acm.toml: no such file").all()
    assert broken["summary.max_ca_iterations"].isna().all()

    for run in runs:
        run_dir = out / "runs" / run.run_id
        assert {"command.txt", "truth.toml", "row.json"} <= {p.name for p in run_dir.iterdir()}
        assert json.loads((run_dir / "row.json").read_text())["status"] == frame.set_index("run_id").at[
            run.run_id, "status"]
        if run.error is None:  # --keep failed (default): an ok run keeps its summary, not its logs
            assert {p.name for p in run_dir.iterdir()} == {"command.txt", "truth.toml", "row.json", "summary.json"}
    report = (out / "report.md").read_text()
    for figure in ("tracking_rms.png", "tracking_peak.png", "ca_iterations.png"):
        data = (out / "figures" / figure).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000 and f"figures/{figure}" in report
    assert "| campaign_acm.toml | ca2 | 2 | 2 | 0 | 0 | 0 | 100 % | 0 / 0 | 0 | 2 / 2 |" in report
    assert "The 4 worst runs" in report and report.count("vtol-sim run ") == 4  # a third of the 12 runs
    assert report.index("## Ranking") < report.index("## Failures") < report.index("## Success rate")
    assert "Failed by every allocator" in report and "no_such_acm.toml / seed 0 / none (nothing flew)" in report
    assert "too few pairs for a verdict" in report  # 2 pairs per comparison: no verdict printed


def _recomputed_verdict(out: Path, name: str, allocators: list[str], columns: list[str]) -> dict:
    """verdict.json's numbers from results.csv by docs/campaign-verdict.md's recipe: the csv module, numpy and
    scipy, none of the project's code."""
    with open(out / "results.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    flown = [r for r in rows if r["status"] in ("ok", "check_failed")]
    acms = list(dict.fromkeys(r["acm"] for r in rows))
    seed = int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "big")

    def value(row: dict, column: str) -> float:
        return float(row[column]) if row.get(column, "") != "" else math.nan

    def figures(acm: str | None, column: str, allocator: str) -> dict:
        mine = [r for r in flown if r["allocator"] == allocator and acm in (None, r["acm"])]
        values = [v for v in (value(r, column) for r in mine) if not math.isnan(v)]
        entry: dict = {"median": float(np.median(values)) if values else None}
        if allocator == allocators[0]:
            return entry
        ref = {(r["acm"], r["failure"], int(r["seed"]), int(r["draw_seed"])): value(r, column) for r in flown
               if r["allocator"] == allocators[0] and acm in (None, r["acm"])}
        pairs = sorted(((r["acm"], r["failure"], int(r["seed"]), int(r["draw_seed"])), value(r, column)) for r in mine
                       if (r["acm"], r["failure"], int(r["seed"]), int(r["draw_seed"])) in ref)
        complete = [(v, ref[k]) for k, v in pairs if not (math.isnan(v) or math.isnan(ref[k]))]
        d = np.array([a - b for a, b in complete])
        entry.update(n_pairs=len(d), n_missing=len(pairs) - len(d), paired_median_difference=None, ci95=None,
                     wilcoxon_p=None)
        if len(d):
            rng = np.random.default_rng(seed)
            entry["paired_median_difference"] = float(np.median(d))
            entry["ci95"] = list(np.percentile(np.median(d[rng.integers(0, len(d), (10_000, len(d)))], axis=1),
                                               [2.5, 97.5]))
            if np.any(d != 0):
                entry["wilcoxon_p"] = stats.wilcoxon(d, zero_method="wilcox", correction=False,
                                                     method="approx").pvalue
        return entry

    results = {c: {a: {**figures(None, c, a), "per_acm": {acm: figures(acm, c, a) for acm in acms}}
                   for a in allocators} for c in columns}
    success = {}
    for a in allocators:
        mine = [r for r in rows if r["allocator"] == a]
        ok = sum(r["status"] == "ok" for r in mine)
        ci = stats.binomtest(ok, len(mine)).proportion_ci(0.95, method="wilson")
        success[a] = {"runs": len(mine), "ok": ok, "wilson95": [ci.low, ci.high]}
    ranks = {}
    for c in columns:
        medians = [results[c][a]["median"] for a in allocators]
        have = [i for i, m in enumerate(medians) if m is not None]
        r = np.full(len(allocators), len(have) + (len(allocators) - len(have) + 1) / 2)
        r[have] = stats.rankdata([medians[i] for i in have], method="average")
        ranks[c] = dict(zip(allocators, r))
    mean_rank = {a: np.mean([ranks[c][a] for c in columns]) for a in allocators}
    overall = dict(zip(allocators, stats.rankdata([mean_rank[a] for a in allocators], method="average")))
    return {"results": results, "success": success, "ranks": ranks, "mean_rank": mean_rank, "overall": overall}


def test_verdict_json_is_recomputed_from_results_csv(local_campaign: Flown) -> None:
    out = local_campaign.out
    verdict = json.loads((out / "verdict.json").read_text())
    campaign = load_campaign(CAMPAIGN)
    allocators = list(campaign.allocators)
    assert verdict["version"] == 1 and verdict["reference"] == "ca1" and verdict["allocators"] == allocators
    columns = [m["column"] for m in verdict["metrics"]]
    assert len(columns) == 14 and "summary.tracking_error_si.theta.rms" in columns
    assert "summary.moment_priority.max_error_saturated_nm" in columns and "summary.max_ca_iterations" in columns
    again = _recomputed_verdict(out, campaign.name, allocators, columns)
    close = {"rel": 1e-12, "abs": 1e-15}
    p_values = []
    for m in verdict["metrics"]:
        for a in allocators:
            got, want = verdict["results"][m["name"]][a], again["results"][m["column"]][a]
            for g, w in [(got, want), *((got["per_acm"][acm], want["per_acm"][acm]) for acm in want["per_acm"])]:
                for key, expected in w.items():
                    if key == "per_acm":
                        continue
                    if expected is None:
                        assert g[key] is None, (m["name"], a, key)
                    else:
                        assert g[key] == pytest.approx(expected, **close), (m["name"], a, key)
                if g.get("wilcoxon_p") is not None:
                    p_values.append(g)
    pooled = verdict["results"]["theta.rms"]["ca2"]
    assert pooled["n_pairs"] == 2 and pooled["n_missing"] == 0  # the two draws of the ACM that flew
    assert verdict["results"]["theta.rms"]["ca2"]["per_acm"]["no_such_acm.toml"]["n_pairs"] == 0
    ordered = sorted(p_values, key=lambda e: e["wilcoxon_p"])
    holm = np.maximum.accumulate([min(1.0, (len(ordered) - i) * e["wilcoxon_p"]) for i, e in enumerate(ordered)])
    assert [e["holm_p"] for e in ordered] == pytest.approx(list(holm), rel=1e-12)
    assert all(e["significant"] == (h <= 0.05) for e, h in zip(ordered, holm))
    for a in allocators:
        s = verdict["success"][a]
        assert (s["runs"], s["ok"]) == (again["success"][a]["runs"], again["success"][a]["ok"]) == (4, 2)
        assert s["wilson95"] == pytest.approx(again["success"][a]["wilson95"], abs=1e-12)
    for m in verdict["metrics"]:
        got = {r["allocator"]: r["rank"] for r in verdict["ranking"]["per_metric"][m["name"]]}
        assert got == pytest.approx(again["ranks"][m["column"]]), m["name"]
    overall = {r["allocator"]: (r["mean_rank"], r["rank"]) for r in verdict["ranking"]["overall"]}
    assert overall == {a: pytest.approx((again["mean_rank"][a], again["overall"][a])) for a in allocators}


def test_command_txt_reproduces_a_run(local_campaign: Flown, tmp_path: Path) -> None:
    frame = local_campaign.frame.set_index("run_id")
    run_id = next(i for i in frame.index if i.startswith("campaign_acm-ca2-") and "-f0-" in i)
    argv = shlex.split((local_campaign.out / "runs" / run_id / "command.txt").read_text())
    assert argv[:2] == ["vtol-sim", "run"]
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    result = subprocess.run([sys.executable, "-m", "ground.sim", *argv[1:], "--no-figures", "--no-progress"],
                            cwd=ROOT, env=env(uuid.uuid4().hex), capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / "again" / "summary.json").read_text())
    row = frame.loc[run_id]
    for c in CHANNELS:
        for s in ("rms", "peak"):
            assert summary["tracking_error_si"][c][s] == row[f"summary.tracking_error_si.{c}.{s}"], (c, s)
    assert summary["max_ca_iterations"] == row["summary.max_ca_iterations"]
    assert summary["moment_priority"]["max_error_saturated_nm"] == row["summary.moment_priority.max_error_saturated_nm"]


def test_resume_after_a_kill_on_an_external_scheduler_flies_only_the_missing_runs(
        request: pytest.FixtureRequest, tmp_path: Path) -> None:
    """Killed half-way (SIGINT) on a LocalCluster, then resumed with ``--scheduler`` on a separately started cluster:
    the kept rows are not flown again, and the table equals the uninterrupted local campaign's exactly (the rows the
    external cluster flew included)."""
    out = tmp_path / "killed"
    mark = uuid.uuid4().hex
    with open(tmp_path / "first.err", "wb") as err:
        proc = subprocess.Popen(campaign_argv(out, "--workers", "2"), cwd=ROOT, env=env(mark),
                                stdout=subprocess.DEVNULL, stderr=err)
    try:
        wait_for(proc, lambda: len(flown_rows(out)) >= 2, RUN_TIMEOUT_S, "two flown runs")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60.0) == EXIT_INTERRUPTED, (tmp_path / "first.err").read_text()
    finally:
        stop([proc])
        wait_gone(mark)
    before = {p.parent.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in flown_rows(out)}
    assert 2 <= len(before) < 6, "the campaign was not stopped half-way"
    partial = pd.read_parquet(out / "results.parquet")
    assert set(before) <= set(partial["run_id"]) and len(partial) == 6 + len(before)

    cluster = request.getfixturevalue("dask_cluster")
    assert cluster.startswith("tcp://127.0.0.1:")
    resumed = fly(out, "--resume", "--scheduler", cluster)
    assert resumed.result.returncode == EXIT_FAILED, resumed.result.stderr
    assert (f"12 of 12 runs ended ({len(before)} kept from before, {6 - len(before)} flown now)"
            in resumed.result.stderr)
    for run_id, (data, mtime_ns) in before.items():  # kept, not flown again
        path = out / "runs" / run_id / "row.json"
        assert path.read_bytes() == data and path.stat().st_mtime_ns == mtime_ns
    local_campaign: Flown = request.getfixturevalue("local_campaign")  # after flying: the other worker's, maybe
    pd.testing.assert_frame_equal(comparable(resumed.frame), comparable(local_campaign.frame), check_exact=True)


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, every port chosen by the system."""
    mark = uuid.uuid4().hex
    scheduler_file = tmp_path / "scheduler.json"
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        log = open(tmp_path / "scheduler.log", "wb")
        logs.append(log)
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
             "--no-dashboard", "--scheduler-file", str(scheduler_file)],
            cwd=tmp_path, env=env(mark), stdout=log, stderr=subprocess.STDOUT))
        wait_for(procs[0], scheduler_file.is_file, 120.0, "the scheduler file")
        wait_for(procs[0], lambda: "address" in scheduler_file.read_text(), 10.0, "the scheduler address")
        address = json.loads(scheduler_file.read_text())["address"]
        for i in range(2):
            log = open(tmp_path / f"worker{i}.log", "wb")
            logs.append(log)
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--host", "127.0.0.1", "--nthreads",
                 "1", "--nworkers", "1", "--no-dashboard", "--name", f"worker{i}"],
                cwd=tmp_path, env=env(mark), stdout=log, stderr=subprocess.STDOUT))
        from distributed import Client

        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120.0)
        yield address
    finally:
        # Idle now: no graceful shutdown needed. SIGKILL every process of this cluster (the scheduler, the nannies
        # and the worker processes they spawned, found by the marker), then reap ours.
        for pid in marked_pids(mark):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        stop(procs)
        for log in logs:
            log.close()
        wait_gone(mark)
