"""CPU per datagram of the vtol-sim ground receiver (ground/link_endpoint.py) against pymavlink parsing the same datagrams.

Run from the repository root::

    python tools/bench_ground_link.py [--steps 2000] [--repeats 7]

The datagrams are one FCS telemetry step each (14 signed MAVLink 2 packets, as the FCS sends them at 100 Hz, the
step's FCS time advancing), made beforehand. Timed: ``GroundLink._handle_datagram`` (signature check per packet,
pinning, one tlog write per datagram into a temporary file, sequence counting, the newest raw packet of each kind
kept) on every datagram, and in the same run pymavlink's ``MAVLink.parse_buffer`` on the same datagrams with
signing checked (what a pymavlink ground station spends to decode them). Medians over the repeats, in
microseconds per datagram, and the ratio pymavlink / ours.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from plumbing.wire import Codec  # noqa: E402
from ground.link import GroundLink  # noqa: E402
from plumbing.dialect import mavlink2  # noqa: E402

KEY = bytes(range(32))
FCS_ADDRESS = ("127.0.0.1", 9)  # the address the datagrams "come from" (discard port: the link's heartbeat goes nowhere)


def telemetry_step(k: int) -> list[tuple[type, tuple]]:
    """The 14 messages of one FCS telemetry step at step ``k`` (values as fcs/telemetry.py sends them)."""
    ms, us = 10 * k, 10_000 * k
    step = [(mavlink2.MAVLink_heartbeat_message, (22, 0, 129, 0, 4, 3)),
            (mavlink2.MAVLink_sys_status_message, (0, 0, 0, 60, 0xFFFF, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
            (mavlink2.MAVLink_attitude_message, (ms, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0)),
            (mavlink2.MAVLink_local_position_ned_message, (ms, 1.0, 0.0, -1000.0, 0.5, 0.0, -0.1)),
            (mavlink2.MAVLink_position_target_local_ned_message,
             (ms, 1, 0b110111000000, 1.0, 0.0, -1000.0, 0.5, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0)),
            (mavlink2.MAVLink_attitude_target_message, (ms, 7, [1.0, 0.0, 0.02, 0.0], 0.0, 0.01, 0.0, 0.0)),
            (mavlink2.MAVLink_actuator_output_status_message, (us, 4, [2.5, 2.4, 1.5, 1.6] + [0.0] * 28)),
            (mavlink2.MAVLink_debug_vect_message, (b"TAU_C", us, 1.0, -9.8, 0.1)),
            (mavlink2.MAVLink_debug_vect_message, (b"TAU_A", us, 1.0, -9.8, 0.1))]
    step += [(mavlink2.MAVLink_named_value_int_message, (ms, name, 3))
             for name in (b"CA_ITER", b"CA_WSET", b"CA_WRATE", b"CA_CONV", b"FAULTS")]
    return step


def free_port() -> int:
    """A UDP port on 127.0.0.1 that is free now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    ours: list[float] = []
    theirs: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            fcs = Codec(1, 1, key=KEY)  # a fresh stream each repeat: never a replay
            datagrams = [b"".join(fcs.encode_all(telemetry_step(k))) for k in range(args.steps)]
            with GroundLink(port=free_port(), tlog_path=Path(tmp) / f"bench{repeat}.tlog", key=KEY) as link:
                t0 = time.process_time()
                for data in datagrams:  # as the receiver thread hands them over (nothing else arrives)
                    link._handle_datagram(data, FCS_ADDRESS)
                ours.append((time.process_time() - t0) / args.steps)
                stats = link.stats
            assert stats.packets_received == 14 * args.steps and stats.rejected_packets == 0, stats
            reader = mavlink2.MAVLink(None)
            reader.signing.secret_key = KEY  # checks signatures, as a signing ground station does
            t0 = time.process_time()
            for data in datagrams:
                assert len(reader.parse_buffer(data)) == 14
            theirs.append((time.process_time() - t0) / args.steps)
    o, t = statistics.median(ours) * 1e6, statistics.median(theirs) * 1e6
    print(f"ground receiver, signed telemetry step (14 packets per datagram), us CPU per datagram (median of "
          f"{args.repeats} x {args.steps}):")
    print(f"  ground.link {o:8.1f}   pymavlink parse_buffer {t:8.1f}   ratio pymavlink / ours {t / o:5.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
