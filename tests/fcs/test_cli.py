"""vtol-fcs command line: a busy port and a bad lifeline are one-line errors with their exit codes; the process
announces itself with a HEARTBEAT before anything else."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fcs.cli import main
from plumbing.exits import EXIT_PORT_BUSY, EXIT_USAGE
from fcs.mavlink.heartbeat import BootHeartbeat
from plumbing.dialect import mavlink2


def test_busy_simulation_port_exits_6_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        code = main(["--sim", f"udpin:127.0.0.1:{port}", "--log-level", "error"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_PORT_BUSY == 6
    assert lines == [f"vtol-fcs: error: simulation link udpin:127.0.0.1:{port}: port {port} is in use"]


def test_bad_lifeline_fd_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--lifeline-fd", "987", "--log-level", "error"]) == EXIT_USAGE
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--lifeline-fd 987: not an open file descriptor" in lines[0]


@pytest.mark.parametrize("value", ["-1", "10001", "fast"])
def test_a_bad_busy_poll_window_is_a_usage_error(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--spin-us", value, "--log-level", "error"]) == EXIT_USAGE
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--spin-us must be" in lines[0]


def test_the_first_thing_sent_is_a_boot_heartbeat_then_the_loop_goes_on_from_the_same_socket() -> None:
    """``python -m fcs`` announces itself (MAV_STATE_BOOT) before its heavy imports, then, from the same address with
    the sequence numbers going on, the STANDBY HEARTBEAT of the running loop (fcs/mavlink/heartbeat.py)."""
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    ground.settimeout(60.0)  # a cold kernel cache may take this long before the loop runs
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        sim_port = probe.getsockname()[1]
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    proc = subprocess.Popen([sys.executable, "-m", "fcs", "--gcs", f"udpout:127.0.0.1:{ground.getsockname()[1]}",
                             "--sim", f"udpin:127.0.0.1:{sim_port}", "--log-level", "error"], cwd=root, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    reader = mavlink2.MAVLink(None)
    received: list[tuple[tuple[str, int], object]] = []
    try:
        while not any(m.get_type() == "HEARTBEAT" and m.system_status == mavlink2.MAV_STATE_STANDBY
                      for _, m in received):
            data, address = ground.recvfrom(65535)
            received += [(address, m) for m in reader.parse_buffer(data) or []]
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30.0)
        ground.close()
    first_address, first = received[0]
    assert first.get_type() == "HEARTBEAT" and first.system_status == mavlink2.MAV_STATE_BOOT
    assert (first.get_srcSystem(), first.get_srcComponent(), first.get_seq()) == (1, 1, 0)
    assert (first.type, first.autopilot) == (mavlink2.MAV_TYPE_VTOL_TILTROTOR, mavlink2.MAV_AUTOPILOT_GENERIC)
    assert {address for address, _ in received} == {first_address}  # one socket: the ground's pin holds
    assert [m.get_seq() for _, m in received] == list(range(len(received)))  # one stream, nothing lost
    assert proc.returncode == 0, err


def test_an_fcs_whose_instance_is_taken_announces_nothing_and_the_link_is_handed_over_once() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        ground.bind(("127.0.0.1", 0))
        ground.setblocking(False)
        holder.bind(("127.0.0.1", 0))
        gcs = f"udpout:127.0.0.1:{ground.getsockname()[1]}"
        sim = f"udpin:127.0.0.1:{holder.getsockname()[1]}"
        assert BootHeartbeat.start(["--sim", sim, "--gcs", gcs]) is None
        with pytest.raises(BlockingIOError):
            ground.recvfrom(65535)  # nothing was sent
        holder.close()  # the instance is free now
        boot = BootHeartbeat.start(["--sim", sim, "--gcs", gcs, "--method", "ca2"])
        assert boot is not None and boot.sent == 1
        ground.settimeout(5.0)
        (message,) = mavlink2.MAVLink(None).parse_buffer(ground.recv(65535))
        assert message.get_type() == "HEARTBEAT" and message.system_status == mavlink2.MAV_STATE_BOOT
        assert boot.take(gcs, bytes(32)) is None  # another key: not the link asked for (closed)
        boot = BootHeartbeat.start(["--sim", sim, "--gcs", gcs])
        assert boot is not None
        link = boot.take(gcs, None)
        assert link is not None and link.codec.seq == 1 and boot.take(gcs, None) is None
        boot.stop()
        link.sock.close()
