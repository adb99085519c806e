"""vtol-gcs station in-process: the socket's place and permissions, a stale socket replaced, the protocol, commands
served through a station against the scripted fake FCS (same output and exit codes as one-shots), and the ground
side's wrong-key diagnosis."""

from __future__ import annotations

import io
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Iterator

import pytest

from ground.gcs import parse_command, run_on_link
from ground.link import GroundLink
from ground.link_endpoint import UNSIGNED, WRONG_KEY
from ground.link_messages import LinkError
from ground.ports import ground_port
from ground.station import Station
from ground.station_socket import (
    LineReader,
    ProtocolError,
    StationError,
    bind_server,
    connect,
    parse_request,
    send_line,
    socket_dir,
    socket_path,
)
from plumbing.dialect import mavlink2, tlog_reader
from plumbing.signing import setup_signing
from tests.ground.test_fake_fcs import FakeFcs, wait_for
from tests.ground.test_gcs import instance  # noqa: F401 - the fixture
from tests.ground.test_gcs import run
from tests.paths import REPO

NOTE = "note: no vtol-gcs station for"


# ---------------------------------------------------------------------------------------------- the socket
def test_directory_0700_and_socket_0600_removed_on_close(runtime_dir: Path) -> None:
    path = socket_path(14550)
    assert path == runtime_dir / f"vtol-gcs-{os.getuid()}" / "station-14550.sock" and path.parent == socket_dir()
    server = bind_server(path)
    assert not server.replaced
    assert stat.S_IMODE(os.lstat(path.parent).st_mode) == 0o700
    assert stat.S_ISSOCK(os.lstat(path).st_mode) and stat.S_IMODE(os.lstat(path).st_mode) == 0o600
    conn = connect(path)
    assert conn is not None
    conn.close()
    server.close()
    assert not path.exists()
    assert connect(path) is None  # no station: a one-shot runs


def test_a_directory_others_may_open_is_refused(runtime_dir: Path) -> None:
    directory = runtime_dir / f"vtol-gcs-{os.getuid()}"
    directory.mkdir(mode=0o755)
    os.chmod(directory, 0o755)
    with pytest.raises(StationError, match="mode 0755, others may open it"):
        bind_server(socket_path(14550))
    with pytest.raises(StationError, match="must be 0700"):
        connect(socket_path(14550))
    assert list(directory.iterdir()) == []


def test_a_stale_socket_is_detected_and_replaced_a_live_one_is_not(runtime_dir: Path) -> None:
    path = socket_path(14570)
    path.parent.mkdir(mode=0o700)
    killed = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)  # a station killed: its file stays, nobody listens
    killed.bind(str(path))
    killed.close()
    assert path.exists() and connect(path) is None
    server = bind_server(path)
    assert server.replaced
    with pytest.raises(StationError, match="a station already serves it"):
        bind_server(path)
    assert path.exists()  # the refused second station left the live one's socket alone
    server.close()
    path.write_text("not a socket")
    with pytest.raises(StationError, match="exists and is not a socket"):
        bind_server(path)


def test_protocol_lines_and_requests() -> None:
    a, b = socket.socketpair()
    with a, b:
        send_line(a, {"argv": ["arm", "--instance", "1"], "cwd": "/tmp"})
        a.sendall(b'{"stream": "out", "te')  # a line split across reads
        a.sendall(b'xt": "x\\n"}\n[1, 2]\nnot json\n')
        reader = LineReader(b)
        request = parse_request(reader.next())
        assert request.argv == ["arm", "--instance", "1"] and request.cwd == Path("/tmp")
        assert reader.next() == {"stream": "out", "text": "x\n"}
        with pytest.raises(ProtocolError, match="expected a JSON object, got list"):
            reader.next()
        with pytest.raises(ProtocolError, match="not a JSON line"):
            reader.next()
        a.close()
        assert reader.next() is None
    with pytest.raises(ProtocolError, match="'argv' must be a list of strings"):
        parse_request({"argv": "arm", "cwd": "/"})
    with pytest.raises(ProtocolError, match="'cwd' must be an absolute path"):
        parse_request({"argv": [], "cwd": "rel"})


# ---------------------------------------------------------------------------------------------- served commands
@pytest.fixture
def station(runtime_dir: Path, instance: int) -> Iterator[Station]:
    """A station on the instance's ground link, serving in a thread (stopped at the end)."""
    link = GroundLink(instance=instance).start()
    server = bind_server(socket_path(ground_port(instance)))
    serving = Station(link, server, parse=parse_command, run_command=run_on_link, timeout_s=5.0, view=False,
                      out=open(os.devnull, "w"))  # noqa: SIM115 - closed below
    thread = threading.Thread(target=serving.serve, daemon=True)
    thread.start()
    try:
        yield serving
    finally:
        serving.stop()
        thread.join(timeout=10.0)
        server.close()
        link.close()
        serving._out.close()
    assert not thread.is_alive()


def test_commands_through_a_station_behave_as_one_shots(capsys: pytest.CaptureFixture[str], station: Station,
                                                        instance: int, tmp_path: Path) -> None:
    n = str(instance)
    with FakeFcs(ground_port(instance)) as fake:
        code, out, err = run(capsys, "arm", "--instance", n)
        assert (code, out) == (0, "arm: accepted\n") and fake.armed and NOTE not in err
        code, out, err = run(capsys, "param", "get", "CA_METHOD", "--instance", n)
        assert (code, out) == (0, "CA_METHOD = 2 (ca2)\n")
        code, out, err = run(capsys, "param", "set", "SP_QUEUED", "3", "--instance", n)
        assert code == 2 and "SP_QUEUED: read-only" in err and out == ""
        code, out, err = run(capsys, "disarm", "--instance", n)
        assert code == 1 and fake.armed and "`vtol-gcs disarm --force` forces it" in err
        code, out, err = run(capsys, "status", "--once", "--instance", n)
        assert code == 0 and "armed: yes" in out
        tlog = tmp_path / "through.tlog"
        code, out, err = run(capsys, "record", str(tlog), "--duration-s", "0.4", "--instance", n)
        assert code == 0 and out.startswith(f"recording 127.0.0.1:{ground_port(instance)} to {tlog} (Ctrl-C to stop)")
        records = int(out.splitlines()[-1].removeprefix(f"{tlog}: ").split()[0])
        assert records >= 2  # the fake heartbeats at 20 Hz (fewer arrive on a loaded machine)
        code, out, err = run(capsys, "disarm", "--force", "--instance", n)
        assert (code, out) == (0, "disarm: accepted\n") and not fake.armed
    assert station.served == 7
    conn = tlog_reader(str(tlog))
    beats = 0
    while conn.recv_match(type="HEARTBEAT") is not None:
        beats += 1
    conn.close()
    assert beats >= 2 and beats <= records


def test_status_runs_beside_another_command_and_a_client_interrupt_ends_it(
        station: Station, instance: int) -> None:
    with FakeFcs(ground_port(instance)):
        path = socket_path(ground_port(instance))
        live = connect(path)
        send_line(live, {"argv": ["status", "--period", "0.1", "--instance", str(instance)], "cwd": "/"})
        reader = LineReader(live)
        first = reader.next()
        assert first["stream"] == "out" and "\x1b[2J" in first["text"]
        beside = connect(path)  # a second command while status streams
        send_line(beside, {"argv": ["param", "get", "CA_IMAX", "--instance", str(instance)], "cwd": "/"})
        answer = LineReader(beside)
        got = [answer.next() for _ in range(3)]
        assert got[0]["text"] == "CA_IMAX = 10" and got[2] == {"exit": 0}
        beside.close()
        send_line(live, {"interrupt": True})
        messages = []
        while (message := reader.next()) is not None:
            messages.append(message)
        live.close()
        assert messages[-1] == {"exit": 130}
        assert {"stream": "err", "text": "interrupted"} in messages


def test_a_bad_key_file_is_named_also_when_a_station_serves(capsys: pytest.CaptureFixture[str], station: Station,
                                                             instance: int, tmp_path: Path) -> None:
    """The station's key signs the link, so a one-shot's --key is not used there; a file that cannot serve as a key
    is still a usage error, not silently passed over."""
    missing = tmp_path / "nokey"
    code, out, err = run(capsys, "--key", str(missing), "status", "--once", "--instance", str(instance))
    assert code == 2 and out == ""
    assert err.strip() == f"error: {missing}: cannot read key file: No such file or directory"
    assert station.served == 0


def test_a_bad_request_gets_exit_2(station: Station, instance: int) -> None:
    conn = connect(socket_path(ground_port(instance)))
    conn.sendall(b'{"argv": 1}\n')
    reader = LineReader(conn)
    first = reader.next()
    assert "bad request to the station: 'argv' must be a list of strings" in first["text"]
    assert reader.next() == {"exit": 2}
    conn.close()


def test_without_a_station_a_command_says_once_how_long_the_fcs_waits(capsys: pytest.CaptureFixture[str],
                                                                   runtime_dir: Path, instance: int) -> None:
    with FakeFcs(ground_port(instance)) as fake:
        fake.params["FS_GCS_TIMEOUT_S"] = 7.0
        code, out, err = run(capsys, "arm", "--instance", str(instance))
    assert (code, out) == (0, "arm: accepted\n")
    assert err.count(NOTE) == 1
    assert "an FCS in real time holds position 7 s (FS_GCS_TIMEOUT_S) after this command's last heartbeat" in err


# ---------------------------------------------------------------------------------------------- wrong key
def _heartbeat(key: bytes | None) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        setup_signing(mav, key)
    return bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, mavlink2.MAV_STATE_STANDBY, 3).pack(mav))


@pytest.mark.parametrize(("sent_key", "expected"), [(b"\x02" * 32, WRONG_KEY), (None, UNSIGNED)],
                         ids=["another-key", "unsigned"])
def test_heartbeats_failing_the_signature_check_are_named_within_2_s(instance: int, sent_key: bytes | None,
                                                                     expected: str) -> None:
    with GroundLink(instance=instance, key=b"\x01" * 32) as link, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fcs:
        for _ in range(3):
            fcs.sendto(_heartbeat(sent_key), ("127.0.0.1", ground_port(instance)))
        assert wait_for(lambda: link.key_problem() is not None, 5.0)
        start = time.monotonic()
        with pytest.raises(LinkError) as caught:
            link.wait_fcs(5.0)
        waited_s = time.monotonic() - start
        assert str(caught.value).startswith(expected) and "3" in str(caught.value)
        assert waited_s <= 2.0
        assert link.fcs_heartbeat is None and link.stats.tlog_records == 0


def test_a_wrong_key_file_on_vtol_gcs(capsys: pytest.CaptureFixture[str], runtime_dir: Path, instance: int,
                                      tmp_path: Path) -> None:
    key_file = tmp_path / "wrong.key"
    key_file.write_text("not-the-fcs-passphrase\n")
    key_file.chmod(0o600)
    stop = threading.Event()

    def fcs() -> None:  # an FCS signing with its own key, heartbeating at 10 Hz
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            while not stop.is_set():
                sock.sendto(_heartbeat(b"\x03" * 32), ("127.0.0.1", ground_port(instance)))
                stop.wait(0.1)

    thread = threading.Thread(target=fcs, daemon=True)
    thread.start()
    try:
        start = time.monotonic()
        code, _, err = run(capsys, "arm", "--instance", str(instance), "--key", str(key_file))
        waited_s = time.monotonic() - start
    finally:
        stop.set()
        thread.join(timeout=5.0)
    assert code == 1 and "heartbeats arrive but fail the signature check: wrong key?" in err
    assert "no FCS heartbeat" not in err and waited_s <= 2.5


# ---------------------------------------------------------------------------------------------- the station's watch
class _StubLink:
    """What Station.check reads of a link, set by hand."""

    address = "127.0.0.1:1"
    fcs_address = ("127.0.0.1", 2)

    def __init__(self) -> None:
        self.fcs_heartbeat: object | None = None
        self.problem: str | None = None
        self.fcs_silent_s: float | None = None
        self.fcs_time_s = 0.0
        self.faults: object | None = None

    def key_problem(self) -> str | None:
        return self.problem

    def latest(self, msg_type: str, name: str | None = None) -> object | None:
        assert (msg_type, name) == ("NAMED_VALUE_INT", "FAULTS")
        return self.faults


def test_the_station_warns_once_per_loss_and_says_when_it_ends() -> None:
    link = _StubLink()
    out = io.StringIO()
    station = Station(link, SimpleNamespace(path=Path("/x.sock")), parse=parse_command, run_command=run_on_link,
                      timeout_s=1.0, view=False, out=out)
    t0 = station._started_s
    link.problem = f"{WRONG_KEY} (2 FCS heartbeats on 127.0.0.1:1 signed with another key)"
    station.check(t0 + 0.5)
    station.check(t0 + 0.7)
    assert out.getvalue().count("station: warning: heartbeats arrive but fail the signature check: wrong key?") == 1
    link.fcs_heartbeat = SimpleNamespace(base_mode=mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
    link.fcs_silent_s, link.fcs_time_s = 0.1, 1.0
    station.check(t0 + 1.0)
    assert out.getvalue().endswith("station: FCS heard at 127.0.0.1:2\n")
    station.check(t0 + 2.5)  # the clock stood 1.5 s > 1 s while armed: no plant
    station.check(t0 + 2.7)
    assert out.getvalue().count("station: warning: lost the plant: the FCS's clock stood at 1.00 s for") == 1
    link.fcs_time_s = 2.0
    station.check(t0 + 2.8)
    assert out.getvalue().endswith("the FCS is heard again with a running clock and a usable state\n")
    link.fcs_silent_s = 1.5
    station.check(t0 + 2.9)
    assert out.getvalue().endswith("station: warning: lost the FCS: no packet from it for 1.5 s (--timeout 1 s)\n")
    link.fcs_silent_s, link.fcs_time_s = 0.1, 3.0
    link.fcs_heartbeat = SimpleNamespace(base_mode=0)  # disarmed: a standing clock is no loss ...
    station.check(t0 + 3.0)
    station.check(t0 + 9.0)
    assert out.getvalue().endswith("the FCS is heard again with a running clock and a usable state\n")
    link.faults = SimpleNamespace(value=1 << 4)  # ... but STATE_STALE is
    station.check(t0 + 9.1)
    assert out.getvalue().endswith("station: warning: the FCS reports STATE_STALE (no usable state from the plant)\n")


def test_ctrl_c_on_a_client_reaches_the_command_as_on_a_one_shot(station: Station, instance: int,
                                                                 tmp_path: Path) -> None:
    """`record` through the station from a process of its own; its Ctrl-C ends the recording with the summary
    line and exit 0, as a one-shot `record` does (the socket path comes from the inherited XDG_RUNTIME_DIR)."""
    tlog = tmp_path / "ctrl_c.tlog"
    with FakeFcs(ground_port(instance)):
        client = subprocess.Popen([sys.executable, "-m", "ground.gcs", "record", "ctrl_c.tlog", "--instance",
                                   str(instance)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  env={**os.environ, "PYTHONPATH": str(REPO)}, text=True)
        try:
            first = client.stdout.readline()  # the station has started recording
            assert first == f"recording 127.0.0.1:{ground_port(instance)} to {tlog} (Ctrl-C to stop)\n"
            heard = station.link.stats.packets_received
            assert wait_for(lambda: station.link.stats.packets_received >= heard + 3, 10.0)
            client.send_signal(signal.SIGINT)
            out, err = client.communicate(timeout=20.0)
        finally:
            if client.poll() is None:
                client.kill()
                client.wait(timeout=5.0)
    assert client.returncode == 0, err
    assert out.startswith(f"{tlog}: ") and "note: no vtol-gcs station" not in err
    records = int(out.removeprefix(f"{tlog}: ").split()[0])
    assert records >= 3 and tlog.stat().st_size > 0  # in the client's directory, not the station's


def test_the_hold_note_names_the_parameter_once_when_its_value_cannot_be_read(
        capsys: pytest.CaptureFixture[str]) -> None:
    """An FCS that does not answer PARAM_REQUEST_READ (an unsigned command to a signed FCS): the note names the
    parameter once, without a value."""
    from ground.gcs import _say_hold_once
    from ground.link_messages import LinkError

    class Unreadable:
        address = "127.0.0.1:14550"

        def param_read(self, name: str, **_: float) -> None:
            raise LinkError(f"no PARAM_VALUE for {name}")

    _say_hold_once(Unreadable())  # type: ignore[arg-type]
    err = capsys.readouterr().err
    assert "holds position FS_GCS_TIMEOUT_S (its value unread) after this command's last heartbeat" in err, err
    assert err.count("FS_GCS_TIMEOUT_S") == 1, err
