"""Where a lockstep step's wall time goes, across the FCS and the plant: one flight with timeline stamps.

Run from the repository root, with the project's environment (``make kernels`` first)::

    .venv/bin/python tools/lockstep_timeline.py                       # ACM 1, ca2
    .venv/bin/python tools/lockstep_timeline.py --acm acm1 --allocators pinv,ca2 --spin-us 0

Each allocator flies ``vtol-sim run ACM --allocator M --no-figures`` with ``VTOL_STEP_TRACE`` set
(plumbing/step_trace.py): the plant stamps state ready / state sent / answer in / re-sent, the FCS state in /
stepped / answered / telemetry sent / waiting, on the one monotonic clock of the machine. The stamps of both
processes are merged into one timeline and each segment of a step is measured from the latest stamp of its start
point to the next stamp of its end point (us: median, mean, 90th percentile), e.g. "wire + FCS receive" from the
plant's state sent to the FCS's state in. The plant's step period (state sent to the next state sent) is given with
its mean, since steps/s is one over the mean: the table's last rows split the flight's wall time by the length of
its steps, so a tail of long steps (a stalled process, a re-send) shows as the share of the time it takes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
VTOL_SIM = Path(sys.executable).with_name("vtol-sim")

# (name, start (role, point), end (role, point))
SEGMENTS = (
    ("wire + FCS receive", ("plant", "state sent"), ("fcs", "state in")),
    ("FCS control step", ("fcs", "state in"), ("fcs", "stepped")),
    ("FCS answer encode + send", ("fcs", "stepped"), ("fcs", "answered")),
    ("wire + plant receive", ("fcs", "answered"), ("plant", "answer in")),
    ("plant integrate", ("plant", "answer in"), ("plant", "state ready")),
    ("plant state encode + send", ("plant", "state ready"), ("plant", "state sent")),
    ("FCS step telemetry (off the path)", ("fcs", "answered"), ("fcs", "telemetry sent")),
    ("plant round trip", ("plant", "state sent"), ("plant", "answer in")),
)
TAIL_EDGES_US = (0.0, 500.0, 1000.0, 2000.0, float("inf"))


def load_timeline(folder: Path) -> list[tuple[int, tuple[str, str]]]:
    """Every stamp of both processes, ``(ns, (role, point name))``, in time order."""
    events: list[tuple[int, tuple[str, str]]] = []
    for meta_path in sorted(folder.glob("*.json")):
        meta = json.loads(meta_path.read_text())
        stamps = np.load(meta_path.with_suffix(".npy"))
        names = meta["points"]
        events.extend((int(ns), (meta["role"], names[int(point)])) for point, ns in stamps)
    events.sort(key=lambda event: event[0])
    return events


def segments_us(events: list[tuple[int, tuple[str, str]]]) -> dict[str, np.ndarray]:
    """Each segment's durations: from the latest stamp of its start point to each stamp of its end point."""
    latest: dict[tuple[str, str], int] = {}
    out: dict[str, list[float]] = {name: [] for name, _, _ in SEGMENTS}
    by_end: dict[tuple[str, str], list[tuple[str, tuple[str, str]]]] = {}
    for name, start, end in SEGMENTS:
        by_end.setdefault(end, []).append((name, start))
    for ns, key in events:
        for name, start in by_end.get(key, ()):
            if start in latest:
                out[name].append((ns - latest[start]) / 1e3)
        latest[key] = ns
    return {name: np.asarray(values) for name, values in out.items()}


def periods_us(events: list[tuple[int, tuple[str, str]]]) -> np.ndarray:
    """The plant's step periods from the first answer on (the wait for the arm before it is not a step of the
    flight): first sends of consecutive states (a re-send is not a new state)."""
    first = next((ns for ns, key in events if key == ("plant", "answer in")), None)
    sent = [ns for ns, key in events if key == ("plant", "state sent") and first is not None and ns > first]
    return np.diff(np.asarray(sent, dtype=np.int64)) / 1e3


def fly(acm: str, allocator: str, spin_us: int | None, folder: Path) -> dict[str, object]:
    """One traced flight; its summary.json ``run`` block."""
    out = folder / "out"
    env = dict(os.environ, VTOL_STEP_TRACE=str(folder / "trace"))
    cmd = [str(VTOL_SIM), "run", acm, "--allocator", allocator, "--no-figures", "--out", str(out)]
    if spin_us is not None:
        cmd += ["--spin-us", str(spin_us)]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {done.returncode}:\n{done.stderr[-2000:]}")
    return json.loads((out / "summary.json").read_text())["run"]


def report(allocator: str, run: dict[str, object], folder: Path) -> None:
    events = load_timeline(folder / "trace")
    resends = sum(1 for _, key in events if key == ("plant", "re-sent"))
    print(f"{allocator}: {run['steps']} steps, {run['steps_per_s']:.0f} steps/s from arm; plant re-sends {resends}")
    print(f"  {'segment':36s} {'median':>8s} {'mean':>8s} {'p90':>8s}  us")
    for name, values in segments_us(events).items():
        if values.size:
            print(f"  {name:36s} {np.median(values):8.1f} {values.mean():8.1f} {np.percentile(values, 90):8.1f}")
    period = periods_us(events)
    if not period.size:
        print("  no step periods: the plant never had an answer")
        return
    print(f"  {'plant step period':36s} {np.median(period):8.1f} {period.mean():8.1f} "
          f"{np.percentile(period, 90):8.1f}")
    total = period.sum()
    for lo, hi in zip(TAIL_EDGES_US[:-1], TAIL_EDGES_US[1:]):
        inside = (period >= lo) & (period < hi)
        span = f"steps of {lo:.0f}-{hi:.0f} us" if np.isfinite(hi) else f"steps of {lo:.0f} us or more"
        print(f"  {span:36s} {int(inside.sum()):8d} steps, {period[inside].sum() / total:6.1%} of the time")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--acm", default="acm1")
    parser.add_argument("--allocators", default="ca2", help="comma-separated (default: ca2)")
    parser.add_argument("--spin-us", type=int, default=None, help="vtol-sim's --spin-us (default: its own)")
    args = parser.parse_args(argv)
    print(f"load average {os.getloadavg()[0]:.2f}; vtol-sim run {args.acm} --no-figures, stamped")
    for allocator in args.allocators.split(","):
        with tempfile.TemporaryDirectory(prefix="vtol-timeline-") as tmp:
            folder = Path(tmp)
            report(allocator, fly(args.acm, allocator, args.spin_us, folder), folder)
    return 0


if __name__ == "__main__":
    sys.exit(main())
