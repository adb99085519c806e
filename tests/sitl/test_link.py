"""The plant's MAVLink endpoint (sitl.link, sitl.clock): unit tests in-process, lockstep and real time over
loopback against the scripted peer with the plant as its own process."""

from __future__ import annotations

import math
import re
import socket
import threading
from collections.abc import Callable
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.clock import LockstepPacer, RealTimeTicker
from sitl.config import PlantVehicle
from sitl.failure_requests import FailureQueue, FailureRequest, FailureRequestError, make_failure_request
from sitl.failures import FailureKind
from sitl.link import ActuatorAnswer, LinkCounters, PlantEndpoint, denormalise_controls, sim_url_for_instance
from sitl.loops import LoopSettings, command_from_answer
from plumbing.dialect import mavlink2
from tests.sitl.conftest import PlantProcess
from tests.sitl.inprocess import FakeClock, ScriptedTransport, run_in_process
from tests.sitl.peer import STEP_USEC, LockstepPeer, StateSample, normalise

MOTOR = mavlink2.FAILURE_UNIT_SYSTEM_MOTOR
SERVO = mavlink2.FAILURE_UNIT_SYSTEM_SERVO


# ------------------------------------------------------------------------------------------ unit tests


def test_instance_ports() -> None:
    assert sim_url_for_instance(0) == "udpout:127.0.0.1:14560"
    assert sim_url_for_instance(3) == "udpout:127.0.0.1:14620"
    for bad in (-1, 2549, True, 1.0):
        with pytest.raises(ValueError):
            sim_url_for_instance(bad)  # type: ignore[arg-type]


def test_failure_request_validation(paper_vehicle: PlantVehicle) -> None:
    u_min, u_max = paper_vehicle.u_min, paper_vehicle.u_max
    request = make_failure_request(101, 1, 2, 0.0, 1.25, u_min, u_max)
    assert request == FailureRequest("thrust", FailureKind.OFF, 2, 0.0, 1_250_000)
    assert make_failure_request(102, 4, 0, 0.5, math.nan, u_min, u_max) == FailureRequest(
        "tilt", FailureKind.WRONG, 0, 0.5, None
    )
    assert make_failure_request(101, 2, 1, 7.0, -3.0, u_min, u_max).effect_time_usec == 0  # past: at once
    cases = [
        ((100, 1, 1, 0.0, 0.0), mavlink2.MAV_RESULT_UNSUPPORTED),  # battery
        ((101, 3, 1, 0.0, 0.0), mavlink2.MAV_RESULT_UNSUPPORTED),  # GARBAGE
        ((101, 1.5, 1, 0.0, 0.0), mavlink2.MAV_RESULT_UNSUPPORTED),
        ((math.nan, 1, 1, 0.0, 0.0), mavlink2.MAV_RESULT_UNSUPPORTED),
        ((101, 1, 3, 0.0, 0.0), mavlink2.MAV_RESULT_DENIED),  # the paper vehicle has 2 thrusters
        ((101, 1, -1, 0.0, 0.0), mavlink2.MAV_RESULT_DENIED),
        ((101, 1, 0.5, 0.0, 0.0), mavlink2.MAV_RESULT_DENIED),
        ((101, 4, 1, 3.0, 0.0), mavlink2.MAV_RESULT_DENIED),  # WRONG factor beyond 2
        ((101, 5, 1, 0.0, 0.0), mavlink2.MAV_RESULT_DENIED),  # SLOW needs a factor in (0, 1]
        ((101, 5, 1, math.nan, 0.0), mavlink2.MAV_RESULT_DENIED),
        ((101, 1, 1, 0.0, math.inf), mavlink2.MAV_RESULT_DENIED),
    ]
    for params, result in cases:
        with pytest.raises(FailureRequestError) as info:
            make_failure_request(*params, u_min, u_max)
        assert info.value.result == result, params


def test_failure_queue_releases_in_order_at_the_first_step_at_or_after_the_effect_time() -> None:
    queue = FailureQueue()
    late = FailureRequest("thrust", FailureKind.OFF, 1, 0.0, 1_000_000)
    now = FailureRequest("tilt", FailureKind.STUCK, 2, 0.0, None)
    early = FailureRequest("thrust", FailureKind.OK, 1, 0.0, 990_000)
    for request in (late, now, early):
        queue.push(request)
    assert queue.pop_due(0) == [now]
    assert queue.pop_due(980_000) == []
    assert queue.pop_due(990_000) == [early]
    assert queue.pop_due(1_000_000) == [late]
    assert queue.pending == []


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_denormalise_inverts_the_fcs_normalisation(paper_vehicle: PlantVehicle, fractions: list[float]) -> None:
    u_min, u_max = np.asarray(paper_vehicle.u_min), np.asarray(paper_vehicle.u_max)
    u = u_min + np.asarray(fractions) * (u_max - u_min)
    back = denormalise_controls(normalise(u, u_min, u_max), u_min, u_max)
    np.testing.assert_allclose(back, u, rtol=0.0, atol=1e-12)
    assert np.all(back >= u_min) and np.all(back <= u_max)


def test_out_of_range_controls_are_clipped_into_the_limits(paper_vehicle: PlantVehicle) -> None:
    u = denormalise_controls(np.array([1.5, -7.0, 2.0, -1.0]), paper_vehicle.u_min, paper_vehicle.u_max)
    np.testing.assert_allclose(u, [5.7, 0.0, math.radians(100.0), 0.0])


def test_denormalise_maps_the_normalised_range_onto_each_actuator_range(paper_vehicle: PlantVehicle) -> None:
    """-1..1 onto u_min..u_max, against the map in exact rational arithmetic: within a few rounding errors of the
    range inside, exactly u_min at and below -1, exactly u_max at and above 1, never outside the limits."""
    u_min, u_max = np.asarray(paper_vehicle.u_min), np.asarray(paper_vehicle.u_max)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(2000):
        controls = rng.uniform(-1.5, 1.5, 4)
        edge = rng.random(4) < 0.3
        controls[edge] = rng.choice([-1.0, 1.0, 0.0, -0.0, 1.0 + 2e-16, -1.0 - 2e-16], int(edge.sum()))
        u = denormalise_controls(controls, u_min, u_max)
        for c, low, high, value in zip(controls.tolist(), u_min.tolist(), u_max.tolist(), u.tolist()):
            if c <= -1.0:
                assert value == low
            elif c >= 1.0:
                assert value == high
            else:
                exact = Fraction(low) + (Fraction(c) + 1) / 2 * (Fraction(high) - Fraction(low))
                error = abs(float(Fraction(value) - exact))
                worst = max(worst, error / (high - low))
                assert error <= 4e-16 * (high - low) + 1e-300, (c, low, high, value)
            assert low <= value <= high
    assert worst > 0.0  # rounding happened somewhere, and stayed within the bound


def test_disarmed_answer_commands_zero_thrust_and_holds_the_tilts(paper_vehicle: PlantVehicle) -> None:
    settings_ = LoopSettings(np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max), np.array([4.9, 4.9, 1.5, 1.4]))
    held = np.array([3.0, 2.0, 1.2, 1.1])
    answer = ActuatorAnswer(0, np.array([1.0, 1.0, 1.0, 1.0]), armed=False)
    np.testing.assert_array_equal(command_from_answer(answer, held, settings_), [0.0, 0.0, 1.2, 1.1])
    armed = ActuatorAnswer(0, np.array([1.0, -1.0, 1.0, -1.0]), armed=True)
    np.testing.assert_allclose(command_from_answer(armed, held, settings_), [5.7, 0.0, math.radians(100.0), 0.0])


def test_loop_settings_reject_bad_values(paper_vehicle: PlantVehicle) -> None:
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    trim = np.array([4.9, 4.9, 1.5, 1.5])
    with pytest.raises(ValueError):
        LoopSettings(u_min, u_max, trim[:3])
    with pytest.raises(ValueError):
        LoopSettings(u_min, u_max, trim, duration_s=-1.0)
    with pytest.raises(ValueError):
        LoopSettings(u_min, u_max, trim, resend_timeout_s=0.0)
    assert LoopSettings(u_min, u_max, trim, duration_s=1.0).total_steps == 100
    assert LoopSettings(u_min, u_max, trim).total_steps is None


def test_pacer_paces_to_the_speed_factor_and_reanchors_after_a_stall() -> None:
    clock = FakeClock()
    pacer = LockstepPacer(2.0, clock)
    pacer.start(0)
    for step in range(1, 5):
        pacer.wait_for_step(step)
    assert clock.sleeps == pytest.approx([0.005] * 4)  # 10 ms steps at 2x real time
    clock.t_s += 3.0  # the FCS went silent for 3 s
    pacer.wait_for_step(5)
    assert pacer.reanchors == 1
    pacer.wait_for_step(6)
    assert clock.sleeps[-1] == pytest.approx(0.005)  # no burst to catch up
    unpaced_clock = FakeClock()
    unpaced = LockstepPacer(None, unpaced_clock)
    unpaced.start(0)
    for step in range(100):
        unpaced.wait_for_step(step)
    assert unpaced_clock.sleeps == []
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            LockstepPacer(bad, clock)


def test_ticker_keeps_absolute_deadlines() -> None:
    clock = FakeClock()
    ticker = RealTimeTicker(clock)
    ticker.start()
    start = clock.t_s
    clock.t_s += 0.003  # work of tick 0
    ticker.wait_for_tick(1)
    assert clock.t_s == pytest.approx(start + 0.01)
    clock.t_s += 0.035  # a long tick: deadlines 2, 3 and 4 are missed
    ticker.wait_for_tick(2)
    assert ticker.overruns == 1
    ticker.wait_for_tick(5)
    assert clock.t_s == pytest.approx(start + 0.05)  # back on the absolute schedule


def _decoded(messages: list[object]) -> list[object]:
    """Pack with a 1/1 sender and parse back, as the endpoint would receive them."""
    sender = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    buffer = b"".join(message.pack(sender) for message in messages)
    return parser.parse_buffer(buffer) or []


def test_dispatch_counts_and_drops_what_it_cannot_use(paper_vehicle: PlantVehicle) -> None:
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    queue = FailureQueue()
    counters = LinkCounters()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    endpoint = PlantEndpoint(f"udpout:127.0.0.1:{sink.getsockname()[1]}", u_min, u_max, queue, counters)
    try:
        endpoint.expected_time_usec = 20_000
        good = [0.1, -0.2, 0.3, 0.4] + [0.0] * 12
        inputs = _decoded(
            [
                mavlink2.MAVLink_hil_actuator_controls_message(10_000, good, 128, 1),  # stale
                mavlink2.MAVLink_hil_actuator_controls_message(20_000, [math.nan] + good[1:], 128, 1),
                mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),  # not for the plant
                mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 1, 0, 0, 0, 0),
                mavlink2.MAVLink_hil_actuator_controls_message(20_000, good, 0, 1),  # the answer (disarmed)
            ]
        )
        assert len(inputs) == 5
        for message in inputs:
            endpoint.dispatch(message)
        assert (counters.stale_answers, counters.rejected_nonfinite, counters.unexpected) == (1, 1, 2)
        assert counters.dropped == 4
        assert queue.pending == []  # the COMMAND_LONG was addressed to 1/1, not to the plant
        assert endpoint.answer is not None and endpoint.answer.time_usec == 20_000 and not endpoint.answer.armed
        np.testing.assert_allclose(endpoint.answer.controls, good[:4], atol=1e-7)
    finally:
        endpoint.close()
        sink.close()


class InboxTransport:
    """Datagrams handed to the endpoint as if they came from ``address``; what it sends is kept."""

    peer = ("127.0.0.1", 14560)

    def __init__(self) -> None:
        self.inbox: list[tuple[bytes, tuple[str, int]]] = []
        self.sent: list[bytes] = []

    def send(self, data: bytes) -> None:
        self.sent.append(data)

    def receive(self) -> tuple[bytes, tuple[str, int]] | None:
        return self.inbox.pop(0) if self.inbox else None

    def wait(self, timeout_s: float) -> bool:
        return bool(self.inbox)

    def close(self) -> None:
        self.inbox.clear()


def _frame(message: object, sysid: int = 1, compid: int = 1, key: bytes | None = None) -> bytes:
    from plumbing.wire import Codec

    return Codec(sysid, compid, key=key).pack(message)


def _controls(time_usec: int) -> object:
    return mavlink2.MAVLink_hil_actuator_controls_message(time_usec, [0.5] * 4 + [0.0] * 12, 128, 1)


def _inject(sysid: int = 1, compid: int = 1) -> object:
    return mavlink2.MAVLink_command_long_message(1, 25, mavlink2.MAV_CMD_INJECT_FAILURE, 0, 101, 1, 1, 0,
                                                math.nan, 0, 0)


def test_only_the_fcs_is_heard_and_each_datagram_is_parsed_on_its_own(paper_vehicle: PlantVehicle) -> None:
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    queue, counters, transport = FailureQueue(), LinkCounters(), InboxTransport()
    endpoint = PlantEndpoint("inbox", u_min, u_max, queue, counters, transport=transport)
    endpoint.expected_time_usec = 10_000
    fcs, other = transport.peer, ("127.0.0.1", 40000)
    transport.inbox += [
        (_frame(_controls(10_000))[:-3], fcs),                   # truncated: costs only its own datagram
        (_frame(_controls(10_000)), other),                      # right ids, wrong address
        (_frame(_controls(10_000), sysid=66), fcs),              # wrong ids
        (_frame(_inject(), sysid=66), fcs),                      # an injection from a third party
        (_frame(_inject()), other),
        (_frame(_controls(10_000)), fcs),                        # the answer
    ]
    endpoint.poll(0.0)
    assert (counters.bad_packets, counters.foreign, counters.answers, counters.failures_accepted) == (1, 4, 1, 0)
    assert queue.pending == []
    # --allow-inject: direct injection (tests) from anyone that reaches the socket; answers still only the FCS's
    endpoint.allow_inject = True
    transport.inbox += [(_frame(_inject(), sysid=66), other), (_frame(_controls(10_000), sysid=66), fcs)]
    endpoint.poll(0.0)
    assert counters.failures_accepted == 1 and counters.foreign == 5 and counters.answers == 1


def test_with_a_key_only_signed_fcs_frames_are_taken(paper_vehicle: PlantVehicle) -> None:
    key = bytes(range(32))
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    queue, counters, transport = FailureQueue(), LinkCounters(), InboxTransport()
    endpoint = PlantEndpoint("inbox", u_min, u_max, queue, counters, transport=transport, key=key)
    endpoint.expected_time_usec = 10_000
    signed = _frame(_controls(10_000), key=key)
    transport.inbox += [(_frame(_controls(10_000)), transport.peer), (_frame(_inject(), key=bytes(32)), transport.peer),
                        (signed, transport.peer), (signed, transport.peer)]
    endpoint.poll(0.0)
    assert (counters.unsigned, counters.bad_signature, counters.replayed, counters.answers) == (1, 1, 1, 1)
    endpoint.send_state(10_000, np.zeros(6), np.zeros(4))
    endpoint.resend_state()
    first, again = transport.sent
    assert first != again and first[2] & 1 and again[2] & 1  # a re-send is re-encoded and re-signed
    parser = mavlink2.MAVLink(None)
    a, b = parser.parse_buffer(first), parser.parse_buffer(again)
    assert [m.get_type() for m in a] == ["ACTUATOR_OUTPUT_STATUS", "ODOMETRY"]  # one datagram per state
    assert [m.get_payload() for m in a] == [m.get_payload() for m in b]  # the same content


@pytest.mark.parametrize("with_sensors", [False, True])
def test_a_state_datagram_is_pymavlinks_bytes(paper_vehicle: PlantVehicle, with_sensors: bool) -> None:
    """send_state encodes the field values of step_values straight into frames: the bytes pymavlink packs from the
    message objects of step_messages (same sequence numbers), with and without a GPS fix in the step."""
    from sitl.step_messages import step_messages
    from plumbing.sensor_values import GpsFix, ImuSample
    from sitl.sensors import BaroSample, SensorFrame

    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    transport = InboxTransport()
    endpoint = PlantEndpoint("inbox", u_min, u_max, FailureQueue(), LinkCounters(), transport=transport)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=mavlink2.MAV_COMP_ID_USER1)

    def packed(step: int, frame: SensorFrame | None) -> bytes:
        frames = []
        for message in step_messages(mav, 2, step * 10_000, state + step, position, frame):
            frames.append(message.pack(mav))
            mav.seq = (mav.seq + 1) % 256  # pymavlink advances it in send(), the codec per frame
        return b"".join(frames)

    state = np.array([1.25, -0.5, 0.03, 0.2, 12.0, -1000.5])
    position = np.array([4.9, 4.8, 1.55, 1.45])
    expected = []
    for step in range(3):
        frame = None
        if with_sensors:
            fix = GpsFix(step * 10_000 - 20_000, 12.3, 1000.4, 1.1, -0.2) if step == 2 else None
            frame = SensorFrame(step * 10_000, ImuSample(0.1, -9.8, 0.01), BaroSample(1000.2, 89874.5), fix)
        endpoint.send_state(step * 10_000, state + step, position, frame)
        expected.append(packed(step, frame))
    endpoint.resend_state()
    expected.append(packed(2, frame))
    assert transport.sent == expected


def test_endpoint_rejects_bad_construction(paper_vehicle: PlantVehicle) -> None:
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    with pytest.raises(ValueError):
        PlantEndpoint("tcp:127.0.0.1:5760", u_min, u_max, FailureQueue(), LinkCounters())
    with pytest.raises(ValueError):
        PlantEndpoint("udpout:127.0.0.1:14560", np.zeros(18), np.ones(18), FailureQueue(), LinkCounters())


class ListRecorder:
    """Collects truth-log rows."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def append(self, time_s: float, state: np.ndarray, actuator_position: np.ndarray, actuator_command: np.ndarray,
               failure_code: np.ndarray, actuator_physical: np.ndarray | None = None) -> None:
        self.rows.append((time_s, state, actuator_position, actuator_command, failure_code))


def test_lockstep_loop_in_process_resends_on_time_and_applies_timed_failures(
    paper_vehicle: PlantVehicle, trim_u: np.ndarray
) -> None:
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    clock = FakeClock()
    connection = ScriptedTransport(clock, list(normalise(trim_u, u_min, u_max)))
    connection.silent_until_s = clock.t_s + 0.9  # the FCS is not armed for the first 0.9 s
    queue = FailureQueue()
    queue.push(FailureRequest("thrust", FailureKind.OFF, 1, 0.0, 100_000))
    settings_ = LoopSettings(u_min, u_max, trim_u.copy(), duration_s=0.2, resend_timeout_s=0.2, resend_min_s=0.2)
    recorder = ListRecorder()
    counters = run_in_process(paper_vehicle, connection, clock, settings_, queue=queue, recorder=recorder)
    assert counters.steps == 20
    assert counters.resends == 5  # re-sent at 0.2, 0.4, 0.6, 0.8 and 1.0 s, answered at 1.0 s
    np.testing.assert_allclose(np.diff([100.0] + connection.resend_clock_s), 0.2)
    assert connection.odometry_times == [0] * 6 + [k * STEP_USEC for k in range(1, 20)]
    assert connection.status_times == connection.odometry_times  # ACTUATOR_OUTPUT_STATUS with every state
    assert [row[0] for row in recorder.rows] == pytest.approx([k * 0.01 for k in range(20)])
    codes = np.array([row[4] for row in recorder.rows])
    assert np.all(codes[:10, 0] == 0) and np.all(codes[10:, 0] == FailureKind.OFF)
    positions = np.array([row[2] for row in recorder.rows])
    assert np.all(positions[10:, 0] == 0.0) and np.all(positions[:10, 0] > 4.0)


def test_lockstep_loop_stops_while_waiting_without_integrating(paper_vehicle: PlantVehicle, trim_u: np.ndarray) -> None:
    from sitl.plant import Plant

    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    clock = FakeClock()
    connection = ScriptedTransport(clock, list(normalise(trim_u, u_min, u_max)))
    connection.silent_until_s = math.inf
    stop = threading.Event()
    counters = LinkCounters()
    original_wait = connection.wait

    def wait_then_stop(timeout_s: float) -> bool:
        if counters.resends >= 3:
            stop.set()
        return original_wait(timeout_s)

    connection.wait = wait_then_stop  # type: ignore[method-assign]
    plant = Plant(paper_vehicle)
    state0 = plant.state
    run_in_process(paper_vehicle, connection, clock, LoopSettings(u_min, u_max, trim_u.copy()), counters=counters,
                   stop=stop, plant=plant)
    assert counters.steps == 0 and counters.resends == 3
    np.testing.assert_array_equal(plant.state, state0)


# ------------------------------------------------------------------------------ over loopback, as processes


def _counters(stderr: str) -> dict[str, int]:
    """The counters of the plant's exit line ("counters: steps=.. resends=.. ...")."""
    line = [text for text in stderr.splitlines() if "counters:" in text][-1]
    return {key: int(value) for key, value in re.findall(r"(\w+)=(\d+)", line)}


def _states_match(a: StateSample, b: StateSample) -> bool:
    return a.time_usec == b.time_usec and np.array_equal(a.state, b.state) and np.array_equal(
        a.actuator_position, b.actuator_position
    )


def test_lockstep_1000_steps_survive_a_silent_peer(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess]
) -> None:
    peer = make_peer()
    plant = start_plant("--instance", str(peer.instance), "--speed", "max", "--resend-timeout", "0.2")
    assert peer.serve(lambda p: len(p.samples) >= 300, timeout_s=60.0), plant.stderr()
    distinct_before = len(peer.samples)
    received_before = len(peer.received)
    resends, silent_s = peer.go_silent(2.0)
    assert silent_s >= 2.0
    assert resends >= 5  # one re-send every 0.2 s: ~10 in 2 s, never waiting forever
    # lockstep: at most the one state already in flight is new; everything else is its re-send
    assert len(peer.samples) - distinct_before <= 1
    pending = peer.samples[-1]
    silent_states = peer.received[received_before:]
    assert len(silent_states) >= resends
    assert all(_states_match(s, pending) for s in silent_states)  # same time_usec, same content
    assert peer.serve(lambda p: len(p.samples) >= 1000, timeout_s=60.0), plant.stderr()
    times = np.array([s.time_usec for s in peer.samples[:1000]])
    np.testing.assert_array_equal(times, np.arange(1000) * STEP_USEC)
    assert peer.gaps == 0
    assert peer.duplicates == len(peer.received) - len(peer.samples)
    assert peer.duplicates >= resends
    by_time = {s.time_usec: s for s in peer.samples}
    assert all(_states_match(s, by_time[s.time_usec]) for s in peer.received)
    assert plant.process.poll() is None  # still running


def test_inject_failure_over_the_link(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], trim_u: np.ndarray
) -> None:
    peer = make_peer()
    plant = start_plant("--instance", str(peer.instance), "--speed", "max")
    assert peer.serve(lambda p: len(p.samples) >= 5, timeout_s=60.0), plant.stderr()
    peer.inject_failure(MOTOR, mavlink2.FAILURE_TYPE_OFF, 1, effect_time_s=0.5)
    peer.inject_failure(MOTOR, mavlink2.FAILURE_TYPE_GARBAGE, 1, effect_time_s=0.5)
    peer.inject_failure(SERVO, mavlink2.FAILURE_TYPE_STUCK, 3)
    peer.send_command_long(mavlink2.MAV_CMD_DO_SET_MODE, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert peer.serve(lambda p: len(p.samples) >= 80 and len(p.acks) >= 4, timeout_s=60.0)
    results = [(a.command, a.result) for a in peer.acks]
    assert results == [
        (mavlink2.MAV_CMD_INJECT_FAILURE, mavlink2.MAV_RESULT_ACCEPTED),
        (mavlink2.MAV_CMD_INJECT_FAILURE, mavlink2.MAV_RESULT_UNSUPPORTED),
        (mavlink2.MAV_CMD_INJECT_FAILURE, mavlink2.MAV_RESULT_DENIED),
        (mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_UNSUPPORTED),
    ]
    assert all(a.target_system == 1 and a.target_component == 1 for a in peer.acks)
    before = [s for s in peer.samples if s.time_usec < 500_000]
    after = [s for s in peer.samples if s.time_usec >= 500_000]
    assert len(before) == 50 and len(after) >= 30
    assert all(abs(s.actuator_position[0] - trim_u[0]) < 1e-3 for s in before)  # healthy until 0.5 s
    assert all(s.actuator_position[0] == 0.0 for s in after)  # fan 1 reads 0 N from exactly t = 0.5 s
    assert all(abs(s.actuator_position[1] - trim_u[1]) < 1e-3 for s in peer.samples)  # fan 2 untouched
    # half the lift is gone: the vehicle starts to sink and pitch after the failure, not before
    assert all(abs(s.state[1]) < 1e-4 for s in before)
    assert after[-1].state[1] > 0.05  # w (body z velocity, down) grows
    # "at once" (NaN time): hold the plant at its pending step k, inject, wait for the ack, then answer:
    # the failure is applied before step k is integrated, so it shows from step k + 1. Counted from the samples
    # there are now: a serve answers each state as it drains the socket, so it can run on past its condition
    answered = len(peer.samples)
    assert peer.serve(lambda p: len(p.samples) > answered, timeout_s=10.0, answer=False)
    pending = peer.samples[-1]
    peer.inject_failure(MOTOR, mavlink2.FAILURE_TYPE_OFF, 2)
    assert peer.serve(lambda p: len(p.acks) >= 5, timeout_s=10.0, answer=False)
    assert peer.acks[4].result == mavlink2.MAV_RESULT_ACCEPTED
    assert peer.serve(lambda p: len(p.samples) >= answered + 10, timeout_s=30.0)
    assert abs(pending.actuator_position[1] - trim_u[1]) < 1e-3  # the state of step k was already sent
    following = [s for s in peer.samples if s.time_usec > pending.time_usec]
    assert following[0].time_usec == pending.time_usec + STEP_USEC
    assert all(s.actuator_position[1] == 0.0 for s in following)  # from step k + 1 on
    assert peer.gaps == 0


def test_nonfinite_and_stale_answers_do_not_advance_lockstep(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess]
) -> None:
    peer = make_peer()
    plant = start_plant("--instance", str(peer.instance), "--speed", "max", "--resend-timeout", "0.05")
    assert peer.serve(lambda p: len(p.received) >= 1, timeout_s=60.0, answer=False), plant.stderr()
    pending = peer.received[-1].time_usec
    assert pending == 0
    peer.send_controls(pending, [math.nan, 0.0, 0.0, 0.0])
    peer.send_controls(pending + STEP_USEC, [0.0, 0.0, 0.0, 0.0])
    peer.send_controls(pending, [math.inf, 0.0, 0.0, 0.0])
    resends_seen, _ = peer.go_silent(5.0, min_resends=3)
    assert resends_seen >= 3
    assert [s.time_usec for s in peer.samples] == [0]  # nothing was integrated
    assert peer.serve(lambda p: len(p.samples) >= 3, timeout_s=30.0)  # a valid answer advances it
    assert [s.time_usec for s in peer.samples[:3]] == [0, STEP_USEC, 2 * STEP_USEC]
    plant.process.terminate()
    assert plant.wait() == 0
    counters = _counters(plant.stderr())
    assert counters["nonfinite"] == 2
    assert counters["stale"] >= 1


def test_realtime_sends_states_and_uses_the_newest_command(
    make_peer: Callable[..., LockstepPeer],
    start_plant: Callable[..., PlantProcess],
    paper_vehicle: PlantVehicle,
    trim_u: np.ndarray,
) -> None:
    u_min, u_max = np.asarray(paper_vehicle.u_min), np.asarray(paper_vehicle.u_max)
    old = trim_u.copy()
    old[2] = math.radians(85.0)
    new = trim_u.copy()
    new[2] = math.radians(80.0)

    def two_answers(sample: StateSample) -> np.ndarray:
        # first an older command, then the newest one: the plant must use the newest
        if peer.answering:
            peer.send_controls(sample.time_usec, list(normalise(old, u_min, u_max)))
        return new

    peer = make_peer(two_answers)
    plant = start_plant("--instance", str(peer.instance), "--mode", "realtime")
    assert peer.serve(lambda p: len(p.samples) >= 5, timeout_s=60.0), plant.stderr()
    # never blocks: states keep coming while the peer is silent
    silent_before = len(peer.samples)
    peer.go_silent(0.5)
    assert len(peer.samples) > silent_before
    target = math.radians(80.0)
    assert peer.serve(lambda p: abs(p.samples[-1].actuator_position[2] - target) < math.radians(0.5), timeout_s=30.0)
    assert peer.gaps == 0 and peer.duplicates == 0  # one state per 10 ms tick, never re-sent


def test_resend_timer_follows_the_round_trip_and_backs_off() -> None:
    from sitl.loops import ResendTimer

    timer = ResendTimer(min_s=0.001, max_s=0.2, initial_s=0.02)
    assert timer.timeout_s(0) == 0.02  # nothing measured yet
    for rtt in [0.0004] * 20 + [0.05] * 5:  # a loopback round trip with a heavy tail (scheduling)
        timer.sample(rtt)
    assert timer.timeout_s(0) == pytest.approx(0.001)  # 2 x 0.4 ms, clamped to the 1 ms floor
    for rtt in [0.003] * 32:
        timer.sample(rtt)
    assert timer.timeout_s(0) == pytest.approx(0.006)
    assert [timer.timeout_s(n) for n in range(1, 4)] == pytest.approx([0.012, 0.024, 0.048])
    assert timer.timeout_s(10) == 0.2  # a silent FCS is asked every 0.2 s at most
    assert timer.timeout_s(10, waiting_for_arm=True) == pytest.approx(0.006)  # before any answer: no back-off


class _SilentAtOneStep(ScriptedTransport):
    """The scripted FCS, silent at the first send of one step's state until the clock reaches ``until_s``."""

    def __init__(self, clock: FakeClock, controls: list[float], time_usec: int, silent_s: float) -> None:
        super().__init__(clock, controls, rtt_s=0.0004)
        self._peek = mavlink2.MAVLink(None)
        self.time_usec, self.silent_s, self.until_s = time_usec, silent_s, None

    def send(self, data: bytes) -> None:
        if self.until_s is None and any(m.get_type() == "ODOMETRY" and m.time_usec == self.time_usec
                                        for m in self._peek.parse_buffer(data) or []):
            self.until_s = self._clock.t_s + self.silent_s
            self.silent_until_s = self.until_s
        super().send(data)


@pytest.mark.parametrize("silent_step", [0, 5])
def test_lockstep_resends_without_back_off_only_before_the_first_answer(
        paper_vehicle: PlantVehicle, trim_u: np.ndarray, silent_step: int) -> None:
    """Before the first answer (the FCS answers once armed) the state is re-sent every initial RTO (20 ms): an FCS
    started after the plant hears it that soon. A silence in flight still backs off (1 ms doubling)."""
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    clock = FakeClock()
    connection = _SilentAtOneStep(clock, list(normalise(trim_u, u_min, u_max)), silent_step * STEP_USEC, 0.15)
    counters = run_in_process(paper_vehicle, connection, clock, LoopSettings(u_min, u_max, trim_u.copy(),
                                                                             duration_s=0.1))
    assert counters.steps == 10
    gaps = np.diff(connection.resend_clock_s)
    if silent_step == 0:
        assert counters.resends == 8  # at 20, 40, ..., 160 ms, the last one after the silence: answered
        np.testing.assert_allclose(gaps, 0.02)
    else:
        assert counters.resends >= 5
        np.testing.assert_allclose(gaps[1:] / gaps[:-1], 2.0)  # 1, 2, 4, ... ms


def _lossy_run(vehicle: PlantVehicle, trim_u: np.ndarray, seed: int) -> tuple[LinkCounters, float]:
    from sitl.transport import LossyTransport

    u_min, u_max = np.array(vehicle.u_min), np.array(vehicle.u_max)
    clock = FakeClock()
    inner = ScriptedTransport(clock, list(normalise(trim_u, u_min, u_max)), rtt_s=0.0005)
    start_s = clock.t_s
    counters = run_in_process(vehicle, LossyTransport(inner, 0.2, seed=seed), clock,
                              LoopSettings(u_min, u_max, trim_u.copy(), duration_s=2.0))
    return counters, clock.t_s - start_s


def test_lockstep_recovers_a_lost_state_after_about_one_round_trip(paper_vehicle: PlantVehicle,
                                                                 trim_u: np.ndarray) -> None:
    counters, waited_s = _lossy_run(paper_vehicle, trim_u, seed=1)
    assert counters.steps == 200
    lost = counters.loss_dropped_out + counters.loss_dropped_in
    assert 40 <= lost <= 120  # ~20 % of ~2 x 250 datagrams
    assert counters.resends >= lost
    # every loss cost a few ms (2 x the 0.5 ms round trip, then doubling), not the 0.2 s ceiling
    assert waited_s < 0.02 + 200 * 0.0005 + lost * 0.01
    again, _ = _lossy_run(paper_vehicle, trim_u, seed=1)  # the same seed: the same losses
    assert (again.loss_dropped_out, again.loss_dropped_in, again.resends) == (
        counters.loss_dropped_out, counters.loss_dropped_in, counters.resends)


def test_badly_signed_frames_from_an_fcs_never_heard_are_called_a_wrong_key_at_once(
        paper_vehicle: PlantVehicle, caplog: pytest.LogCaptureFixture) -> None:
    """An FCS with another key: the plant says so in one ERROR line as soon as its frames arrive, once; badly
    signed frames beside an FCS that is heard are counted but not called a wrong key."""
    import logging

    key = bytes(range(32))
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)

    def said() -> list[str]:
        return [r.getMessage() for r in caplog.records if "fail the signature check" in r.getMessage()]

    with caplog.at_level(logging.ERROR, logger="sitl.link"):
        transport = InboxTransport()
        endpoint = PlantEndpoint("inbox", u_min, u_max, FailureQueue(), LinkCounters(), transport=transport, key=key)
        endpoint.poll(0.0)
        assert said() == []
        transport.inbox += [(_frame(_controls(10_000), key=bytes(32)), transport.peer)] * 2
        endpoint.poll(0.0)
        assert said() == ["frames from the FCS arrive but fail the signature check: wrong key? (2 refused; every "
                          "process of a run must load the same key file)"]
        transport.inbox += [(_frame(_controls(20_000), key=bytes(32)), transport.peer)]
        endpoint.poll(0.0)
        assert len(said()) == 1 and endpoint.counters.bad_signature == 3
        caplog.clear()
        transport = InboxTransport()
        endpoint = PlantEndpoint("inbox", u_min, u_max, FailureQueue(), LinkCounters(), transport=transport, key=key)
        endpoint.expected_time_usec = 10_000
        transport.inbox += [(_frame(_controls(10_000), key=key), transport.peer),
                            (_frame(_controls(10_000), key=bytes(32)), transport.peer)]
        endpoint.poll(0.0)
        assert said() == [] and endpoint.counters.bad_signature == 1 and endpoint.counters.answers == 1


def test_a_refused_injection_is_answered_with_its_reason_then_the_ack(paper_vehicle: PlantVehicle) -> None:
    """The FCS relays the plant's verdict to the ground: a refusal carries the plant's reason (a STATUSTEXT in
    the datagram of the COMMAND_ACK); an accepted one is the ACK alone."""
    u_min, u_max = np.array(paper_vehicle.u_min), np.array(paper_vehicle.u_max)
    queue, counters, transport = FailureQueue(), LinkCounters(), InboxTransport()
    endpoint = PlantEndpoint("inbox", u_min, u_max, queue, counters, transport=transport)
    wrong = mavlink2.MAVLink_command_long_message(1, 25, mavlink2.MAV_CMD_INJECT_FAILURE, 0, 101,
                                                  mavlink2.FAILURE_TYPE_WRONG, 1, 99.0, math.nan, 0, 0)
    transport.inbox += [(_frame(wrong), transport.peer), (_frame(_inject()), transport.peer)]
    endpoint.poll(0.0)
    refused, accepted = (mavlink2.MAVLink(None).parse_buffer(data) for data in transport.sent)
    assert [m.get_type() for m in refused] == ["STATUSTEXT", "COMMAND_ACK"]
    assert "factor" in refused[0].text and "99" in refused[0].text and refused[1].result == mavlink2.MAV_RESULT_DENIED
    assert [(m.get_type(), m.result) for m in accepted] == [("COMMAND_ACK", mavlink2.MAV_RESULT_ACCEPTED)]
    assert (counters.failures_rejected, counters.failures_accepted) == (1, 1)
