"""sitl.truthlog: round trip of every key, row semantics, chunking, atomic and partial writes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sitl.config import load_vehicle
from sitl.plant import Plant, hover_trim
from sitl.truthlog import TruthLog, load_truth_log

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


@pytest.mark.parametrize("chunk_rows", [7, 10_000])
def test_round_trip(tmp_path: Path, chunk_rows: int) -> None:
    path = tmp_path / "truth.npz"
    with TruthLog(path, PAPER, chunk_rows=chunk_rows) as log:
        expected = _fly(log, PAPER, 45)
        assert log.rows == 45
        assert not path.exists()                       # written on close only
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


def test_raw_file_keys_load_without_pickle(tmp_path: Path) -> None:
    path = tmp_path / "six.npz"
    with TruthLog(path, SIX_FAN) as log:
        _fly(log, SIX_FAN, 3)
    with np.load(path, allow_pickle=False) as data:
        assert set(data.files) == {"time_s", "state", "actuator_position", "actuator_command", "failure_code",
                                   "actuator_physical", "u_min", "u_max", "rate_limit", "position_x_m",
                                   "thrust_scale", "thruster_names", "vehicle_name"}
        assert data["actuator_command"].shape == (3, 12)
        assert data["thruster_names"].tolist()[0] == "canard_left"
        assert str(data["vehicle_name"]) == "six_fan"


def test_empty_log_has_the_right_shapes(tmp_path: Path) -> None:
    path = tmp_path / "empty.npz"
    TruthLog(path, PAPER).close()
    data = load_truth_log(path)
    assert data.time_s.shape == (0,) and data.state.shape == (0, 6) and data.failure_code.shape == (0, 4)
    assert data.failure_code.dtype == np.int8


def test_partial_run_is_written_and_the_error_propagates(tmp_path: Path) -> None:
    path = tmp_path / "partial.npz"
    with pytest.raises(RuntimeError, match="boom"):
        with TruthLog(path, PAPER, chunk_rows=4) as log:
            _fly(log, PAPER, 10)
            raise RuntimeError("boom")
    assert load_truth_log(path).time_s.shape == (10,)


def test_atomic_replace_and_no_temporary_left(tmp_path: Path) -> None:
    path = tmp_path / "truth.npz"
    with TruthLog(path, PAPER) as log:
        _fly(log, PAPER, 5)
    first = path.read_bytes()
    log = TruthLog(path, PAPER)
    _fly(log, PAPER, 8)
    assert path.read_bytes() == first                 # the old file stays until the new one is complete
    log.close()
    assert load_truth_log(path).time_s.shape == (8,)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["truth.npz"]


def test_close_is_idempotent_and_final(tmp_path: Path) -> None:
    log = TruthLog(tmp_path / "t.npz", PAPER)
    _fly(log, PAPER, 2)
    assert log.close() == tmp_path / "t.npz"
    assert log.close() == tmp_path / "t.npz" and log.closed
    with pytest.raises(RuntimeError):
        log.append(0.0, np.zeros(6), np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int8))


def test_bad_rows_are_refused_and_add_nothing(tmp_path: Path) -> None:
    log = TruthLog(tmp_path / "t.npz", PAPER)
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


def test_refused_step_logs_nothing(tmp_path: Path) -> None:
    log = TruthLog(tmp_path / "t.npz", PAPER)
    plant = Plant(PAPER)
    with pytest.raises(ValueError):
        log.record_step(plant, [np.nan, 0.0, 0.0, 0.0])
    assert log.rows == 0 and plant.time_s == 0.0


def test_missing_directory_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        TruthLog(tmp_path / "no" / "such" / "t.npz", PAPER)
    with pytest.raises(ValueError):
        TruthLog(tmp_path / "t.npz", PAPER, chunk_rows=0)


def test_written_log_is_world_readable(tmp_path) -> None:
    """mkstemp creates 0600 files; the truth log is an output for others to read (0644)."""
    import stat

    from sitl.config import load_vehicle
    from sitl.truthlog import TruthLog

    vehicle = load_vehicle("configs/vehicles/paper.toml")
    path = tmp_path / "truth.npz"
    log = TruthLog(path, vehicle)
    log.close()
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
