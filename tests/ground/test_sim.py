"""vtol-sim without the real plant/FCS: argument handling, instance choice, process command lines, and that
the processes are stopped (and named) when the run fails."""

from __future__ import annotations

import io
import random
import socket
import sys
from pathlib import Path

import pytest

import ground.flight as flight
import ground.launch as launch
import ground.sim as sim
from ground.acm import FAILURE_TYPES, FAILURE_UNITS, load_vehicle_limits, with_events
from ground.acm_file import failure_event, load_acm
from ground.link_messages import LinkError
from ground.ports import ground_port, sim_port
from ground.procs import ProcessCrashed
from tests.ground.test_procs import alive

ROOT = Path(__file__).resolve().parents[2]
ACM_DIR = ROOT / "configs" / "acm"
ACM1 = ACM_DIR / "acm1.toml"
PAPER = ROOT / "configs" / "vehicles" / "paper.toml"


def test_speed_parsing() -> None:
    assert sim.parse_speed("max") == "max" and sim.parse_speed("MAX") == "max"
    assert sim.parse_speed("3") == "3.0"
    for bad in ("0", "-1", "fast", "inf", "nan"):
        with pytest.raises(Exception, match="--speed"):
            sim.parse_speed(bad)


def test_free_instance_skips_ports_in_use() -> None:
    n = launch.find_free_instance(random.Random(1))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", sim_port(n)))
        m = launch.find_free_instance(random.Random(1))  # same start: must step past n
    assert m != n and 1 <= m <= launch.MAX_INSTANCE
    assert ground_port(m) == 14550 + 20 * m


def test_command_lines() -> None:
    acm = load_acm(ACM1)
    truth = Path("/tmp/x/truth.npy")
    argv = launch.plant_argv(acm, acm.vehicle_file, 7, "max", truth)
    assert "--lifeline-fd" not in argv
    with_lifeline = launch.plant_argv(acm, acm.vehicle_file, 7, "max", truth, lifeline_fd=9)
    assert with_lifeline[with_lifeline.index("--lifeline-fd") + 1] == "9"
    assert launch.fcs_argv(acm.vehicle_file, 7, "ca3", launch.FCS_CONFIG, lifeline_fd=9)[-2:] == ["--lifeline-fd", "9"]
    assert argv[:3] == [sys.executable, "-m", "sitl"]
    joined = " ".join(argv)
    assert "--instance 7" in joined and "--mode lockstep" in joined and "--speed max" in joined
    assert "--duration 80.0" in joined and f"--log {truth}" in joined
    assert argv[argv.index("--initial") + 1] == "0.0,0.0,0.0,0.0,0.0,1000.0"
    fcs = launch.fcs_argv(acm.vehicle_file, 7, "ca3", launch.FCS_CONFIG)
    assert fcs[:3] == [sys.executable, "-m", "fcs"] and fcs[fcs.index("--method") + 1] == "ca3"
    assert fcs[fcs.index("--mode") + 1] == "lockstep" and fcs[fcs.index("--instance") + 1] == "7"


def test_fail_option_is_an_acm_fail_event() -> None:
    acm = load_acm(ACM1)
    vehicle = load_vehicle_limits(acm.vehicle_file)
    keys = sim.parse_fail("12.345:tilt:wrong:2:0.5")
    assert keys == {"t_s": 12.345, "unit": "tilt", "type": "wrong", "instance": 2, "factor": 0.5}
    event = failure_event("--fail", "fail", keys, acm, vehicle)
    assert (event.t_s, event.unit, event.failure_type, event.instance, event.factor, event.target) == (
        12.345, FAILURE_UNITS["tilt"], FAILURE_TYPES["wrong"], 2, 0.5, 0)
    merged = with_events(acm, [event])
    times = [e.t_s for e in merged.events]
    assert times == sorted(times) and len(merged.events) == len(acm.events) + 1
    assert merged.events[2] is event  # after the two events at 5 s, before those at 45 s


def test_truth_override_reaches_the_plant() -> None:
    acm = load_acm(ACM1)
    argv = launch.plant_argv(acm, acm.vehicle_file, 7, "max", Path("/tmp/x/truth.npy"), Path("/tmp/x/override.toml"))
    assert argv[argv.index("--truth") + 1] == "/tmp/x/override.toml"
    assert "--truth" not in launch.plant_argv(acm, acm.vehicle_file, 7, "max", Path("/tmp/x/truth.npy"))


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["run", "acm1", "--out", "o"], "--allocator"),
        (["run", "acm1", "--allocator", "ca9", "--out", "o"], "invalid choice: 'ca9'"),
        (["run", "acm1", "--allocator", "ca1"], "--out"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--speed", "0"], "--speed"),
        (["compare", "acm1", "--out", "o", "--methods", "ca1,ca1"], "twice"),
        (["compare", "acm1", "--out", "o", "--methods", "ca1,foo"], "comma list"),
        (["run", "no_such", "--allocator", "ca1", "--out", "o"], "no ACM named 'no_such'"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fcs-config", "/nonexistent.toml"], "no such file"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--truth", "/nonexistent.toml"], "--truth: no such file"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--truth", "configs"],
         "--truth: configs is a directory, not a file"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fcs-config", "configs"],
         "--fcs-config: configs is a directory, not a file"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--sensors", "configs"],
         "argument --sensors: configs is a directory, not a file (a sensor file, or 'default')"),
        (["campaign", "configs", "--out", "o"], "error: configs: is a directory, not a file"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fail", "5:thrust:off"], "T:UNIT:TYPE:INSTANCE"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fail", "5:fan:off:1"], "--fail unit"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fail", "5:thrust:ok:1"], "--fail type"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fail", "5:thrust:off:3"], "instance: must be 0"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fail", "81:thrust:off:1"], "t_s: must be in"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--fail", "5:thrust:wrong:1"], "fail.factor: missing"),
        (["run", "acm1", "--allocator", "ca1", "--out", "o", "--seed", "-1"], "--seed"),
    ],
)
def test_usage_errors_exit_2(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert sim.main(argv) == 2
    assert fragment in capsys.readouterr().err


def test_a_vehicle_that_cannot_hover_exits_2_naming_its_file_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    heavy = tmp_path / "heavy.toml"
    heavy.write_text(PAPER.read_text().replace("mass_kg = 1.0", "mass_kg = 1.3"))
    acm = tmp_path / "acm1_heavy.toml"
    acm.write_text((ACM_DIR / "acm1.toml").read_text().replace('"../vehicles/paper.toml"', f'"{heavy}"'))
    for argv in (["run", str(acm), "--allocator", "ca2"], ["run", "acm1", "--allocator", "ca2", "--vehicle", str(heavy)]):
        assert sim.main(argv + ["--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert f"{heavy}: vehicle.mass_kg: the vehicle cannot hover: it needs 12.75 N" in err, err
        assert "11.40 N upward at most" in err
    assert not (tmp_path / "out").exists()


def test_vehicle_option_takes_a_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert sim._vehicle_option("six_fan") == ROOT / "configs" / "vehicles" / "six_fan.toml"
    assert sim.main(["run", "acm1", "--allocator", "ca2", "--out", "o", "--vehicle", "sixfan"]) == 2
    assert "--vehicle: no vehicle named 'sixfan'" in capsys.readouterr().err


SLEEPER = "import threading; print('up', flush=True); threading.Event().wait(120)"  # hangs until stopped


def test_both_processes_get_the_busy_poll_window_only_when_one_is_set() -> None:
    acm = load_acm(ACM1)
    truth = Path("/tmp/x/truth.npy")
    for argv in (launch.plant_argv(acm, acm.vehicle_file, 7, "max", truth, spin_us=1000),
                 launch.fcs_argv(acm.vehicle_file, 7, "ca2", launch.FCS_CONFIG, spin_us=1000)):
        assert argv[argv.index("--spin-us") + 1] == "1000"
    for argv in (launch.plant_argv(acm, acm.vehicle_file, 7, "max", truth),
                 launch.fcs_argv(acm.vehicle_file, 7, "ca2", launch.FCS_CONFIG)):
        assert "--spin-us" not in argv


def test_crash_stops_the_other_process_and_names_the_crashed_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(flight, "plant_argv", lambda *a: [sys.executable, "-c", "import sys; print('plant boom'); sys.exit(5)"])
    monkeypatch.setattr(flight, "fcs_argv", lambda *a: [sys.executable, "-c", SLEEPER])
    acm = load_acm(ACM1)
    settings = launch.SimSettings(startup_timeout_s=20.0, progress=False)
    with pytest.raises(ProcessCrashed) as info:
        flight.fly(acm, "ca2", tmp_path, settings=settings, stderr=io.StringIO())
    assert info.value.name == "sitl" and info.value.returncode == 5 and "plant boom" in str(info.value)
    assert "up" in (tmp_path / "fcs.log").read_text()


def test_no_heartbeat_times_out_and_stops_both(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pids: list[int] = []
    script = "import os, threading; print(os.getpid(), flush=True); threading.Event().wait(120)"
    monkeypatch.setattr(flight, "plant_argv", lambda *a: [sys.executable, "-c", script])
    monkeypatch.setattr(flight, "fcs_argv", lambda *a: [sys.executable, "-c", script])
    acm = load_acm(ACM1)
    settings = launch.SimSettings(startup_timeout_s=3.0, progress=False)
    with pytest.raises(LinkError, match="no FCS heartbeat on 127.0.0.1:.* within 3 s"):
        flight.fly(acm, "ca1", tmp_path, settings=settings, stderr=io.StringIO())
    for name in ("sitl", "fcs"):
        text = (tmp_path / f"{name}.log").read_text().split()
        if text:
            pids.append(int(text[0]))
    assert pids and not any(alive(pid) for pid in pids)


# The FCS's own start-up HEARTBEAT (fcs/mavlink/heartbeat.py, as ``python -m fcs`` starts it), then never ready:
# an FCS stuck loading (e.g. compiling its kernels on a cold cache).
BOOTING = ("import sys, threading; from fcs.mavlink.heartbeat import BootHeartbeat; "
           "print('boot', BootHeartbeat.start(sys.argv[1:]) is not None, flush=True); threading.Event().wait(120)")


def test_a_booting_fcs_is_waited_for_longer_and_named_still_starting(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    real_fcs_argv = launch.fcs_argv
    monkeypatch.setattr(flight, "fcs_argv", lambda *a, **k: [sys.executable, "-c", BOOTING, *real_fcs_argv(*a, **k)[3:]])
    monkeypatch.setattr(flight, "plant_argv", lambda *a: [sys.executable, "-c", SLEEPER])
    monkeypatch.setattr(flight, "BOOT_NOTICE_S", 1.0)
    settings = launch.SimSettings(startup_timeout_s=2.0, boot_timeout_s=4.0, progress=False)
    err = io.StringIO()
    with pytest.raises(LinkError, match=r"within 4 s \(the FCS is still starting: its HEARTBEATs say MAV_STATE_BOOT\)"):
        flight.fly(load_acm(ACM1), "ca2", tmp_path, settings=settings, stderr=err)
    assert "boot True" in (tmp_path / "fcs.log").read_text()
    assert "the FCS is still starting after" in err.getvalue() and "waiting up to 4 s" in err.getvalue()


def test_unknown_method_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown allocator"):
        flight.fly(load_acm(ACM1), "lqr", tmp_path)


def test_child_exit_codes_map_to_ours_with_the_childs_one_line() -> None:
    tail = "2026 sitl.cli INFO: counters: steps=9\nvtol-sitl: error: cannot write the truth log /o/truth.npy: No space"
    error = launch.as_run_error(ProcessCrashed("sitl", 4, tail))
    assert isinstance(error, launch.OutputError) and launch.exit_code_of(error) == 4
    assert str(error) == "vtol-sitl: cannot write the truth log /o/truth.npy: No space"  # "error:" said once, by us
    busy = launch.as_run_error(ProcessCrashed("fcs", 6, "vtol-fcs: error: simulation link udpin:127.0.0.1:14570: "
                                                     "port 14570 is in use"))
    assert isinstance(busy, launch.PortBusy) and launch.exit_code_of(busy) == 6 and "port 14570" in str(busy)
    refused = launch.as_run_error(ProcessCrashed("fcs", 2, "vtol-fcs: error: allocator mine (my-dist 1.0, m:A): "
                                                          "import failed: ImportError: no numpy"))
    assert isinstance(refused, launch.ChildUsageError) and launch.exit_code_of(refused) == 2
    assert str(refused) == "vtol-fcs: allocator mine (my-dist 1.0, m:A): import failed: ImportError: no numpy"
    unframed = launch.as_run_error(ProcessCrashed("sitl", 2, "sitl.cli ERROR: bad file: error: here"))
    assert str(unframed) == "sitl: sitl.cli ERROR: bad file: error: here"  # not a program's error line: kept whole
    crash = ProcessCrashed("fcs", 1, "Traceback ...")
    assert launch.as_run_error(crash) is crash and launch.exit_code_of(crash) == 1
    from ground.outdir import OutDirError, OutDirLocked
    assert launch.exit_code_of(OutDirLocked("x")) == 5 and launch.exit_code_of(OutDirError(20, "x")) == 4


def test_busy_ports_are_named() -> None:
    n = launch.find_free_instance(random.Random(3))
    assert launch.busy_ports(n) == []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", ground_port(n)))
        assert launch.busy_ports(n) == [f"port {ground_port(n)} (ground link of instance {n})"]


_BAD_PLANT_FILES = [
    ("--truth", "[truth]\nthrust_scale = [1.0, 2.5]\n", "truth.thrust_scale[1]: must be in (0, 2] (got 2.5)"),
    ("--truth", "[truth]\nposition_x_m = [1.0, -1.0, 0.5]\n",
     "truth.position_x_m: has 3 values but vehicle 'paper' has 2 thrusters"),
    ("--truth", '[truth]\nvehicle = "six_fan"\n', "truth.vehicle: is 'six_fan' but the vehicle file"),
    ("--truth", "[truth]\nmass = 1.0\n", "truth.mass: unknown key"),
    ("--truth", "[truth\nmass_kg = 1.0\n", "invalid TOML"),
    ("--truth", b"[truth]\n# caf\xe9\nmass_kg = 1.0\n", "not UTF-8 text"),
    ("--truth", "[truth]\nmass_kg = 1" + "0" * 400 + "\n", "truth.mass_kg: must be finite"),
    ("--sensors", "[sensors]\nseed = 1\n", ": accelerometer: missing"),
    ("--sensors", b"[sensors]\nseed = 1 # \xff\n", "not UTF-8 text"),
]


@pytest.mark.parametrize(
    "command,option,text,fragment",
    [("run", *bad) for bad in _BAD_PLANT_FILES]
    + [("compare", *bad) for bad in _BAD_PLANT_FILES if bad[0] == "--sensors"],
)
def test_a_bad_truth_or_sensor_file_exits_2_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, option: str, text: str | bytes,
        fragment: str) -> None:
    """The plant's own reader judges --truth (against the vehicle flown) and --sensors in vtol-sim itself: exit 2
    naming the option, the file, the key and the reason, and no process started, no output folder made
    (``compare`` has no --truth)."""
    bad = tmp_path / "bad.toml"
    bad.write_bytes(text if isinstance(text, bytes) else text.encode())
    argv = [command, "acm1", "--out", str(tmp_path / "out"), option, str(bad)]
    argv += ["--allocator", "ca2"] if command == "run" else []
    assert sim.main(argv) == 2
    err = capsys.readouterr().err
    assert f"error: {option}: {bad}: " in err and fragment in err, err
    assert not (tmp_path / "out").exists()


def test_a_gps_failure_without_sensors_exits_2_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The FCS flies on the true state without --sensors and would refuse the GPS failure mid-flight."""
    argv = ["run", "climb_step", "--allocator", "ca2", "--out", str(tmp_path / "out"), "--fail", "3:gps:off:0"]
    assert sim.main(argv) == 2
    err = capsys.readouterr().err
    assert "the GPS failure at t = 3 s needs the plant's sensors" in err and "--sensors default" in err, err
    assert not (tmp_path / "out").exists()
