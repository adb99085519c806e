"""Benchmark: a 16-run campaign on a LocalCluster of two workers against one, on this machine.

The campaign: the 8 s climb step (configs/acm/climb_step.toml) x pinv, CA1, CA2, CA3 x 4 seeds of model mismatch
= 16 runs, each a whole ``vtol-sim run`` (plant, FCS and ground as three processes). ``vtol-sim campaign`` is
timed end to end (cluster start-up, every run, table and report) with ``--workers 1`` and ``--workers 2``,
interleaved (1, 2, 2, 1, 1, 2, ...) so that a change in the machine's load hits both alike; the medians and their
ratio are printed, with the median wall time of one run inside each (the cost of sharing the cores).

Usage: ``python tools/bench_campaign.py [--repeats 2] [--keep-output DIR]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
CAMPAIGN = """
[campaign]
name = "bench16"
acms = ["climb_step"]
allocators = ["pinv", "ca1", "ca2", "ca3"]
seeds = 4

[mismatch]
mass_scale = [0.95, 1.05]
thrust_scale = [0.95, 1.0]
"""
N_RUNS = 16


def fly(campaign: Path, out: Path, workers: int) -> tuple[float, float]:
    """(wall seconds of the whole campaign, median wall seconds of one run in it)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    start = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "ground.sim", "campaign", str(campaign), "--out", str(out),
                             "--workers", str(workers), "--keep", "none", "--no-progress"],
                            cwd=REPO, env=env, capture_output=True, text=True)
    wall_s = time.monotonic() - start
    table = out / "results.parquet"
    frame = pd.read_parquet(table) if table.is_file() else pd.DataFrame({"status": []})
    # Every run must have flown to its end; a missed final target under mismatch (check_failed, exit 3) is a result.
    flown = frame["status"].isin(("ok", "check_failed"))
    if result.returncode not in (0, 3) or len(frame) != N_RUNS or not flown.all():
        raise SystemExit(f"campaign with {workers} worker(s) did not fly {N_RUNS} runs to their end "
                         f"(exit {result.returncode}):\n{result.stderr[-3000:]}")
    return wall_s, float(frame["summary.run.wall_s"].median())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2, help="campaigns per worker count (interleaved)")
    parser.add_argument("--keep-output", type=Path, default=None, help="keep the campaigns' output here")
    args = parser.parse_args()
    base = args.keep_output or Path(tempfile.mkdtemp(prefix="bench_campaign-"))
    base.mkdir(parents=True, exist_ok=True)
    campaign = base / "bench16.toml"
    campaign.write_text(CAMPAIGN)
    order = []
    for i in range(args.repeats):
        order += [1, 2] if i % 2 == 0 else [2, 1]
    walls: dict[int, list[float]] = {1: [], 2: []}
    per_run: dict[int, list[float]] = {1: [], 2: []}
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    print(f"{N_RUNS}-run campaign (climb_step x pinv, ca1, ca2, ca3 x 4 seeds), {args.repeats} repeats, interleaved")
    for k, workers in enumerate(order):
        wall_s, run_s = fly(campaign, base / f"out_{k}_w{workers}", workers)
        walls[workers].append(wall_s)
        per_run[workers].append(run_s)
        print(f"  {workers} worker(s): {wall_s:7.1f} s for {N_RUNS} runs ({60.0 * N_RUNS / wall_s:5.1f} runs/min), "
              f"median run {run_s:5.1f} s")
    one, two = statistics.median(walls[1]), statistics.median(walls[2])
    print(f"median: 1 worker {one:.1f} s, 2 workers {two:.1f} s; speed-up 2 workers / 1 worker = {one / two:.2f}x")
    print(f"median wall time of one run: {statistics.median(per_run[1]):.1f} s alone, "
          f"{statistics.median(per_run[2]):.1f} s beside another")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
