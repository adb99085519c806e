"""CPU of the FCS's step telemetry in process: ``TelemetryEncoder.step`` (the due streams as ``(cls, values)``) and
the ground codec's ``encode_all`` (framing, CRC, signing), for a CA2 step with a control output, signed.

Run from the repository root::

    python tools/bench_telemetry_step.py [--number 2000] [--repeats 7]

CPU time of this process (``time.process_time``), not wall time: on a machine shared with other work the wall
clock mostly measures the others. Medians over the repeats, microseconds per step; run it beside another checkout
(interleaved) for a before/after.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import timeit
from pathlib import Path
from types import SimpleNamespace

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from fcs.allocation import make_allocator  # noqa: E402
from fcs.config import load_fcs, load_vehicle  # noqa: E402
from fcs.mavlink.telemetry import StepRecord, TelemetryEncoder, TelemetryRates  # noqa: E402
from plumbing.wire import Codec  # noqa: E402

KEY = bytes(range(32))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    vehicle = load_vehicle(REPO / "configs" / "vehicles" / "paper.toml")
    allocator = make_allocator("ca2", vehicle, load_fcs(REPO / "configs" / "fcs.toml"))
    allocator.reset(vehicle.hover_trim())
    for _ in range(50):
        result = allocator.allocate(np.array([1.0, -9.0, 0.1]))
    control = SimpleNamespace(x_ref_m=1.0, h_ref_m=1000.0, vx_ref_m_per_s=0.5, vz_ref_m_per_s=-0.1,
                              theta_ref_rad=0.02, q_ref_rad_per_s=0.01)
    state = np.array([1.0, 0.1, 0.01, 0.02, 5.0, -1000.0])
    total = 3 * args.number * (args.repeats + 1)
    records = iter([StepRecord(t_s=0.01 * k, state_time_usec=10_000 * k, state=state, control=control,
                               allocation=result, command_u=result.u, armed=True, mode=3, faults=0)
                    for k in range(1, total + 1)])
    encoder, rates, codec = TelemetryEncoder(vehicle.u_min, vehicle.u_max), TelemetryRates(), Codec(1, 1, key=KEY)

    def encode() -> list:
        return encoder.step(next(records), rates, 60, 0, 0, plant_reachable=True)

    messages = encode()

    def frame() -> bytes:
        return b"".join(codec.encode_all(messages))

    def packed() -> bytes:
        return codec.encode_packed(messages)[0]

    def both() -> bytes:
        return codec.encode_packed(encode())[0]

    print(f"FCS step telemetry, {len(messages)} messages, signed: us CPU per step (median of {args.repeats} x "
          f"{args.number})")
    codec.prepare_packed()
    for name, fn in (("TelemetryEncoder.step", encode), ("Codec.encode_all", frame), ("Codec.encode_packed", packed),
                     ("encoder + packed", both)):
        times = timeit.repeat(fn, number=args.number, repeat=args.repeats, timer=time.process_time)
        print(f"  {name:22s} {statistics.median(times) / args.number * 1e6:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
