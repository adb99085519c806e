"""Bounds on what an authenticated ground peer can fill (issue: no input ends the FCS): the timed queue's
capacity and the failsafe's reserved slot, the effect-time horizon, far-future setpoints and the ground-loss hold.
In process, fake monotonic clock (times passed in)."""

from __future__ import annotations

import pytest

from fcs.app import FlightControlApp
from fcs.faults import Fault
from fcs.mavlink.commander import (HOLD_WAITS_FOR_S, MAV_CMD_DO_SET_MODE, MAV_CMD_INJECT_FAILURE)
from fcs.setpoints import MAX_EFFECT_AHEAD_S, PositionSetpoint, SetpointError, TimedQueue
from fcs.step.guidance import PositionHold
from tests.fcs.test_app import Loop, acks, cmd

CLIMB = PositionSetpoint(x_m=None, h_m=1010.0, x_rate_m_per_s=None, h_rate_m_per_s=2.0)


def _texts(messages: list) -> str:
    return " ".join(getattr(m, "text", "") for m in messages)


def test_queue_refuses_at_its_capacity_but_keeps_the_reserve_for_the_fcs_own_items() -> None:
    queue: TimedQueue[str] = TimedQueue(capacity=3, reserve=1)
    for k in range(3):
        queue.push(float(k), f"ground {k}")
    with pytest.raises(SetpointError, match="queue full"):
        queue.push(0.0, "one too many")
    assert len(queue) == 3
    queue.push(0.0, "hold", own=True)             # the reserved slot
    with pytest.raises(SetpointError, match="queue full"):
        queue.push(0.0, "hold again", own=True)   # the reserve is bounded too
    assert len(queue) == 4 and [e.item for e in queue.pop_due(0.0)] == ["ground 0", "hold"]
    assert queue.count(lambda item: True) == 2 and queue.count(lambda item: True, due_by_s=1.5) == 1


def test_far_future_effect_times_are_refused_on_receipt_and_queue_nothing() -> None:
    loop = Loop()
    app = loop.app
    loop.run(0.2)
    for k in range(50):                           # the flood: time_boot_ms = 4e9
        answer = app.submit(4e6 + k, CLIMB)
        assert "more than 3600 s ahead" in _texts(answer)
    assert len(app.queue) == 0 and app.faults.is_set(Fault.SETPOINT_REJECTED)
    app.submit(MAX_EFFECT_AHEAD_S, CLIMB)      # now is 0.2 s: just inside the horizon, queued
    assert len(app.queue) == 1
    declare = cmd(MAV_CMD_INJECT_FAILURE, 101.0, 1.0, 1.0, 0.0, 4e6, 1.0)   # FCS-only, far ahead
    answer = app.command(declare, plant_reachable=True)
    assert acks(answer) == [2] and "ahead" in _texts(answer) and len(app.queue) == 1


def test_a_full_queue_refuses_commands_with_an_ack_and_never_raises() -> None:
    loop = Loop()
    app = loop.app
    loop.run(0.2)
    capacity = app.queue.capacity
    for k in range(capacity):                     # fill it with valid setpoints inside the horizon
        app.submit(100.0 + k * 0.5, CLIMB)
    assert len(app.queue) == capacity
    answer = app.submit(50.0, CLIMB)
    assert "queue full" in _texts(answer) and len(app.queue) == capacity
    answer = app.command(cmd(MAV_CMD_DO_SET_MODE, 1.0, 1.0), plant_reachable=True)
    assert acks(answer) == [1] and "DO_SET_MODE refused: setpoint queue full" in _texts(answer)  # TEMPORARILY_REJECTED
    answer = app.command(cmd(MAV_CMD_INJECT_FAILURE, 101.0, 1.0, 1.0, 0.0, 1.0, 1.0), plant_reachable=True)
    assert acks(answer) == [1] and "INJECT_FAILURE refused: setpoint queue full" in _texts(answer)
    loop.run(0.2)                                 # flies on
    assert app.armed and len(app.queue) == capacity


def test_ground_loss_hold_takes_its_slot_in_a_full_queue_and_far_setpoints_do_not_defer_it() -> None:
    loop = Loop()
    app = FlightControlApp(loop.vehicle, loop.config, armed=True, realtime=True)
    loop.app = app
    app.ground_heartbeat(0.0)
    loop.run(0.5)
    for k in range(app.queue.capacity):           # every slot taken, all due after the hold's wait
        app.submit(0.5 + HOLD_WAITS_FOR_S + 1.0 + k * 0.1, CLIMB)
    assert len(app.queue) == app.queue.capacity
    app.watch_ground_link(10.0)                   # lost (10 s > 5 s): the hold, at once
    assert app.faults.is_set(Fault.GROUND_LINK_LOST) and app.faults.is_set(Fault.FAILSAFE_HOLD)
    assert app.queue.count(lambda item: isinstance(item, PositionHold)) == 1
    assert len(app.queue) == app.queue.capacity + 1
    loop.step()                                   # the hold applies
    assert app.queue.count(lambda item: isinstance(item, PositionHold)) == 0


def test_a_setpoint_due_soon_still_defers_the_hold() -> None:
    loop = Loop()
    app = FlightControlApp(loop.vehicle, loop.config, armed=True, realtime=True)
    loop.app = app
    app.ground_heartbeat(0.0)
    loop.run(0.5)
    app.submit(0.5 + HOLD_WAITS_FOR_S - 1.0, CLIMB)
    app.watch_ground_link(10.0)
    assert app.faults.is_set(Fault.GROUND_LINK_LOST) and not app.faults.is_set(Fault.FAILSAFE_HOLD)


def test_a_flood_of_valid_frames_is_handed_on_a_bounded_batch_per_poll_and_none_is_lost() -> None:
    import select
    import socket

    from fcs.mavlink.endpoint import MAX_ACCEPTED_DATAGRAM, MAX_FRAMES_PER_POLL, MavSocket
    from plumbing.dialect import mavlink2
    from plumbing.wire import Codec

    key = bytes(range(32))
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    fcs = MavSocket(f"udpin:127.0.0.1:{port}", key=key)
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    codec = Codec(255, 190, key=key)
    heartbeat = (mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 0, 4, 3)
    try:
        sent = 0
        for _ in range(40):                       # 40 datagrams of 10 signed HEARTBEATs each
            ground.sendto(b"".join(codec.encode(*heartbeat) for _ in range(10)), ("127.0.0.1", port))
            sent += 10
        ground.sendto(b"".join(codec.encode(*heartbeat) for _ in range(MAX_ACCEPTED_DATAGRAM // 20)),
                      ("127.0.0.1", port))            # one datagram too long: dropped unparsed
        select.select([fcs], [], [], 5.0)
        batches = []
        for _ in range(200):                      # bounded: the datagrams are on loopback already
            got = fcs.receive()
            if not got and not fcs.pending and not select.select([fcs], [], [], 0.05)[0]:
                break
            batches.append(len(got))
        assert max(batches) == MAX_FRAMES_PER_POLL and all(b <= MAX_FRAMES_PER_POLL for b in batches)
        assert sum(batches) == sent == fcs.received and fcs.oversize == 1
        assert fcs.codec.rx.replayed == 0 and fcs.rejected == 1
        forged = Codec(255, 190, key=bytes(32))   # the wrong key: every frame refused, yet each costs a read
        for _ in range(3 * MAX_FRAMES_PER_POLL):
            ground.sendto(forged.encode(*heartbeat), ("127.0.0.1", port))
        select.select([fcs], [], [], 5.0)
        assert fcs.receive() == [] and fcs.codec.rx.bad_signature == MAX_FRAMES_PER_POLL  # one poll's reads only
    finally:
        fcs.close()
        ground.close()
