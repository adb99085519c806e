"""Benchmark one FCS control step (FlightControlApp.step) against one solve_wls call, in the same run.

Run from the repository root, with the project's environment (``make kernels`` first, so no step pays for the
solver kernel's compilation)::

    .venv/bin/python tools/bench_fcs.py            # paper vehicle, every allocator and case, 2000 steps each
    .venv/bin/python tools/bench_fcs.py --quick    # 500 steps
    .venv/bin/python tools/bench_fcs.py --case truth --method ca2
    .venv/bin/python tools/bench_fcs.py --vehicle configs/vehicles/six_fan.toml --method ca2
    .venv/bin/python tools/bench_fcs.py --split    # also the allocate() median and the rest of the step
    .venv/bin/python tools/bench_fcs.py --profile --steps 1000  # cProfile: each stage's share of the step

Three cases per allocator, each flown from its own fresh FCS and plant:

``truth``
    the truth-fed estimator (the plant's state, as ODOMETRY carries it) and weighted priority (the paper's Wv):
    the figure issue 9 judges (p99 <= 300 us);
``ekf``
    the FCS flying on the plant's sensors through its EKF, as ``vtol-sim run --sensors default`` does: the plant
    samples ``configs/plant/sensors_default.toml`` (``--seed``) and the FCS gets each step's IMU, baro and GPS fixes
    (handed over in process, without the wire's quantisation). The steps before control starts (the FCS holds
    its trim until the EKF knows the position) are flown but not timed;
``strict``
    the truth-fed estimator with strict (sequential) priority, ``[allocation] priority = "strict"`` (pinv has no
    priority: not flown).

Each allocator flies the same manoeuvre (forward 4 m/s, pitch 5 deg, reverse, climb: rate and position bounds
are hit) closed loop in-process with the project's plant (sitl.plant, not timed); every FlightControlApp step
(guards, estimator, setpoints, control laws, allocation, detection, telemetry record; outboxes drained) is timed
with ``time.perf_counter_ns``. Interleaved with each step, one ``solve_wls`` call on that step's problem (G_u at
the previous command, the step's tau_c, the rate-limit box inside the position limits, warm start from the
previous answer, weighted in every case) is timed, so machine load hits both alike. The table gives median and
99th percentile (microseconds), the median as a fraction of the 10 ms budget, and the ratio step / solve (quote
the ratios on a shared machine: the p99 columns there are mostly preemption). The ``cpu`` columns are the same
steps in this thread's CPU time (``time.thread_time_ns``: the time the thread was preempted is not in it; its
clock ticks coarser than perf_counter's), what the step costs on a machine of its own. ``--split`` also times each
``allocate()`` call inside the step (a wrapper around the running allocator's method) and prints its median and
the median of the rest of the step (step minus its allocation: estimator, control laws, detection, bookkeeping).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from fcs.allocation.effectors import tau_jacobian  # noqa: E402
from fcs.allocation.wls import solve_wls  # noqa: E402
from fcs.app import FlightControlApp, PlantState  # noqa: E402
from fcs.config import load_fcs, load_vehicle  # noqa: E402
from fcs.estimation import SensorStep  # noqa: E402
from plumbing.sensor_values import GpsFix, ImuSample  # noqa: E402
from fcs.step.state_source import SensorState  # noqa: E402
from plumbing.methods import BUILT_IN_NAMES, METHOD_NAMES  # noqa: E402
from fcs.setpoints import PitchSetpoint, VelocitySetpoint  # noqa: E402
from sitl.config import load_vehicle as load_plant_vehicle  # noqa: E402
from sitl.plant import Plant  # noqa: E402
from plumbing.plant_files import load_sensors  # noqa: E402
from sitl.sensors import SensorFrame, SensorSuite  # noqa: E402

BUDGET_S = 0.01
CASES = ("truth", "ekf", "strict")
SENSORS = REPO / "configs" / "plant" / "sensors_default.toml"
START_LIMIT_STEPS = 3000  # the EKF case: control must start within 30 s of sensor data


def manoeuvre(app: FlightControlApp, t0_s: float = 0.0) -> None:
    """Timed setpoints of the benchmark flight (Table 2 limits respected), from FCS time ``t0_s`` on."""
    app.submit(t0_s + 0.5, VelocitySetpoint(vx_m_per_s=4.0, vz_m_per_s=0.0))
    app.submit(t0_s + 1.0, PitchSetpoint(theta_rad=math.radians(5.0)))
    app.submit(t0_s + 8.0, VelocitySetpoint(vx_m_per_s=-3.0, vz_m_per_s=0.0))
    app.submit(t0_s + 14.0, VelocitySetpoint(vx_m_per_s=2.0, vz_m_per_s=-0.1))


def sensor_state(frame: SensorFrame, actuator_position: np.ndarray) -> SensorState:
    """The FCS's view of one plant sensor frame (what the link decodes from HIL_SENSOR / HIL_GPS, unquantised)."""
    fixes = () if frame.gps is None else (GpsFix(frame.gps.time_usec, frame.gps.north_m, frame.gps.altitude_m,
                                                 frame.gps.v_north_m_per_s, frame.gps.v_down_m_per_s),)
    imu = ImuSample(frame.imu.f_x_m_per_s2, frame.imu.f_z_m_per_s2, frame.imu.q_rad_per_s)
    return SensorState(frame.time_usec, SensorStep(frame.time_usec, imu, frame.baro.altitude_m, fixes),
                       actuator_position)


class AllocationTimer:
    """Times ``allocate()`` of whichever allocator the app runs (it is rebuilt on some parameter changes)."""

    def __init__(self, app: FlightControlApp) -> None:
        self._app = app
        self._wrapped: object = None
        self.last_ns = 0

    def arm(self) -> None:
        """Wrap the running allocator's ``allocate`` (once per allocator) and zero the last time."""
        allocator = self._app.control.allocator
        self.last_ns = 0
        if allocator is self._wrapped:
            return
        allocate = allocator.allocate

        def timed(tau_c: np.ndarray) -> object:
            t0 = time.perf_counter_ns()
            result = allocate(tau_c)
            self.last_ns += time.perf_counter_ns() - t0
            return result

        allocator.allocate = timed  # type: ignore[method-assign]
        self._wrapped = allocator


def bench(vehicle_path: Path, config_path: Path, method: str, steps: int, case: str = "truth",
          seed: int | None = None, split: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fly ``steps`` timed closed-loop steps with ``method`` in ``case`` (module docstring); per-step app times,
    interleaved solve_wls times, (``split``) the allocate() times inside the steps (zeros without) and the steps'
    CPU times (``time.thread_time_ns``: this thread's CPU, without the time it was preempted), all in s."""
    vehicle = load_vehicle(vehicle_path)
    config = load_fcs(config_path)
    if case == "strict":
        config = dataclasses.replace(config, allocation=dataclasses.replace(config.allocation, priority="strict"))
    app = FlightControlApp(vehicle, config, method=method, armed=True, estimator="ekf" if case == "ekf" else "truth")
    plant_vehicle = load_plant_vehicle(vehicle_path)
    plant = Plant(plant_vehicle)
    sensors = None
    if case == "ekf":
        sensor_config = load_sensors(SENSORS)
        sensors = SensorSuite(sensor_config if seed is None else sensor_config.with_seed(seed),
                              plant_vehicle.gravity_m_per_s2)
    k = 0

    def state_of_step() -> PlantState | SensorState:
        if sensors is None:
            return PlantState(k * 10_000, plant.state.copy(), plant.actuator_position.copy())
        frame = sensors.sample(k, plant.state, plant.state_derivative())
        return sensor_state(frame, plant.actuator_position.copy())

    while case == "ekf" and app.last_control is None:  # the EKF settles; the FCS holds its trim (not timed)
        if k >= START_LIMIT_STEPS:
            raise RuntimeError(f"{method}: control did not start within {START_LIMIT_STEPS} sensor steps")
        out = app.step(state_of_step(), k * 0.01)
        app.drain_ground_messages()
        app.drain_plant_commands()
        assert out is not None
        plant.step(np.array(out.command_u), 0.01)
        k += 1
    manoeuvre(app, k * 0.01)

    a = config.allocation
    n = vehicle.n_thrusters
    wv = np.diag(np.asarray(a.wv, dtype=float))
    wu = np.diag(np.concatenate([np.full(n, a.wu_thrust), np.full(n, a.wu_tilt)]))
    step_limit = np.asarray(vehicle.rate_limit) * config.control_period_s
    u_prev = vehicle.hover_trim() if app.last_command is None else app.last_command
    w_prev = np.zeros(2 * n, dtype=np.int8)
    app_s = np.empty(steps)
    cpu_s = np.empty(steps)
    wls_s = np.empty(steps)
    alloc_s = np.zeros(steps)
    timer = AllocationTimer(app) if split else None
    for i in range(steps):
        state = state_of_step()
        if timer is not None:
            timer.arm()
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        out = app.step(state, k * 0.01)
        app.drain_ground_messages()
        app.drain_plant_commands()
        t1 = time.perf_counter_ns()
        c1 = time.thread_time_ns()
        assert out is not None and app.last_control is not None
        tau_c = np.asarray(app.last_control.tau_c)
        lower = np.maximum(vehicle.u_min, u_prev - step_limit)
        upper = np.minimum(vehicle.u_max, u_prev + step_limit)
        t2 = time.perf_counter_ns()
        result = solve_wls(tau_jacobian(u_prev, vehicle.position_x_m), tau_c, lower, upper, Wv=wv, Wu=wu,
                           u_pref=u_prev, gamma=a.gamma, u0=u_prev, W0=w_prev, i_max=a.i_max)
        t3 = time.perf_counter_ns()
        u_prev = np.array(out.command_u)
        w_prev = np.asarray(result.working_set, dtype=np.int8)
        plant.step(u_prev, 0.01)
        app_s[i] = (t1 - t0) * 1e-9
        cpu_s[i] = (c1 - c0) * 1e-9
        wls_s[i] = (t3 - t2) * 1e-9
        if timer is not None:
            alloc_s[i] = timer.last_ns * 1e-9
        k += 1
    return app_s, wls_s, alloc_s, cpu_s


STAGES = (  # ControlStep.step and what it calls, in order (fcs/control_step.py, fcs/step/*)
    ("step (whole)", "fcs/control_step.py", "step"),
    ("0 source readings", "fcs/step/state_source.py", "readings"),
    ("1 guards admit", "fcs/step/guards.py", "admit"),
    ("2 guidance", "fcs/step/guidance.py", "update"),
    ("3 tau_c guard", "fcs/step/guards.py", "demand_finite"),
    ("4 allocation stage", "fcs/step/allocation.py", "allocate"),
    ("  Allocator.allocate", "fcs/allocation/base.py", "allocate"),
    ("    propose", "fcs/allocation/", "propose"),
    ("      solve_wls", "fcs/allocation/wls.py", "solve_wls"),
    ("  flags", "fcs/step/allocation.py", "_allocator_flags"),
    ("5 detection detect", "fcs/step/detection.py", "detect"),
    ("5 detection advance", "fcs/step/detection.py", "advance"),
    ("6 output frozen", "fcs/step/output.py", "frozen"),
    ("6 output record", "fcs/step/output.py", "record"),
)


def profile(vehicle_path: Path, config_path: Path, method: str, steps: int, rounds: int, top: int) -> None:
    """cProfile the timed steps of the truth case ``rounds`` times; print per stage (:data:`STAGES`) the calls per
    step and the median share of the step's profiled time, then the ``top`` functions by own time. Under load the
    profiled microseconds are not the step's (cProfile adds a cost per call); the shares and counts are the figures."""
    import cProfile
    import pstats

    bench(vehicle_path, config_path, method, min(steps, 200))  # warm-up (kernels, caches), not profiled
    shares: dict[str, list[float]] = {}
    counts: dict[str, float] = {}
    own: dict[tuple[str, int, str], list[float]] = {}
    own_calls: dict[tuple[str, int, str], float] = {}
    for _ in range(rounds):
        profiler = cProfile.Profile()
        profiler.enable()
        bench(vehicle_path, config_path, method, steps)
        profiler.disable()
        stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
        whole = sum(ct for (f, _, name), (_, _, _, ct, _) in stats.items()
                    if f.endswith("fcs/control_step.py") and name == "step")
        for label, file, name in STAGES:
            hits = [(nc, ct) for (f, _, fn), (_, nc, _, ct, _) in stats.items()
                    if file in f.replace("\\", "/") and fn == name]
            shares.setdefault(label, []).append(100.0 * sum(ct for _, ct in hits) / whole)
            counts[label] = sum(nc for nc, _ in hits) / steps
        for key, (_, nc, tt, _, _) in stats.items():
            own.setdefault(key, []).append(100.0 * tt / whole)
            own_calls[key] = nc / steps
    print(f"{method}: cProfile of {steps} truth-fed steps x {rounds} rounds; % of ControlStep.step's profiled time "
          "(median over rounds), calls per step")
    for label, _, _ in STAGES:
        print(f"  {label:24s} {np.median(shares[label]):6.1f} %  {counts[label]:5.2f}/step")
    print(f"  top {top} by own time:")
    ranked = sorted(own, key=lambda key: -float(np.median(own[key] + [0.0] * (rounds - len(own[key])))))
    for key in ranked[:top]:
        file, line, name = key
        where = f"{Path(file).relative_to(REPO) if file.startswith(str(REPO)) else Path(file).name}:{line}({name})"
        print(f"  {np.median(own[key]):6.1f} %  {own_calls[key]:6.2f}/step  {where}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", type=Path, default=REPO / "configs" / "vehicles" / "paper.toml")
    parser.add_argument("--config", type=Path, default=REPO / "configs" / "fcs.toml")
    parser.add_argument("--method", choices=(*METHOD_NAMES, "all"), default="all")
    parser.add_argument("--case", choices=(*CASES, "all"), default="all")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=None, help="sensor seed of the ekf case (default: the file's)")
    parser.add_argument("--quick", action="store_true", help="500 steps")
    parser.add_argument("--split", action="store_true", help="also time allocate() inside the step")
    parser.add_argument("--profile", action="store_true",
                        help="cProfile the truth case instead: stage shares and call counts (3 rounds)")
    args = parser.parse_args(argv)
    steps = 500 if args.quick else args.steps
    if args.profile:
        for method in BUILT_IN_NAMES if args.method == "all" else (args.method,):
            profile(args.vehicle, args.config, method, steps, 3, 15)
        return 0
    warmup = min(100, steps // 5)
    methods = BUILT_IN_NAMES if args.method == "all" else (args.method,)
    cases = CASES if args.case == "all" else (args.case,)
    print(f"vehicle {args.vehicle.name}, {steps} steps (first {warmup} dropped as warm-up), budget 10 ms; "
          f"truth = truth-fed, weighted priority; ekf = on sensors; strict = truth-fed, strict priority")
    print(f"{'method':6s} {'case':6s} {'step med us':>11s} {'step p99 us':>11s} {'% budget':>8s} "
          f"{'wls med us':>10s} {'wls p99 us':>10s} {'step/wls':>8s} {'cpu med us':>10s} {'cpu p99 us':>10s}"
          + (f" {'alloc med us':>12s} {'rest med us':>11s}" if args.split else ""))
    for method in methods:
        for case in cases:
            if case == "strict" and method == "pinv":
                print(f"{method:6s} {case:6s} {'(pinv has no priority: not flown)':>40s}")
                continue
            app_s, wls_s, alloc_s, cpu_s = bench(args.vehicle, args.config, method, steps, case, args.seed, args.split)
            a, w, al, c = app_s[warmup:] * 1e6, wls_s[warmup:] * 1e6, alloc_s[warmup:] * 1e6, cpu_s[warmup:] * 1e6
            a_med, w_med = float(np.median(a)), float(np.median(w))
            split = f" {np.median(al):12.1f} {np.median(a - al):11.1f}" if args.split else ""
            print(f"{method:6s} {case:6s} {a_med:11.1f} {np.percentile(a, 99):11.1f} "
                  f"{100 * a_med * 1e-6 / BUDGET_S:7.2f}% {w_med:10.1f} {np.percentile(w, 99):10.1f} "
                  f"{a_med / w_med:8.1f} {np.median(c):10.1f} {np.percentile(c, 99):10.1f}{split}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
