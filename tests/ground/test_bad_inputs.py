"""Every bad input a new user met (issue: the stack as MAVLink users meet it): its exit code and its one-line
message, for `python -m ground.gcs` (against the scripted fake FCS) and `vtol-sim` (refused before any process
starts), plus the one wording of an unknown configuration key in all three programs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fcs.config import load_fcs
from ground.link import GroundLink
from plumbing.dialect import tlog_reader
from ground.operations import status_snapshot
from ground.ports import ground_port
from plumbing.pilot_limits import PILOT_LIMIT_KEYS
from plumbing.tables import ConfigError
from ground.sim import main as sim_main
from tests.ground.test_fake_fcs import FakeFcs, free_udp_port, wait_for
from tests.ground.test_gcs import instance  # noqa: F401 - the fixture
from tests.ground.test_gcs import run as gcs

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "vehicles" / "paper.toml"


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def acm_file(tmp_path: Path, h_m: float, theta_deg: float = 2.0) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(f"""
[acm]
name = "bad"
vehicle_file = "{PAPER}"
duration_s = 10.0
[[event]]
t_s = 1.0
kind = "position"
h_m = 1010.0
[[event]]
t_s = 2.0
kind = "position"
h_m = {h_m}
[[event]]
t_s = 3.0
kind = "pitch"
theta_deg = {theta_deg}
""")
    return path


# ------------------------------------------------------------------------------------------- the FCS's limits
def test_gcs_setpoint_outside_the_published_limits_exits_2_and_sends_nothing(
        capsys: pytest.CaptureFixture[str], instance: int) -> None:
    with FakeFcs(ground_port(instance)) as fake:
        code, _, err = gcs(capsys, "setpoint", "position", "--h-m", "99999", "--instance", str(instance))
        assert code == 2
        assert one_line(err) == ("error: setpoint position h 99999 m: altitude 99999 m outside [-1000, 3000] m (the "
                                 "FCS's LIM_* parameters): the FCS would refuse it; nothing sent")
        code, _, err = gcs(capsys, "setpoint", "pitch", "--theta-deg", "12", "--instance", str(instance))
        assert code == 2 and "pitch 12 deg outside [-10, 10] deg" in one_line(err)
        code, _, err = gcs(capsys, "setpoint", "velocity", "--vx", "0", "--vz", "-3", "--instance", str(instance))
        assert code == 2 and "flight-path angle 90 deg outside [-2, 4] deg" in one_line(err)
        code, _, err = gcs(capsys, "setpoint", "velocity", "--v", "90", "--lambda-deg", "0", "--instance", str(instance))
        assert code == 2 and "airspeed 90 m/s outside [-5, 80] m/s" in one_line(err)
        assert fake.queued == [] and fake.applied == []
        code, _, _ = gcs(capsys, "setpoint", "position", "--h-m", "3000", "--instance", str(instance))
        assert code == 0 and len(fake.applied) == 1  # on the limit: allowed


def test_gcs_acm_outside_the_limits_exits_2_before_uploading(capsys: pytest.CaptureFixture[str], instance: int,
                                                             tmp_path: Path) -> None:
    path = acm_file(tmp_path, h_m=5000.0, theta_deg=11.0)
    with FakeFcs(ground_port(instance)) as fake:
        code, _, err = gcs(capsys, "acm", "run", str(path), "--instance", str(instance))
        assert code == 2
        assert one_line(err) == (f"error: {path}: event[1] (position at t = 2 s): altitude 5000 m outside [-1000, 3000]"
                                 " m (the FCS's LIM_* parameters) (and 1 more): the FCS would refuse it; nothing sent")
        assert fake.queued == [] and not fake.armed


def test_sim_acm_outside_the_fcs_config_exits_2_before_any_process(capsys: pytest.CaptureFixture[str],
                                                                  tmp_path: Path) -> None:
    path = acm_file(tmp_path, h_m=5000.0)
    code = sim_main(["run", str(path), "--allocator", "ca2", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert one_line(err) == (f"error: {path}: event[1] (position at t = 2 s): altitude 5000 m outside [-1000, 3000] m "
                             f"({REPO / 'configs' / 'fcs.toml'}): the FCS would refuse it")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------------- vtol-sim arguments
@pytest.mark.parametrize(("old", "new", "message"), [
    ("k_u_per_s", "k_uu_per_s", "ndi.k_uu_per_s: unknown key (allowed: k_q_per_s, k_u_per_s, k_w_per_s)"),
    ("i_max = 10", "i_max = -3", "allocation.i_max: must be >= 1 (got -3)"),
    ("pitch_limit_deg", "pitch_limit_dg",
     f"pilot_limits.pitch_limit_dg: unknown key (allowed: {', '.join(sorted(PILOT_LIMIT_KEYS))})"),
], ids=["ndi", "allocation", "pilot_limits"])
def test_sim_fcs_config_typo_exits_2_up_front(capsys: pytest.CaptureFixture[str], tmp_path: Path, old: str, new: str,
                                              message: str) -> None:
    """A bad key in any table of --fcs-config is refused before anything starts, worded as the FCS words it."""
    bad = tmp_path / "fcs.toml"
    bad.write_text((REPO / "configs" / "fcs.toml").read_text().replace(old, new, 1))
    code = sim_main(["run", "acm1", "--allocator", "ca2", "--fcs-config", str(bad), "--out", str(tmp_path / "out")])
    assert code == 2
    assert one_line(capsys.readouterr().err) == f"error: --fcs-config: {bad}: {message}"
    with pytest.raises(ConfigError) as fcs_refusal:  # the FCS's own loader, word for word
        load_fcs(bad)
    assert str(fcs_refusal.value) == f"{bad}: {message}"
    assert not (tmp_path / "out").exists()


def test_sim_acm_path_with_a_wrong_suffix(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)
    code = sim_main(["run", "configs/acm/acm1.tom", "--allocator", "ca2", "--out", str(tmp_path / "out")])
    assert code == 2
    assert one_line(capsys.readouterr().err) == (
        "error: configs/acm/acm1.tom: no such ACM file (did you mean configs/acm/acm1.toml?)")


# ------------------------------------------------------------------------------------------- vtol-gcs commands
@pytest.mark.parametrize("argv, message", [
    (["--type", "wrong"], "error: fail inject --type wrong needs --factor (the plant has no default for it)"),
    (["--type", "slow"], "error: fail inject --type slow needs --factor (the plant has no default for it)"),
    (["--type", "off", "--factor", "0.5"], "error: fail inject --type off takes no --factor"),
    (["--type", "wrong", "--factor", "3"], "error: fail inject --type wrong: --factor must be in [0, 2] (got 3)"),
    # the factor travels as a 32-bit float (COMMAND_LONG): 1e-50 would reach the plant as 0
    (["--type", "slow", "--factor", "1e-50"],
     "error: fail inject --type slow: --factor must be in (0, 1] (got 1e-50, 0 as the command's 32-bit float)"),
    (["--unit", "gps", "--type", "stuck"],
     "error: fail inject --unit gps: a GPS failure is off or wrong (--factor = north offset in m)"),
    (["--unit", "gps", "--type", "wrong", "--factor", "2e4"],
     "error: fail inject --type wrong: --factor must be in [-10000, 10000] (got 20000)"),
])
def test_fail_inject_factor_checked_before_sending(capsys: pytest.CaptureFixture[str], argv: list[str],
                                                   message: str) -> None:
    unit = [] if "--unit" in argv else ["--unit", "tilt"]
    code, _, err = gcs(capsys, "--port", str(free_udp_port()), "fail", "inject", *unit, "--instance", "1", *argv)
    assert code == 2 and one_line(err) == message


@pytest.mark.parametrize("argv, message", [
    (["setpoint", "pitch", "--theta-deg", "2", "--at-s", "1e308"],
     "error: vtol-gcs setpoint pitch: argument --at-s: expected at most 4294967 s (the FCS's time since boot is a "
     "32-bit count of milliseconds; got '1e308')"),
    (["setpoint", "position", "--h-m", "1020", "--at-s", "4294967.5"],
     "error: vtol-gcs setpoint position: argument --at-s: expected at most 4294967 s (the FCS's time since boot is "
     "a 32-bit count of milliseconds; got '4294967.5')"),
    (["setpoint", "position", "--x-m", "-1e3", "--at-s", "1e308"],  # -1e3 a value, not an option
     "error: vtol-gcs setpoint position: argument --at-s: expected at most 4294967 s (the FCS's time since boot is a "
     "32-bit count of milliseconds; got '1e308')"),
    (["fail", "inject", "--unit", "tilt", "--type", "stuck", "--instance", "2", "--at-s", "1e308"],
     "error: vtol-gcs fail inject: argument --at-s: expected at most 4294967 s (the FCS's time since boot is a "
     "32-bit count of milliseconds; got '1e308')"),
    (["setpoint", "velocity", "--v", "5", "--lambda-deg", "400"],  # not wrapped to 40 deg behind the user's back
     "error: vtol-gcs setpoint velocity: argument --lambda-deg: expected an angle in [-90, 90] deg (to fly backwards "
     "give a negative --v; got '400')"),
    (["param", "set", "FS_GCS_TIMEOUT_S", "-1e39"],
     "error: vtol-gcs param set: argument value: expected a number within +-3.402823e+38 (PARAM_SET carries a "
     "32-bit float; got '-1e39')"),
])
def test_values_the_wire_cannot_carry_exit_2_before_sending(capsys: pytest.CaptureFixture[str], argv: list[str],
                                                            message: str) -> None:
    """An effect time beyond a time_boot_ms, a parameter beyond a float32: the argument named, nothing sent (there
    is no FCS: a send would time out and exit 1)."""
    code, _, err = gcs(capsys, "--port", str(free_udp_port()), "--timeout", "0.2", *argv)
    assert code == 2 and one_line(err) == message


@pytest.mark.parametrize("argv", [
    ["setpoint", "pitch", "--theta-deg", "2", "--at-s", "4294967"],
    ["fail", "clear", "--unit", "tilt", "--instance", "2", "--at-s", "4294967"],
    ["setpoint", "velocity", "--v", "-5", "--lambda-deg", "-90"],
    ["setpoint", "velocity", "--v", "5", "--lambda-deg", "90"],
    ["param", "set", "CA_GAMMA", "3.4028234663852886e38"],
    ["setpoint", "position", "--h-m", "-1e-3", "--x-m", "-2.5E2"],
])
def test_the_limits_themselves_are_accepted(argv: list[str]) -> None:
    from ground.gcs import parse_command

    assert not isinstance(parse_command(argv), int), argv


def test_param_set_refuses_a_value_beyond_float32_in_the_library() -> None:
    from plumbing.float32 import FLOAT32_MAX

    assert FLOAT32_MAX == float(np.finfo(np.float32).max)
    with GroundLink(port=free_udp_port()) as link:
        with pytest.raises(ValueError, match="within \\+-3.402823e\\+38"):
            link.param_set("FS_GCS_TIMEOUT_S", 1e39, timeout_s=0.01, retries=0)
        assert link.stats.packets_sent == 0


def test_param_get_unknown_names_the_fcs_address_and_its_reason(capsys: pytest.CaptureFixture[str],
                                                                instance: int) -> None:
    with FakeFcs(ground_port(instance)) as fake:
        fcs_port = fake.sock.getsockname()[1]
        code, _, err = gcs(capsys, "param", "get", "NOPE", "--instance", str(instance))
    line = one_line(err)
    assert code == 1
    assert f"from the FCS at 127.0.0.1:{fcs_port} after 4 attempts" in line
    assert f":{ground_port(instance)}" not in line  # not the ground's own port
    assert line.endswith("(PARAM_REQUEST_READ refused: unknown parameter 'NOPE')")


def test_a_refused_parameter_is_explained_by_its_refusal_not_by_the_newest_text(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The FCS's PARAM_SET refusal, then an unrelated fault text and another parameter's refusal before the retries
    run out: the error quotes this parameter's refusal (it quoted whichever STATUSTEXT came last), if it is at most
    2 s old."""
    import ground.link
    from ground.link_messages import StatusText

    now = 1000.0
    monkeypatch.setattr(ground.link.time, "time", lambda: now)
    with GroundLink(port=free_udp_port()) as link:
        texts = [StatusText(now - 2.5, 4, "PARAM_SET refused: unknown parameter 'OLD'"),
                 StatusText(now - 1.0, 4, "PARAM_SET refused: unknown parameter 'NO_SUCH_PARAM'"),
                 StatusText(now - 0.5, 4, "PARAM_SET CA_IMAX refused: out of range"),
                 StatusText(now, 6, "FAULT CLEARED CA_SATURATED (allocator): no bound active")]
        monkeypatch.setattr(link, "statustexts", lambda: texts)
        assert link._recent_reason("PARAM_SET", "NO_SUCH_PARAM") == \
            " (PARAM_SET refused: unknown parameter 'NO_SUCH_PARAM')"
        assert link._recent_reason("PARAM_SET", "OLD") == ""  # 2.5 s old: not this request's answer
        assert link._recent_reason("PARAM_REQUEST_READ", "NO_SUCH_PARAM") == ""
        assert link._recent_reason() == " (FAULT CLEARED CA_SATURATED (allocator): no bound active)"
        assert link._recent_reason(containing="refused") == " (PARAM_SET CA_IMAX refused: out of range)"


def test_status_marks_a_silent_fcs_as_link_lost(instance: int) -> None:
    with GroundLink(instance=instance) as link:
        with FakeFcs(ground_port(instance)) as fake:
            fake.streaming = True
            link.wait_fcs(5.0)
            assert wait_for(lambda: link.fcs_time_s > 0.05)
            assert "LINK LOST" not in status_snapshot(link)
        # the fake has stopped: nothing more arrives; once the silence passes the threshold the view says so
        assert wait_for(lambda: (link.fcs_silent_s or 0.0) > 0.3)
        snapshot = status_snapshot(link, link_lost_s=0.3)
        first = snapshot.splitlines()[0]
        assert "LINK LOST: nothing from the FCS for" in first and "(values below are stale)" in first


def test_record_stopped_by_sigterm_leaves_a_valid_tlog(tmp_path: Path) -> None:
    port = free_udp_port()
    tlog = tmp_path / "flight.tlog"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with FakeFcs(port) as fake:
        fake.streaming = True
        proc = subprocess.Popen([sys.executable, "-m", "ground.gcs", "record", str(tlog), "--port", str(port)],
                                cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # the recorder heartbeats once it has heard the FCS: from then on it is recording
            assert wait_for(lambda: any(m.get_type() == "HEARTBEAT" for m in fake.received), 30.0)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, err
    assert tlog.stat().st_size > 0
    records = int(out.strip().splitlines()[-1].split(": ")[1].split()[0])
    conn = tlog_reader(str(tlog))
    count = 0
    while conn.recv_match() is not None:
        count += 1
    conn.close()
    assert count >= records > 0  # (the receiver may log one more record between the count and the close)


# ------------------------------------------------------------------------------------------- config-key wording
def test_unknown_config_key_worded_one_way_in_the_three_programs(capsys: pytest.CaptureFixture[str],
                                                                 tmp_path: Path) -> None:
    from fcs.cli import main as fcs_main
    from sitl.cli import main as sitl_main

    bad = tmp_path / "vehicle.toml"
    bad.write_text(PAPER.read_text().replace("mass_kg", "mas_kg", 1))
    expected = (f"{bad}: vehicle.mas_kg: unknown key (allowed: gravity_m_per_s2, inertia_yy_kg_m2, mass_kg, name)")
    assert fcs_main(["--vehicle", str(bad), "--instance", "2548"]) == 2
    assert one_line(capsys.readouterr().err) == f"vtol-fcs: error: {expected}"
    assert sitl_main(["--vehicle", str(bad), "--instance", "2548"]) == 2
    assert one_line(capsys.readouterr().err) == f"vtol-sitl: error: {expected}"
    assert sim_main(["run", "acm1", "--allocator", "ca2", "--vehicle", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert one_line(capsys.readouterr().err) == f"error: {expected}"


def test_a_busy_ground_port_is_named_with_the_likely_holder(capsys: pytest.CaptureFixture[str], instance: int) -> None:
    with GroundLink(instance=instance):  # e.g. a `record` running
        code, _, err = gcs(capsys, "arm", "--instance", str(instance))
    assert code == 1
    assert one_line(err) == (f"error: cannot listen on 127.0.0.1:{ground_port(instance)}: Address already in use "
                             "(another ground station listens there: vtol-gcs record or status, MAVProxy, "
                             "QGroundControl?)")
