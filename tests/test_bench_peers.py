"""tools/bench_realtime.py's peers, the bare pymavlink tick and the bare socket tick: each times every tick it is
asked for, back to back and after its sleeps, and the socket tick leaves no socket behind (TIM-8, TIM-15)."""

from __future__ import annotations

import math
import os

from tools import bench_realtime as bench


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_the_bare_ticks_time_each_tick_asked_for_and_the_socket_tick_closes_its_sockets() -> None:
    warm, after, state_bytes, answer_bytes = bench.bare_tick(ticks=4)
    assert len(warm) == len(after) == 4
    # The plant's step datagram (ACTUATOR_OUTPUT_STATUS + ODOMETRY) and the answer, both signed frames.
    assert state_bytes > 2 * (12 + 13) and answer_bytes > 12 + 13
    before = _open_fds()
    socket_warm, socket_after = bench.bare_socket_tick(state_bytes, answer_bytes, ticks=4)
    assert _open_fds() == before
    assert len(socket_warm) == len(socket_after) == 4
    assert all(math.isfinite(t) and t >= 0.0 for t in warm + after + socket_warm + socket_after)
