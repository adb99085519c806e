"""sitl.truthlog: round trip of every field, row semantics, streaming (readable after SIGKILL, partial tails),
write failures (disk full), refused input."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl.config import load_vehicle
from sitl.plant import Plant, hover_trim
from sitl import truthlog
from sitl.truthlog import HEADER_BYTES, TruthLog, TruthLogError, load_truth_log, meta_path, read_records

ROOT = Path(__file__).resolve().parents[2]
PAPER = load_vehicle(ROOT / "configs" / "vehicles" / "paper.toml")
SIX_FAN = load_vehicle(ROOT / "configs" / "vehicles" / "six_fan.toml")


def _command(k: int, trim: np.ndarray) -> np.ndarray:
    n = trim.size // 2
    command = trim.copy()
    command[:n] += 0.8 * math.sin(0.05 * k)
    command[n:] -= 0.2 * math.sin(0.03 * k)
    if k == 7:
        command[0] = 50.0            # beyond the limit: the log holds the clipped command
    return command


def _fly(log: TruthLog, vehicle, steps: int) -> list[tuple[np.ndarray, ...]]:
    """Fly with record_step, and independently capture what row k must hold."""
    _, trim = hover_trim(vehicle)
    plant = Plant(vehicle)
    expected = []
    for k in range(steps):
        if k == 20:
            plant.inject("thrust", "wrong", 1, 0.5)
        if k == 30:
            plant.inject("tilt", "stuck", 2)
        command = _command(k, trim)
        expected.append((np.array([plant.time_s]), plant.state, plant.actuator_position,
                         np.clip(command, vehicle.u_min, vehicle.u_max), plant.failure_code,
                         plant.actuator_physical))
        log.record_step(plant, command)
    return expected


@pytest.mark.parametrize("flush_rows", [7, 50])
def test_round_trip(tmp_path: Path, flush_rows: int) -> None:
    path = tmp_path / "truth.npy"
    with TruthLog(path, PAPER, flush_rows=flush_rows) as log:
        expected = _fly(log, PAPER, 45)
        assert log.rows == 45
        assert log.rows_written == 45 // flush_rows * flush_rows      # streamed: whole chunks are on disk
        assert np.load(path).shape == (log.rows_written,)
    data = load_truth_log(path)
    assert data.time_s.shape == (45,) and data.state.shape == (45, 6)
    for name in ("actuator_position", "actuator_command", "failure_code", "actuator_physical"):
        assert getattr(data, name).shape == (45, 4)
    assert data.failure_code.dtype == np.int8
    for k, (time_s, state, position, command, code, physical) in enumerate(expected):
        assert data.time_s[k] == time_s[0]
        np.testing.assert_array_equal(data.state[k], state)
        np.testing.assert_array_equal(data.actuator_position[k], position)
        np.testing.assert_array_equal(data.actuator_command[k], command)
        np.testing.assert_array_equal(data.failure_code[k], code)
        np.testing.assert_array_equal(data.actuator_physical[k], physical)
    np.testing.assert_allclose(data.time_s, np.arange(45) * 0.01, rtol=0, atol=1e-12)
    assert data.actuator_command[7, 0] == 5.7
    # failures appear from the row of the step they act on
    assert data.failure_code[19].tolist() == [0, 0, 0, 0] and data.failure_code[20].tolist() == [4, 0, 0, 0]
    assert data.failure_code[30].tolist() == [4, 0, 0, 2]
    assert data.actuator_physical[25, 0] == pytest.approx(0.5 * data.actuator_position[25, 0], rel=1e-15)
    np.testing.assert_array_equal(data.u_min, PAPER.u_min)
    np.testing.assert_array_equal(data.u_max, PAPER.u_max)
    np.testing.assert_array_equal(data.rate_limit, PAPER.rate_limit)
    np.testing.assert_array_equal(data.position_x_m, PAPER.position_x_m)
    np.testing.assert_array_equal(data.thrust_scale, PAPER.thrust_scale)
    assert data.thruster_names == ("canard", "wing") and data.vehicle_name == "paper"


def test_numpy_alone_reads_the_files(tmp_path: Path) -> None:
    path = tmp_path / "six.npy"
    with TruthLog(path, SIX_FAN) as log:
        _fly(log, SIX_FAN, 3)
    records = np.load(path, allow_pickle=False)
    assert records.shape == (3,) and records.dtype.names == (
        "time_s", "state", "actuator_position", "actuator_command", "failure_code", "actuator_physical")
    assert records["actuator_command"].shape == (3, 12) and records["failure_code"].dtype == np.int8
    assert path.read_bytes()[:6] == b"\x93NUMPY" and path.stat().st_size == HEADER_BYTES + 3 * records.dtype.itemsize
    meta = json.loads(meta_path(path).read_text())
    assert meta_path(path).name == "six.json"
    assert meta["format"] == "vtol-sitl-truth" and meta["version"] == 1 and meta["rows_file"] == "six.npy"
    assert meta["thruster_names"][0] == "canard_left" and meta["vehicle_name"] == "six_fan"
    assert meta["u_max"] == [float(v) for v in SIX_FAN.u_max] and meta["dt_s"] == 0.01


def test_empty_log_has_the_right_shapes(tmp_path: Path) -> None:
    path = tmp_path / "empty.npy"
    TruthLog(path, PAPER).close()
    data = load_truth_log(path)
    assert data.time_s.shape == (0,) and data.state.shape == (0, 6) and data.failure_code.shape == (0, 4)
    assert data.failure_code.dtype == np.int8
    assert np.load(path).shape == (0,)


def test_partial_run_is_written_and_the_error_propagates(tmp_path: Path) -> None:
    path = tmp_path / "partial.npy"
    with pytest.raises(RuntimeError, match="boom"):
        with TruthLog(path, PAPER, flush_rows=4) as log:
            _fly(log, PAPER, 10)
            raise RuntimeError("boom")
    assert load_truth_log(path).time_s.shape == (10,)
    assert np.load(path).shape == (10,)


# A writer that SIGKILLs itself mid-chunk: 3017 rows appended with 50 per flush.
_KILLED_WRITER = """
import os, signal, sys
import numpy as np
from sitl.config import load_vehicle
from sitl.truthlog import TruthLog
log = TruthLog(sys.argv[1], load_vehicle(sys.argv[2]))
for k in range(3017):
    log.append(k * 0.01, np.full(6, float(k)), np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int8))
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_writer_leaves_a_log_numpy_reads(tmp_path: Path) -> None:
    path = tmp_path / "truth.npy"
    result = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(path), str(ROOT / "configs" / "vehicles" /
                            "paper.toml")], cwd=ROOT, capture_output=True, timeout=120)
    assert result.returncode == -signal.SIGKILL, result.stderr
    records = np.load(path)                      # numpy alone, no project code
    assert records.shape == (3000,)              # the 17 rows of the unflushed chunk are lost, no more
    np.testing.assert_array_equal(records["time_s"], np.arange(3000) * 0.01)
    np.testing.assert_array_equal(records["state"][:, 0], np.arange(3000.0))
    assert load_truth_log(path).time_s[-1] == pytest.approx(29.99)


def test_rows_past_the_header_and_a_partial_record_are_handled(tmp_path: Path) -> None:
    path = tmp_path / "truth.npy"
    log = TruthLog(path, PAPER, flush_rows=10)
    _fly(log, PAPER, 30)
    itemsize = truthlog.record_dtype(4).itemsize
    # As if killed between a chunk's write and its header rewrite, in the middle of the next record:
    with open(path, "r+b") as stream:
        stream.write(truthlog._header(truthlog.record_dtype(4), 20))
        stream.seek(0, os.SEEK_END)
        stream.write(b"\x01" * (itemsize // 2))
    assert np.load(path).shape == (20,)          # numpy.load: up to the header's count
    assert read_records(path).shape == (30,)     # every complete record; the half record is ignored
    assert load_truth_log(path).time_s[-1] == pytest.approx(0.29)


def test_disk_full_names_the_file_and_keeps_the_rows_written(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "truth.npy"
    log = TruthLog(path, PAPER, flush_rows=10)
    _fly(log, PAPER, 20)
    real_write = os.write

    def full(fd: int, data: bytes) -> int:
        if fd == log._fd:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(truthlog.os, "write", full)
    with pytest.raises(TruthLogError) as info:
        _fly(log, PAPER, 10)
    assert info.value.errno == errno.ENOSPC
    assert str(path) in str(info.value) and "No space left on device" in str(info.value)
    with pytest.raises(RuntimeError, match="closed"):
        log.append(0.0, np.zeros(6), np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int8))
    log.close()                                  # no second error; the file is closed
    monkeypatch.undo()
    assert np.load(path).shape == (20,) and load_truth_log(path).time_s.shape == (20,)


def test_close_is_idempotent_and_final(tmp_path: Path) -> None:
    log = TruthLog(tmp_path / "t.npy", PAPER)
    _fly(log, PAPER, 2)
    assert log.close() == tmp_path / "t.npy"
    assert log.close() == tmp_path / "t.npy" and log.closed
    with pytest.raises(RuntimeError):
        log.append(0.0, np.zeros(6), np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int8))


def test_bad_rows_are_refused_and_add_nothing(tmp_path: Path) -> None:
    log = TruthLog(tmp_path / "t.npy", PAPER)
    good = (0.0, np.zeros(6), np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int8))
    for index, bad in ((1, np.zeros(5)), (2, np.zeros(6)), (3, np.zeros((2, 2))), (4, np.zeros(4)),
                       (4, np.zeros(3, dtype=np.int8))):
        row = list(good)
        row[index] = bad
        with pytest.raises(ValueError):
            log.append(*row)
    assert log.rows == 0
    log.append(*good)
    assert log.rows == 1
    log.close()


def test_refused_step_logs_nothing(tmp_path: Path) -> None:
    log = TruthLog(tmp_path / "t.npy", PAPER)
    plant = Plant(PAPER)
    with pytest.raises(ValueError):
        log.record_step(plant, [np.nan, 0.0, 0.0, 0.0])
    assert log.rows == 0 and plant.time_s == 0.0
    log.close()


def test_bad_paths_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        TruthLog(tmp_path / "no" / "such" / "t.npy", PAPER)
    with pytest.raises(ValueError, match="must end in .npy"):
        TruthLog(tmp_path / "t.npz", PAPER)
    with pytest.raises(ValueError):
        TruthLog(tmp_path / "t.npy", PAPER, flush_rows=0)
    assert list(tmp_path.iterdir()) == []


def test_written_files_are_world_readable(tmp_path: Path) -> None:
    path = tmp_path / "truth.npy"
    old = os.umask(0o077)
    try:
        TruthLog(path, PAPER).close()
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert stat.S_IMODE(meta_path(path).stat().st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["truth.json", "truth.npy"]
