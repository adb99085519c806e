"""What the ground receiver costs a lockstep pair beside it: a two-process ping-pong beside the receiver polling its
socket every 5 ms against every 1 ms (ground/link_endpoint.py DRAIN_PERIOD_S; each poll drains what is queued).

Run from the repository root::

    python tools/bench_ground_stall.py [--rounds 5] [--steps 3000]

Two processes (this script with ``--role plant`` / ``--role fcs``) play the lockstep pair on 127.0.0.1 UDP as the
stack does: each waits for its peer busy-polling up to 1 ms with ``sched_yield`` before it blocks (vtol-sim's
``--spin-us`` default), works a fixed time per step (plant 30 us, FCS 120 us, busy), and the FCS sends the ground
one datagram per step: a signed telemetry step of 14 packets (tools/bench_ground_link.py's, made beforehand). The
ground is this process: a :class:`ground.link.GroundLink` (its receiver thread, signature check, tlog into a
temporary file) as vtol-sim runs it. Per round both polling periods, in alternating order; per run the plant's step
period (mean, which sets steps/s, median and p99), in microseconds, and the ground's CPU per datagram. Medians over
rounds; the ratio 1 ms / 5 ms of the mean period is in the same round.
"""

from __future__ import annotations

import argparse
import json
import os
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

SPIN_S = 0.001
WORK_S = {"plant": 30e-6, "fcs": 120e-6}


def _work(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def _receive(sock: socket.socket) -> bytes:
    """The peer's datagram: busy-polled (sched_yield) up to SPIN_S, then waited for."""
    deadline = time.perf_counter() + SPIN_S
    while time.perf_counter() < deadline:
        try:
            return sock.recv(65535, socket.MSG_DONTWAIT)
        except BlockingIOError:
            os.sched_yield()
    return sock.recv(65535)


def role(name: str, port: int, peer: int, ground: int, steps: int) -> int:
    """One end of the pair; the plant prints its step periods' statistics (JSON)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    to_peer = ("127.0.0.1", peer)
    work = WORK_S[name]
    if name == "fcs":
        from bench_ground_link import KEY, telemetry_step
        from plumbing.wire import Codec

        tx = Codec(1, 1, key=KEY)
        telemetry = [b"".join(tx.encode_all(telemetry_step(k))) for k in range(steps)]
        sock.sendto(b"ready", to_peer)
        for k in range(steps):
            _receive(sock)
            _work(work)
            sock.sendto(b"a" * 80, to_peer)
            sock.sendto(telemetry[k], ("127.0.0.1", ground))
        return 0
    sock.settimeout(60.0)
    sock.recv(65535)  # the FCS end has made its telemetry
    periods = []
    last = time.perf_counter_ns()
    for _ in range(steps):
        _work(work)
        sock.sendto(b"s" * 120, to_peer)
        _receive(sock)
        now = time.perf_counter_ns()
        periods.append((now - last) / 1000.0)
        last = now
    periods.sort()
    print(json.dumps({"mean": statistics.fmean(periods), "median": statistics.median(periods),
                      "p99": periods[int(0.99 * len(periods))]}))
    return 0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


PERIODS_S = (0.005, 0.001)


def run_once(period_s: float, steps: int, tmp: str) -> dict[str, float]:
    """One lockstep run beside a ground receiver polling every ``period_s``."""
    import ground.link_endpoint as endpoint
    from bench_ground_link import KEY
    from ground.link import GroundLink

    endpoint.DRAIN_PERIOD_S = period_s
    plant, fcs, ground = _free_port(), _free_port(), _free_port()
    me = str(Path(__file__).resolve())
    with GroundLink(port=ground, tlog_path=Path(tmp) / f"stall{period_s}.tlog", key=KEY) as link:
        cpu0 = time.process_time()
        plant_proc = subprocess.Popen([sys.executable, me, "--role", "plant", "--port", str(plant), "--peer",
                                       str(fcs), "--ground", str(ground), "--steps", str(steps)],
                                      stdout=subprocess.PIPE, text=True)
        time.sleep(0.5)  # the plant end binds before the FCS end says it is ready
        fcs_proc = subprocess.Popen([sys.executable, me, "--role", "fcs", "--port", str(fcs), "--peer", str(plant),
                                     "--ground", str(ground), "--steps", str(steps)])
        stdout, _ = plant_proc.communicate(timeout=300)
        fcs_proc.wait(timeout=30)
        link.wait_until(lambda: link.stats.datagrams_received >= steps, timeout_s=10.0)
        cpu = time.process_time() - cpu0
        stats = link.stats
    assert stats.rejected_packets == 0 and stats.lost_packets == 0, stats
    result = json.loads(stdout)
    result["ground_us_per_datagram"] = cpu / max(stats.datagrams_received, 1) * 1e6
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--role", choices=["plant", "fcs"])
    parser.add_argument("--port", type=int)
    parser.add_argument("--peer", type=int)
    parser.add_argument("--ground", type=int)
    args = parser.parse_args(argv)
    if args.role:
        return role(args.role, args.port, args.peer, args.ground, args.steps)
    runs: dict[float, list[dict[str, float]]] = {p: [] for p in PERIODS_S}
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            order = PERIODS_S if r % 2 == 0 else PERIODS_S[::-1]
            got = {period: run_once(period, args.steps, tmp) for period in order}
            for period in order:
                runs[period].append(got[period])
            ratios.append(got[PERIODS_S[1]]["mean"] / got[PERIODS_S[0]]["mean"])
            print(f"round {r + 1}: " + "  ".join(
                f"{p * 1e3:g} ms: mean {got[p]['mean']:.0f} median {got[p]['median']:.0f} p99 {got[p]['p99']:.0f} us, "
                f"ground {got[p]['ground_us_per_datagram']:.0f} us/datagram" for p in PERIODS_S), flush=True)
    print(f"plant step period, us (medians of {args.rounds} rounds x {args.steps} steps):")
    for period in PERIODS_S:
        med = {key: statistics.median(run[key] for run in runs[period]) for key in runs[period][0]}
        print(f"  receiver polls every {period * 1e3:g} ms: mean {med['mean']:7.1f}  median {med['median']:7.1f}  "
              f"p99 {med['p99']:7.1f}  ground CPU {med['ground_us_per_datagram']:5.1f} us/datagram")
    print(f"  ratio of the mean period, 1 ms / 5 ms (same round): median {statistics.median(ratios):.3f} "
          f"(range {min(ratios):.3f}-{max(ratios):.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
