"""Encode / decode time of the hot sim-link messages: the wire codec (plumbing/wire.py) vs pymavlink.

Each figure is the median over ``--repeats`` runs of ``--number`` calls, in microseconds per message, and
the ratio pymavlink / ours measured in the same run. Signed (a 32-byte key) and unsigned. Last, one step of the
FCS's ground telemetry framed from values (``Codec.encode_all``, the FCS's path), from pymavlink message objects
through the codec (``Codec.pack``, the FCS's path before), and by pymavlink itself.

    python tools/bench_codec.py [--number 5000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from plumbing.dialect import mavlink2  # noqa: E402  (after the path set-up, a script)

from plumbing.wire import Codec  # noqa: E402

KEY = bytes(range(32))
NAN21 = [math.nan] * 21
MESSAGES = {
    "ODOMETRY": (mavlink2.MAVLink_odometry_message,
                 (10_000, 1, 12, 1.5, 0.0, -1000.0, [1.0, 0.0, 0.01, 0.0], 0.5, 0.0, -0.1, 0.0, 0.02, 0.0,
                  NAN21, NAN21, 0, 0, 0)),
    "ACTUATOR_OUTPUT_STATUS": (mavlink2.MAVLink_actuator_output_status_message,
                               (10_000, 4, [2.5, 2.4, 1.5, 1.6] + [0.0] * 28)),
    "HIL_ACTUATOR_CONTROLS": (mavlink2.MAVLink_hil_actuator_controls_message,
                              (10_000, [0.1, -0.2, 0.3, 0.4] + [0.0] * 12, 128, 1)),
    "HIL_SENSOR": (mavlink2.MAVLink_hil_sensor_message,
                   (10_000, 0.1, 0.0, -9.8, 0.0, 0.01, 0.0, 0.2, 0.0, 0.4, 898.0, 0.0, 1000.0, 20.0, 0x1FFF, 0)),
    "DEBUG_VECT": (mavlink2.MAVLink_debug_vect_message, (b"TAU_C", 10_000, 1.0, -9.8, 0.1)),
}


def _median_us(fn, number: int, repeats: int) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeats)) / number * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    print(f"{'message':24s} {'signing':8s} {'encode ours':>11s} {'pymavlink':>10s} {'ratio':>6s} "
          f"{'decode ours':>11s} {'pymavlink':>10s} {'ratio':>6s}   (us per message, medians)")
    for signed in (False, True):
        key = KEY if signed else None
        for name, (cls, values) in MESSAGES.items():
            tx = Codec(1, 25, key=key)
            mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=25)
            reader = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
            if key is not None:
                for m in (mav, reader):
                    m.signing.secret_key = key
                    m.signing.link_id = 0
                    m.signing.timestamp = tx.timestamp
                mav.signing.sign_outgoing = True
            enc_ours = _median_us(lambda: tx.encode(cls, *values), args.number, args.repeats)
            enc_theirs = _median_us(lambda: cls(*values).pack(mav), args.number, args.repeats)
            # a fresh frame per decode (signed: increasing timestamps, never a replay), made beforehand
            frames = iter([tx.encode(cls, *values) for _ in range(2 * (args.repeats + 1) * args.number)])
            rx = Codec(1, 1, key=key)
            assert rx.parse(next(frames))[0].message().get_type() == reader.parse_buffer(next(frames))[0].get_type()
            dec_ours = _median_us(lambda: rx.parse(next(frames))[0].message(), args.number, args.repeats)
            dec_theirs = _median_us(lambda: reader.parse_buffer(next(frames))[0], args.number, args.repeats)
            print(f"{name:24s} {'signed' if signed else 'unsigned':8s} {enc_ours:11.2f} {enc_theirs:10.2f} "
                  f"{enc_theirs / enc_ours:6.1f} {dec_ours:11.2f} {dec_theirs:10.2f} {dec_theirs / dec_ours:6.1f}")
    # one step of FCS -> ground telemetry (14 messages) as (cls, values) pairs, as fcs.mavlink.telemetry makes them
    step = [(mavlink2.MAVLink_heartbeat_message, (22, 0, 129, 0, 4, 3)),
            (mavlink2.MAVLink_sys_status_message, (0, 0, 0, 60, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
            (mavlink2.MAVLink_attitude_message, (1000, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0)),
            (mavlink2.MAVLink_local_position_ned_message, (1000, 1.0, 0.0, -1000.0, 0.5, 0.0, -0.1)),
            (mavlink2.MAVLink_position_target_local_ned_message,
             (1000, 1, 0b110111000000, 1.0, 0.0, -1000.0, 0.5, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0)),
            (mavlink2.MAVLink_attitude_target_message, (1000, 7, [1.0, 0.0, 0.02, 0.0], 0.0, 0.01, 0.0, 0.0)),
            (mavlink2.MAVLink_actuator_output_status_message, (10_000, 4, [2.5, 2.4, 1.5, 1.6] + [0.0] * 28)),
            (mavlink2.MAVLink_debug_vect_message, (b"TAU_C", 10_000, 1.0, -9.8, 0.1)),
            (mavlink2.MAVLink_debug_vect_message, (b"TAU_A", 10_000, 1.0, -9.8, 0.1))]
    step += [(mavlink2.MAVLink_named_value_int_message, (1000, name, 3))
             for name in (b"CA_ITER", b"CA_WSET", b"CA_WRATE", b"CA_CONV", b"FAULTS")]
    number = max(args.number // 10, 1)
    print(f"{'telemetry step':24s} {'signing':8s} {'from values':>11s} {'objects':>10s} {'ratio':>6s} "
          f"{'pymavlink':>10s} {'ratio':>6s}   (us per step of {len(step)} messages, medians)")
    for signed in (False, True):
        key = KEY if signed else None
        tx = Codec(1, 1, key=key)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        if key is not None:
            mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.timestamp = key, True, 0
        for frame, (cls, values) in zip(Codec(1, 1, key=key, wall_s=lambda: 0.0).encode_all(step), step):
            assert frame == cls(*values).pack(mav)  # the same bytes (pymavlink's seq and timestamp kept in step)
            mav.seq += 1
        ours = _median_us(lambda: b"".join(tx.encode_all(step)), number, args.repeats)
        objects = _median_us(lambda: b"".join([tx.pack(cls(*values)) for cls, values in step]), number, args.repeats)
        theirs = _median_us(lambda: b"".join([cls(*values).pack(mav) for cls, values in step]), number, args.repeats)
        print(f"{'':24s} {'signed' if signed else 'unsigned':8s} {ours:11.2f} {objects:10.2f} {objects / ours:6.1f} "
              f"{theirs:10.2f} {theirs / ours:6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
