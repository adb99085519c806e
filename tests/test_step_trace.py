"""plumbing/step_trace.py and tools/lockstep_timeline.py: stamps written, merged across processes, measured."""

from __future__ import annotations

import json

import numpy as np

from plumbing.step_trace import ENV_VAR, StepTrace
from tools import lockstep_timeline as lt


def test_off_without_the_variable(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert StepTrace.from_environment("fcs", ("a",)) is None


def test_marks_are_written_in_order_with_their_names(monkeypatch, tmp_path):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "trace"))
    trace = StepTrace.from_environment("plant", ("state ready", "state sent"))
    assert trace is not None
    for point in (0, 1, 0, 1):
        trace.mark(point)
    path = trace.write()
    stamps = np.load(path)
    assert stamps[:, 0].tolist() == [0, 1, 0, 1]
    assert np.all(np.diff(stamps[:, 1]) >= 0)  # one monotonic clock
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta == {"role": "plant", "points": ["state ready", "state sent"]}


def _write(folder, role, points, rows):
    folder.mkdir(parents=True, exist_ok=True)
    np.save(folder / f"{role}-1.npy", np.asarray(rows, dtype=np.int64))
    (folder / f"{role}-1.json").write_text(json.dumps({"role": role, "points": list(points)}))


def test_two_processes_merge_into_segments(tmp_path):
    plant_points = ("state ready", "state sent", "answer in", "re-sent")
    fcs_points = ("state in", "stepped", "answered", "telemetry sent", "waiting")
    plant, fcs = [], []
    for k in range(3):  # a step every 300 us: sent at 0, FCS in at +40, stepped +140, answered +160, back at +200
        t0 = k * 300_000
        plant += [(0, t0 - 30_000), (1, t0), (2, t0 + 200_000)]
        fcs += [(0, t0 + 40_000), (1, t0 + 140_000), (2, t0 + 160_000), (3, t0 + 230_000), (4, t0 + 240_000)]
    _write(tmp_path, "plant", plant_points, plant)
    _write(tmp_path, "fcs", fcs_points, fcs)
    events = lt.load_timeline(tmp_path)
    segments = lt.segments_us(events)
    np.testing.assert_allclose(segments["wire + FCS receive"], [40.0] * 3)
    np.testing.assert_allclose(segments["FCS control step"], [100.0] * 3)
    np.testing.assert_allclose(segments["FCS answer encode + send"], [20.0] * 3)
    np.testing.assert_allclose(segments["wire + plant receive"], [40.0] * 3)
    np.testing.assert_allclose(segments["plant round trip"], [200.0] * 3)
    np.testing.assert_allclose(segments["FCS step telemetry (off the path)"], [70.0] * 3)
    np.testing.assert_allclose(segments["plant integrate"], [70.0] * 2)  # answer in -> the next state ready
    np.testing.assert_allclose(lt.periods_us(events), [300.0])  # states 1 -> 2 (state 0 was sent before any answer)


def test_the_wait_for_the_arm_is_not_a_step_period():
    """State 0 sent 50 ms before its answer (the plant re-sends it until the FCS is armed): the periods start at the
    first answer, so the flight's tail of long steps is not the wait before it."""
    events = [(0, ("plant", "state sent")), (20_000_000, ("plant", "re-sent")), (50_000_000, ("plant", "answer in")),
              (50_100_000, ("plant", "state sent")), (50_300_000, ("plant", "answer in")),
              (50_400_000, ("plant", "state sent")), (50_600_000, ("plant", "answer in")),
              (50_800_000, ("plant", "state sent"))]
    np.testing.assert_allclose(lt.periods_us(events), [300.0, 400.0])
