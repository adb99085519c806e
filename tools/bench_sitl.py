"""Benchmark: the plant's CPU per lockstep step against a bare pymavlink exchange measured in the same run.

Three figures, CPU time per 10 ms step (``time.process_time``; median of ``--runs``):

- plant: the plant's own lockstep loop (``sitl.loops.run_lockstep``, unpaced), signed as the stack signs, writing its
  truth log, against an FCS stand-in inside the transport that answers each state at once through the wire codec
  (``plumbing.wire``); the stand-in's own CPU is timed and taken off, so the figure is the plant's: framing and
  signing, dispatch, denormalisation, physics, truth log (no socket: the kernel's share is the same for any
  implementation);
- peer: one end of ``tools/bench_e2e.py``'s floor per step, without socket either: the step's
  ACTUATOR_OUTPUT_STATUS and ODOMETRY built and packed by pymavlink (signed) and one HIL_ACTUATOR_CONTROLS parsed by
  pymavlink: what a bare pymavlink plant costs before it does any physics;
- physics alone: ``Plant.step`` in a loop.

The ratio plant / peer is what to quote (both measured under the same load). ``VTOL_NO_NUMBA=1`` runs the plant's
kernels interpreted.

Usage: ``python tools/bench_sitl.py [--steps 2000] [--runs 5] [--vehicle configs/vehicles/paper.toml]``
"""

from __future__ import annotations

import argparse
import collections
import statistics
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sitl.clock import LockstepPacer, MonotonicClock
from sitl.config import load_vehicle
from sitl.failure_requests import FailureQueue
from sitl.link import LinkCounters, PlantEndpoint, STEP_S
from sitl.loops import LoopSettings, run_lockstep
from plumbing.dialect import mavlink2
from sitl.plant import Plant, hover_trim
from sitl.step_messages import step_messages
from sitl.truthlog import TruthLog
from plumbing.keys import mavutil_timestamp
from plumbing.wire import Codec

KEY = bytes(range(32))
_TIME_USEC = struct.Struct("<Q")  # the first field on the wire of ODOMETRY and HIL_SENSOR


class AnsweringTransport:
    """The FCS's side inside the transport: each state datagram is parsed (signed) and answered at once with
    the same normalised controls; ``cpu_s`` is the time spent doing that (taken off the plant's figure)."""

    peer = ("127.0.0.1", 14560)

    def __init__(self, controls: list[float]) -> None:
        self._codec = Codec(1, 1, key=KEY)
        self._controls = controls + [0.0] * (16 - len(controls))
        self._inbox: collections.deque[bytes] = collections.deque()
        self.cpu_s = 0.0

    def send(self, data: bytes) -> None:
        start = time.process_time()
        last = self._codec.parse(data)[-1]
        time_usec = _TIME_USEC.unpack_from(last.payload)[0]
        self._inbox.append(self._codec.encode(mavlink2.MAVLink_hil_actuator_controls_message, time_usec,
                                              self._controls, 128, 1))
        self.cpu_s += time.process_time() - start

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        return (self._inbox.popleft(), self.peer) if self._inbox else None

    def wait(self, timeout_s: float) -> bool:
        return bool(self._inbox)

    def close(self) -> None:
        self._inbox.clear()


def _trim_controls(vehicle) -> tuple[np.ndarray, list[float]]:  # type: ignore[no-untyped-def]
    _, trim_u = hover_trim(vehicle)
    u_min, u_max = np.array(vehicle.u_min), np.array(vehicle.u_max)
    return trim_u, list(2.0 * (trim_u - u_min) / (u_max - u_min) - 1.0)


def plant_us(vehicle_path: Path, steps: int) -> float:
    """The plant's CPU per step in its lockstep loop (module docstring)."""
    vehicle = load_vehicle(vehicle_path)
    trim_u, controls = _trim_controls(vehicle)
    controls[0] += 0.2  # off trim: the vehicle climbs and pitches, the limits act now and then
    u_min, u_max = np.array(vehicle.u_min), np.array(vehicle.u_max)
    queue = FailureQueue()
    transport = AnsweringTransport(controls)
    endpoint = PlantEndpoint("in-process", u_min, u_max, queue, LinkCounters(), transport=transport, key=KEY)
    settings = LoopSettings(u_min, u_max, np.array(trim_u), duration_s=steps * STEP_S)
    clock = MonotonicClock()
    plant = Plant(vehicle)
    with tempfile.TemporaryDirectory() as tmp:
        recorder = TruthLog(Path(tmp) / "truth.npy", vehicle)
        start = time.process_time()
        counters = run_lockstep(plant, endpoint, queue, settings, LockstepPacer(None, clock), clock,
                                threading.Event(), recorder)
        elapsed = time.process_time() - start
        recorder.close()
    if counters.steps != steps:
        raise RuntimeError(f"ran {counters.steps} steps instead of {steps}")
    return 1e6 * (elapsed - transport.cpu_s) / steps


def peer_us(steps: int) -> float:
    """One end of the pymavlink floor per step (module docstring)."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=25)
    mav.robust_parsing = True
    mav.signing.secret_key = KEY
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = mavutil_timestamp()
    fcs = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    fcs.signing.secret_key = KEY
    fcs.signing.sign_outgoing = True
    fcs.signing.timestamp = mavutil_timestamp()
    controls = [0.5] * 4 + [0.0] * 12
    answers = [fcs.hil_actuator_controls_encode(k * 10_000, controls, 128, 1).pack(fcs) for k in range(steps)]
    state = np.array([0.0, 0.0, 0.0, 0.02, 1.0, -100.0])
    actuators = np.array([4.9, 4.9, 1.5, 1.5])
    start = time.process_time()
    for k in range(steps):
        b"".join(m.pack(mav) for m in step_messages(mav, 2, k * 10_000, state, actuators, None))
        messages = mav.parse_buffer(answers[k]) or []
        if len(messages) != 1:
            raise RuntimeError(f"pymavlink parsed {len(messages)} messages from one answer")
    return 1e6 * (time.process_time() - start) / steps


def physics_us(vehicle_path: Path, steps: int) -> float:
    """``Plant.step`` alone, per step."""
    vehicle = load_vehicle(vehicle_path)
    trim_u, _ = _trim_controls(vehicle)
    plant = Plant(vehicle)
    command = trim_u.copy()
    command[0] += 0.5  # off trim, as in plant_us
    start = time.process_time()
    for _ in range(steps):
        plant.step(command, STEP_S)
    return 1e6 * (time.process_time() - start) / steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--vehicle", type=Path, default=REPO / "configs" / "vehicles" / "paper.toml")
    args = parser.parse_args(argv)
    if args.steps < 1 or args.runs < 1:
        parser.error("--steps and --runs must be >= 1")
    plant_us(args.vehicle, 100)  # kernels loaded, caches warm
    plant, peer, physics = [], [], []
    for _ in range(args.runs):  # interleaved: a change of load hits all three
        plant.append(plant_us(args.vehicle, args.steps))
        peer.append(peer_us(args.steps))
        physics.append(physics_us(args.vehicle, args.steps))
    p, q, r = statistics.median(plant), statistics.median(peer), statistics.median(physics)
    print(f"vehicle {args.vehicle.name}, {args.steps} lockstep steps of 10 ms, CPU per step, "
          f"median of {args.runs} runs")
    print(f"plant (lockstep loop, signed, truth log): {p:7.1f} us  ({min(plant):.1f}-{max(plant):.1f})")
    print(f"peer (pymavlink plant end, no physics):   {q:7.1f} us  ({min(peer):.1f}-{max(peer):.1f})")
    print(f"physics alone (Plant.step):               {r:7.1f} us  ({min(physics):.1f}-{max(physics):.1f})")
    print(f"plant / peer: {p / q:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
