"""The ground link against the scripted fake FCS: heartbeat both ways, acks with retries, params, the tlog it
records (read back by pymavlink), lost-packet counting, garbage handling, and the timeline upload."""

from __future__ import annotations

import math
import socket
from collections import Counter
from pathlib import Path

import pytest

from ground.acm_file import load_acm
from ground.gcs import check_method
from ground.link import GroundLink
from ground.link_messages import LinkError
from plumbing.dialect import mavlink2, tlog_reader
from ground.operations import arm, upload_timeline
from ground.ports import ground_port, sim_port
from tests.ground.test_fake_fcs import PARAMS, FakeFcs, Script, free_udp_port, wait_for

ROOT = Path(__file__).resolve().parents[2]
ACM1 = ROOT / "configs" / "acm" / "acm1.toml"
STUCK = ROOT / "configs" / "acm" / "paper_tilt_stuck_acm2.toml"


def test_ports_of_instances() -> None:
    assert (ground_port(0), sim_port(0)) == (14550, 14560)
    assert (ground_port(3), sim_port(3)) == (14610, 14620)
    with pytest.raises(ValueError):
        ground_port(-1)


def test_no_fcs_gives_the_documented_message() -> None:
    port = free_udp_port()
    with GroundLink(port=port) as link:
        with pytest.raises(LinkError, match=rf"no FCS heartbeat on 127\.0\.0\.1:{port} within 0\.2 s"):
            link.wait_fcs(0.2)
        with pytest.raises(LinkError, match="nowhere to send"):
            link.param_read("CA_METHOD")


def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.1", 0))
        port = other.getsockname()[1]
        with pytest.raises(LinkError, match=f"cannot listen on 127.0.0.1:{port}"):
            GroundLink(port=port).start()


def test_heartbeats_both_ways_and_params(tmp_path: Path) -> None:
    port = free_udp_port()
    with GroundLink(port=port, heartbeat_period_s=0.05) as link, FakeFcs(port) as fake:
        hb = link.wait_fcs(2.0)
        assert hb.type == mavlink2.MAV_TYPE_VTOL_TILTROTOR
        assert link.fcs_address == fake.sock.getsockname()
        assert wait_for(lambda: sum(m.get_type() == "HEARTBEAT" for m in fake.received) >= 2)
        ground_hb = next(m for m in fake.received if m.get_type() == "HEARTBEAT")
        assert (ground_hb.get_srcSystem(), ground_hb.get_srcComponent()) == (255, 190)
        assert ground_hb.type == mavlink2.MAV_TYPE_GCS
        assert link.param_read("CA_IMAX").value == 10.0
        assert link.param_set("CA_IMAX", 7.0).value == 7.0
        assert fake.params["CA_IMAX"] == 7.0
        values = link.param_list()
        assert [v.name for v in values] == list(PARAMS)
        check_method(link, "ca2")
        with pytest.raises(LinkError, match="runs allocator ca2 .*expected ca3"):
            check_method(link, "ca3")


def test_refused_param_set_names_the_kept_value_and_reason() -> None:
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, Script(refuse_params=frozenset({"CA_GAMMA"}))) as fake:
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match=r"CA_GAMMA = 5 refused: the FCS kept 1e\+06 \(PARAM_SET CA_GAMMA refused"):
            link.param_set("CA_GAMMA", 5.0)
        assert fake.params["CA_GAMMA"] == 1.0e6
        with pytest.raises(ValueError):
            link.param_set("CA_GAMMA", math.nan)


def _arm_commands(script: Script) -> list[object]:
    """Arm a fake FCS that follows ``script`` (armed at the end); the ARM_DISARM commands it received."""
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, script) as fake:
        link.wait_fcs(2.0)
        arm(link)
        assert fake.armed
        return [m for m in fake.commands if m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM]


def test_command_retries_until_acknowledged() -> None:
    arms = _arm_commands(Script(drop_acks=2))
    assert [m.confirmation for m in arms] == [0, 1, 2]  # two lost acks, answered on the third attempt


def test_arm_asks_again_while_the_fcs_has_not_heard_the_plant() -> None:
    assert len(_arm_commands(Script(arm_rejections=3))) == 4  # three TEMPORARILY_REJECTED, then accepted
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, Script(arm_rejections=1000)) as fake:
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match="arm"):
            arm(link, busy_timeout_s=0.2, busy_retry_s=0.05)
        assert not fake.armed and any(m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM for m in fake.commands)


def test_command_without_ack_and_refused_command() -> None:
    port = free_udp_port()
    script = Script(drop_acks=100, results={mavlink2.MAV_CMD_INJECT_FAILURE: mavlink2.MAV_RESULT_UNSUPPORTED})
    with GroundLink(port=port) as link, FakeFcs(port, script) as fake:
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match="no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM .* after 3 attempts of 0.1 s"):
            link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=0.1, retries=2)
        assert len(fake.commands) == 3
        fake._drop_acks = 0
        ack = link.command_long(mavlink2.MAV_CMD_INJECT_FAILURE, (101, 1, 1))
        assert ack.result_name == "MAV_RESULT_UNSUPPORTED"
        with pytest.raises(LinkError, match="thrust OFF: FCS answered MAV_RESULT_UNSUPPORTED"):
            link.require_accepted(ack, "thrust OFF")


def test_tlog_records_both_directions_and_pymavlink_reads_it(tmp_path: Path) -> None:
    port = free_udp_port()
    tlog = tmp_path / "link.tlog"
    with GroundLink(port=port, tlog_path=tlog) as link, FakeFcs(port) as fake:
        link.wait_fcs(2.0)
        for k in range(50):
            fake.telemetry(k)
        link.param_read("CA_METHOD")
        assert wait_for(lambda: link.fcs_time_s >= 0.49)
        assert link.latest("NAMED_VALUE_INT", "CA_ITER").value == 2
        assert link.latest("DEBUG_VECT", "TAU_C").y == pytest.approx(-9.81)
        assert link.latest("ATTITUDE").pitch == pytest.approx(0.05)
        assert link.latest("NAMED_VALUE_INT", "NOPE") is None
        with pytest.raises(ValueError):
            link.latest("NAMED_VALUE_INT")
    stats = link.stats
    assert stats.lost_packets == 0 and stats.bad_datagrams == 0
    conn = tlog_reader(str(tlog))
    counts: Counter[str] = Counter()
    ground_sent = 0
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        counts[msg.get_type()] += 1
        if msg.get_srcSystem() == 255:
            ground_sent += 1
    conn.close()
    assert counts["ACTUATOR_OUTPUT_STATUS"] == 50 and counts["NAMED_VALUE_INT"] == 200
    assert counts["PARAM_REQUEST_READ"] == 1 and counts["PARAM_VALUE"] == 1
    assert ground_sent == stats.packets_sent
    assert stats.tlog_records == stats.packets_received + stats.packets_sent


def test_lost_packets_and_garbage_are_counted(tmp_path: Path) -> None:
    port = free_udp_port()
    tlog = tmp_path / "g.tlog"
    with GroundLink(port=port, tlog_path=tlog) as link, FakeFcs(port) as fake:
        link.wait_fcs(2.0)
        fake.telemetry(0)
        fake.telemetry(1, skip_seq=5)  # five sequence numbers skipped = five packets lost
        fake.send_raw(b"\x00garbage")
        fake.telemetry(2)
        assert wait_for(lambda: link.fcs_time_s >= 0.02 and link.stats.bad_datagrams == 1)
    assert link.stats.lost_packets == 5
    # The garbage never reaches the tlog: pymavlink reads it cleanly to the end.
    conn = tlog_reader(str(tlog))
    n = 0
    while conn.recv_match(type="ACTUATOR_OUTPUT_STATUS") is not None:
        n += 1
    conn.close()
    assert n == 3


def test_upload_timeline_confirms_each_setpoint_and_resends() -> None:
    port = free_udp_port()
    acm = load_acm(ACM1)
    with GroundLink(port=port) as link, FakeFcs(port, Script(drop_setpoints=2)) as fake:
        link.wait_fcs(2.0)
        report = upload_timeline(link, acm)
        assert report.setpoints_queued == 4 and report.resends == 2
        assert [m.time_boot_ms for m in fake.queued] == [5000, 5000, 45000, 45000]
        assert fake.params["SP_QUEUED"] == 4.0
        climb = fake.queued[0]
        assert climb.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and climb.z == -1050.0 and climb.vz == 4.0
        pitch = fake.queued[1]
        assert pitch.get_type() == "SET_ATTITUDE_TARGET" and pitch.body_pitch_rate == pytest.approx(0.01)


def test_upload_timeline_failures_carry_their_effect_time() -> None:
    port = free_udp_port()
    acm = load_acm(STUCK)
    with GroundLink(port=port) as link, FakeFcs(port) as fake:
        link.wait_fcs(2.0)
        report = upload_timeline(link, acm)
        assert report.failures == 1
        (cmd,) = [m for m in fake.commands if m.command == mavlink2.MAV_CMD_INJECT_FAILURE]
        assert (cmd.param1, cmd.param2, cmd.param3, cmd.param5, cmd.param6) == (102, 2, 2, 10.0, 0)


def test_upload_timeline_refuses_a_dirty_fcs_and_reports_rejections() -> None:
    port = free_udp_port()
    acm = load_acm(ACM1)
    with GroundLink(port=port) as link, FakeFcs(port, Script(initial_queued=3)):
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match="already holds 3 queued setpoints"):
            upload_timeline(link, acm)
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, Script(reject_setpoints=True)):
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match=r"event\[0\] \(position h 1050 m at 4 m/s\) rejected by the FCS: "
                                             "setpoint rejected: altitude out of range"):
            upload_timeline(link, acm)
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, Script(drop_setpoints=100)):
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match=r"not accepted: SP_QUEUED stayed at 0 after 2 attempts"):
            upload_timeline(link, acm, retries=1)


def test_chunked_statustext_is_joined() -> None:
    from ground.link_messages import StatusTextAssembler

    asm = StatusTextAssembler()
    text = "pitch rate 0.573 deg/s exceeds the 0.4 deg/s limit: limited to 0.4 deg/s (Table 2)"
    chunks = [text[i:i + 50] for i in range(0, len(text), 50)]
    msgs = [mavlink2.MAVLink_statustext_message(6, c.encode(), 7, k) for k, c in enumerate(chunks)]
    assert asm.add((1, 1), msgs[0]) is None
    assert asm.add((1, 1), msgs[1]) == text
    assert asm.add((1, 1), mavlink2.MAVLink_statustext_message(6, b"short", 0, 0)) == "short"
    assert asm.add((1, 1), msgs[1]) is None  # a continuation without its first chunk is dropped


def test_temporarily_rejected_failure_is_retried() -> None:
    from ground.acm import FailureEvent
    from ground.operations import inject_failure

    port = free_udp_port()
    script = Script(results={mavlink2.MAV_CMD_INJECT_FAILURE: mavlink2.MAV_RESULT_TEMPORARILY_REJECTED})
    event = FailureEvent(t_s=5.0, unit=101, failure_type=1, instance=1, factor=0.0, target=0)
    with GroundLink(port=port) as link, FakeFcs(port, script) as fake:
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match="MAV_RESULT_TEMPORARILY_REJECTED"):
            inject_failure(link, event, busy_timeout_s=0.3, busy_retry_s=0.05)
        attempts = len(fake.commands)
        assert attempts >= 3  # retried while busy
        fake.script.results = {}  # the plant is heard now: accepted on the next attempt
        inject_failure(link, event, busy_timeout_s=5.0, busy_retry_s=0.05)
        assert len(fake.commands) == attempts + 1


def test_wait_plant_asks_for_sys_status_until_the_motor_outputs_are_healthy() -> None:
    from ground.operations import wait_plant

    port = free_udp_port()
    checks: list[int] = []
    with GroundLink(port=port) as link, FakeFcs(port, Script(plant_after_requests=3)) as fake:
        link.wait_fcs(2.0)
        assert wait_plant(link, 30.0, poll_s=0.005, alive=lambda: checks.append(1)) == 4  # 3 without the plant
        requests = [m for m in fake.commands if m.command == mavlink2.MAV_CMD_REQUEST_MESSAGE]
        assert [m.param1 for m in requests] == [mavlink2.MAVLINK_MSG_ID_SYS_STATUS] * 4 and len(checks) == 4
        assert link.request_message("SYS_STATUS").onboard_control_sensors_health == 0xFFFFFFFF
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port) as fake:  # the plant already heard: one request
        link.wait_fcs(2.0)
        assert wait_plant(link, 30.0) == 1 and fake.status_requests == 1


def test_wait_plant_fails_clearly() -> None:
    from ground.operations import wait_plant

    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, Script(plant_after_requests=None)) as fake:
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match=r"the FCS has not heard the plant on the simulation link within 0.1 s "
                                            r"\(its SYS_STATUS reports the motor outputs, "
                                            r"MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS, unhealthy after \d+ requests\)"):
            wait_plant(link, 0.1, poll_s=0.01)
        assert fake.status_requests >= 1
        dead = RuntimeError("the plant exited")

        def crashed() -> None:
            raise dead

        with pytest.raises(RuntimeError) as info:  # a process that died ends the wait at once
            wait_plant(link, 30.0, alive=crashed)
        assert info.value is dead
        with pytest.raises(ValueError, match="timeout_s must be finite"):
            wait_plant(link, math.nan)
    port = free_udp_port()
    script = Script(results={mavlink2.MAV_CMD_REQUEST_MESSAGE: mavlink2.MAV_RESULT_UNSUPPORTED})
    with GroundLink(port=port) as link, FakeFcs(port, script):  # an FCS that does not answer the request
        link.wait_fcs(2.0)
        with pytest.raises(LinkError, match="REQUEST_MESSAGE SYS_STATUS: FCS answered MAV_RESULT_UNSUPPORTED"):
            wait_plant(link, 30.0)


@pytest.mark.parametrize("hold", [False, True], ids=["applied-at-once", "held-for-next-step"])
def test_upload_with_an_at_once_setpoint(tmp_path: Path, hold: bool) -> None:
    path = tmp_path / "a.toml"
    path.write_text(
        f'[acm]\nname = "a"\nvehicle_file = "{ROOT / "configs" / "vehicles" / "paper.toml"}"\nduration_s = 9.0\n'
        '[[event]]\nt_s = 0.0\nkind = "position"\nx_m = 2.0\n'
        '[[event]]\nt_s = 5.0\nkind = "pitch"\ntheta_deg = 1.0\n'
    )
    port = free_udp_port()
    with GroundLink(port=port) as link, FakeFcs(port, Script(hold_immediate=hold)) as fake:
        link.wait_fcs(2.0)
        report = upload_timeline(link, load_acm(path))
        assert (report.setpoints_immediate, report.setpoints_queued, report.resends) == (1, 1, 0)
        setpoints = [m for m in fake.received if m.get_type().startswith("SET_")]
        assert [m.time_boot_ms for m in setpoints] == [0, 5000]  # each sent once


def _fcs_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _fcs_mav(key: bytes | None = None) -> object:
    from plumbing.signing import setup_signing

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        setup_signing(mav, key)
    return mav


def _status(mav: object, time_usec: int) -> bytes:
    """An ATTITUDE stamped ``time_usec`` (FCS time, in ms on the wire)."""
    return mavlink2.MAVLink_attitude_message(min(time_usec // 1000, 2**32 - 1), 0, 0, 0, 0, 0, 0).pack(mav)


def test_telemetry_only_from_the_pinned_fcs_unsigned(tmp_path: Path) -> None:
    """A fake FCS on another address (the 'sim_s 4.6e12' attack) is dropped, counted and not recorded."""
    port = free_udp_port()
    tlog = tmp_path / "t.tlog"
    real, fake = _fcs_socket(), _fcs_socket()
    try:
        with GroundLink(port=port, tlog_path=tlog) as link:
            real.sendto(_status(_fcs_mav(), 1_000_000), ("127.0.0.1", port))
            assert link.wait_until(lambda: link.fcs_time_s == 1.0, 5.0)
            fake.sendto(_status(_fcs_mav(), 4_000_000_000_000), ("127.0.0.1", port))
            other_ids = mavlink2.MAVLink(None, srcSystem=66, srcComponent=1)
            real.sendto(_status(other_ids, 5_000_000), ("127.0.0.1", port))
            real.sendto(_status(_fcs_mav(), 2_000_000), ("127.0.0.1", port))
            assert link.wait_until(lambda: link.fcs_time_s == 2.0, 5.0)
            stats = link.stats
        assert stats.foreign_packets == 2 and stats.packets_received == 2
        assert stats.tlog_records == stats.packets_received + stats.packets_sent  # the fakes are not recorded
    finally:
        real.close()
        fake.close()


@pytest.mark.parametrize("silence_s", [1.0, 0.0], ids=["live_fcs", "fcs_silent"])
def test_with_a_key_only_signed_packets_count_and_a_signed_one_re_pins_a_silent_fcs(silence_s: float) -> None:
    key = bytes(range(32))
    port = free_udp_port()
    a, b = _fcs_socket(), _fcs_socket()
    try:
        with GroundLink(port=port, key=key, repin_silence_s=silence_s) as link:
            signed = _fcs_mav(key)
            a.sendto(_status(signed, 1_000_000), ("127.0.0.1", port))
            assert link.wait_until(lambda: link.fcs_time_s == 1.0, 5.0)
            a.sendto(_status(_fcs_mav(), 9_000_000), ("127.0.0.1", port))        # unsigned
            a.sendto(_status(_fcs_mav(bytes(32)), 9_000_000), ("127.0.0.1", port))  # wrong key
            b.sendto(_status(signed, 3_000_000), ("127.0.0.1", port))           # signed, from elsewhere
            if silence_s > 0.0:
                assert link.wait_until(lambda: link.stats.foreign_packets == 1, 5.0)
            else:
                assert link.wait_until(lambda: link.fcs_time_s == 3.0, 5.0)
            stats = link.stats
            if silence_s > 0.0:  # the pinned FCS is alive: the other address is refused
                assert link.fcs_address == a.getsockname() and link.fcs_time_s == 1.0
                assert stats.foreign_packets == 1
            else:  # the FCS restarted elsewhere: re-pinned by the signed packet
                assert link.fcs_address == b.getsockname() and link.fcs_time_s == 3.0
                assert stats.foreign_packets == 0
        assert (stats.unsigned_packets, stats.bad_signature_packets) == (1, 1)
    finally:
        a.close()
        b.close()


def test_a_keyless_ground_station_facing_a_signed_fcs_is_told_to_give_the_key() -> None:
    """A signed FCS drops what an unsigned ground station sends, so its commands time out: the error says why."""
    port = free_udp_port()
    fcs = _fcs_socket()
    try:
        with GroundLink(port=port) as link:
            fcs.sendto(_status(_fcs_mav(bytes(range(32))), 1_000_000), ("127.0.0.1", port))
            assert link.wait_until(lambda: link.fcs_time_s == 1.0, 5.0)  # signed telemetry is readable
            with pytest.raises(LinkError, match=r"no COMMAND_ACK .* \(it signs its link .* give this command the "
                                                r"FCS's --key\)"):
                link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=0.05, retries=0)
        with GroundLink(port=port) as link:  # an unsigned FCS: no such hint
            fcs.sendto(_status(_fcs_mav(), 1_000_000), ("127.0.0.1", port))
            assert link.wait_until(lambda: link.fcs_time_s == 1.0, 5.0)
            with pytest.raises(LinkError) as err:
                link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout_s=0.05, retries=0)
            assert "--key" not in str(err.value)
    finally:
        fcs.close()


def test_the_receiver_records_a_signed_stream_packet_for_packet_and_what_arrived_before_close(
        tmp_path: Path) -> None:
    """Every packet accepted is in the tlog, in order, the same bytes (timestamps from an injected clock), those
    still queued in the socket when the link closes too; what is refused (a replayed datagram, a packet of
    another key) is counted and never recorded."""
    from plumbing.wire import Codec

    key = bytes(range(32))
    fcs, stranger = Codec(1, 1, key=key), Codec(1, 1, key=bytes(32))
    datagrams = []
    for k in range(300):
        ms = 10 * k
        step = [(mavlink2.MAVLink_attitude_message, (ms, 0.0, 0.05, 0.0, 0.0, 0.01, 0.0))]
        step += [(mavlink2.MAVLink_named_value_int_message, (ms, name, k)) for name in (b"CA_ITER", b"FAULTS")]
        datagrams.append(b"".join(fcs.encode_all(step)))
    expected = [bytes(p) for d in datagrams for p in _packets(d)]
    sent = datagrams[:100] + [datagrams[50], stranger.encode_all([(mavlink2.MAVLink_attitude_message,
                                                                  (1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))])[0]]
    sent += datagrams[100:]
    port = free_udp_port()
    tlog = tmp_path / "r.tlog"
    sock = _fcs_socket()
    try:
        with GroundLink(port=port, tlog_path=tlog, key=key, wall_clock_us=lambda: 1_700_000_000_000_000) as link:
            for data in sent:
                sock.sendto(data, ("127.0.0.1", port))  # closed at once: the receiver may not have drained them yet
        stats = link.stats
    finally:
        sock.close()
    assert link.fcs_time_s == pytest.approx(2.99)
    from ground.tlog import iter_tlog

    records = [r for r in iter_tlog(tlog) if r.header.sysid == 1]  # the ground's own HEARTBEATs aside
    assert [r.packet for r in records] == expected
    assert {r.timestamp_us for r in records} == {1_700_000_000_000_000}
    assert (stats.packets_received, stats.lost_packets, stats.replayed_packets, stats.bad_signature_packets) == (
        900, 0, 3, 1)


def _packets(datagram: bytes) -> list[bytes]:
    from ground.tlog import split_packets

    return split_packets(datagram)


def test_a_waiter_is_handed_what_arrives_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """GND-10: the receiver sleeps between drains, but while a command's reply or the flight's last step is awaited
    it waits on the socket: with a drain period far longer than the test, the FCS's heartbeat, a parameter's value
    and a step's telemetry still reach their waiters."""
    import ground.link_endpoint as endpoint

    monkeypatch.setattr(endpoint, "DRAIN_PERIOD_S", 60.0)
    port = free_udp_port()
    with GroundLink(port=port, heartbeat_period_s=0.05) as link, FakeFcs(port) as fake:
        assert link.wait_fcs(10.0).type == mavlink2.MAV_TYPE_VTOL_TILTROTOR
        assert link.param_read("CA_IMAX").value == 10.0
        fake.telemetry(7)
        assert link.wait_until(lambda: link.fcs_time_s >= 0.07 - 1e-9, 10.0)
        assert not link.wait_until(lambda: False, 0.05)
