"""The FCS's links (fcs/mavlink/: link.py, endpoint.py, runtime.py) in-process on loopback: pinned peers, signing,
state plausibility, one datagram per step per direction. The lockstep loop runs in a thread; every wait is on a
socket with a timeout."""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest

from fcs.app import FlightControlApp
from fcs.config import load_fcs, load_vehicle
from fcs.mavlink.endpoint import PLANT_COMPID, PLANT_SYSID, MavSocket
from fcs.mavlink.link import FcsLinks
from fcs.mavlink import runtime
from fcs.mavlink.runtime import FcsRuntime
from plumbing.dialect import mavlink2
from plumbing.stop_event import StopEvent
from plumbing.wire import Codec

PAPER = "configs/vehicles/paper.toml"
KEY = bytes(range(32))
NAN21 = [math.nan] * 21


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    return s


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Rig:
    """A lockstep FCS in a thread, a 'plant' socket and a 'ground' socket."""

    links: FcsLinks
    plant: socket.socket
    ground: socket.socket
    sim_address: tuple[str, int]
    plant_codec: Codec

    def state(self, time_usec: int, codec: Codec | None = None) -> bytes:
        c = codec or self.plant_codec
        status = c.encode(mavlink2.MAVLink_actuator_output_status_message, time_usec, 4, [2.5, 2.5, 1.57, 1.57] + [0.0] * 28)
        odometry = c.encode(mavlink2.MAVLink_odometry_message, time_usec, mavlink2.MAV_FRAME_LOCAL_NED,
                            mavlink2.MAV_FRAME_BODY_FRD, 0.0, 0.0, -1000.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0,
                            0.0, 0.0, NAN21, NAN21, 0, 0, 0)
        return status + odometry

    def answer(self, sock: socket.socket | None = None) -> list[object]:
        """The messages of the next datagram the FCS sends to ``sock`` (the plant by default)."""
        data, _ = (sock or self.plant).recvfrom(65535)
        return mavlink2.MAVLink(None).parse_buffer(data) or []


@contextlib.contextmanager
def running(app: FlightControlApp, key: bytes | None = None) -> Iterator[Rig]:
    """``app`` as a lockstep FCS in a thread, its plant and ground sockets; all closed and the thread ended after."""
    ground = _socket()
    sim_port = _free_port()
    sim = MavSocket(f"udpin:127.0.0.1:{sim_port}", key=key, accept_ids=frozenset({(PLANT_SYSID, PLANT_COMPID)}))
    gcs = MavSocket(f"udpout:127.0.0.1:{ground.getsockname()[1]}", key=key)
    links = FcsLinks(app, sim, gcs)
    stop = StopEvent()
    thread = threading.Thread(target=FcsRuntime(links, stop).run_lockstep, daemon=True)
    thread.start()
    plant = _socket()
    try:
        yield Rig(links, plant, ground, ("127.0.0.1", sim_port), Codec(PLANT_SYSID, PLANT_COMPID, key=key))
    finally:
        stop.set()
        thread.join(timeout=5.0)
        sim.close()
        gcs.close()
        plant.close()
        ground.close()
        stop.close()
    assert not thread.is_alive()


@pytest.fixture(params=[None, KEY], ids=["unsigned", "signed"])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    with running(FlightControlApp(load_vehicle(PAPER), load_fcs("configs/fcs.toml"), armed=True), request.param) as r:
        yield r


def test_a_stop_ends_the_lockstep_wait_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """The loop waits on its sockets in slices (WAIT_SLICE_S) and checks the stop between them; a StopEvent wakes
    the slice in progress (plumbing/stop_event.py). With a slice longer than the join below, only the wake can end
    the loop in time."""
    monkeypatch.setattr(runtime, "WAIT_SLICE_S", 120.0)
    ground = _socket()
    app = FlightControlApp(load_vehicle(PAPER), load_fcs("configs/fcs.toml"), armed=True)
    sim = MavSocket(f"udpin:127.0.0.1:{_free_port()}", accept_ids=frozenset({(PLANT_SYSID, PLANT_COMPID)}))
    gcs = MavSocket(f"udpout:127.0.0.1:{ground.getsockname()[1]}")
    stop = StopEvent()
    thread = threading.Thread(target=FcsRuntime(FcsLinks(app, sim, gcs), stop).run_lockstep, daemon=True)
    try:
        thread.start()
        ground.recvfrom(65535)  # its first housekeeping sent the idle heartbeat: the loop is in its wait now
        stop.set()
        thread.join(timeout=10.0)
        assert not thread.is_alive()
    finally:
        stop.set()
        thread.join(timeout=1.0)  # a daemon thread: a failed wake leaves it behind, not the test waiting on it
        sim.close()
        gcs.close()
        ground.close()
        stop.close()


def _time(messages: list[object]) -> int:
    (answer,) = [m for m in messages if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    return int(answer.time_usec)


def test_one_datagram_per_step_each_way_pinned_plant_and_time_jumps_dropped(rig: Rig) -> None:
    rig.plant.sendto(rig.state(0), rig.sim_address)
    first = rig.answer()
    assert [m.get_type() for m in first] == ["HIL_ACTUATOR_CONTROLS"] and _time(first) == 0
    telemetry = rig.answer(rig.ground)
    while [m.get_type() for m in telemetry] == ["HEARTBEAT"]:  # the idle heartbeat of wall time
        telemetry = rig.answer(rig.ground)
    # the step's whole telemetry in one datagram
    kinds = [m.get_type() for m in telemetry]
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ACTUATOR_OUTPUT_STATUS", "DEBUG_VECT"} <= set(kinds)
    assert len(kinds) >= 10
    # a third process sending valid states (right ids, another address): dropped, never answered
    intruder = _socket()
    try:
        intruder.sendto(rig.state(10_000, Codec(PLANT_SYSID, PLANT_COMPID)), rig.sim_address)
        # the plant's re-send is answered from the cache; then a jump of 1e12 us is dropped; then step 1
        rig.plant.sendto(rig.state(0), rig.sim_address)
        assert _time(rig.answer()) == 0
        rig.plant.sendto(rig.state(10**12), rig.sim_address)
        rig.plant.sendto(rig.state(10_000), rig.sim_address)
        assert _time(rig.answer()) == 10_000
        intruder.settimeout(0.2)
        with pytest.raises(TimeoutError):
            intruder.recvfrom(65535)  # commands only ever go to the pinned plant
    finally:
        intruder.close()
    counters = rig.links.counters
    assert counters.time_jumps == 1 and counters.duplicates == 1 and counters.answers == 3
    assert rig.links.sim.rejected == 2  # the intruder's status + odometry (foreign, or unsigned with a key)


@pytest.mark.parametrize("rig", [KEY], ids=["signed"], indirect=True)
def test_with_a_key_unsigned_states_and_commands_change_nothing(rig: Rig) -> None:
    forger = Codec(PLANT_SYSID, PLANT_COMPID)  # right ids, right address, no key
    rig.plant.sendto(rig.state(0, forger), rig.sim_address)
    rig.plant.sendto(rig.state(0), rig.sim_address)
    assert _time(rig.answer()) == 0
    ground = Codec(255, 190)
    disarm = ground.pack(mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                               0, 21196, 0, 0, 0, 0, 0))
    rig.answer(rig.ground)
    rig.ground.sendto(disarm, rig.links.gcs.local_address)
    rig.plant.sendto(rig.state(10_000), rig.sim_address)
    answer = [m for m in rig.answer() if m.get_type() == "HIL_ACTUATOR_CONTROLS"][0]
    assert answer.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED  # still armed
    assert rig.links.app.armed
    assert rig.links.sim.codec.rx.unsigned == 2  # the forged status + odometry
    assert rig.links.gcs.codec.rx.unsigned == 1  # the forged DISARM


def test_a_signed_plant_frame_re_pins_only_after_the_pinned_plant_went_silent() -> None:
    from fcs.clock import FakeClock

    clock = FakeClock(100.0)
    port = _free_port()
    sim = MavSocket(f"udpin:127.0.0.1:{port}", key=KEY, accept_ids=frozenset({(PLANT_SYSID, PLANT_COMPID)}),
                    clock=clock.now_s)
    old, new = _socket(), _socket()
    codec = Codec(PLANT_SYSID, PLANT_COMPID, key=KEY)
    heartbeat = (mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 0, 3, 3)

    def deliver(sock: socket.socket) -> list[object]:
        sock.sendto(codec.encode(*heartbeat), ("127.0.0.1", port))
        got: list[object] = []
        for _ in range(500):  # the datagram is on loopback already; bounded polling, no sleep
            got = sim.receive()
            if got or sim.foreign:
                return got
            select.select([sim], [], [], 0.01)
        return got

    try:
        assert len(deliver(old)) == 1 and sim.peer == old.getsockname()
        assert deliver(new) == [] and sim.foreign == 1 and sim.peer == old.getsockname()  # the plant is live
        clock.advance(1.5)
        assert len(deliver(new)) == 1 and sim.peer == new.getsockname() and sim.repins == 1  # it restarted
    finally:
        sim.close()
        old.close()
        new.close()


@pytest.mark.parametrize("rig", [None], ids=["unsigned"], indirect=True)
def test_sys_status_on_request_says_whether_a_plant_is_heard_as_the_failure_protocol_does(rig: Rig) -> None:
    """MAV_CMD_REQUEST_MESSAGE(SYS_STATUS) is answered at once, before any step (SYS_STATUS then its ACK, one
    datagram): the motor outputs are unhealthy exactly while a forwarded failure would be TEMPORARILY_REJECTED."""
    ground = Codec(255, 190)
    motors = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS

    def command(number: int, *params: float) -> list[object]:
        """Send COMMAND_LONG ``number``; the messages of the datagram that carries its COMMAND_ACK."""
        values = (list(params) + [0.0] * 7)[:7]
        rig.ground.sendto(ground.pack(mavlink2.MAVLink_command_long_message(1, 1, number, 0, *values)),
                          rig.links.gcs.local_address)
        for _ in range(100):  # idle heartbeats and step telemetry may come first
            messages = rig.answer(rig.ground)
            if any(m.get_type() == "COMMAND_ACK" and m.command == number for m in messages):
                return messages
        raise AssertionError(f"no COMMAND_ACK for {number}")

    def status() -> object:
        messages = [m for m in command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_SYS_STATUS)
                    if m.get_type() != "HEARTBEAT"]
        assert [m.get_type() for m in messages] == ["SYS_STATUS", "COMMAND_ACK"]
        assert messages[1].result == mavlink2.MAV_RESULT_ACCEPTED
        return messages[0]

    stuck = (102.0, 2.0, 2.0, 0.0, 10.0, 0.0)  # tilt 2 STUCK at t = 10 s, in the plant
    assert not status().onboard_control_sensors_health & motors  # no plant yet
    refused = command(mavlink2.MAV_CMD_INJECT_FAILURE, *stuck)
    assert [m.result for m in refused if m.get_type() == "COMMAND_ACK"] == [mavlink2.MAV_RESULT_TEMPORARILY_REJECTED]
    text = "".join(m.text for m in refused if m.get_type() == "STATUSTEXT")  # 50-character chunks
    assert text == "INJECT_FAILURE refused for now: no plant on the simulation link yet"
    rig.plant.sendto(rig.state(0), rig.sim_address)
    assert _time(rig.answer()) == 0  # the plant is heard (and answered): its address is pinned
    assert status().onboard_control_sensors_health & motors
    # Forwarded: IN_PROGRESS at once, the final answer the plant's own (MAVLink's long-running commands).
    in_progress = command(mavlink2.MAV_CMD_INJECT_FAILURE, *stuck)
    assert [m.result for m in in_progress if m.get_type() == "COMMAND_ACK"] == [mavlink2.MAV_RESULT_IN_PROGRESS]
    forwarded = [m for m in rig.answer() if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.param1, m.param3) for m in forwarded] == [(mavlink2.MAV_CMD_INJECT_FAILURE, 102.0, 2.0)]

    def plant_answers(result: int, reason: str = "") -> list[object]:
        """The plant's verdict (after its reason); the ground datagram that carries the final COMMAND_ACK."""
        text = [rig.plant_codec.encode(mavlink2.MAVLink_statustext_message, 4, reason.encode(), 0, 0)] if reason else []
        ack = rig.plant_codec.encode(mavlink2.MAVLink_command_ack_message, mavlink2.MAV_CMD_INJECT_FAILURE, result,
                                     0, 0, 1, 1)
        rig.plant.sendto(b"".join(text) + ack, rig.sim_address)
        for _ in range(100):
            messages = rig.answer(rig.ground)
            if any(m.get_type() == "COMMAND_ACK" for m in messages):
                return messages
        raise AssertionError("no final COMMAND_ACK")

    final = plant_answers(mavlink2.MAV_RESULT_ACCEPTED)
    assert [(m.command, m.result, m.target_system, m.target_component) for m in final
            if m.get_type() == "COMMAND_ACK"] == [(mavlink2.MAV_CMD_INJECT_FAILURE, mavlink2.MAV_RESULT_ACCEPTED,
                                                   255, 190)]
    wrong = command(mavlink2.MAV_CMD_INJECT_FAILURE, 101.0, 4.0, 1.0, 99.0, 10.0, 0.0)  # a factor the plant refuses
    assert [m.result for m in wrong if m.get_type() == "COMMAND_ACK"] == [mavlink2.MAV_RESULT_IN_PROGRESS]
    refused = plant_answers(mavlink2.MAV_RESULT_DENIED, "factor must be in [0, 2] (got 99.0)")
    assert [m.result for m in refused if m.get_type() == "COMMAND_ACK"] == [mavlink2.MAV_RESULT_DENIED]
    assert "".join(m.text for m in refused if m.get_type() == "STATUSTEXT") == (
        "INJECT_FAILURE refused by the plant (result 2): factor must be in [0, 2] (got 99.0)")
    version = [m.get_type() for m in command(mavlink2.MAV_CMD_REQUEST_MESSAGE,
                                             mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION) if m.get_type() != "HEARTBEAT"]
    assert version == ["AUTOPILOT_VERSION", "COMMAND_ACK"]


def test_badly_signed_frames_from_a_peer_never_heard_are_called_a_wrong_key_at_once(caplog) -> None:
    """Plant and ground with another key: the FCS says so on its first housekeeping after they arrive (one log line
    each, ERROR, and a STATUSTEXT), once; with the right key nothing of the kind is said."""
    import logging

    ground = _socket()
    sim_port = _free_port()
    app = FlightControlApp(load_vehicle(PAPER), load_fcs("configs/fcs.toml"))
    sim = MavSocket(f"udpin:127.0.0.1:{sim_port}", key=KEY, accept_ids=frozenset({(PLANT_SYSID, PLANT_COMPID)}))
    gcs = MavSocket(f"udpout:127.0.0.1:{ground.getsockname()[1]}", key=KEY)
    links = FcsLinks(app, sim, gcs)
    plant, station = _socket(), _socket()
    wrong = bytes(32)
    rig = Rig(links, plant, ground, ("127.0.0.1", sim_port), Codec(PLANT_SYSID, PLANT_COMPID, key=wrong))
    station_codec = Codec(255, 190, key=wrong)

    def deliver(sock: socket.socket, data: bytes, endpoint: MavSocket, to: tuple[str, int]) -> None:
        before = endpoint.codec.rx.bad_signature
        sock.sendto(data, to)
        for _ in range(500):  # on loopback already; bounded polling, no sleep
            links.poll(endpoint)
            if endpoint.codec.rx.bad_signature > before:
                return
            select.select([endpoint], [], [], 0.01)
        raise AssertionError("the badly signed datagram never arrived")

    def said() -> list[str]:
        return [r.getMessage() for r in caplog.records if "fail the signature check" in r.getMessage()]

    try:
        with caplog.at_level(logging.ERROR, logger="fcs.mavlink.link"):
            links.housekeeping()
            assert said() == []
            deliver(plant, rig.state(0), sim, rig.sim_address)
            links.housekeeping()
            assert said() == ["frames from the plant arrive but fail the signature check: wrong key? (2 refused; "
                              "every process of a run must load the same key file)"]
            heartbeat = station_codec.encode(mavlink2.MAVLink_heartbeat_message, 6, 8, 0, 0, 0, 3)
            deliver(station, heartbeat, gcs, gcs.local_address)
            deliver(plant, rig.state(10_000), sim, rig.sim_address)
            links.housekeeping()
            assert len(said()) == 2 and said()[1].startswith("frames from the ground arrive but fail the signature")
            texts = []
            for _ in range(50):
                readable, _, _ = select.select([ground], [], [], 0.1)
                if not readable:
                    break
                texts += [m.text for m in rig.answer(ground) if m.get_type() == "STATUSTEXT"]
            joined = "".join(texts)  # STATUSTEXT chunks of 50 characters
            assert joined.count("fail the signature check: wrong key?") == 2
    finally:
        sim.close()
        gcs.close()
        plant.close()
        station.close()
        ground.close()


def test_lockstep_housekeeping_runs_on_its_wall_period_not_once_per_state(rig: Rig) -> None:
    from fcs.mavlink.runtime import HOUSEKEEPING_PERIOD_S

    calls: list[float] = []
    housekeeping = rig.links.housekeeping
    called = threading.Event()

    def counted() -> None:
        calls.append(time.perf_counter())
        called.set()
        housekeeping()

    rig.links.housekeeping = counted  # type: ignore[method-assign]
    start = time.perf_counter()
    steps = 200
    for k in range(steps):
        rig.plant.sendto(rig.state(k * 10_000), rig.sim_address)
        assert _time(rig.answer()) == k * 10_000
    elapsed = time.perf_counter() - start
    during = len(calls)
    assert during <= elapsed / HOUSEKEEPING_PERIOD_S + 2 and during < steps
    called.clear()  # idle: the loop wakes on its wait slice and keeps its wall-time duties
    assert called.wait(timeout=10.0) and len(calls) > during


def _wait(condition: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met within the timeout"
        select.select([], [], [], 0.005)


def test_a_state_gated_before_the_first_arm_is_answered_at_the_arm_not_at_its_re_send() -> None:
    """The plant re-sends its first state with a backoff of up to 0.2 s while the FCS is disarmed; the FCS keeps
    the newest gated state and answers it as soon as it is armed, without waiting for the next re-send."""
    app = FlightControlApp(load_vehicle(PAPER), load_fcs("configs/fcs.toml"), armed=False)
    with running(app) as rig:
        links = rig.links
        _, fcs_address = rig.ground.recvfrom(65535)  # the idle heartbeat: the loop runs
        rig.plant.sendto(rig.state(0), rig.sim_address)
        rig.plant.sendto(rig.state(0), rig.sim_address)  # a re-send, still disarmed
        _wait(lambda: links.counters.gated_states == 2)
        assert links.counters.answers == 0
        arm = Codec(255, 190).encode(mavlink2.MAVLink_command_long_message, 1, 1,
                                     mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0, 0, 0, 0, 0, 0, 0)
        rig.ground.sendto(arm, fcs_address)
        first = rig.answer()  # no further state sent: only the gated one can be answered
        assert _time(first) == 0 and app.armed
        _wait(lambda: links.counters.answers == 1)
        rig.plant.sendto(rig.state(0), rig.sim_address)  # the plant's re-send, in flight meanwhile: the cached answer
        assert _time(rig.answer()) == 0
        _wait(lambda: links.counters.duplicates == 1)
