"""Benchmark: lockstep SITL speed of the plant against an instant in-process peer.

The plant's own lockstep loop (``sitl.link.run_lockstep``, unpaced: ``--speed max``) runs against a peer
that answers every state at once with the hover trim, in two forms:

- instant: the peer sits inside the connection object and answers synchronously (real MAVLink encoding and
  decoding on both sides, no socket, no thread): the plant's own cost per step;
- loopback: a peer thread in the same process on a loopback UDP socket (adds the kernel and thread hand-offs).

Printed as real-time factors (simulated seconds per wall-clock second), median of a few runs, next to the
physics alone (``Plant.step`` in a loop, measured in the same run) so the link's share is visible.

Usage: ``python tools/bench_sitl.py [--steps 2000] [--runs 5] [--vehicle configs/vehicles/paper.toml]``
"""

from __future__ import annotations

import argparse
import collections
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

from sitl.mav import mavlink2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sitl.clock import LockstepPacer, MonotonicClock
from sitl.config import load_vehicle
from sitl.link import (
    STEP_S,
    FailureQueue,
    LinkCounters,
    LoopSettings,
    PlantEndpoint,
    run_lockstep,
)
from sitl.plant import Plant, hover_trim


class InstantTransport:
    """A transport whose peer answers inside ``send``: each ODOMETRY gets its HIL_ACTUATOR_CONTROLS at once."""

    peer = ("127.0.0.1", 14560)

    def __init__(self, controls: list[float]) -> None:
        self._peer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._peer.robust_parsing = True
        self._controls = controls + [0.0] * (16 - len(controls))
        self._inbox: collections.deque[bytes] = collections.deque()

    def send(self, data: bytes) -> None:
        for message in self._peer.parse_buffer(data) or []:
            if message.get_type() == "ODOMETRY":
                answer = mavlink2.MAVLink_hil_actuator_controls_message(message.time_usec, self._controls, 128, 1)
                self._inbox.append(answer.pack(self._peer))

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        return (self._inbox.popleft(), self.peer) if self._inbox else None

    def wait(self, timeout_s: float) -> bool:
        return bool(self._inbox)

    def close(self) -> None:
        self._inbox.clear()


class InstantPeer(threading.Thread):
    """Answers every ODOMETRY at once with fixed normalised controls (sysid 1, compid 1)."""

    def __init__(self, controls: list[float]) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.controls = controls + [0.0] * (16 - len(controls))
        self.stop_event = threading.Event()
        self.answers = 0

    def run(self) -> None:
        parser = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        parser.robust_parsing = True
        while not self.stop_event.is_set():
            try:
                data, address = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for message in parser.parse_buffer(data) or []:
                if message.get_type() == "ODOMETRY":
                    answer = mavlink2.MAVLink_hil_actuator_controls_message(message.time_usec, self.controls, 128, 1)
                    self.sock.sendto(answer.pack(parser), address)
                    self.answers += 1

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=2.0)
        self.sock.close()


def lockstep_rtf(vehicle_path: Path, steps: int, loopback: bool) -> float:
    """Real-time factor of one unpaced lockstep run of ``steps`` steps against the instant peer
    (in the connection, or on a loopback socket in a thread)."""
    vehicle = load_vehicle(vehicle_path)
    _, trim_u = hover_trim(vehicle)
    u_min, u_max = np.array(vehicle.u_min), np.array(vehicle.u_max)
    controls = list(2.0 * (trim_u - u_min) / (u_max - u_min) - 1.0)
    queue = FailureQueue()
    peer: InstantPeer | None = None
    if loopback:
        peer = InstantPeer(controls)
        peer.start()
        endpoint = PlantEndpoint(f"udpout:127.0.0.1:{peer.port}", u_min, u_max, queue, LinkCounters())
    else:
        endpoint = PlantEndpoint("instant", u_min, u_max, queue, LinkCounters(), transport=InstantTransport(controls))
    settings = LoopSettings(u_min, u_max, np.array(trim_u), duration_s=steps * STEP_S)
    clock = MonotonicClock()
    try:
        plant = Plant(vehicle)
        start = time.perf_counter()
        counters = run_lockstep(plant, endpoint, queue, settings, LockstepPacer(None, clock), clock,
                                threading.Event())
        elapsed = time.perf_counter() - start
    finally:
        endpoint.close()
        if peer is not None:
            peer.close()
    if counters.steps != steps or counters.resends:
        raise RuntimeError(f"ran {counters.steps} steps ({counters.resends} resends) instead of {steps}")
    return steps * STEP_S / elapsed


def physics_rtf(vehicle_path: Path, steps: int) -> float:
    """Real-time factor of ``Plant.step`` alone (the same steps, no link)."""
    vehicle = load_vehicle(vehicle_path)
    _, trim_u = hover_trim(vehicle)
    plant = Plant(vehicle)
    start = time.perf_counter()
    for _ in range(steps):
        plant.step(trim_u, STEP_S)
    return steps * STEP_S / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--vehicle", type=Path, default=REPO / "configs" / "vehicles" / "paper.toml")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.runs < 1:
        parser.error("--steps and --runs must be >= 1")
    instant = [lockstep_rtf(args.vehicle, args.steps, loopback=False) for _ in range(args.runs)]
    loopback = [lockstep_rtf(args.vehicle, args.steps, loopback=True) for _ in range(args.runs)]
    physics = [physics_rtf(args.vehicle, args.steps) for _ in range(args.runs)]
    print(f"vehicle {args.vehicle.name}, {args.steps} steps of 10 ms, median of {args.runs} runs")
    physics_median = statistics.median(physics)
    for label, runs in (("lockstep, instant in-process peer", instant), ("lockstep, loopback peer thread", loopback),
                        ("physics alone (Plant.step)", physics)):
        median = statistics.median(runs)
        print(f"{label:34s}: {median:7.1f} x real time  ({1e3 * STEP_S / median:.3f} ms per step, "
              f"{median / physics_median:.2f} of the physics alone)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
