"""``vtol-sitl`` / ``python -m sitl`` (sitl.cli): duration and truth log, --fail, signals, fatal errors."""

from __future__ import annotations

import argparse
import errno
import math
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sitl.cli import (
    FailureSpec,
    build_parser,
    failure_requests,
    main,
    parse_failure,
    parse_initial,
    parse_speed,
)
from sitl.config import PlantVehicle
from sitl.failure_requests import FailureRequest
from sitl.failures import FailureKind
from plumbing.dialect import mavlink2
from sitl.truthlog import load_truth_log
from tests.sitl.conftest import PAPER_TOML, REPO, PlantProcess
from tests.sitl.peer import STEP_USEC, LockstepPeer

FLOAT32_RTOL = 1e-6
FLOAT32_ATOL = 1e-4  # ODOMETRY is float32: 1000 m of altitude resolves to ~6e-5 m


# ------------------------------------------------------------------------------------------ parsing


def test_parse_speed_initial_and_failure() -> None:
    assert parse_speed("max") is None
    assert parse_speed("1") == 1.0
    assert parse_speed("12.5") == 12.5
    for bad in ("0", "-2", "inf", "nan", "fast"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_speed(bad)
    np.testing.assert_allclose(parse_initial("1,2,0.1,10,5,100"), [1.0, 2.0, 0.1, math.radians(10.0), 5.0, -100.0])
    for bad in ("1,2,3", "1,2,3,4,5,x", "1,2,3,4,5,nan"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_initial(bad)
    assert parse_failure("2.5:thrust:off:1") == FailureSpec(2.5, 101, 1, 1, 0.0)
    assert parse_failure("0:102:slow:0:0.5") == FailureSpec(0.0, 102, 5, 0, 0.5)
    assert parse_failure("1:tilt:4:2:1.5") == FailureSpec(1.0, 102, 4, 2, 1.5)
    for bad in ("1:thrust:off", "x:thrust:off:1", "-1:thrust:off:1", "1:rotor:off:1", "1:thrust:broken:1",
                "1:thrust:off:one", "1:thrust:wrong:1:big", "1:thrust:off:1:2:3"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_failure(bad)


def test_failure_specs_are_checked_against_the_vehicle(paper_vehicle: PlantVehicle) -> None:
    assert failure_requests([FailureSpec(0.5, 101, 1, 2, 0.0)], paper_vehicle) == [
        FailureRequest("thrust", FailureKind.OFF, 2, 0.0, 500_000)
    ]
    for spec in (FailureSpec(0.5, 101, 1, 3, 0.0), FailureSpec(0.5, 101, 3, 1, 0.0), FailureSpec(0.5, 103, 1, 1, 0.0),
                 FailureSpec(0.5, 102, 5, 1, 1.5)):
        with pytest.raises(ValueError):
            failure_requests([spec], paper_vehicle)
    with pytest.raises(ValueError) as refused:  # the spec named as the user writes it, not by its wire codes
        failure_requests([FailureSpec(20.0, 102, 2, 7, 0.0)], paper_vehicle)
    assert str(refused.value) == "--fail 20:tilt:stuck:7: instance must be 0 (all) or 1..2 (got 7)"
    with pytest.raises(ValueError) as refused:
        failure_requests([FailureSpec(0.5, 103, 3, 1, 0.0)], paper_vehicle)
    assert str(refused.value).startswith("--fail 0.5:103:3:1: ")


def test_an_unreadable_truth_or_sensor_file_is_named_without_a_placeholder(tmp_path: Path) -> None:
    from plumbing.plant_files import PlantConfigError, _read_toml

    with pytest.raises(PlantConfigError) as refused:
        _read_toml(tmp_path / "missing.toml")
    assert str(refused.value) == f"{tmp_path / 'missing.toml'}: cannot read file (No such file or directory)"
    (tmp_path / "bad.toml").write_text("x =\n")
    with pytest.raises(PlantConfigError) as refused:
        _read_toml(tmp_path / "bad.toml")
    assert str(refused.value).startswith(f"{tmp_path / 'bad.toml'}: invalid TOML (")


def test_defaults() -> None:
    args = build_parser().parse_args([])
    assert args.vehicle == PAPER_TOML
    assert (args.instance, args.connect, args.mode, args.speed, args.duration) == (0, None, "lockstep", 1.0, None)
    assert (args.physics_dt_ms, args.resend_timeout, args.log, args.fail) == (1.0, 0.2, None, [])


def test_bad_arguments_exit_2_with_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--speed", "0"], ["--instance", "-1"], ["--fail", "1:thrust:off:9"], ["--mode", "warp"],
                 ["--mode", "realtime", "--speed", "max"], ["--physics-dt-ms", "3"], ["--spin-us", "-1"],
                 ["--spin-us", "10001"], ["--spin-us", "fast"]):
        code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2, argv  # a bad argument, as documented (docs/operations.md, exit codes)
        assert len(err) == 1 and err[0].startswith("vtol-sitl: error: "), (argv, err)


# ------------------------------------------------------------------------------------------ processes


def _logging_plant(make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], log_path: Path,
                   *options: str, pass_fds: tuple[int, ...] = ()) -> tuple[LockstepPeer, PlantProcess]:
    """A scripted peer, and a plant on its instance at full speed writing its truth log to ``log_path``, started
    with ``options`` besides (``pass_fds``: descriptors the plant inherits)."""
    peer = make_peer()
    plant = start_plant("--instance", str(peer.instance), "--speed", "max", "--log", str(log_path), *options,
                        pass_fds=pass_fds)
    return peer, plant


def _run_to_exit(peer: LockstepPeer, plant: PlantProcess, timeout_s: float = 60.0) -> int:
    """Answer the plant until it exits; return its exit code."""
    assert peer.serve(lambda _p: plant.process.poll() is not None, timeout_s=timeout_s), plant.stderr()
    return plant.wait()


def test_duration_ends_the_run_and_the_truth_log_matches_the_states_sent(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], tmp_path: Path,
    trim_u: np.ndarray,
) -> None:
    log_path = tmp_path / "truth.npy"
    peer, plant = _logging_plant(make_peer, start_plant, log_path, "--duration", "1.5", "--initial", "0.5,0,0,2,0,200",
                                 "--truth", str(REPO / "configs" / "plant" / "mismatch_example.toml"))
    assert _run_to_exit(peer, plant) == 0, plant.stderr()
    assert [s.time_usec for s in peer.samples] == list(np.arange(150) * STEP_USEC)
    log = load_truth_log(log_path)
    assert log.state.shape == (150, 6)
    np.testing.assert_allclose(log.time_s, np.arange(150) * 0.01, rtol=0.0, atol=1e-12)
    sent_states = np.array([s.state for s in peer.samples])
    sent_positions = np.array([s.actuator_position for s in peer.samples])
    np.testing.assert_allclose(log.state, sent_states, rtol=FLOAT32_RTOL, atol=FLOAT32_ATOL)
    np.testing.assert_allclose(log.actuator_position, sent_positions, rtol=FLOAT32_RTOL, atol=1e-6)
    np.testing.assert_allclose(log.state[0], [0.5, 0.0, 0.0, math.radians(2.0), 0.0, -200.0], atol=1e-12)
    np.testing.assert_allclose(log.actuator_command, np.tile(trim_u, (150, 1)), atol=1e-6)  # the peer's command
    assert np.all(log.failure_code == 0)
    assert 0.1 < log.state[-1][4] < 0.75  # it moved forward (0.5 m/s at the start, decelerating)
    # the plant-only truth override is in force: its moment arms, its thrust scales, its own trim to start from
    np.testing.assert_array_equal(log.position_x_m, [1.1, -1.1])
    np.testing.assert_array_equal(log.thrust_scale, [1.0, 0.95])
    np.testing.assert_allclose(log.actuator_position[0, :2], [4.905, 4.905 / 0.95], rtol=1e-9)


def test_the_first_thing_the_plant_sends_is_a_boot_heartbeat(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], tmp_path: Path,
) -> None:
    """Sent before the physics is imported (sitl/cli.py): sequence number 0 of the plant's stream, MAV_STATE_BOOT."""
    peer, plant = _logging_plant(make_peer, start_plant, tmp_path / "truth.npy", "--duration", "0.05")
    assert _run_to_exit(peer, plant) == 0, plant.stderr()
    (heartbeat,) = [m for m in peer.other if m.get_type() == "HEARTBEAT"]
    assert (heartbeat.get_srcSystem(), heartbeat.get_srcComponent(), heartbeat.get_seq()) == (1, 25, 0)
    assert (heartbeat.type, heartbeat.autopilot, heartbeat.system_status) == (
        mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_INVALID, mavlink2.MAV_STATE_BOOT)
    assert [s.time_usec for s in peer.samples] == [0, STEP_USEC, 2 * STEP_USEC, 3 * STEP_USEC, 4 * STEP_USEC]


def test_fail_option_shows_from_exactly_its_step(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], tmp_path: Path,
    trim_u: np.ndarray,
) -> None:
    log_path = tmp_path / "truth.npy"
    peer, plant = _logging_plant(make_peer, start_plant, log_path, "--duration", "0.6",
                                 "--fail", "0.3:thrust:off:1", "--fail", "0.45:tilt:stuck:2")
    assert _run_to_exit(peer, plant) == 0, plant.stderr()
    before = [s for s in peer.samples if s.time_usec < 300_000]
    after = [s for s in peer.samples if s.time_usec >= 300_000]
    assert len(before) == 30 and len(after) == 30
    assert all(abs(s.actuator_position[0] - trim_u[0]) < 1e-3 for s in before)
    assert all(s.actuator_position[0] == 0.0 for s in after)
    log = load_truth_log(log_path)
    code = log.failure_code
    assert np.all(code[:30, 0] == 0) and np.all(code[30:, 0] == FailureKind.OFF)
    assert np.all(code[:45, 3] == 0) and np.all(code[45:, 3] == FailureKind.STUCK)
    assert np.all(code[:, [1, 2]] == 0)


def test_sigterm_and_sigint_give_a_clean_exit_with_the_truth_log(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], tmp_path: Path
) -> None:
    log_path = tmp_path / "truth.npy"
    peer, plant = _logging_plant(make_peer, start_plant, log_path)
    assert peer.serve(lambda p: len(p.samples) >= 50, timeout_s=60.0), plant.stderr()
    plant.process.send_signal(signal.SIGTERM)
    assert _run_to_exit(peer, plant) == 0, plant.stderr()
    log = load_truth_log(log_path)
    assert len(peer.samples) - 1 <= log.time_s.shape[0] <= len(peer.samples)  # the last state may be unanswered
    assert "counters: steps=" in plant.stderr()
    # SIGINT while waiting for the first answer; --connect overrides --instance
    quiet = make_peer()
    waiting = start_plant("--instance", "0", "--connect", f"udpout:127.0.0.1:{14560 + 20 * quiet.instance}",
                          "--resend-timeout", "0.05")
    assert quiet.serve(lambda p: p.duplicates >= 2, timeout_s=60.0, answer=False), waiting.stderr()
    waiting.process.send_signal(signal.SIGINT)
    assert waiting.wait() == 0
    assert [s.time_usec for s in quiet.received] == [0] * len(quiet.received)  # time never started
    assert "steps=0" in waiting.stderr()


def test_bad_vehicle_file_exits_non_zero_naming_the_key(tmp_path: Path) -> None:
    """Also while another plant holds the instance (as one in another test may): the file's error is the one told."""
    from sitl.cli import instance_claim
    from sitl.link import sim_url_for_instance

    text = PAPER_TOML.read_text().replace("thrust_zeta = 1.0", "thrust_zeta = -1.0", 1)
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    instance = 997
    with instance_claim(sim_url_for_instance(instance)):
        done = subprocess.run([sys.executable, "-m", "sitl", "--vehicle", str(bad), "--instance", str(instance)],
                              cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert str(bad) in lines[0] and "thruster[0].thrust_zeta" in lines[0] and "> 0" in lines[0]


def test_missing_vehicle_file_exits_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--vehicle", str(tmp_path / "none.toml")]) != 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "none.toml" in lines[0] and "cannot read" in lines[0]


def test_socket_that_cannot_be_opened_is_a_one_line_fatal_error(capsys: pytest.CaptureFixture[str]) -> None:
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # no SO_REUSEADDR: nobody else may bind it
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        code = main(["--connect", f"udpin:127.0.0.1:{port}", "--duration", "0", "--log-level", "error"])
    finally:
        holder.close()
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 6  # EXIT_PORT_BUSY
    assert len(lines) == 1 and f"udpin:127.0.0.1:{port}" in lines[0] and "in use" in lines[0]


def test_sigkill_at_30_s_leaves_a_truth_log_numpy_reads_to_29_s(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], tmp_path: Path
) -> None:
    log_path = tmp_path / "truth.npy"
    peer, plant = _logging_plant(make_peer, start_plant, log_path, "--log-level", "warning")
    assert peer.serve(lambda p: bool(p.samples) and p.samples[-1].time_usec >= 30_000_000, timeout_s=120.0), \
        plant.stderr()
    plant.process.send_signal(signal.SIGKILL)
    assert plant.wait() == -signal.SIGKILL
    records = np.load(log_path)  # numpy alone: up to the last flush
    assert records["time_s"][-1] >= 29.0
    np.testing.assert_allclose(records["time_s"], np.arange(records.shape[0]) * 0.01, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(records["state"])) and abs(records["state"][-1, 5] + 1000.0) < 1.0  # hovering
    log = load_truth_log(log_path)
    assert log.time_s.shape[0] >= records.shape[0] and log.u_max.tolist() == [5.7, 5.7, *log.u_max[2:]]


def test_lifeline_eof_stops_the_plant_cleanly(
    make_peer: Callable[..., LockstepPeer], start_plant: Callable[..., PlantProcess], tmp_path: Path
) -> None:
    log_path = tmp_path / "truth.npy"
    read_end, write_end = os.pipe()
    try:
        peer, plant = _logging_plant(make_peer, start_plant, log_path, "--lifeline-fd", str(read_end),
                                     pass_fds=(read_end,))
    finally:
        os.close(read_end)
    assert peer.serve(lambda p: len(p.samples) >= 120, timeout_s=60.0), plant.stderr()
    os.close(write_end)  # as if the supervisor died
    assert _run_to_exit(peer, plant) == 0, plant.stderr()
    assert "supervisor gone" in plant.stderr()
    log = load_truth_log(log_path)
    assert len(peer.samples) - 1 <= log.time_s.shape[0] <= len(peer.samples)  # complete: every answered step


def test_bad_lifeline_and_unwritable_log_are_one_line_errors(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--lifeline-fd", "987", "--duration", "0"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--lifeline-fd 987" in lines[0]
    missing = tmp_path / "no" / "such" / "truth.npy"
    assert main(["--log", str(missing), "--duration", "0", "--log-level", "error"]) == 4  # EXIT_OUTPUT
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and str(missing) in lines[0] and "no such directory" in lines[0]
    assert main(["--log", str(tmp_path / "truth.npz")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and ".npy" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_disk_full_exits_4_naming_the_truth_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from sitl import truthlog

    def full(fd: int, data: bytes) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(truthlog.os, "write", full)
    path = tmp_path / "truth.npy"
    assert main(["--log", str(path), "--duration", "0", "--log-level", "error"]) == 4
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"vtol-sitl: error: cannot write the truth log {path}: No space left on device"]
