"""Why a real-time tick costs more than a lockstep one (issue 22 item 4): the same FCS step after a short and a long
wait, in one process, interleaved step by step.

Run from the repository root, with the project's environment (``make kernels`` first)::

    .venv/bin/python tools/bench_tick.py                 # ca2, truth-fed, 3000 steps
    .venv/bin/python tools/bench_tick.py --method ca3 --steps 1500

The closed loop of tools/bench_fcs.py (paper vehicle, truth-fed, its manoeuvre, the project's plant stepped
in-process between FCS steps). Before each FCS step the loop waits, the wait cycling block by block (20 steps)
through:

``none``
    no wait: the step follows the previous step's plant step at once (a lockstep FCS gets the plant's answer
    within ~0.1 ms of its own reply);
``0.2 ms``
    a 0.2 ms ``time.sleep`` (a lockstep FCS blocked in ``recv`` for the plant's step);
``sleep 1 ms``, ``sleep 3 ms``
    between the two (how the cost grows with the time the step's code and data were left alone);
``sleep 9 ms``
    a 9 ms ``time.sleep`` (a real-time FCS between ticks: the machine runs other work meanwhile);
``spin 9 ms``
    9 ms of busy-waiting on ``perf_counter`` (nothing else of this process runs); the steps whose spin ran on a
    CPU for at least 95 % of its wall time (the thread not preempted while it waited) are also shown apart;
``compiled spin 9 ms``
    a numba loop of integer arithmetic calibrated to 9 ms: no interpreter code and no memory touched while it
    waits, so what the step then pays is not what the wait itself ran over the step's code and data.

``--stages`` also times the step's stages (the state's readings, the guards, guidance, the tau_c guard, the
allocation stage, detection, the record, the outbox drains: the methods of :mod:`fcs.step` the step calls, each
wrapped in a timer) and prints, per stage, its median after no wait and after the 9 ms sleep: where the cost
after a wait lands (the wrappers add their own calls, alike in both).

Each step is timed in wall time (``perf_counter_ns``) and in this thread's CPU time (``thread_time_ns``: the time
it was preempted is not in it). The table gives, per wait, the median and p99 of both and the medians as multiples
of the ``none`` median. Under load, quote the ratios.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from fcs.app import FlightControlApp, PlantState  # noqa: E402
from fcs.config import load_fcs, load_vehicle  # noqa: E402
from plumbing.methods import BUILT_IN_NAMES  # noqa: E402
from sitl.config import load_vehicle as load_plant_vehicle  # noqa: E402
from sitl.plant import Plant  # noqa: E402
from tools.bench_fcs import manoeuvre  # noqa: E402

PAPER = REPO / "configs" / "vehicles" / "paper.toml"


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _compiled_spinner(seconds: float) -> Callable[[], None] | None:
    """A compiled busy loop of about ``seconds`` (calibrated here), or None without numba."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(cache=False)
    def busy(n):  # type: ignore[no-untyped-def]
        s = 0
        for i in range(n):
            s = (s * 31 + i) % 1000003  # a dependency chain: no closed form, nothing in memory
        return s

    busy(10)
    calibration = 2_000_000
    start = time.perf_counter()
    busy(calibration)
    n = max(1, int(calibration * seconds / (time.perf_counter() - start)))

    def spin() -> None:
        busy(n)

    return spin


BLOCK, SETTLE = 20, 4  # steps per block of one wait; the first steps of a block not counted (the wait before changed)
WAITS = (("none", lambda: None), ("sleep 0.2 ms", lambda: time.sleep(0.0002)),
         ("sleep 1 ms", lambda: time.sleep(0.001)), ("sleep 3 ms", lambda: time.sleep(0.003)),
         ("sleep 9 ms", lambda: time.sleep(0.009)), ("spin 9 ms", lambda: _spin(0.009)))
SPIN = len(WAITS) - 1  # the perf_counter spin's index (its steps kept on the CPU are shown apart)


class StageTimer:
    """Wall nanoseconds per stage of the current step, the stages' methods wrapped on their instances."""

    def __init__(self, app: FlightControlApp) -> None:
        step = app.control
        self.targets = (("readings", step._source, "readings"), ("guards admit", step._guards, "admit"),
                        ("guidance", step._guidance, "update"), ("tau_c guard", step._guards, "demand_finite"),
                        ("allocation", step._allocation, "allocate"), ("detect", step._detection, "detect"),
                        ("detection advance", step._detection, "advance"), ("record", step._recorder, "record"),
                        ("outbox drains", app, "drain_ground_messages"), ("outbox drains", app, "drain_plant_commands"))
        self.names = list(dict.fromkeys(name for name, _, _ in self.targets))
        self.now_ns = dict.fromkeys(self.names, 0)
        for name, owner, attribute in self.targets:
            setattr(owner, attribute, self._timed(name, getattr(owner, attribute)))

    def _timed(self, name: str, method: Callable[..., object]) -> Callable[..., object]:
        def timed(*args: object, **kwargs: object) -> object:
            start = time.perf_counter_ns()
            try:
                return method(*args, **kwargs)
            finally:
                self.now_ns[name] += time.perf_counter_ns() - start
        return timed

    def take(self) -> list[int]:
        """This step's nanoseconds per stage (in :attr:`names` order); the counters start again."""
        out = [self.now_ns[name] for name in self.names]
        self.now_ns = dict.fromkeys(self.names, 0)
        return out


def fly(method: str, steps: int, stages: bool = False) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]],
                                                                  dict[str, dict[str, np.ndarray]]]:
    """Fly ``steps`` closed-loop steps, the wait before each step cycling through :data:`WAITS` (and the compiled
    spin, with numba) block by block (:data:`BLOCK` steps each); wait name -> (wall us, CPU us) of its steps (the
    first 100 steps dropped, and the first :data:`SETTLE` of each block); with ``stages``, also wait name ->
    stage -> us of its steps (:class:`StageTimer`)."""
    spinner = _compiled_spinner(0.009)
    waits = WAITS + ((("compiled spin 9 ms", spinner),) if spinner is not None else ())
    app = FlightControlApp(load_vehicle(PAPER), load_fcs(REPO / "configs" / "fcs.toml"), method=method, armed=True,
                           estimator="truth")
    plant = Plant(load_plant_vehicle(PAPER))
    manoeuvre(app)
    timer = StageTimer(app) if stages else None
    per_stage = np.zeros((steps, len(timer.names) if timer is not None else 0))
    wall = np.empty(steps)
    cpu = np.empty(steps)
    on_cpu = np.empty(steps)  # the share of the wait this thread spent on a CPU
    mode = (np.arange(steps) // BLOCK) % len(waits)
    for k in range(steps):
        state = PlantState(k * 10_000, plant.state.copy(), plant.actuator_position.copy())
        w_c0, w_t0 = time.thread_time_ns(), time.perf_counter_ns()
        waits[mode[k]][1]()
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        on_cpu[k] = (c0 - w_c0) / max(t0 - w_t0, 1)
        out = app.step(state, k * 0.01)
        app.drain_ground_messages()
        app.drain_plant_commands()
        t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
        wall[k], cpu[k] = (t1 - t0) / 1e3, (c1 - c0) / 1e3
        if timer is not None:
            per_stage[k] = np.asarray(timer.take()) / 1e3
        assert out is not None
        plant.step(np.array(out.command_u), 0.01)
    kept = np.arange(steps)
    kept = kept[(kept >= 100) & (kept % BLOCK >= SETTLE)]
    out = {name: (wall[kept[mode[kept] == i]], cpu[kept[mode[kept] == i]]) for i, (name, _) in enumerate(waits)}
    spun = kept[(mode[kept] == SPIN) & (on_cpu[kept] >= 0.95)]
    out[f"spin 9 ms, kept on CPU ({len(spun)})"] = (wall[spun], cpu[spun])
    by_stage = {name: {stage: per_stage[kept[mode[kept] == i], j] for j, stage in enumerate(timer.names)}
                for i, (name, _) in enumerate(waits)} if timer is not None else {}
    return out, by_stage


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", choices=BUILT_IN_NAMES, default="ca2")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--stages", action="store_true", help="also time the step's stages (module docstring)")
    args = parser.parse_args(argv)
    results, by_stage = fly(args.method, args.steps, args.stages)
    base_wall, base_cpu = (float(np.median(x)) for x in results["none"])
    print(f"{args.method}, truth-fed, {args.steps} steps, waits cycling in blocks of {BLOCK}; us per FCS step")
    print(f"{'wait before the step':22s} {'wall med':>9s} {'wall p99':>9s} {'cpu med':>9s} {'cpu p99':>9s} "
          f"{'wall/none':>10s} {'cpu/none':>9s}")
    for name, (wall, cpu) in results.items():
        if wall.size == 0:  # e.g. no spin kept its CPU on a loaded machine
            print(f"{name:22s} {'-':>9s}")
            continue
        print(f"{name:22s} {np.median(wall):9.1f} {np.percentile(wall, 99):9.1f} {np.median(cpu):9.1f} "
              f"{np.percentile(cpu, 99):9.1f} {np.median(wall) / base_wall:10.2f} {np.median(cpu) / base_cpu:9.2f}")
    if by_stage:
        quiet, slept = by_stage["none"], by_stage["sleep 9 ms"]
        print(f"\nthe step's stages, wall us (median): {'none':>8s} {'sleep 9 ms':>11s} {'ratio':>6s} {'added':>7s}")
        for stage in quiet:
            a, b = float(np.median(quiet[stage])), float(np.median(slept[stage]))
            print(f"  {stage:34s} {a:8.1f} {b:11.1f} {b / max(a, 1e-9):6.1f} {b - a:7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
