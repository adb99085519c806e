"""Benchmark the WLS allocation solver against scipy's bvls, and the allocators, on 100 Hz sequences.

Run from the repository root::

    python tools/bench_allocation.py          # full run (well under a minute)
    python tools/bench_allocation.py --quick  # short run

Solver section: the same seeded problems, in the same run, for 3x4 (the paper vehicle,
configs/vehicles/paper.toml) and 3x12 (configs/vehicles/six_fan.toml). Each problem is one sample of a
100 Hz sequence: the effectiveness G_u = d tau / d u at hover, a smooth demand that sometimes saturates,
and the rate-limit box [u - rate dt, u + rate dt] intersected with the position limits. Three timings per
problem, interleaved so that machine load hits all three alike:

* ``solve_wls warm``: warm-started from the previous sample's (u, W), as the allocators do;
* ``solve_wls cold``: u0 = the box midpoint, W0 = 0;
* ``scipy bvls``: ``scipy.optimize.lsq_linear(A, b, bounds, method="bvls")`` on the stacked problem
  (building A and b included, as solve_wls includes its own set-up).

A second table times the warm sequence and bvls each back to back (the whole sequence at once, mean per call):
that is how the solver runs in the flight loop, with warm caches and no timer call per solve.

First section (:func:`print_compiled_loop`): the solver inside the loop. ACM 1's first 25 s flown with ca2
(tests/data/acm1_ca2_demands.npz: the demands of an in-process truth-fed flight, ``--record`` flies it again) are
replayed through ca2's allocator, which hands over every solve it makes; a numba-jitted loop then calls the solver's
compiled kernel (:func:`fcs.allocation.wls.compiled_kernel`) on them back to back, against solve_wls called from
Python and scipy's bvls on the same problems, interleaved round by round (median of the per-round ratios).

Allocator section (:func:`bench_allocators`): ``allocate()`` per method on the paper vehicle with
configs/fcs.toml along a 100 Hz demand sequence, and its median as a multiple of the warm 3x4 solve's median
measured above in the same run (what the allocator costs around its solve).

Times are per call, from ``time.perf_counter_ns``, after a warm-up; the table gives the median and the
99th percentile in microseconds and the median ratio against scipy measured in the same run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DT_S = 0.01
GAMMA = 1e6
WV_DIAG = (1.0, 2.0, 10.0)  # tau = [F_X, F_Z, M], configs/fcs.toml


@dataclass(frozen=True)
class SolverProblem:
    """One sample of a 100 Hz allocation sequence, with the warm start the sequence hands it."""

    B: np.ndarray
    v: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    u_pref: np.ndarray
    Wv: np.ndarray
    Wu: np.ndarray
    u_prev: np.ndarray
    W_prev: np.ndarray


def _import_repo() -> None:
    """Make ``fcs`` importable when the script is run from a checkout without an installed package."""
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))


def demand(t_s: float, weight_n: float) -> np.ndarray:
    """The 100 Hz demand tau_c(t) = [F_X, F_Z, M]: smooth, saturating at times (position and rate)."""
    return np.array(
        [2.8 * math.sin(2.0 * t_s), -weight_n + 1.0 * math.sin(1.2 * t_s), 0.8 * math.sin(1.9 * t_s)]
    )


def _tau(u: np.ndarray, x_m: np.ndarray) -> np.ndarray:
    n = x_m.size
    thrust, tilt = u[:n], u[n:]
    return np.array(
        [np.sum(thrust * np.cos(tilt)), -np.sum(thrust * np.sin(tilt)), np.sum(x_m * thrust * np.sin(tilt))]
    )


def _effectiveness(u: np.ndarray, x_m: np.ndarray) -> np.ndarray:
    n = x_m.size
    thrust, tilt = u[:n], u[n:]
    s, c = np.sin(tilt), np.cos(tilt)
    return np.array([np.r_[c, -thrust * s], np.r_[-s, -thrust * c], np.r_[x_m * s, x_m * thrust * c]])


def solver_sequence(vehicle_file: str, steps: int) -> list[SolverProblem]:
    """The seeded 100 Hz problem sequence for one vehicle (warm starts from solving it warm)."""
    _import_repo()
    from fcs.allocation.wls import solve_wls
    from fcs.config import load_vehicle

    vehicle = load_vehicle(REPO / "configs" / "vehicles" / vehicle_file)
    x_m = np.asarray(vehicle.position_x_m, dtype=float)
    m = 2 * x_m.size
    u_hover = vehicle.hover_trim()
    B = _effectiveness(u_hover, x_m)
    weight_n = vehicle.mass_kg * vehicle.gravity_m_per_s2
    u = u_hover.copy()
    W = np.zeros(m, dtype=np.int8)
    Wv, Wu = np.diag(WV_DIAG), np.eye(m)
    problems = []
    for i in range(steps):
        v = demand(i * DT_S, weight_n) - _tau(u_hover, x_m) + B @ u_hover
        lo = np.maximum(vehicle.u_min, u - vehicle.rate_limit * DT_S)
        hi = np.minimum(vehicle.u_max, u + vehicle.rate_limit * DT_S)
        problems.append(SolverProblem(B, v, lo, hi, u_hover, Wv, Wu, u.copy(), W.copy()))
        result = solve_wls(B, v, lo, hi, Wv=Wv, Wu=Wu, u_pref=u_hover, gamma=GAMMA, u0=u, W0=W, i_max=10)
        u, W = result.u, result.working_set
    return problems


def _summary(times_ns: list[int]) -> tuple[float, float]:
    us = np.asarray(times_ns, dtype=float) / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def bench_solver(problems: list[SolverProblem], passes: int) -> dict[str, tuple[float, float, float]]:
    """Time warm, cold and bvls on every problem (interleaved); returns name -> (median, p99, mean iterations)."""
    _import_repo()
    from scipy.optimize import lsq_linear

    from fcs.allocation.wls import solve_wls

    sqrt_gamma = math.sqrt(GAMMA)

    def warm(p: SolverProblem) -> int:
        return solve_wls(
            p.B, p.v, p.umin, p.umax, Wv=p.Wv, Wu=p.Wu, u_pref=p.u_pref, gamma=GAMMA, u0=p.u_prev, W0=p.W_prev,
            i_max=10,
        ).iterations

    def cold(p: SolverProblem) -> int:
        return solve_wls(
            p.B, p.v, p.umin, p.umax, Wv=p.Wv, Wu=p.Wu, u_pref=p.u_pref, gamma=GAMMA, u0=0.5 * (p.umin + p.umax),
            W0=np.zeros(p.umin.size, dtype=np.int8), i_max=10,
        ).iterations

    def bvls(p: SolverProblem) -> int:
        A = np.vstack((sqrt_gamma * p.Wv @ p.B, p.Wu))
        b = np.concatenate((sqrt_gamma * p.Wv @ p.v, p.Wu @ p.u_pref))
        return int(lsq_linear(A, b, bounds=(p.umin, p.umax), method="bvls", max_iter=200).nit)

    runners: dict[str, Callable[[SolverProblem], int]] = {
        "solve_wls warm": warm, "solve_wls cold": cold, "scipy bvls": bvls,
    }
    for p in problems[: min(len(problems), 200)]:  # warm-up
        for run in runners.values():
            run(p)
    times: dict[str, list[int]] = {name: [] for name in runners}
    iterations: dict[str, list[int]] = {name: [] for name in runners}
    clock = time.perf_counter_ns
    for _ in range(passes):
        for p in problems:
            for name, run in runners.items():
                t0 = clock()
                its = run(p)
                times[name].append(clock() - t0)
                iterations[name].append(its)
    return {name: (*_summary(times[name]), float(np.mean(iterations[name]))) for name in runners}


def bench_solver_back_to_back(problems: list[SolverProblem], passes: int) -> tuple[float, float]:
    """Mean microseconds per call of the warm sequence and of bvls, each run back to back (not interleaved).

    This is how the solver runs in the flight loop: one warm solve after another on the same few arrays, so the
    caches stay warm and there is no timer call per solve. Returns the median over passes of (warm, bvls).
    """
    _import_repo()
    from scipy.optimize import lsq_linear

    from fcs.allocation.wls import solve_wls

    sqrt_gamma = math.sqrt(GAMMA)
    stacked = [(np.vstack((sqrt_gamma * p.Wv @ p.B, p.Wu)), np.concatenate((sqrt_gamma * p.Wv @ p.v, p.Wu @ p.u_pref)))
               for p in problems]
    clock = time.perf_counter_ns
    warm_us: list[float] = []
    bvls_us: list[float] = []
    for _ in range(max(passes, 3)):
        t0 = clock()
        for p in problems:
            solve_wls(p.B, p.v, p.umin, p.umax, Wv=p.Wv, Wu=p.Wu, u_pref=p.u_pref, gamma=GAMMA, u0=p.u_prev,
                      W0=p.W_prev, i_max=10)
        warm_us.append((clock() - t0) / len(problems) / 1e3)
        t0 = clock()
        for p, (A, b) in zip(problems, stacked):
            lsq_linear(A, b, bounds=(p.umin, p.umax), method="bvls", max_iter=200)
        bvls_us.append((clock() - t0) / len(problems) / 1e3)
    return float(np.median(warm_us)), float(np.median(bvls_us))


def bench_allocators(steps: int, passes: int) -> dict[str, tuple[float, float, float, float]] | None:
    """Time ``allocate()`` per method on the paper vehicle along a 100 Hz demand sequence.

    Returns method -> (median us, p99 us, mean iterations, converged fraction), or None when
    ``fcs.allocation.make_allocator`` is not available (docs/architecture.md §3 API).
    """
    _import_repo()
    try:
        from fcs.allocation import make_allocator
    except ImportError:
        return None
    from fcs.config import load_fcs, load_vehicle
    from plumbing.methods import BUILT_IN_NAMES

    vehicle = load_vehicle(REPO / "configs" / "vehicles" / "paper.toml")
    settings = load_fcs(REPO / "configs" / "fcs.toml")
    weight_n = vehicle.mass_kg * vehicle.gravity_m_per_s2
    demands = [demand(i * DT_S, weight_n) for i in range(steps)]
    out = {}
    clock = time.perf_counter_ns
    for method in BUILT_IN_NAMES:
        allocator = make_allocator(method, vehicle, settings)
        allocator.reset(vehicle.hover_trim())
        for tau_c in demands[: min(steps, 200)]:  # warm-up
            allocator.allocate(tau_c)
        times: list[int] = []
        iterations: list[int] = []
        converged: list[bool] = []
        for _ in range(passes):
            allocator.reset(vehicle.hover_trim())
            for tau_c in demands:
                t0 = clock()
                result = allocator.allocate(tau_c)
                times.append(clock() - t0)
                iterations.append(result.iterations)
                converged.append(result.converged)
        out[method] = (*_summary(times), float(np.mean(iterations)), float(np.mean(converged)))
    return out


ACM1_DEMANDS = REPO / "tests" / "data" / "acm1_ca2_demands.npz"
ACM1_RECORD_S = 25.0  # ACM 1's hover, its climb at the rate limit with the pitch ramp (t = 5 s to 17.5 s), and after


def record_acm1_demands(method: str = "ca2", seconds: float = ACM1_RECORD_S) -> dict[str, np.ndarray]:
    """Fly ACM 1 (configs/acm/acm1.toml's events) in-process, truth-fed, with ``method`` on the paper vehicle and
    the project's plant; returns every ``allocate()`` demand ``tau_c`` (N, 3), the allocator's position at its
    first call ``u_start`` (2n,) and every command ``u`` (N, 2n) (how :func:`solve_sequence_of` is checked)."""
    _import_repo()
    from fcs.app import FlightControlApp, PlantState
    from fcs.config import load_fcs, load_vehicle
    from fcs.setpoints import PitchSetpoint, PositionSetpoint
    from sitl.config import load_vehicle as load_plant_vehicle
    from sitl.plant import Plant

    vehicle_path = REPO / "configs" / "vehicles" / "paper.toml"
    app = FlightControlApp(load_vehicle(vehicle_path), load_fcs(REPO / "configs" / "fcs.toml"), method=method,
                           armed=True, estimator="truth")
    plant = Plant(load_plant_vehicle(vehicle_path))
    allocator = app.control.allocator
    allocate = allocator.allocate
    demands: list[np.ndarray] = []
    commands: list[np.ndarray] = []
    starts: list[np.ndarray] = []

    def recording(tau_c: np.ndarray) -> object:
        if not starts:
            starts.append(np.array(allocator.u_previous))
        demands.append(np.array(tau_c, dtype=float))
        result = allocate(tau_c)
        commands.append(np.array(result.u))
        return result

    allocator.allocate = recording  # type: ignore[method-assign]
    for t_s, h_m, h_rate, theta_deg in ((5.0, 1050.0, 4.0, 5.0), (45.0, 1000.0, 2.0, 0.0)):
        app.submit(t_s, PositionSetpoint(h_m=h_m, h_rate_m_per_s=h_rate))
        app.submit(t_s, PitchSetpoint(theta_rad=math.radians(theta_deg), rate_rad_per_s=0.01))
    for k in range(round(seconds / DT_S)):
        out = app.step(PlantState(k * 10_000, plant.state.copy(), plant.actuator_position.copy()), k * DT_S)
        app.drain_ground_messages()
        app.drain_plant_commands()
        assert out is not None and app.control.allocator is allocator
        plant.step(np.array(out.command_u), DT_S)
    return {"tau_c": np.array(demands), "u_start": starts[0], "u": np.array(commands)}


@dataclass(frozen=True)
class SolveSequence:
    """Every solve_wls call of an allocator along a demand sequence, stacked (N calls), with its answers.

    The inputs as the allocator passed them (``B`` (N, k, m), ``v`` (N, k), ``umin``/``umax``/``u_pref``/``u0``
    (N, m), ``W0`` (N, m) int8, ``Wv``/``Wu`` the same every call), read-only; the answers ``u``, ``W``,
    ``iterations`` that solve_wls returned."""

    B: np.ndarray
    v: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    Wv: np.ndarray
    Wu: np.ndarray
    u_pref: np.ndarray
    u0: np.ndarray
    W0: np.ndarray
    gamma: float
    i_max: int
    u: np.ndarray
    W: np.ndarray
    iterations: np.ndarray
    commands: np.ndarray

    def inputs(self) -> tuple:
        """The compiled kernel's inputs, stacked (the order of :func:`fcs.allocation.wls.compiled_kernel`)."""
        return (self.B, self.v, self.umin, self.umax, self.Wv, self.Wu, self.u_pref, self.u0, self.W0,
                self.gamma, self.i_max)


def solve_sequence_of(recording: dict[str, np.ndarray], method: str = "ca2") -> SolveSequence:
    """Replay a recorded demand sequence through ``method``'s allocator (the flight's allocator from its
    ``u_start``: the same calls, so the same commands; checked) and stack every solve_wls call it makes."""
    _import_repo()
    import fcs.allocation.base as base
    from fcs.allocation import make_allocator
    from fcs.config import load_fcs, load_vehicle

    allocator = make_allocator(method, load_vehicle(REPO / "configs" / "vehicles" / "paper.toml"),
                               load_fcs(REPO / "configs" / "fcs.toml"))
    allocator.reset(recording["u_start"])
    allocator._one_call = None  # the steps, whose solve_wls calls are recorded (the one call makes the same solves
    # inside one kernel, bit for bit: tests/fcs/allocation/test_fused.py)
    calls: list[tuple] = []
    solve = base.solve_wls

    def recorded(B, v, umin, umax, *, Wv, Wu, u_pref, gamma, u0, W0, i_max):  # type: ignore[no-untyped-def]
        result = solve(B, v, umin, umax, Wv=Wv, Wu=Wu, u_pref=u_pref, gamma=gamma, u0=u0, W0=W0, i_max=i_max)
        calls.append((np.array(B), np.array(v), np.array(umin), np.array(umax), np.array(Wv), np.array(Wu),
                      np.array(u_pref), np.array(u0), np.array(W0, dtype=np.int8), gamma, i_max, result))
        return result

    base.solve_wls = recorded
    try:
        commands = np.array([np.array(allocator.allocate(tau_c).u) for tau_c in recording["tau_c"]])
    finally:
        base.solve_wls = solve
    if not np.array_equal(commands, recording["u"]):
        raise RuntimeError(f"{method}: the replayed commands differ from the recorded flight's")
    if {(c[9], c[10]) for c in calls} != {(calls[0][9], calls[0][10])} or \
            any(not (np.array_equal(c[4], calls[0][4]) and np.array_equal(c[5], calls[0][5])) for c in calls):
        raise RuntimeError(f"{method}: Wv, Wu, gamma or i_max change along the sequence")

    def stack(i: int, dtype: type = float) -> np.ndarray:
        out = np.ascontiguousarray([c[i] for c in calls], dtype=dtype)
        out.flags.writeable = False
        return out

    Wv, Wu = (np.ascontiguousarray(calls[0][i], dtype=float) for i in (4, 5))
    Wv.flags.writeable = Wu.flags.writeable = False
    return SolveSequence(stack(0), stack(1), stack(2), stack(3), Wv, Wu, stack(6), stack(7), stack(8, np.int8),
                         float(calls[0][9]), int(calls[0][10]), np.array([c[11].u for c in calls]),
                         np.array([c[11].working_set for c in calls], dtype=np.int8),
                         np.array([c[11].iterations for c in calls]), commands)


def compiled_loop(views: bool = False):  # type: ignore[no-untyped-def]
    """A numba-jitted loop that calls the solver's compiled kernel back to back over a :class:`SolveSequence`'s
    stacked inputs (``loop(*sequence.inputs(), u, W, iterations)`` fills the (N, m), (N, m) int8 and (N,)
    outputs and returns how many calls were invalid), or None when the kernel is not compiled.

    The loop holds one set of the kernel's arrays, as a compiled flight loop holds its step's: each sample is
    copied into them, the kernel fills the loop's ``u`` and ``W``, which are copied out. ``views=True``: the
    kernel is handed views of the stacked arrays instead (``B[i]``, ``v[i]``, ...), each a new array object
    whose reference count numba moves before and after the call, about an eighth of a warm solve's time."""
    _import_repo()
    from fcs.allocation.wls import compiled_kernel

    kernel = compiled_kernel()
    if kernel is None:
        return None
    import numba

    @numba.njit(nogil=True)
    def loop_views(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, u, W,  # type: ignore[no-untyped-def]
                   iterations):
        invalid = 0
        for i in range(len(v)):
            its, _, valid = kernel(B[i], v[i], umin[i], umax[i], Wv, Wu, u_pref[i], u0[i], W0[i], gamma, i_max, u[i],
                                   W[i])
            iterations[i] = its
            invalid += 0 if valid else 1
        return invalid

    @numba.njit(nogil=True)
    def loop_held(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, u, W,  # type: ignore[no-untyped-def]
                  iterations):
        k, m = B.shape[1], B.shape[2]
        B_i, v_i, umin_i, umax_i = np.empty((k, m)), np.empty(k), np.empty(m), np.empty(m)
        u_pref_i, u0_i, W0_i, u_i, W_i = np.empty(m), np.empty(m), np.empty(m, np.int8), np.empty(m), \
            np.empty(m, np.int8)
        invalid = 0
        for i in range(len(v)):
            for a in range(k):
                v_i[a] = v[i, a]
                for j in range(m):
                    B_i[a, j] = B[i, a, j]
            for j in range(m):
                umin_i[j], umax_i[j], u_pref_i[j], u0_i[j], W0_i[j] = umin[i, j], umax[i, j], u_pref[i, j], \
                    u0[i, j], W0[i, j]
            its, _, valid = kernel(B_i, v_i, umin_i, umax_i, Wv, Wu, u_pref_i, u0_i, W0_i, gamma, i_max, u_i, W_i)
            for j in range(m):
                u[i, j], W[i, j] = u_i[j], W_i[j]
            iterations[i] = its
            invalid += 0 if valid else 1
        return invalid

    return loop_views if views else loop_held


def bench_compiled_loop(sequence: SolveSequence, rounds: int) -> dict[str, list[float]]:
    """Per-call mean (us) of the whole sequence solved back to back, per round, interleaved: the compiled loop
    calling the kernel on the arrays it holds, the same loop handing it views, solve_wls called from Python, scipy's
    bvls on the stacked problems (A and b built beforehand). Returns each one's round means by name (the two
    compiled loops empty when the kernel is not compiled)."""
    from scipy.optimize import lsq_linear

    from fcs.allocation.wls import solve_wls

    loops = {name: compiled_loop(views) for name, views in (("compiled loop", False), ("compiled loop, views", True))}
    n, m = sequence.v.shape[0], sequence.umin.shape[1]
    u, W, its = np.empty((n, m)), np.empty((n, m), np.int8), np.empty(n, np.int64)
    sqrt_gamma = math.sqrt(sequence.gamma)
    stacked = [(np.vstack((sqrt_gamma * sequence.Wv @ B, sequence.Wu)),
                np.concatenate((sqrt_gamma * sequence.Wv @ v, sequence.Wu @ p)))
               for B, v, p in zip(sequence.B, sequence.v, sequence.u_pref)]
    inputs = sequence.inputs()
    for loop in loops.values():
        if loop is not None:
            loop(*inputs, u, W, its)  # compiles the loop (not timed)
    clock = time.perf_counter_ns
    times_us: dict[str, list[float]] = {name: [] for name in (*loops, "solve_wls (Python)", "scipy bvls")}
    for _ in range(rounds):
        for name, loop in loops.items():
            if loop is not None:
                t0 = clock()
                loop(*inputs, u, W, its)
                times_us[name].append((clock() - t0) / n / 1e3)
        t0 = clock()
        for i in range(n):
            solve_wls(sequence.B[i], sequence.v[i], sequence.umin[i], sequence.umax[i], Wv=sequence.Wv,
                      Wu=sequence.Wu, u_pref=sequence.u_pref[i], gamma=sequence.gamma, u0=sequence.u0[i],
                      W0=sequence.W0[i], i_max=sequence.i_max)
        times_us["solve_wls (Python)"].append((clock() - t0) / n / 1e3)
        t0 = clock()
        for (A, b), lo, hi in zip(stacked, sequence.umin, sequence.umax):
            lsq_linear(A, b, bounds=(lo, hi), method="bvls", max_iter=200)
        times_us["scipy bvls"].append((clock() - t0) / n / 1e3)
    return times_us


def _numpy_add_us() -> float:
    """Best-of-5 time of one small numpy operation: a yardstick for how loaded the machine is."""
    x = np.zeros(4)
    best = math.inf
    clock = time.perf_counter_ns
    for _ in range(5):
        t0 = clock()
        for _ in range(10000):
            x + x
        best = min(best, (clock() - t0) / 10000 / 1e3)
    return best


def print_compiled_loop(rounds: int) -> None:
    """The solver inside the loop (issue 22 item 5): ACM 1's ca2 solves, compiled back to back, against bvls."""
    with np.load(ACM1_DEMANDS) as recording:
        sequence = solve_sequence_of(dict(recording))
    times_us = bench_compiled_loop(sequence, rounds)
    iterations = np.bincount(sequence.iterations)
    print(f"solver inside the loop: ACM 1's first {ACM1_RECORD_S:g} s with ca2 (truth-fed, paper vehicle, "
          f"{ACM1_DEMANDS.relative_to(REPO)}): {len(sequence.v)} warm 3x4 solves as ca2 made them "
          f"(iterations 1..{len(iterations) - 1}: {iterations[1:].tolist()}), {rounds} interleaved rounds of the whole "
          "sequence back to back, mean us per solve; the compiled loop copies each sample into the arrays it hands "
          "the kernel, as a flight loop holds its step's (', views': it hands over views of the stacked arrays)")
    if not times_us["compiled loop"]:
        print("  compiled loops: skipped (the kernel is not compiled in this process)")
        for name in ("compiled loop", "compiled loop, views"):
            times_us[name] = [math.nan] * rounds
    for name, values in times_us.items():
        print(f"  {name:20s} median {np.median(values):7.2f} us  (rounds {min(values):.2f}..{max(values):.2f})")
    bvls_us = np.asarray(times_us["scipy bvls"])
    for name in ("compiled loop", "compiled loop, views"):
        ratios = bvls_us / np.asarray(times_us[name])
        target = "  (targets: compiled <= 1.5 us, >= 50x bvls)" if name == "compiled loop" else ""
        print(f"  bvls / {name}: median {np.median(ratios):.1f}x over rounds ({np.min(ratios):.1f}.."
              f"{np.max(ratios):.1f}){target}")
    print()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (fewer samples, one pass)")
    parser.add_argument("--record", action="store_true",
                        help=f"fly ACM 1 with ca2 in-process again and rewrite {ACM1_DEMANDS.relative_to(REPO)}")
    args = parser.parse_args(argv)
    steps, passes = (300, 1) if args.quick else (2000, 3)
    if args.record:
        np.savez_compressed(ACM1_DEMANDS, **record_acm1_demands())
    print_compiled_loop(5 if args.quick else 25)

    print(f"machine: a numpy 4-vector add takes {_numpy_add_us():.3f} us now (numbers scale with load; ratios do not)")
    print(f"solver: {steps} samples of a 100 Hz sequence x {passes} passes, gamma {GAMMA:g}, i_max 10")
    print(f"{'problem':8s} {'method':16s} {'median us':>10s} {'p99 us':>10s} {'mean iter':>10s} {'ours/scipy':>11s}")
    sequences: list[tuple[str, float, float]] = []
    for label, vehicle_file in (("3x4", "paper.toml"), ("3x12", "six_fan.toml")):
        results = bench_solver(solver_sequence(vehicle_file, steps), passes)
        scipy_median = results["scipy bvls"][0]
        if label == "3x4":
            warm_3x4_us = results["solve_wls warm"][0]
        for name, (median, p99, its) in results.items():
            ratio = f"{median / scipy_median:11.3f}" if name != "scipy bvls" else f"{'':11s}"
            print(f"{label:8s} {name:16s} {median:10.1f} {p99:10.1f} {its:10.2f} {ratio}")
        sequences.append((label, *bench_solver_back_to_back(solver_sequence(vehicle_file, steps), passes)))
    print("back to back (the whole 100 Hz sequence timed at once, as in the flight loop; mean us per call):")
    for label, warm_us, bvls_us in sequences:
        print(f"{label:8s} solve_wls warm {warm_us:7.1f}   scipy bvls {bvls_us:7.1f}   ours/scipy {warm_us / bvls_us:.3f}")

    allocators = bench_allocators(steps, passes)
    print()
    if allocators is None:
        print("allocators: skipped (fcs.allocation.make_allocator not available)")
        return 0
    print(f"allocators: paper vehicle, configs/fcs.toml, {steps} samples x {passes} passes, allocate() per call")
    print(f"{'method':8s} {'median us':>10s} {'p99 us':>10s} {'mean iter':>10s} {'converged':>10s} "
          f"{'x 3x4 warm solve':>17s}")
    for method, (median, p99, its, conv) in allocators.items():
        print(f"{method:8s} {median:10.1f} {p99:10.1f} {its:10.2f} {conv:10.3f} {median / warm_3x4_us:17.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
