"""CPU of the figures (``ground.figures.write_figures``) against the same figures on matplotlib's default path.

Run from the repository root::

    python tools/bench_figures.py                  # flies vtol-sim compare acm1 --no-figures once, then
                                                   # draws from its logs
    python tools/bench_figures.py --logs DIR       # the logs of an earlier `vtol-sim compare ACM --out DIR`
    python tools/bench_figures.py --repeat 7       # warm sets per path (medians quoted)

Three figure sets, each drawn from the same logs by both paths:

- ``one run``: the five PNGs of ``vtol-sim run ACM --allocator ca2`` (the ca2 run of the compare);
- ``compare``: the five ``compare_*.png`` of the four runs on shared axes (alone, on a new FigurePool);
- ``compare cmd``: what ``vtol-sim compare`` draws in all, the four runs' own sets and the compare set (25 PNGs),
  on one FigurePool as ``vtol-sim compare`` draws them.

The peer is the same drawing code (``ground.figures``' panels, lines, labels, legends and event markers) with
the path matplotlib's documentation shows and this project used before (docs/decisions/ground.md
GND-8): a ``pyplot`` figure at the default 100 dpi, ``tight_layout``, ``savefig`` at 110 dpi (which draws
the figure again at that dpi) with the default PNG compression. "warm" is the median CPU of ``--repeat`` sets in
this process, ours and the peer's alternating so load hits both alike; "cold" is a fresh process per set, with
its matplotlib import and first font loads, as ``vtol-sim run`` pays them (the median of ``--cold`` processes).
CPU is user + system time of this process (``resource.getrusage``), not wall clock.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Sequence

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from plumbing.methods import BUILT_IN_NAMES  # noqa: E402

METHODS = BUILT_IN_NAMES


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def load_runs(logs: Path, acm_name: str) -> tuple[Any, Any, list[Any]]:
    """The ACM, its vehicle limits and the four runs' figure data, read as ``vtol-sim`` reads them."""
    from ground.acm import load_vehicle_limits
    from ground.acm_file import load_acm
    from ground.flightlog import mask_untracked_references, read_flight_log
    from ground.truthlog import load_truth
    from ground.figures import RunData

    acm = load_acm(REPO / "configs" / "acm" / f"{acm_name}.toml")
    vehicle = load_vehicle_limits(acm.vehicle_file)
    runs = []
    for method in METHODS:
        run_dir = logs / method
        flight = mask_untracked_references(read_flight_log(run_dir / "flight.tlog", 2 * vehicle.n_thrusters), acm)
        runs.append(RunData(method, flight, load_truth(run_dir / "truth.npy")))
    return acm, vehicle, runs


class Peer:
    """``ground.figures`` drawn on matplotlib's default path (the module's figure and save steps swapped)."""

    def __enter__(self) -> "Peer":
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as pyplot

        import ground.figures as figures

        def figure(nrows: int, ncols: int, figsize: tuple[float, float], *, kind: str, squeeze: bool = True) -> Any:
            return pyplot.subplots(nrows, ncols, figsize=figsize, sharex=True, squeeze=squeeze)

        def save(fig: Any, path: Path) -> Path:
            top = fig.subplotpars.top  # room for the title and the compare legend, as the fixed layout leaves it
            fig.tight_layout()
            fig.subplots_adjust(top=min(top, fig.subplotpars.top))
            fig.savefig(path, dpi=figures.DPI)
            pyplot.close(fig)
            return path

        self._saved = (figures._figure, figures.save_png)
        figures._figure, figures.save_png = figure, save
        return self

    def __exit__(self, *exc: object) -> None:
        import ground.figures as figures

        figures._figure, figures.save_png = self._saved


def figure_sets(acm: Any, vehicle: Any, runs: Sequence[Any], out: Path, *,
                peer: bool = False) -> dict[str, Callable[[], None]]:
    """The three figure sets, on FigurePools as ``vtol-sim`` draws them: a new pool per ``vtol-sim run``, one pool
    for the five calls of a ``vtol-sim compare`` (none for the peer: matplotlib's default path makes every figure
    anew)."""
    from ground.figures import FigurePool, event_markers, write_figures

    events = event_markers(acm)
    by_method = {run.label: run for run in runs}

    def new_pool() -> FigurePool | None:
        return None if peer else FigurePool()

    def one() -> None:
        write_figures([by_method["ca2"]], vehicle, out / "one", title=f"{acm.name} ca2", events=events,
                      pool=new_pool())

    def compare(pool: FigurePool | None = None) -> None:
        write_figures(runs, vehicle, out, title=f"{acm.name} compare", prefix="compare_", events=events,
                      pool=pool if pool is not None else new_pool())

    def compare_cmd() -> None:
        pool = new_pool()
        for run in runs:
            write_figures([run], vehicle, out / run.label, title=f"{acm.name} {run.label}", events=events, pool=pool)
        compare(pool)

    return {"one run": one, "compare": compare, "compare cmd": compare_cmd}


def cold_child(args: argparse.Namespace) -> None:
    """One figure set in this fresh process: the logs are read first, then matplotlib's import and the set."""
    acm, vehicle, runs = load_runs(args.logs, args.acm)
    draw = figure_sets(acm, vehicle, runs, args.out, peer=args.path == "peer")[args.set]
    before = cpu_s()
    if args.path == "peer":
        with Peer():
            draw()
    else:
        draw()
    print(f"{cpu_s() - before:.4f}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--logs", type=Path, help="a `vtol-sim compare --out DIR` of the ACM (default: fly one)")
    parser.add_argument("--acm", default="acm1")
    parser.add_argument("--repeat", type=int, default=5, help="warm sets per path")
    parser.add_argument("--cold", type=int, default=3, help="fresh processes per path for the cold one-run set")
    parser.add_argument("--out", type=Path, help="where the PNGs go (default: a temporary directory)")
    parser.add_argument("--role", choices=("main", "cold"), default="main", help=argparse.SUPPRESS)
    parser.add_argument("--path", choices=("ours", "peer"), default="ours", help=argparse.SUPPRESS)
    parser.add_argument("--set", default="one run", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role == "cold":
        cold_child(args)
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_figures_") as tmp:
        logs = args.logs
        if logs is None:
            logs = Path(tmp) / "logs"
            print(f"flying vtol-sim compare {args.acm} --no-figures ...", flush=True)
            subprocess.run([sys.executable, "-m", "ground.sim", "compare", args.acm, "--out", str(logs),
                            "--no-figures", "--no-progress"], cwd=REPO, check=True, stdout=subprocess.DEVNULL)
        out = args.out or Path(tmp) / "png"
        acm, vehicle, runs = load_runs(logs, args.acm)
        cold: dict[str, list[float]] = {"ours": [], "peer": []}
        for _ in range(args.cold):
            for path in ("ours", "peer"):
                child = subprocess.run([sys.executable, __file__, "--role", "cold", "--path", path, "--logs",
                                        str(logs), "--acm", args.acm, "--out", str(out / f"cold_{path}")],
                                       cwd=REPO, check=True, capture_output=True, text=True)
                cold[path].append(float(child.stdout.split()[-1]))
        ours_sets = figure_sets(acm, vehicle, runs, out / "ours")
        peer_sets = figure_sets(acm, vehicle, runs, out / "peer", peer=True)
        ours_sets["one run"]()  # matplotlib imported, fonts loaded: warm from here on
        with Peer():
            peer_sets["one run"]()
        warm: dict[str, dict[str, list[float]]] = {name: {"ours": [], "peer": []} for name in ours_sets}
        for _ in range(args.repeat):
            for name in ours_sets:
                before = cpu_s()
                ours_sets[name]()
                warm[name]["ours"].append(cpu_s() - before)
                with Peer():
                    before = cpu_s()
                    peer_sets[name]()
                    warm[name]["peer"].append(cpu_s() - before)
        print(f"{args.acm}: CPU s per figure set, medians (warm: {args.repeat} sets in process; cold: "
              f"{args.cold} fresh processes, matplotlib import included)")
        print(f"{'set':<22} {'PNGs':>5} {'ours':>8} {'peer':>8} {'peer/ours':>10}")
        pngs = {"one run": 5, "compare": 5, "compare cmd": 25}
        rows = [(f"{name} (warm)", pngs[name], warm[name]["ours"], warm[name]["peer"]) for name in ours_sets]
        rows.insert(1, ("one run (cold)", 5, cold["ours"], cold["peer"]))
        for name, n_png, ours, peer in rows:
            ours_s, peer_s = statistics.median(ours), statistics.median(peer)
            print(f"{name:<22} {n_png:>5} {ours_s:>8.3f} {peer_s:>8.3f} {peer_s / ours_s:>9.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
