"""Figures on synthetic data: every PNG is written, non-trivial, for one run and for a comparison."""

from __future__ import annotations

from pathlib import Path

from ground.analysis import load_truth, read_flight_log
from ground.figures import RunData, write_figures
from tests.ground.test_analysis import (
    PAPER,
    write_synthetic_tlog,
    write_synthetic_truth,
)

NAMES = ("states.png", "errors.png", "effectors.png", "virtual.png", "limits.png")


def test_single_and_compare_figures(tmp_path: Path) -> None:
    write_synthetic_tlog(tmp_path / "f.tlog", 120)
    write_synthetic_truth(tmp_path / "t.npy", 120)
    flight = read_flight_log(tmp_path / "f.tlog", 4)
    truth = load_truth(tmp_path / "t.npy")
    paths = write_figures([RunData("ca2", flight, truth)], PAPER, tmp_path / "one", title="syn ca2")
    assert [p.name for p in paths] == list(NAMES)
    runs = [RunData("ca1", flight, truth), RunData("ca2", flight, None), RunData("custom", flight, truth)]
    compare = write_figures(runs, PAPER, tmp_path, title="syn compare", prefix="compare_")
    assert [p.name for p in compare] == [f"compare_{n}" for n in NAMES]
    for path in paths + compare:
        data = path.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, path
