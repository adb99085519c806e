"""Benchmark one FCS control step (FlightControlApp.step) against one solve_wls call, in the same run.

Run from the repository root::

    python tools/bench_fcs.py            # paper vehicle, every allocator, 2000 steps each
    python tools/bench_fcs.py --quick    # 500 steps
    python tools/bench_fcs.py --vehicle configs/vehicles/six_fan.toml --method ca2

Each allocator flies the same manoeuvre (forward 4 m/s, pitch 5 deg, reverse, climb: rate and position bounds
are hit) closed loop in-process with the project's plant (sitl.plant, not timed); every FlightControlApp step
(guards, setpoints, control laws, allocation, detection, telemetry record; outboxes drained) is timed with
``time.perf_counter_ns``. Interleaved with
each step, one ``solve_wls`` call on that step's problem (G_u at the previous command, the step's tau_c, the
rate-limit box inside the position limits, warm start from the previous answer) is timed, so machine load hits
both alike. The table gives median and 99th percentile (microseconds), the median as a fraction of the 10 ms
budget, and the ratio step / solve.
"""

from __future__ import annotations

import argparse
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
from fcs.setpoints import PitchSetpoint, VelocitySetpoint  # noqa: E402
from sitl.config import load_vehicle as load_plant_vehicle  # noqa: E402
from sitl.plant import Plant  # noqa: E402

BUDGET_S = 0.01


def manoeuvre(app: FlightControlApp) -> None:
    """Timed setpoints of the benchmark flight (Table 2 limits respected)."""
    app.submit(0.5, VelocitySetpoint(vx_m_per_s=4.0, vz_m_per_s=0.0))
    app.submit(1.0, PitchSetpoint(theta_rad=math.radians(5.0)))
    app.submit(8.0, VelocitySetpoint(vx_m_per_s=-3.0, vz_m_per_s=0.0))
    app.submit(14.0, VelocitySetpoint(vx_m_per_s=2.0, vz_m_per_s=-0.1))


def bench(vehicle_path: Path, config_path: Path, method: str, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Fly ``steps`` closed-loop steps with ``method``; per-step app times and interleaved solve_wls times (s)."""
    vehicle = load_vehicle(vehicle_path)
    config = load_fcs(config_path)
    app = FlightControlApp(vehicle, config, method=method, armed=True)
    manoeuvre(app)
    plant = Plant(load_plant_vehicle(vehicle_path))
    a = config.allocation
    n = vehicle.n_thrusters
    wv = np.diag(np.asarray(a.wv, dtype=float))
    wu = np.diag(np.concatenate([np.full(n, a.wu_thrust), np.full(n, a.wu_tilt)]))
    step_limit = np.asarray(vehicle.rate_limit) * config.control_period_s
    u_prev = vehicle.hover_trim()
    w_prev = np.zeros(2 * n, dtype=np.int8)
    app_s = np.empty(steps)
    wls_s = np.empty(steps)
    for k in range(steps):
        state = PlantState(k * 10_000, plant.state.copy(), plant.actuator_position.copy())
        t0 = time.perf_counter_ns()
        out = app.step(state, k * 0.01)
        app.drain_ground_messages()
        app.drain_plant_commands()
        t1 = time.perf_counter_ns()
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
        app_s[k] = (t1 - t0) * 1e-9
        wls_s[k] = (t3 - t2) * 1e-9
    return app_s, wls_s


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", type=Path, default=REPO / "configs" / "vehicles" / "paper.toml")
    parser.add_argument("--config", type=Path, default=REPO / "configs" / "fcs.toml")
    parser.add_argument("--method", choices=("pinv", "ca1", "ca2", "ca3", "all"), default="all")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--quick", action="store_true", help="500 steps")
    args = parser.parse_args(argv)
    steps = 500 if args.quick else args.steps
    warmup = min(100, steps // 5)
    methods = ("pinv", "ca1", "ca2", "ca3") if args.method == "all" else (args.method,)
    print(f"vehicle {args.vehicle.name}, {steps} steps (first {warmup} dropped as warm-up), budget 10 ms")
    print(f"{'method':6s} {'step med us':>11s} {'step p99 us':>11s} {'% budget':>8s} "
          f"{'wls med us':>10s} {'wls p99 us':>10s} {'step/wls':>8s}")
    for method in methods:
        app_s, wls_s = bench(args.vehicle, args.config, method, steps)
        a, w = app_s[warmup:] * 1e6, wls_s[warmup:] * 1e6
        a_med, w_med = float(np.median(a)), float(np.median(w))
        print(f"{method:6s} {a_med:11.1f} {np.percentile(a, 99):11.1f} {100 * a_med * 1e-6 / BUDGET_S:7.2f}% "
              f"{w_med:10.1f} {np.percentile(w, 99):10.1f} {a_med / w_med:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
