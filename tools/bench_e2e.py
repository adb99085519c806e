"""Benchmark the whole stack against its floor: a bare two-process pymavlink exchange, in the same run.

Run from the repository root::

    python tools/bench_e2e.py                    # floor, then vtol-sim run acm1 per allocator, 1 round
    python tools/bench_e2e.py --rounds 3         # three rounds (medians quoted)
    python tools/bench_e2e.py --allocators ca2   # one allocator
    python tools/bench_e2e.py --base ../old      # and another checkout's stack, interleaved (before / after)

The floor: two processes (this script with ``--role plant`` / ``--role fcs``) exchange, through pymavlink on
127.0.0.1 UDP, the message set the stack sends per lockstep step on the simulation link: the plant's
ACTUATOR_OUTPUT_STATUS + ODOMETRY in one datagram, the FCS's HIL_ACTUATOR_CONTROLS in one datagram back, written as
a user would write it: messages built from plain values with pymavlink's ``*_encode``, a blocking socket without a
timeout, no numpy; both ends encode and parse every packet with pymavlink (``MAVLink.parse_buffer``), nothing else
happens per step. When the stack signs its links
(``vtol-sim run`` has a signing key setting), the floor signs too: MAVLink 2 signing with a random key, every
packet signed and every received signature checked by pymavlink.

The stack: ``vtol-sim run acm1 --allocator A --no-figures`` as a subprocess, its rate read from its own log line
("launch to arm X s; N steps in Y s from arm"): steps per second from the arm command to the last step's
telemetry. Each round measures the floor right before and right after each allocator's run (their geometric mean
is that run's floor), so load hits both alike; the table gives medians over rounds and the ratio stack / floor
(target for ca2: >= 0.8), plus launch-to-arm. The stack runs with vtol-sim's default lockstep busy-poll
window (``--spin-us``, docs/decisions/wire.md WIR-15); the floor blocks in pymavlink's receive, as a bare
ping-pong does. ``--spin-us 0`` measures the stack blocking the same way.

``--base DIR``: another checkout of this repository (``git worktree add DIR REV``) flies too, right after this
tree's run of each allocator in each round and with its own floor before and after, through this interpreter from
DIR (``python -m ground.sim`` there, so its own code): a before / after measured in the same run, interleaved.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import re
import secrets
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from plumbing.methods import BUILT_IN_NAMES  # noqa: E402

ALLOCATORS = BUILT_IN_NAMES
FLOOR_STEPS = 8000  # ACM 1 flies 80 s = 8000 steps
STOP_WAIT_S = 10.0  # how long the FCS end may take to see "stop" and exit
STACK_LINE = re.compile(r"launch to arm ([0-9.]+) s; (\d+) steps in ([0-9.]+) s from arm")


def stack_signs() -> bool:
    """Whether ``vtol-sim run`` signs its links (it has a signing-key setting)."""
    from ground.launch import SimSettings

    return any("key" in f.name for f in dataclasses.fields(SimSettings))


# ---------------------------------------------------------------------------------------------- the floor
def _endpoint(key: bytes | None, src_system: int, src_component: int):  # type: ignore[no-untyped-def]
    from plumbing.dialect import mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = int((time.time() - 1420070400.0) * 1e5)  # 10 us units since 2015-01-01
    return mav


def _parse(mav, data: bytes, expected: tuple[str, ...]) -> None:  # type: ignore[no-untyped-def]
    messages = mav.parse_buffer(data) or []
    types = tuple(m.get_type() for m in messages)
    if types != expected:
        raise SystemExit(f"bench_e2e floor: expected {expected} in one datagram, got {types}")


def role_plant(port: int, steps: int, key: bytes | None) -> None:
    """The plant's end, as a user would write it: one step's messages built from plain values in one datagram, a
    blocking socket without a timeout, then wait for the answer; print steps/s."""
    mav = _endpoint(key, 1, 25)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer = ("127.0.0.1", port)
    u, w, q, theta, x, z = 0.0, 0.0, 0.0, 0.02, 1.0, -100.0
    positions = [4.9, 4.9, 1.5, 1.5] + [0.0] * 28
    attitude = [math.cos(0.5 * theta), 0.0, math.sin(0.5 * theta), 0.0]
    unknown = [math.nan] * 21
    start = 0.0
    for k in range(steps):
        if k == 1:
            start = time.perf_counter()  # from the first answer on (the FCS end is then surely up)
        time_usec = k * 10_000
        status = mav.actuator_output_status_encode(time_usec, 4, positions)
        odometry = mav.odometry_encode(time_usec, 1, 12, x, 0.0, z, attitude, u, 0.0, w, 0.0, q, 0.0, unknown,
                                       unknown, 0, 0, 0)
        sock.sendto(status.pack(mav) + odometry.pack(mav), peer)
        data, _ = sock.recvfrom(65536)
        _parse(mav, data, ("HIL_ACTUATOR_CONTROLS",))
    elapsed = time.perf_counter() - start
    sock.sendto(b"stop", peer)
    print(f"floor {steps - 1} {elapsed:.6f}", flush=True)


def role_fcs(port: int, key: bytes | None) -> None:
    """The FCS's end: answer each step's datagram with one HIL_ACTUATOR_CONTROLS datagram (blocking, no timeout;
    the parent kills it if the plant's end dies)."""
    mav = _endpoint(key, 1, 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    print("ready", flush=True)
    controls = [0.5] * 4 + [0.0] * 12
    while True:
        data, peer = sock.recvfrom(65536)
        if data == b"stop":
            return
        messages = mav.parse_buffer(data) or []
        types = tuple(m.get_type() for m in messages)
        if types != ("ACTUATOR_OUTPUT_STATUS", "ODOMETRY"):
            raise SystemExit(f"bench_e2e floor: unexpected datagram {types}")
        answer = mav.hil_actuator_controls_encode(messages[-1].time_usec, controls, 0, 0)
        sock.sendto(answer.pack(mav), peer)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def measure_floor(steps: int, signed: bool) -> float:
    """Steps per second of the two-process pymavlink exchange (both processes always stopped)."""
    port = _free_udp_port()
    key = secrets.token_hex(32) if signed else ""
    base = [sys.executable, __file__, "--port", str(port), "--key-hex", key]
    fcs = subprocess.Popen(base + ["--role", "fcs"], stdout=subprocess.PIPE, text=True)
    plant = None
    try:
        if fcs.stdout is None or fcs.stdout.readline().strip() != "ready":
            raise SystemExit("bench_e2e: the floor's FCS end did not start")
        plant = subprocess.Popen(base + ["--role", "plant", "--steps", str(steps)], stdout=subprocess.PIPE,
                                 text=True)
        out, _ = plant.communicate(timeout=300)
        fields = out.split()
        if plant.returncode != 0 or len(fields) != 3 or fields[0] != "floor":
            raise SystemExit(f"bench_e2e: the floor's plant end failed (exit {plant.returncode}): {out!r}")
        fcs.wait(timeout=STOP_WAIT_S)
        return int(fields[1]) / float(fields[2])
    finally:
        for proc in (plant, fcs):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


# ---------------------------------------------------------------------------------------------- the stack
@dataclasses.dataclass(frozen=True)
class StackRun:
    steps_per_s: float
    launch_to_arm_s: float
    wall_s: float


def measure_stack(allocator: str, acm: str, extra: list[str], repo: Path = REPO) -> StackRun:
    """One ``vtol-sim run ACM --allocator A --no-figures [EXTRA]`` of the checkout ``repo`` (its own output
    directory, removed afterwards)."""
    with tempfile.TemporaryDirectory(prefix="bench_e2e_") as out:
        argv = [sys.executable, "-m", "ground.sim", "run", acm, "--allocator", allocator, "--no-figures",
                "--no-progress", "--log-level", "info", *extra, "--out", out]
        t0 = time.monotonic()
        proc = subprocess.run(argv, cwd=repo, capture_output=True, text=True, timeout=1800)
        wall = time.monotonic() - t0
    match = STACK_LINE.search(proc.stderr)
    if proc.returncode != 0 or match is None:
        tail = "\n".join(proc.stderr.splitlines()[-15:])
        raise SystemExit(f"bench_e2e: vtol-sim run {acm} --allocator {allocator} in {repo} failed "
                         f"(exit {proc.returncode}):\n{tail}")
    arm_s, steps, flight_s = float(match.group(1)), int(match.group(2)), float(match.group(3))
    return StackRun(steps / flight_s, arm_s, wall)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=1, help="rounds (each: floor + stack per allocator)")
    parser.add_argument("--allocators", default=",".join(ALLOCATORS), help="comma-separated (default: all)")
    parser.add_argument("--acm", default="acm1")
    parser.add_argument("--floor-steps", type=int, default=FLOOR_STEPS)
    parser.add_argument("--sign", choices=("auto", "on", "off"), default="auto",
                        help="sign the floor's packets (auto: when the stack signs its links)")
    parser.add_argument("--spin-us", type=int, default=None,
                        help="pass --spin-us to vtol-sim run (default: vtol-sim's own; 0: the stack blocks at once)")
    parser.add_argument("--base", type=Path, default=None,
                        help="another checkout whose stack flies too, interleaved (module docstring)")
    parser.add_argument("--role", choices=("plant", "fcs"), help=argparse.SUPPRESS)
    parser.add_argument("--port", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--steps", type=int, default=FLOOR_STEPS, help=argparse.SUPPRESS)
    parser.add_argument("--key-hex", default="", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.role is not None:
        key = bytes.fromhex(args.key_hex) if args.key_hex else None
        if args.role == "plant":
            role_plant(args.port, args.steps, key)
        else:
            role_fcs(args.port, key)
        return 0

    allocators = [a.strip() for a in args.allocators.split(",") if a.strip()]
    unknown = sorted(set(allocators) - set(ALLOCATORS))
    if unknown or args.rounds < 1:
        parser.error(f"unknown allocators {unknown}" if unknown else "--rounds must be >= 1")
    signed = stack_signs() if args.sign == "auto" else args.sign == "on"
    print(f"floor: 2 processes, pymavlink, ACTUATOR_OUTPUT_STATUS+ODOMETRY / HIL_ACTUATOR_CONTROLS, one datagram "
          f"each way, {'signed' if signed else 'unsigned'}, {args.floor_steps} steps; stack: vtol-sim run "
          f"{args.acm} --no-figures{' --spin-us ' + str(args.spin_us) if args.spin_us is not None else ''}; "
          f"{args.rounds} round(s)")
    extra = [] if args.spin_us is None else ["--spin-us", str(args.spin_us)]
    trees = {"": REPO}
    if args.base is not None:
        base = args.base.resolve()
        if not (base / "ground" / "sim.py").is_file():
            parser.error(f"--base {args.base}: no checkout of this repository there (ground/sim.py missing)")
        trees["base "] = base
    floors: dict[str, list[float]] = {t + a: [] for t in trees for a in allocators}
    runs: dict[str, list[StackRun]] = {t + a: [] for t in trees for a in allocators}
    for r in range(args.rounds):
        for allocator in allocators:
            for tag, repo in trees.items():
                name = tag + allocator
                before = measure_floor(args.floor_steps, signed)
                runs[name].append(measure_stack(allocator, args.acm, extra, repo))
                floors[name].append(math.sqrt(before * measure_floor(args.floor_steps, signed)))
                f, s = floors[name][-1], runs[name][-1]
                print(f"  round {r + 1} {name:10s} floor {f:8.0f} steps/s   stack {s.steps_per_s:7.0f} steps/s   "
                      f"ratio {s.steps_per_s / f:.3f}   launch to arm {s.launch_to_arm_s:.2f} s", flush=True)
    if args.base is not None:
        print(f"base: {args.base.resolve()}")
    print(f"{'allocator':14s} {'floor st/s':>11s} {'stack st/s':>11s} {'x real time':>11s} {'stack/floor':>11s} "
          f"{'launch-arm s':>12s}   (medians over rounds)")
    for name in runs:
        floor = statistics.median(floors[name])
        stack = statistics.median(s.steps_per_s for s in runs[name])
        ratio = statistics.median(s.steps_per_s / f for s, f in zip(runs[name], floors[name]))
        arm = statistics.median(s.launch_to_arm_s for s in runs[name])
        print(f"{name:14s} {floor:11.0f} {stack:11.0f} {stack / 100.0:11.1f} {ratio:11.3f} {arm:12.2f}")
    all_floors = [f for fs in floors.values() for f in fs]
    print(f"floor over the run: median {statistics.median(all_floors):.0f}, min {min(all_floors):.0f}, "
          f"max {max(all_floors):.0f} steps/s")
    return 0 if all(math.isfinite(f) for f in all_floors) else 1


if __name__ == "__main__":
    sys.exit(main())
