"""The real-time tick's part recorder (fcs/tick_parts.py): per part wall and CPU time, by hand."""

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

import fcs.tick_parts as tick_parts
from fcs.tick_parts import ENV_VAR, TickParts


def test_off_without_the_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert TickParts.from_environment(("wait", "work")) is None


def test_parts_by_hand(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    # two ticks of (wait, a, b): wall steps 9000/300/700 then 9500/100/900 ns; CPU 50/300/600 then 0/100/800 ns
    wall = iter([0, 9000, 9300, 10000, 19500, 19600, 20500])
    cpu = iter([0, 50, 350, 950, 950, 1050, 1850])
    fake = SimpleNamespace(perf_counter_ns=lambda: next(wall), thread_time_ns=lambda: next(cpu),
                           process_time_ns=lambda: 0)
    monkeypatch.setattr(tick_parts, "time", fake)
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "parts.json"))
    parts = TickParts.from_environment(("wait", "a", "b"))
    assert parts is not None
    for _ in range(6):
        parts.mark()
    fake.perf_counter_ns = lambda: 40_000  # the summary's own reading of the loop's wall time
    fake.process_time_ns = lambda: 4_000
    parts.write()
    out = json.loads((tmp_path / "parts.json").read_text())
    assert out["ticks"] == 2
    p = out["parts_us"]
    assert p["wait"]["wall_p50"] == pytest.approx(9.25) and p["wait"]["cpu_mean"] == pytest.approx(0.025)
    assert p["a"]["wall_mean"] == pytest.approx(0.2) and p["b"]["cpu_p50"] == pytest.approx(0.7)
    work = p["tick (all but the wait)"]
    assert work["wall_p50"] == pytest.approx((1.0 + 1.0) / 2) and work["cpu_mean"] == pytest.approx((0.9 + 0.9) / 2)
    assert out["process_cpu_share"] == pytest.approx(4_000 / 40_000)


def test_calls_are_counted_per_part(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """With VTOL_TICK_CALLS the calls of each part are counted: 3 in part a, 1 in part b, per tick; then off."""
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "parts.json"))
    monkeypatch.setenv(tick_parts.CALLS_VAR, "1")

    def leaf() -> None:
        pass

    parts = TickParts.from_environment(("wait", "a", "b"))
    assert parts is not None
    try:
        for _ in range(4):
            parts.mark()  # wake-up: part a starts
            leaf(), leaf(), abs(-1)
            parts.mark()  # part b
            leaf()
            parts.mark()  # the tick's end: the wait starts
    finally:
        parts.write()
    assert sys.getprofile() is None
    calls = json.loads((tmp_path / "parts.json").read_text())["calls_per_tick"]
    # the recorder's own marks (and what they call) are not counted; the first wait holds the few calls between the
    # recorder's start and the first mark (the loop's range() among them), a fraction of one per tick
    assert (calls["a"], calls["b"]) == (3.0, 1.0) and calls["wait"] < 1.0, calls
