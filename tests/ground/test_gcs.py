"""vtol-gcs against the scripted fake FCS: every subcommand's outcome, exit codes and messages."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from ground.gcs import main
from ground.launch import find_free_instance
from plumbing.dialect import mavlink2, tlog_reader
from ground.ports import ground_port
from tests.ground.test_fake_fcs import FakeFcs, Script, wait_for


@pytest.fixture
def instance() -> int:
    return find_free_instance(random.Random())


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_no_fcs(capsys: pytest.CaptureFixture[str], instance: int) -> None:
    code, _, err = run(capsys, "arm", "--instance", str(instance), "--timeout", "0.2")
    assert code == 1
    assert f"no FCS heartbeat on 127.0.0.1:{ground_port(instance)} within 0.2 s" in err


def test_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(capsys, "fly")[0] == 2
    assert run(capsys, "setpoint", "pitch")[0] == 2  # --theta-deg missing
    code, _, err = run(capsys, "setpoint", "velocity", "--vx", "1")
    assert code == 2 and "both --vx and --vz" in err
    code, _, err = run(capsys, "setpoint", "position", "--rate", "-1", "--h-m", "3")
    assert code == 2 and "expected a number > 0" in err
    code, _, err = run(capsys, "acm", "run", "no_such_acm", "--timeout", "0.1")
    assert code == 2 and "no ACM named 'no_such_acm'" in err  # as vtol-sim: a bad ACM is a usage error


def test_arm_mode_params_and_status(capsys: pytest.CaptureFixture[str], instance: int) -> None:
    n = str(instance)
    with FakeFcs(ground_port(instance)) as fake:
        code, out, _ = run(capsys, "arm", "--instance", n)
        assert code == 0 and "arm: accepted" in out and fake.armed
        code, out, _ = run(capsys, "--instance", n, "mode", "velocity")
        assert code == 0 and fake.mode == 1
        code, out, _ = run(capsys, "param", "get", "CA_METHOD", "--instance", n)
        assert code == 0 and out.strip() == "CA_METHOD = 2 (ca2)"
        code, out, _ = run(capsys, "param", "set", "CA_IMAX", "6", "--instance", n)
        assert code == 0 and "CA_IMAX = 6: accepted" in out and fake.params["CA_IMAX"] == 6.0
        code, out, _ = run(capsys, "param", "list", "--instance", n)
        assert code == 0 and out.splitlines()[0].split() == ["CA_METHOD", "2", "(ca2)"] and len(out.splitlines()) == 12
        code, _, err = run(capsys, "param", "set", "SP_QUEUED", "3", "--instance", n)  # judged before sending
        assert code == 2 and "SP_QUEUED: read-only: the FCS would refuse it; nothing sent" in err, err
        code, _, err = run(capsys, "param", "set", "CA_IMAX", "101", "--instance", n)
        assert code == 2 and "CA_IMAX: must be in [1, 100] (got 101)" in err, err
        code, _, err = run(capsys, "param", "get", "A_NAME_OF_17_CHAR", "--instance", n)
        assert code == 2 and "1..16 ASCII characters" in err, err
        assert [m.param_id for m in fake.received if m.get_type() == "PARAM_SET"] == ["CA_IMAX"]  # the 6 alone
        fake.streaming = True
        code, out, _ = run(capsys, "status", "--once", "--instance", n)
        assert code == 0
        assert "mode: velocity   armed: yes" in out
        assert "h  1000.000 m" in out and "h  1050.000 m" in out  # actual and reference
        assert "T [N]  4.900  4.900" in out and "Gamma [deg]   90.00   90.00" in out
        assert "CA iterations: 2" in out
        assert "working set (T..., Gamma...; r = rate bound): +r 0 0 0" in out
        assert "faults: CA_SATURATED, ACTUATOR_1_FAILED" in out
        code, out, err = run(capsys, "disarm", "--instance", n)
        assert code == 1 and fake.armed and "DENIED" in err and "disarm refused: armed in flight" in err
        assert "`vtol-gcs disarm --force` forces it" in err and "param2" not in err  # our option, not the wire's
        code, out, _ = run(capsys, "disarm", "--force", "--instance", n)
        assert code == 0 and not fake.armed and fake.commands[-1].param2 == 21196.0


def test_setpoints(capsys: pytest.CaptureFixture[str], instance: int) -> None:
    n = str(instance)
    with FakeFcs(ground_port(instance)) as fake:
        code, out, _ = run(capsys, "setpoint", "position", "--h-m", "1010", "--rate", "2", "--at-s", "3", "--instance", n)
        assert code == 0 and "queued by the FCS for t = 3 s (SP_QUEUED = 1;" in out
        sp = fake.queued[0]
        assert sp.time_boot_ms == 3000 and sp.z == -1010.0 and sp.vz == 2.0
        code, out, _ = run(capsys, "setpoint", "velocity", "--v", "-5", "--lambda-deg", "0", "--instance", n)
        assert code == 0 and "applied by the FCS" in out
        assert fake.applied[-1].vx == pytest.approx(-5.0)
        code, _, _ = run(capsys, "setpoint", "pitch", "--theta-deg", "5", "--rate-deg-s", "0.4", "--instance", n)
        assert code == 0 and fake.applied[-1].get_type() == "SET_ATTITUDE_TARGET"
    instance2 = find_free_instance(random.Random())
    with FakeFcs(ground_port(instance2), Script(reject_setpoints=True)):
        code, _, err = run(capsys, "setpoint", "position", "--h-m", "1010", "--instance", str(instance2))
        assert code == 1 and "rejected by the FCS: setpoint rejected: altitude out of range" in err


def test_a_setpoint_timed_in_the_past_is_said_to_apply_at_once(capsys: pytest.CaptureFixture[str],
                                                                instance: int) -> None:
    """``--at-s`` behind the FCS's clock: an armed FCS takes it at its next step, a disarmed one at the arm, and the
    command says which instead of "queued for t = 1 s"."""
    argv = ("setpoint", "position", "--h-m", "1010", "--at-s", "1", "--instance", str(instance))
    with FakeFcs(ground_port(instance)) as fake:
        fake._k = 6000  # the FCS's telemetry says t = 60 s
        fake.streaming = True
        code, disarmed, _ = run(capsys, *argv)
        fake.armed = True
        fake.heartbeat()
        code_armed, armed, _ = run(capsys, *argv)
    assert code == code_armed == 0, (disarmed, armed)
    for out in (disarmed, armed):
        assert "setpoint position h 1010 m: t = 1 s is already past (FCS time 60." in out, out
        assert "queued by the FCS" not in out, out
    assert "the FCS applies it at the arm (only the last per channel and mode count then)" in disarmed, disarmed
    assert "the FCS applies it at its next control step" in armed, armed


def test_fail_inject_and_clear(capsys: pytest.CaptureFixture[str], instance: int) -> None:
    with FakeFcs(ground_port(instance)) as fake:
        code, out, _ = run(capsys, "--instance", str(instance), "fail", "inject", "--unit", "thrust", "--type", "off",
                           "--instance", "2", "--at-s", "7.5")
        assert code == 0 and "thrust 2 off at t = 7.5 s (physical): accepted" in out
        cmd = fake.commands[-1]
        assert (cmd.command, cmd.param1, cmd.param2, cmd.param3, cmd.param5, cmd.param6) == (
            mavlink2.MAV_CMD_INJECT_FAILURE, 101, 1, 2, 7.5, 0)
        code, out, _ = run(capsys, "fail", "clear", "--unit", "tilt", "--instance", "0", "--fcs-only",
                           "--sitl-instance", str(instance))
        assert code == 0 and fake.commands[-1].param2 == 0 and fake.commands[-1].param6 == 1
    instance2 = find_free_instance(random.Random())
    script = Script(results={mavlink2.MAV_CMD_INJECT_FAILURE: mavlink2.MAV_RESULT_UNSUPPORTED})
    with FakeFcs(ground_port(instance2), script):
        code, _, err = run(capsys, "--instance", str(instance2), "fail", "inject", "--unit", "tilt", "--type", "wrong",
                           "--factor", "0.5", "--instance", "1")
        assert code == 1 and "FCS answered MAV_RESULT_UNSUPPORTED" in err


def test_acm_run_shifts_a_running_fcs_clock(capsys: pytest.CaptureFixture[str], instance: int) -> None:
    with FakeFcs(ground_port(instance)) as fake:
        fake._k = 1234  # the FCS clock already runs (12.34 s when streaming starts)
        fake.streaming = True
        code, out, _ = run(capsys, "acm", "run", "acm1", "--no-wait", "--instance", str(instance))
        assert code == 0, out
        # Shift = FCS time + 1 s lead, rounded up to a 10 ms step; every effect time is shifted by it.
        shift_ms = fake.queued[0].time_boot_ms - 5000
        assert shift_ms >= 13340 and shift_ms % 10 == 0
        assert [m.time_boot_ms for m in fake.queued] == [s + shift_ms for s in (5000, 5000, 45000, 45000)]
        assert f"timeline shifted by {shift_ms / 1000:g} s" in out and fake.armed


def test_record(capsys: pytest.CaptureFixture[str], instance: int, tmp_path: Path) -> None:
    path = tmp_path / "rec.tlog"
    with FakeFcs(ground_port(instance)) as fake:
        # The recorder is another process in real use; here main() runs in this thread for a bounded time
        # while the fake heartbeats (20 Hz).
        code, out, _ = run(capsys, "record", str(path), "--duration-s", "0.3", "--instance", str(instance))
        assert code == 0 and "records" in out
    conn = tlog_reader(str(path))
    beats = 0
    while conn.recv_match(type="HEARTBEAT") is not None:
        beats += 1
    conn.close()
    assert beats >= 2
    assert wait_for(lambda: any(m.get_type() == "HEARTBEAT" for m in fake.received), 0.1)


def test_a_parameter_is_printed_whole_and_ca_method_with_its_allocator() -> None:
    """A plug-in's 7-digit CA_METHOD code in full (``:g`` printed 6.24437e+06) and the allocator it names; other
    values as ``:g`` (a float32's 0.949999988 as 0.95)."""
    from ground.gcs import _param_text
    from plumbing.methods import METHOD_CODES

    assert _param_text("CA_METHOD", float(METHOD_CODES["ca3"])) == f"{METHOD_CODES['ca3']} (ca3)"
    assert _param_text("CA_METHOD", 6244371.0) == "6244371 (no registered allocator here)"
    assert _param_text("CA_CF_GAIN", 0.949999988079071) == "0.95"
    assert _param_text("CA_IMAX", 6.0) == "6" and _param_text("CA_GAMMA", 1.0e6) == "1000000"
