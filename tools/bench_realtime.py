"""Real-time benchmark: the FCS's 10 ms loop in ``--mode realtime`` over a whole ACM, beside a bare sleeper.

Run from the repository root::

    python tools/bench_realtime.py                      # ACM 1 (80 s) with ca2
    python tools/bench_realtime.py --method ca3 --acm configs/acm/climb_step.toml

The README's three-terminal flow, scripted: the plant (``python -m sitl --mode realtime --speed 1``) and the FCS
(``python -m fcs --mode realtime``) on a free instance, then the ground station (``python -m ground.gcs acm run
FILE``) uploads the ACM, arms and watches it to its end; the FCS is then stopped and its ``--stats`` file gives the
whole-run loop statistics (every tick from start to stop, not a window): ticks, overruns, skipped ticks, compute
time and period (start-time) error median / p99 / max.

The peer, in the same run: a process of this script (``--role sleeper``) that does nothing but wait for absolute
10 ms deadlines with the FCS's own clock (``fcs.clock.MonotonicClock``: it sleeps, no spin) for as
long as the FCS runs. Its period errors are the machine's own (timer slack, preemption by the other processes);
the ratio FCS / sleeper says how much of the FCS's jitter is its own. Issue target: FCS period error p99 <= 0.5 ms
with no overruns, on a quiet machine.

Also printed: the FCS's and the plant's CPU share during the flight (their CPU time from /proc over the flight's
wall time; issue target FCS <= 10 % of a core), and the FCS's tick split by part (``VTOL_TICK_PARTS``,
:mod:`fcs.tick_parts`): wall and thread CPU time per part (the wait, both polls, the step, the answer, the step
telemetry, housekeeping, the scheduler's finish), whole run, with the ticks that found no new state and the
phase lock's shifts (:mod:`fcs.phase`). The parts after the wait add up to the compute figure (and the few
operations after finish_tick).

The second peer, right after the flight: a bare pymavlink tick (:func:`bare_tick`): the FCS's end of a lockstep
step as a user would write it with pymavlink (the plant's signed ACTUATOR_OUTPUT_STATUS + ODOMETRY datagram parsed,
a signed HIL_ACTUATOR_CONTROLS answer encoded; no control law, no telemetry, no socket), timed in thread CPU back
to back and after each wait for an absolute 10 ms deadline on the FCS's clock: what the machine charges any
Python tick for starting after a sleep (docs/decisions/timing.md TIM-8). The third, after it: a bare socket tick
(:func:`bare_socket_tick`): the same tick's socket calls alone (a select, the state's recv, the answer's and the
telemetry's sends), nothing parsed or computed, timed the same way: what the kernel's UDP path costs a tick after
a sleep (TIM-15).

``--count-calls`` also counts the Python and C function calls per part (``VTOL_TICK_CALLS``): a hook on every
call, so that run's times are not the FCS's; its counts are.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from fcs.tick_parts import CALLS_VAR, ENV_VAR  # noqa: E402
from ground.launch import find_free_instance  # noqa: E402
from plumbing.methods import METHOD_NAMES  # noqa: E402
from plumbing.ports import MAX_INSTANCE  # noqa: E402

PAPER = REPO / "configs" / "vehicles" / "paper.toml"
PERIOD_S = 0.01
STATUS_TRIES = 20
COMMAND_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0
TELEMETRY_BYTES = 830    # a step's telemetry datagram: ~17 signed frames of ~49 bytes (a flight's tlog, ACM 1)


def sleeper(out: Path, stop_file: Path) -> None:
    """The peer: absolute 10 ms deadlines on the FCS's clock until ``stop_file`` exists; errors to ``out``."""
    from fcs.clock import MonotonicClock

    clock = MonotonicClock()
    errors_s: list[float] = []
    t0 = clock.now_s() + PERIOD_S
    k = 0
    while True:
        due = t0 + k * PERIOD_S
        clock.sleep_until(due)
        error = clock.now_s() - due
        errors_s.append(error)
        k += 1
        if error > PERIOD_S:  # skip the missed ticks, as the FCS's scheduler does
            k = int((clock.now_s() - t0) / PERIOD_S) + 1
        if k % 100 == 0 and stop_file.exists():
            break
    out.write_text(json.dumps({"errors_s": errors_s}))


def bare_tick(ticks: int = 500) -> tuple[list[float], list[float], int, int]:
    """Thread CPU (s) of ``ticks`` bare pymavlink FCS ticks back to back, then of as many after each 10 ms wait: the
    plant's step datagram (sitl.step_messages, pymavlink's encoders) parsed, a HIL_ACTUATOR_CONTROLS answer encoded,
    both ends signed (plumbing.signing.setup_signing); and the sizes of the step datagram and the answer in bytes."""
    import secrets

    import numpy as np

    from fcs.clock import MonotonicClock
    from plumbing.dialect import mavlink2
    from plumbing.signing import setup_signing
    from sitl.step_messages import step_messages

    key = secrets.token_bytes(32)
    plant = mavlink2.MAVLink(None, srcSystem=1, srcComponent=25)
    fcs = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    fcs.robust_parsing = True
    setup_signing(plant, key)
    setup_signing(fcs, key)
    state, positions = np.array([0.0, 0.0, 0.0, 0.02, 1.0, -100.0]), np.array([4.9, 4.9, 1.5, 1.5])
    controls = [0.5] * 4 + [0.0] * 12
    datagrams = [b"".join(m.pack(plant) for m in step_messages(plant, 2, k * 10_000, state, positions, None))
                 for k in range(2 * ticks)]

    answer_bytes = len(fcs.hil_actuator_controls_encode(0, controls, 128, 1).pack(fcs))  # the size, untimed

    def one(data: bytes) -> float:
        start = time.thread_time_ns()
        messages = fcs.parse_buffer(data)
        fcs.hil_actuator_controls_encode(messages[0].time_usec, controls, 128, 1).pack(fcs)
        return (time.thread_time_ns() - start) * 1e-9

    warm = [one(data) for data in datagrams[:ticks]]
    clock, after = MonotonicClock(), []
    t0 = clock.now_s() + PERIOD_S
    for k, data in enumerate(datagrams[ticks:]):
        clock.sleep_until(t0 + k * PERIOD_S)
        after.append(one(data))
    return warm, after, len(datagrams[0]), answer_bytes


def bare_socket_tick(state_bytes: int, answer_bytes: int, ticks: int = 500) -> tuple[list[float], list[float]]:
    """Thread CPU (s) of ``ticks`` ticks of the FCS's socket calls alone, back to back, then of as many after each
    wait for an absolute 10 ms deadline: a zero-timeout select on the simulation and the ground sockets (the
    FCS's two polls), one recv of the state datagram (``state_bytes``, the plant's step; sent to it before the
    wait, as the plant's state arrives while the FCS sleeps), one send of the answer (``answer_bytes``) and one of a
    step's telemetry datagram (TELEMETRY_BYTES). Every socket is this process's, on 127.0.0.1, and the answer and the
    telemetry are drained after the timed part: no other process is woken, so this is what the kernel's UDP
    path costs a tick by itself, nothing parsed or computed (docs/decisions/timing.md TIM-15)."""
    import select
    import socket

    from fcs.clock import MonotonicClock

    def bound() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        return s

    sim, ground, plant_end, ground_end, feeder = bound(), bound(), bound(), bound(), bound()
    state, answer, telemetry = b"s" * state_bytes, b"a" * answer_bytes, b"t" * TELEMETRY_BYTES
    plant_address, ground_address, sim_address = plant_end.getsockname(), ground_end.getsockname(), sim.getsockname()
    readers = [sim, ground]

    def drain(sock: socket.socket) -> None:
        try:
            while True:
                sock.recv(65536)
        except BlockingIOError:
            pass

    def one() -> float:
        start = time.thread_time_ns()
        readable = select.select(readers, [], [], 0.0)[0]
        if sim in readable:
            sim.recv(65536)
        sim.sendto(answer, plant_address)
        ground.sendto(telemetry, ground_address)
        spent = (time.thread_time_ns() - start) * 1e-9
        drain(plant_end)
        drain(ground_end)
        return spent

    try:
        warm = []
        for _ in range(ticks):
            feeder.sendto(state, sim_address)
            warm.append(one())
        clock, after = MonotonicClock(), []
        t0 = clock.now_s() + PERIOD_S
        for k in range(ticks):
            feeder.sendto(state, sim_address)
            clock.sleep_until(t0 + k * PERIOD_S)
            after.append(one())
        return warm, after
    finally:
        for sock in (sim, ground, plant_end, ground_end, feeder):
            sock.close()


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def parts_cpu(work: Path, *names: str) -> float:
    """The sum of these tick parts' CPU medians (us) from the run's tick-parts file."""
    parts = json.loads((work / "tick_parts.json").read_text())["parts_us"]
    return sum(parts[name]["cpu_p50"] for name in names)


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def run(args: argparse.Namespace) -> int:
    work = Path(tempfile.mkdtemp(prefix="bench_realtime_"))
    instance = find_free_instance(low=100, high=MAX_INSTANCE)  # above vtol-sim's own range (docs/decisions/ground.md GND-26)
    stop_file = work / "stop"
    procs: list[subprocess.Popen[bytes]] = []

    def start(name: str, argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        with open(work / f"{name}.log", "wb") as log:
            proc = subprocess.Popen([sys.executable, *argv], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                    env=env)
        procs.append(proc)
        return proc

    def gcs(*argv: str) -> tuple[int, str]:
        proc = start("gcs", ["-m", "ground.gcs", *argv, "--instance", str(instance), "--timeout", "20"])
        code = proc.wait(timeout=args.acm_timeout_s)
        return code, (work / "gcs.log").read_text(errors="replace")

    try:
        peer = start("sleeper", [__file__, "--role", "sleeper", "--peer-out", str(work / "sleeper.json"),
                                 "--stop-file", str(stop_file)])
        plant = start("sitl", ["-m", "sitl", "--instance", str(instance), "--vehicle", str(PAPER), "--mode",
                               "realtime", "--speed", "1", "--log", str(work / "truth.npy")])
        fcs = start("fcs", ["-m", "fcs", "--instance", str(instance), "--vehicle", str(PAPER), "--mode", "realtime",
                            "--method", args.method, "--stats", str(work / "fcs_stats.json")],
                    env={**os.environ, ENV_VAR: str(work / "tick_parts.json"),
                         **({CALLS_VAR: "1"} if args.count_calls else {})})
        for _ in range(STATUS_TRIES):  # the FCS answers and the plant's states show (both may still be starting)
            code, text = gcs("status", "--once")
            if code == 0 and "actuators: T [N]" in text:
                break
        else:
            raise RuntimeError(f"the FCS did not come up; logs in {work}")
        flight = [cpu_s(fcs.pid), cpu_s(plant.pid), time.monotonic()]
        code, text = gcs("acm", "run", str(args.acm))
        flight = [cpu_s(fcs.pid) - flight[0], cpu_s(plant.pid) - flight[1], time.monotonic() - flight[2]]
        if code != 0:
            raise RuntimeError(f"acm run exited {code}; logs in {work}\n{text[-2000:]}")
        fcs.terminate()
        fcs.wait(timeout=STOP_TIMEOUT_S)
        stop_file.touch()
        peer.wait(timeout=STOP_TIMEOUT_S)
        plant.terminate()
        plant.wait(timeout=STOP_TIMEOUT_S)
    finally:
        stop_file.touch()
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    warm, after, state_bytes, answer_bytes = bare_tick()
    socket_warm, socket_after = bare_socket_tick(state_bytes, answer_bytes)
    loop = json.loads((work / "fcs_stats.json").read_text())["loop"]
    errors = json.loads((work / "sleeper.json").read_text())["errors_s"]
    peer_p50, peer_p99, peer_max = (statistics.median(errors), quantile(errors, 0.99), max(errors))
    print(f"FCS --mode realtime, {args.method}, {args.acm.name} flown by the ground station; whole run "
          f"({loop['steps']} ticks); peer: a bare sleeper on the same clock, same time")
    print(f"{'':10s} {'ticks':>7s} {'overruns':>8s} {'skipped':>7s} {'err p50 us':>10s} {'err p99 us':>10s} "
          f"{'err max us':>10s} {'compute p50/p99/max us':>24s}")
    print(f"{'FCS':10s} {loop['steps']:7d} {loop['overruns']:8d} {loop['skipped_ticks']:7d} "
          f"{loop['period_error_median_s'] * 1e6:10.0f} {loop['period_error_p99_s'] * 1e6:10.0f} "
          f"{loop['period_error_max_s'] * 1e6:10.0f} "
          f"{loop['compute_median_s'] * 1e6:8.0f}/{loop['compute_p99_s'] * 1e6:.0f}/{loop['compute_max_s'] * 1e6:.0f}")
    print(f"{'sleeper':10s} {len(errors):7d} {'-':>8s} {'-':>7s} {peer_p50 * 1e6:10.0f} {peer_p99 * 1e6:10.0f} "
          f"{peer_max * 1e6:10.0f}")
    ratio = loop["period_error_p99_s"] / peer_p99 if peer_p99 > 0 else float("inf")
    print(f"period error p99 FCS / sleeper: {ratio:.2f}   (target: FCS p99 <= 500 us, 0 overruns)")
    beside = "" if args.count_calls else (f" (the FCS's poll sim + answer, the sum of their medians: "
                                          f"{parts_cpu(work, 'poll sim', 'answer'):.0f} us)")
    print(f"bare pymavlink tick (the FCS's end of a step: 2 signed messages parsed, 1 signed answer encoded), thread "
          f"CPU: back to back p50 {statistics.median(warm) * 1e6:.0f} us; after a 10 ms sleep p50 "
          f"{statistics.median(after) * 1e6:.0f} / p99 {quantile(after, 0.99) * 1e6:.0f} us{beside}")
    print(f"bare socket tick (the FCS's socket calls alone: a select on 2 sockets, 1 recv of {state_bytes} bytes, "
          f"2 sends of {answer_bytes} and {TELEMETRY_BYTES} bytes; nobody woken), thread CPU: back to back p50 "
          f"{statistics.median(socket_warm) * 1e6:.0f} us; after a 10 ms sleep p50 "
          f"{statistics.median(socket_after) * 1e6:.0f} / p99 {quantile(socket_after, 0.99) * 1e6:.0f} us")
    print(f"CPU share during the flight ({flight[2]:.1f} s wall, /proc): FCS {flight[0] / flight[2]:.1%} of a core, "
          f"plant {flight[1] / flight[2]:.1%}   (target: FCS <= 10 %)")
    parts = json.loads((work / "tick_parts.json").read_text())
    print(f"FCS tick by part, whole run ({parts['ticks']} ticks), us; the FCS's own CPU over its loop: "
          f"{parts['process_cpu_share']:.1%}")
    calls = parts.get("calls_per_tick")
    if calls is not None:
        calls["tick (all but the wait)"] = sum(n for name, n in calls.items() if name != "wait")
        print("(--count-calls: every call hooked, the times are not the FCS's; the calls per tick are)")
    print(f"{'part':24s} {'wall p50':>9s} {'wall p99':>9s} {'wall mean':>9s} {'cpu p50':>9s} {'cpu p99':>9s} "
          f"{'cpu mean':>9s}" + (f" {'calls':>7s}" if calls else ""))
    for name, v in parts["parts_us"].items():
        print(f"{name:24s} {v['wall_p50']:9.1f} {v['wall_p99']:9.1f} {v['wall_mean']:9.1f} {v['cpu_p50']:9.1f} "
              f"{v['cpu_p99']:9.1f} {v['cpu_mean']:9.1f}" + (f" {calls[name]:7.0f}" if calls else ""))
    print("counts: " + ", ".join(f"{k} {v}" for k, v in parts["counts"].items()))
    print(f"logs: {work}")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--acm", type=Path, default=REPO / "configs" / "acm" / "acm1.toml")
    p.add_argument("--method", default="ca2", choices=METHOD_NAMES)
    p.add_argument("--acm-timeout-s", type=float, default=300.0, help="bound on each ground-station command")
    p.add_argument("--count-calls", action="store_true", help="count the FCS's calls per tick part (times invalid)")
    p.add_argument("--role", default="bench", choices=("bench", "sleeper"), help=argparse.SUPPRESS)
    p.add_argument("--peer-out", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--stop-file", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.role == "sleeper":
        sleeper(args.peer_out, args.stop_file)
        return 0
    started = time.monotonic()
    code = run(args)
    print(f"({time.monotonic() - started:.0f} s)")
    return code


if __name__ == "__main__":
    sys.exit(main())
