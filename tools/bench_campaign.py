"""Benchmark: what a campaign costs beside its flights, warm start against cold start, in one run.

The campaign (issue 22): the 8 s climb step (configs/acm/climb_step.toml) x CA2, CA3 x 8 seeds of model mismatch
= 16 runs on a LocalCluster of 2 workers, ``vtol-sim campaign`` timed end to end (cluster start-up, every run,
table and report), once with the warm start (each worker's fork server, ground/campaign/task.py) and once with
``--cold-start``, interleaved (warm, cold, cold, warm, ...) so that a change in the machine's load hits both alike.

One run alone, in the same run: ``ground.flight.fly`` of climb_step with CA2 in this process, its plant and FCS
started cold (fresh processes) or forked by a warm start server (plumbing/warm_start.py), interleaved; its
"launch to arm" (wall, from the start of the launch to the arm command's answer) and its flight time (wall, from
arm to the last step's telemetry) are ``FlightRecord.arm_wall_s`` and ``flight_wall_s``.

Printed per campaign: its wall time, the CPU seconds of every process it started (``RUSAGE_CHILDREN``: the
campaign, its warm start server, the runs and their plants and FCSs) and their share of the machine's cores
(near 100 %: the campaign is bound by CPU, and its wall by what all its processes spend, not by waiting), and a
run's median FCS and plant CPU (``cpu_at_exit_s`` of their ``--stats``).

Printed: the overhead ratio = campaign wall x workers / (runs x one run's median flight time), warm and cold, and
their ratio (target <= 3; 7.7 on 89cef61, quiet machine); launch to arm, cold and warm (target <= 0.3 s warm).
Medians throughout. On a loaded machine the absolute figures move with the load; the warm/cold ratio measured
in the same run is the figure to read.

Usage: ``python tools/bench_campaign.py [--repeats 1] [--singles 3] [--keep-output DIR]``
"""

from __future__ import annotations

import argparse
import io
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

CAMPAIGN = """
[campaign]
name = "bench16"
acms = ["climb_step"]
allocators = ["ca2", "ca3"]
seeds = 8

[mismatch]
mass_scale = [0.95, 1.05]
inertia_scale = [0.9, 1.1]
arm_scale = [0.97, 1.03]
thrust_scale = [0.95, 1.0]
"""
N_RUNS = 16
WORKERS = 2


@dataclass(frozen=True)
class CampaignCost:
    """One campaign: its wall seconds, the CPU seconds of it and every process it started (reaped: the runs and
    their plants and FCSs too), and per run the median CPU of its FCS and its plant (their ``--stats``)."""

    wall_s: float
    cpu_s: float
    fcs_cpu_s: float
    plant_cpu_s: float


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def fly_campaign(campaign: Path, out: Path, warm: bool) -> CampaignCost:
    """What the whole campaign cost (every run must fly to its end)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    argv = [sys.executable, "-m", "ground.sim", "campaign", str(campaign), "--out", str(out), "--workers",
            str(WORKERS), "--keep", "none", "--no-progress"] + ([] if warm else ["--cold-start"])
    cpu_before_s = _children_cpu_s()
    start = time.monotonic()
    result = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True)
    wall_s = time.monotonic() - start
    cpu_s = _children_cpu_s() - cpu_before_s
    table = out / "results.parquet"
    frame = pd.read_parquet(table) if table.is_file() else pd.DataFrame({"status": []})
    # A missed final target under mismatch (check_failed, exit 3) is a result; every run must have flown.
    flown = frame["status"].isin(("ok", "check_failed"))
    if result.returncode not in (0, 3) or len(frame) != N_RUNS or not flown.all():
        raise SystemExit(f"campaign ({'warm' if warm else 'cold'}) did not fly {N_RUNS} runs to their end "
                         f"(exit {result.returncode}):\n{result.stderr[-3000:]}")
    fcs, plant = (f"summary.run.{name}.start_up.cpu_at_exit_s" for name in ("fcs_links", "plant_link"))
    return CampaignCost(wall_s, cpu_s, float(frame[fcs].median()), float(frame[plant].median()))


def fly_single(out: Path, server: object | None) -> tuple[float, float]:
    """(launch to arm, flight from arm to the last step) of climb_step / CA2, cold or through ``server``."""
    from ground.acm_file import load_acm
    from ground.flight import fly
    from ground.launch import SimSettings
    from plumbing import warm_start

    if server is not None:
        os.environ[warm_start.ENV] = server.socket_path  # type: ignore[attr-defined]
    else:
        os.environ.pop(warm_start.ENV, None)
    try:
        record = fly(load_acm(REPO / "configs" / "acm" / "climb_step.toml"), "ca2", out,
                     settings=SimSettings(progress=False), stderr=io.StringIO())
    finally:
        os.environ.pop(warm_start.ENV, None)
    return record.arm_wall_s, record.flight_wall_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=1, help="campaigns of each kind (interleaved)")
    parser.add_argument("--singles", type=int, default=3, help="single runs of each kind (interleaved)")
    parser.add_argument("--keep-output", type=Path, default=None, help="keep the output here")
    args = parser.parse_args()
    from ground.launch import WARM_PRELOAD
    from ground.procs import child_env
    from plumbing import warm_start

    base = args.keep_output or Path(tempfile.mkdtemp(prefix="bench_campaign-"))
    base.mkdir(parents=True, exist_ok=True)
    campaign = base / "bench16.toml"
    campaign.write_text(CAMPAIGN)
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start")
    arm: dict[bool, list[float]] = {True: [], False: []}
    flight: dict[bool, list[float]] = {True: [], False: []}
    with warm_start.WarmServer(WARM_PRELOAD, env=child_env(), cwd=REPO) as server:
        for k in range(args.singles):
            for warm in ((True, False) if k % 2 == 0 else (False, True)):
                a, f = fly_single(base / f"single_{k}_{'warm' if warm else 'cold'}", server if warm else None)
                arm[warm].append(a)
                flight[warm].append(f)
                print(f"  one run, {'warm' if warm else 'cold'}: launch to arm {a:.3f} s, flight {f:.3f} s")
    walls: dict[bool, list[float]] = {True: [], False: []}
    cores = os.cpu_count() or 1
    for k in range(args.repeats):
        for warm in ((True, False) if k % 2 == 0 else (False, True)):
            cost = fly_campaign(campaign, base / f"campaign_{k}_{'warm' if warm else 'cold'}", warm)
            walls[warm].append(cost.wall_s)
            print(f"  {N_RUNS}-run campaign, {WORKERS} workers, {'warm' if warm else 'cold'}: {cost.wall_s:.1f} s; "
                  f"CPU of all its processes {cost.cpu_s:.1f} s ({cost.cpu_s / (cores * cost.wall_s):.0%} of "
                  f"{cores} cores), a run's FCS {cost.fcs_cpu_s:.3f} s and plant {cost.plant_cpu_s:.3f} s (median)")
    one_flight = statistics.median(flight[True] + flight[False])
    print(f"one run's flight (arm to last step), median of {len(flight[True]) + len(flight[False])}: "
          f"{one_flight:.3f} s (warm {statistics.median(flight[True]):.3f}, "
          f"cold {statistics.median(flight[False]):.3f})")
    print(f"launch to arm, median: warm {statistics.median(arm[True]):.3f} s, cold {statistics.median(arm[False]):.3f} s "
          f"(target <= 0.3 s warm)")
    ratio = {warm: statistics.median(walls[warm]) * WORKERS / (N_RUNS * one_flight) for warm in (True, False)}
    print(f"campaign overhead ratio (wall x workers / (runs x one flight)): warm {ratio[True]:.2f}, "
          f"cold {ratio[False]:.2f} (target <= 3); warm / cold = {ratio[True] / ratio[False]:.2f}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
