"""ACM timeline files: the shipped ones parse as the paper says; every kind of bad input names file, key, reason."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ground.acm import (
    AcmError,
    FailureEvent,
    PitchEvent,
    PositionEvent,
    VelocityEvent,
    load_vehicle_limits,
    plant_failures,
)
from ground.acm_file import load_acm, resolve_acm
from ground.acm_messages import (
    pitch_target_message,
    position_target_message,
    setpoint_messages,
    velocity_target_message,
)
from plumbing.dialect import mavlink2

ROOT = Path(__file__).resolve().parents[2]
ACM_DIR = ROOT / "configs" / "acm"
PAPER = ROOT / "configs" / "vehicles" / "paper.toml"
SIX_FAN = ROOT / "configs" / "vehicles" / "six_fan.toml"

HEAD = f"""
[acm]
name = "t"
vehicle_file = "{PAPER}"
duration_s = 10.0
"""


def write(tmp_path: Path, body: str, head: str = HEAD) -> Path:
    path = tmp_path / "t.toml"
    path.write_text(head + body)
    return path


def test_acm1_is_the_paper_section_6_1() -> None:
    acm = load_acm(ACM_DIR / "acm1.toml")
    assert acm.vehicle_file == PAPER
    assert acm.initial is not None and acm.initial.h_m == 1000.0 and acm.initial.x_m == 0.0
    climb, pitch_up, descend, pitch_down = acm.events
    assert climb == PositionEvent(t_s=5.0, x_m=None, h_m=1050.0, x_rate_m_per_s=None, h_rate_m_per_s=4.0)
    assert pitch_up == PitchEvent(t_s=5.0, theta_rad=math.radians(5.0), rate_rad_per_s=0.01)
    assert descend == PositionEvent(t_s=45.0, x_m=None, h_m=1000.0, x_rate_m_per_s=None, h_rate_m_per_s=2.0)
    assert pitch_down == PitchEvent(t_s=45.0, theta_rad=0.0, rate_rad_per_s=0.01)
    # 50 m at 4 m/s = 12.5 s (the paper's "for 12.5 s"), 50 m at 2 m/s = 25 s; pitch limited to 0.4 deg/s
    # (docs/decisions/errata.md ERR-4) ends at 45 + 12.5 = 57.5 s: the run must last beyond 70 s to settle.
    assert acm.duration_s >= 75.0
    final = {t.channel: (t.value, t.tolerance) for t in acm.final}
    assert final["h"] == (1000.0, 0.5) and final["x"] == (0.0, 0.5)
    assert final["theta"][0] == 0.0 and final["theta"][1] == pytest.approx(math.radians(0.2))


def test_acm2_is_the_paper_section_6_2() -> None:
    acm = load_acm(ACM_DIR / "acm2.toml")
    reverse, pitch_up, pitch_down = acm.events
    assert isinstance(reverse, VelocityEvent) and reverse.t_s == 5.0
    assert reverse.vx_m_per_s == pytest.approx(-5.0) and reverse.vz_m_per_s == pytest.approx(0.0, abs=1e-12)
    assert pitch_up == PitchEvent(t_s=5.0, theta_rad=math.radians(5.0), rate_rad_per_s=0.01)
    assert pitch_down == PitchEvent(t_s=20.0, theta_rad=0.0, rate_rad_per_s=0.01)
    channels = {t.channel for t in acm.final}
    assert "x" not in channels and {"vx", "vz", "theta", "h"} <= channels


@pytest.mark.parametrize("path", sorted(ACM_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_acm_loads_and_expands(path: Path) -> None:
    acm = load_acm(path)
    assert acm.name == path.stem
    assert acm.final, "every shipped ACM states final targets"
    for setpoint in setpoint_messages(acm):
        assert setpoint.message.time_boot_ms == round(setpoint.t_s * 1000)
        assert setpoint.queued == (setpoint.t_s > 0)


def test_failure_scenarios_name_their_vehicles() -> None:
    canard = load_acm(ACM_DIR / "six_fan_canard_off_hover.toml")
    assert canard.vehicle_file == SIX_FAN
    (fail,) = canard.events
    assert fail == FailureEvent(t_s=5.0, unit=101, failure_type=1, instance=1, factor=0.0, target=0)
    stuck = load_acm(ACM_DIR / "paper_tilt_stuck_acm2.toml")
    fails = [e for e in stuck.events if isinstance(e, FailureEvent)]
    assert fails == [FailureEvent(t_s=10.0, unit=102, failure_type=2, instance=2, factor=0.0, target=0)]


def test_plant_failures_are_the_physical_fail_and_clear_events(tmp_path: Path) -> None:
    """What vtol-sim waits for the plant before uploading: the events the FCS forwards, not its own declarations."""
    stuck = load_acm(ACM_DIR / "paper_tilt_stuck_acm2.toml")
    assert plant_failures(stuck) == tuple(e for e in stuck.events if isinstance(e, FailureEvent))
    assert plant_failures(load_acm(ACM_DIR / "acm1.toml")) == ()
    path = tmp_path / "declared.toml"
    path.write_text(f'[acm]\nname = "d"\nvehicle_file = "{PAPER}"\nduration_s = 9.0\n'
                    '[[event]]\nt_s = 1.0\nkind = "fail"\nunit = "thrust"\ntype = "off"\ninstance = 1\n'
                    'target = "fcs"\n'
                    '[[event]]\nt_s = 2.0\nkind = "clear"\nunit = "thrust"\ninstance = 1\n')
    declared, cleared = load_acm(path).events
    assert declared.target == 1 and plant_failures(load_acm(path)) == (cleared,)  # the clear goes to the plant


def test_resolve_by_name_or_path(tmp_path: Path) -> None:
    assert resolve_acm("acm1", ACM_DIR) == ACM_DIR / "acm1.toml"
    assert resolve_acm(str(ACM_DIR / "acm2.toml"), ACM_DIR) == ACM_DIR / "acm2.toml"
    with pytest.raises(AcmError, match="no ACM named 'nope'.*acm1"):
        resolve_acm("nope", ACM_DIR)
    with pytest.raises(AcmError, match="no such ACM file"):
        resolve_acm(str(tmp_path / "missing.toml"), ACM_DIR)


BAD_CASES = [
    # (body, key in the message, reason fragment)
    ("[[event]]\nt_s = 1.0\nkind = \"warp\"\n", "event[0].kind", "unknown kind 'warp'"),
    ("[[event]]\nt_s = 1.0\nkind = \"position\"\nh_m = 1.0\nspeed = 3.0\n", "event[0].speed", "unknown key"),
    ("[[event]]\nkind = \"position\"\nh_m = 1.0\n", "event[0].t_s", "missing key"),
    ("[[event]]\nt_s = \"soon\"\nkind = \"position\"\nh_m = 1.0\n", "event[0].t_s", "must be a number"),
    ("[[event]]\nt_s = true\nkind = \"position\"\nh_m = 1.0\n", "event[0].t_s", "must be a number"),
    ("[[event]]\nt_s = 11.0\nkind = \"position\"\nh_m = 1.0\n", "event[0].t_s", "must be in [0, 10]"),
    ("[[event]]\nt_s = 0.0005\nkind = \"position\"\nh_m = 1.0\n", "event[0].t_s", "whole number of milliseconds"),
    ("[[event]]\nt_s = 5.0\nkind = \"position\"\nh_m = 1.0\n[[event]]\nt_s = 4.0\nkind = \"pitch\"\ntheta_deg = 1.0\n",
     "event[1].t_s", "must not decrease"),
    ("[[event]]\nt_s = 1.0\nkind = \"position\"\n", "event[0]", "needs x_m and/or h_m"),
    ("[[event]]\nt_s = 1.0\nkind = \"position\"\nh_m = 1.0\nx_rate_m_per_s = 1.0\n", "event[0].x_rate_m_per_s",
     "without x_m"),
    ("[[event]]\nt_s = 1.0\nkind = \"position\"\nh_m = 1.0\nh_rate_m_per_s = 0.0\n", "event[0].h_rate_m_per_s",
     "must be in (0, 50]"),
    ("[[event]]\nt_s = 1.0\nkind = \"position\"\nh_m = nan\n", "event[0].h_m", "must be finite"),
    ("[[event]]\nt_s = 1.0\nkind = \"velocity\"\nvx_m_per_s = 1.0\n", "event[0].vz_m_per_s", "missing key"),
    ("[[event]]\nt_s = 1.0\nkind = \"velocity\"\nvx_m_per_s = 1.0\nvz_m_per_s = 0.0\nv_m_per_s = 1.0\n",
     "event[0]", "not both"),
    ("[[event]]\nt_s = 1.0\nkind = \"velocity\"\nv_m_per_s = 1.0\nlambda_deg = 120.0\n", "event[0].lambda_deg",
     "must be in [-90, 90]"),
    ("[[event]]\nt_s = 1.0\nkind = \"pitch\"\nrate_rad_per_s = 0.01\n", "event[0].theta_deg", "missing key"),
    ("[[event]]\nt_s = 1.0\nkind = \"pitch\"\ntheta_deg = 1.0\nrate_rad_per_s = 0.01\nrate_deg_per_s = 0.5\n",
     "event[0]", "not both"),
    ("[[event]]\nt_s = 1.0\nkind = \"mode\"\nmode = \"velocity\"\n", "event[0].t_s", "only allowed at t_s = 0"),
    ("[[event]]\nt_s = 0.0\nkind = \"mode\"\nmode = \"hover\"\n", "event[0].mode", "must be one of position, velocity"),
    ("[[event]]\nt_s = 2.0\nkind = \"param\"\nname = \"CA_IMAX\"\nvalue = 5.0\n", "event[0].t_s", "only allowed at t_s = 0"),
    ("[[event]]\nt_s = 0.0\nkind = \"param\"\nname = \"NOSUCH\"\nvalue = 5.0\n", "event[0].name",
     "unknown parameter 'NOSUCH': the FCS would refuse it"),
    ("[[event]]\nt_s = 0.0\nkind = \"param\"\nname = \"CA_IMAX\"\nvalue = -5.0\n", "event[0].value",
     "CA_IMAX: must be in [1, 100] (got -5): the FCS would refuse it"),
    ("[[event]]\nt_s = 0.0\nkind = \"param\"\nname = \"CA_IMAX\"\nvalue = 5.5\n", "event[0].value",
     "CA_IMAX: must be an integer"),
    ("[[event]]\nt_s = 0.0\nkind = \"param\"\nname = \"SP_QUEUED\"\nvalue = 1.0\n", "event[0].value",
     "SP_QUEUED: read-only"),
    ("[[event]]\nt_s = 0.0\nkind = \"param\"\nname = \"CA_METHOD\"\nvalue = 999.0\n", "event[0].value",
     "CA_METHOD must be the code of a registered allocator"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"off\"\ninstance = 3\n", "event[0].instance",
     "thruster number 1..2 of paper"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"off\"\ninstance = 1.5\n", "event[0].instance",
     "must be an integer"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"rotor\"\ntype = \"off\"\ninstance = 1\n", "event[0].unit",
     "must be one of thrust, tilt"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"melted\"\ninstance = 1\n", "event[0].type",
     "must be one of off, stuck, wrong, slow"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"slow\"\ninstance = 1\n", "event[0].factor",
     "required for type slow"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"slow\"\ninstance = 1\nfactor = 1.5\n",
     "event[0].factor", "must be in (0, 1]"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"slow\"\ninstance = 1\nfactor = 1e-50\n",
     "event[0].factor", "must be in (0, 1] (got 1e-50, 0 as the command's 32-bit float)"),
    ("[[event]]\nt_s = 1.0\nkind = \"fail\"\nunit = \"thrust\"\ntype = \"off\"\ninstance = 1\nfactor = 0.5\n",
     "event[0].factor", "only meaningful"),
    ("[[event]]\nt_s = 1.0\nkind = \"clear\"\nunit = \"tilt\"\ninstance = 1\ntarget = \"moon\"\n", "event[0].target",
     "must be one of physical, fcs"),
    ("[final]\nh_m = 1000.0\n", "final.h_m", "needs a tolerance final.h_tol_m"),
    ("[final]\nh_tol_m = 1.0\n", "final.h_tol_m", "given without final.h_m"),
    ("[final]\nh_m = 1000.0\nh_tol_m = -1.0\n", "final.h_tol_m", "must be in (0"),
    ("[final]\naltitude = 3.0\n", "final.altitude", "unknown key"),
    ("[initial]\nx_m = 3.0\n", "initial.h_m", "missing key"),
    ("[extra]\na = 1\n", "extra", "unknown key"),
    ("[[event]]\nt_s = 1.0\nkind = \"position\"\nh_m = [1.0]\n", "event[0].h_m", "must be a number"),
]


@pytest.mark.parametrize("body,key,reason", BAD_CASES, ids=[c[1] + ":" + c[2][:20] for c in BAD_CASES])
def test_bad_acm_names_file_key_and_reason(tmp_path: Path, body: str, key: str, reason: str) -> None:
    path = write(tmp_path, body)
    with pytest.raises(AcmError) as info:
        load_acm(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert reason in message, message
    assert info.value.key == key


@pytest.mark.parametrize(
    "head,key,reason",
    [
        ("[acm]\nname = \"t\"\nduration_s = 1.0\n", "acm.vehicle_file", "missing key"),
        (f"[acm]\nname = \"t\"\nvehicle_file = \"{PAPER}\"\nduration_s = 0.0\n", "acm.duration_s", "must be in (0"),
        (f"[acm]\nname = \"\"\nvehicle_file = \"{PAPER}\"\nduration_s = 1.0\n", "acm.name", "must not be empty"),
        ("[acm]\nname = \"t\"\nvehicle_file = \"nowhere.toml\"\nduration_s = 1.0\n", "acm.vehicle_file", "no such file"),
        (f"[acm]\nname = \"t\"\nvehicle_file = \"{PAPER}\"\nduration_s = 1.0\ncolour = 1\n", "acm.colour", "unknown key"),
        ("name = \"t\"\n", "name", "unknown key"),
    ],
)
def test_bad_header(tmp_path: Path, head: str, key: str, reason: str) -> None:
    path = write(tmp_path, "", head=head)
    with pytest.raises(AcmError) as info:
        load_acm(path)
    assert info.value.key == key and reason in str(info.value)


def test_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    path = write(tmp_path, "[[event]\n")
    with pytest.raises(AcmError, match="invalid TOML"):
        load_acm(path)
    with pytest.raises(AcmError, match="no such file"):
        load_acm(tmp_path / "absent.toml")


def test_vehicle_file_relative_to_the_acm(tmp_path: Path) -> None:
    (tmp_path / "vehicles").mkdir()
    (tmp_path / "vehicles" / "v.toml").write_text(PAPER.read_text())
    (tmp_path / "acm").mkdir()
    path = tmp_path / "acm" / "a.toml"
    path.write_text("[acm]\nname = \"a\"\nvehicle_file = \"../vehicles/v.toml\"\nduration_s = 2.0\n")
    assert load_acm(path).vehicle_file == tmp_path / "vehicles" / "v.toml"


def test_vehicle_file_by_name(tmp_path: Path) -> None:
    path = tmp_path / "a.toml"
    path.write_text("[acm]\nname = \"a\"\nvehicle_file = \"six_fan\"\nduration_s = 2.0\n")
    acm = load_acm(path)
    assert acm.vehicle_file == SIX_FAN and load_vehicle_limits(acm.vehicle_file).n_thrusters == 6


def test_an_acm_copied_out_of_configs_keeps_its_relative_vehicle(tmp_path: Path) -> None:
    """acm1's ``../vehicles/paper.toml`` does not exist beside a copy in tmp_path: the vehicle of that file name is
    found in configs/vehicles/."""
    copy = tmp_path / "mine.toml"
    copy.write_text((ACM_DIR / "acm1.toml").read_text())
    assert not (tmp_path.parent / "vehicles" / "paper.toml").exists()
    assert load_acm(copy).vehicle_file == PAPER


@pytest.mark.parametrize(
    "ref, fragment",
    [
        ("six_fann", "no vehicle named 'six_fann' (no file "),
        ("../nowhere/v.toml", "no such file "),
        ("", "must be a vehicle name or a file path"),
    ],
)
def test_a_bad_vehicle_file_names_file_key_and_reason(tmp_path: Path, ref: str, fragment: str) -> None:
    path = tmp_path / "a.toml"
    path.write_text(f"[acm]\nname = \"a\"\nvehicle_file = \"{ref}\"\nduration_s = 2.0\n")
    with pytest.raises(AcmError) as info:
        load_acm(path)
    assert str(info.value).startswith(f"{path}: acm.vehicle_file: {fragment}"), str(info.value)
    if ref:
        assert "paper, six_fan" in str(info.value)  # the names it could have been


def test_good_events_of_every_kind(tmp_path: Path) -> None:
    body = """
[[event]]
t_s = 0.0
kind = "mode"
mode = "velocity"
[[event]]
t_s = 0.0
kind = "param"
name = "CA_IMAX"
value = 8.0
[[event]]
t_s = 1.0
kind = "velocity"
v_m_per_s = 2.0
lambda_deg = 30.0
[[event]]
t_s = 1.0
kind = "pitch"
theta_deg = 2.0
rate_deg_per_s = 0.3
[[event]]
t_s = 2.0
kind = "fail"
unit = "tilt"
type = "wrong"
instance = 0
factor = 0.5
target = "fcs"
[[event]]
t_s = 3.0
kind = "clear"
unit = "tilt"
instance = 0
"""
    acm = load_acm(write(tmp_path, body))
    mode, param, vel, pitch, fail, clear = acm.events
    assert mode.mode == 1 and param.name == "CA_IMAX" and param.value == 8.0
    assert vel.vx_m_per_s == pytest.approx(2.0 * math.cos(math.radians(30)))
    assert vel.vz_m_per_s == pytest.approx(-1.0)  # climbing: NED vz negative
    assert pitch.rate_rad_per_s == pytest.approx(math.radians(0.3))
    assert fail == FailureEvent(t_s=2.0, unit=102, failure_type=4, instance=0, factor=0.5, target=1)
    assert clear.failure_type == 0 and clear.t_s == 3.0


def test_position_message_fields() -> None:
    msg = position_target_message(time_boot_ms=5000, x_m=None, h_m=1050.0, h_rate_m_per_s=4.0)
    assert msg.time_boot_ms == 5000 and msg.coordinate_frame == mavlink2.MAV_FRAME_LOCAL_NED
    assert msg.z == -1050.0 and msg.vz == 4.0
    assert msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
    assert msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    assert not msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
    assert not msg.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    vel = velocity_target_message(time_boot_ms=0, vx_m_per_s=-5.0, vz_m_per_s=0.0)
    position_bits = (mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
                     | mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    assert vel.type_mask & position_bits == position_bits and vel.vx == -5.0
    assert not vel.type_mask & mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
    pitch = pitch_target_message(time_boot_ms=20000, theta_rad=math.radians(5.0), rate_rad_per_s=0.01)
    assert 2 * math.atan2(pitch.q[2], pitch.q[0]) == pytest.approx(math.radians(5.0))
    assert pitch.body_pitch_rate == 0.01
    assert not pitch.type_mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    no_rate = pitch_target_message(time_boot_ms=0, theta_rad=0.0, rate_rad_per_s=None)
    assert no_rate.type_mask & mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    with pytest.raises(ValueError):
        position_target_message(time_boot_ms=0, x_m=None, h_m=None)
    with pytest.raises(ValueError):
        pitch_target_message(time_boot_ms=-1, theta_rad=0.0, rate_rad_per_s=None)
    with pytest.raises(ValueError):
        velocity_target_message(time_boot_ms=0, vx_m_per_s=math.inf, vz_m_per_s=0.0)


def test_time_offset_shifts_every_setpoint() -> None:
    acm = load_acm(ACM_DIR / "acm1.toml")
    shifted = setpoint_messages(acm, time_offset_s=12.34)
    assert [s.message.time_boot_ms for s in shifted] == [17340, 17340, 57340, 57340]
    with pytest.raises(ValueError):
        setpoint_messages(acm, time_offset_s=-1.0)


def test_vehicle_limits_reader() -> None:
    paper = load_vehicle_limits(PAPER)
    np.testing.assert_allclose(paper.u_min, [0.0, 0.0, math.radians(-30.0), 0.0])
    np.testing.assert_allclose(paper.u_max, [5.7, 5.7, math.radians(100.0), math.radians(100.0)])
    np.testing.assert_allclose(paper.rate_limit, [4.0, 4.0, math.radians(30.0), math.radians(30.0)])
    np.testing.assert_allclose(paper.position_x_m, [1.0, -1.0])
    assert paper.actuator_names == ("T_canard", "T_wing", "Gamma_canard", "Gamma_wing")
    six = load_vehicle_limits(SIX_FAN)
    assert six.n_thrusters == 6 and six.u_max.shape == (12,)
    with pytest.raises(ValueError):
        paper.u_min[0] = 1.0  # read-only


def test_bad_vehicle_file(tmp_path: Path) -> None:
    text = PAPER.read_text().replace("tilt_min_deg = 0.0", "tilt_min_deg = 120.0")
    path = tmp_path / "v.toml"
    path.write_text(text)
    with pytest.raises(AcmError) as info:
        load_vehicle_limits(path)
    assert info.value.key == "thruster[1].tilt_min_deg" and "must be < tilt_max_deg" in str(info.value)
    path.write_text(PAPER.read_text().replace("thrust_zeta = 1.0", "thrust_zeta = 1.0\nspin = 2", 1))
    with pytest.raises(AcmError, match=r"thruster\[0\]\.spin: unknown key"):
        load_vehicle_limits(path)
