"""tools/compare_flights.py: Table 5 column by column within the stated tolerances, on the stored 89cef61 figures."""

from __future__ import annotations

import copy
import json
from pathlib import Path

from tools import compare_flights as cf

ROOT = Path(__file__).resolve().parents[1]
STORED = ROOT / "tests" / "data" / "table5_89cef61.json"


def _base() -> dict:
    return cf.load_runs(STORED)[("acm1", "ca2")]


def _verdicts(new: dict) -> dict[str, bool]:
    return {r.column: r.ok for r in cf.compare_run(_base(), new)}


def test_the_stored_figures_agree_with_themselves_and_name_every_column() -> None:
    runs = cf.load_runs(STORED)
    assert set(runs) == {("acm1", m) for m in ("pinv", "ca1", "ca2", "ca3")}
    rows = cf.compare_runs(runs, runs)
    assert rows and all(r.ok for r in rows)
    columns = {r.column for r in rows}
    assert {"x rms", "h peak", "theta rms", "q peak", "max CA iterations", "constraints", "violations",
            "final targets"} <= columns


def test_one_percent_on_rms_and_peaks_with_the_floor() -> None:
    new = copy.deepcopy(_base())
    h = new["tracking_error_si"]["h"]
    h["rms"] *= 1.0099
    assert _verdicts(new)["h rms"]
    h["rms"] = _base()["tracking_error_si"]["h"]["rms"] * 1.0101
    assert not _verdicts(new)["h rms"]
    tiny = copy.deepcopy(_base())  # a figure near zero moves by up to the floor
    tiny["tracking_error_si"]["x"]["peak"] = 1e-9
    base = copy.deepcopy(_base())
    base["tracking_error_si"]["x"]["peak"] = 0.0
    assert {r.column: r.ok for r in cf.compare_run(base, tiny)}["x peak"]
    tiny["tracking_error_si"]["x"]["peak"] = 2e-4
    assert not {r.column: r.ok for r in cf.compare_run(base, tiny)}["x peak"]


def test_iterations_within_one() -> None:
    new = copy.deepcopy(_base())
    new["max_ca_iterations"] += 1
    assert _verdicts(new)["max CA iterations"]
    new["max_ca_iterations"] += 1
    assert not _verdicts(new)["max CA iterations"]


def test_constraints_equal_outside_short_intervals() -> None:
    new = copy.deepcopy(_base())
    new["constraints_activated"].append({"label": "T_canard min", "kind": "position", "intervals_s": [[3.0, 3.05]]})
    assert _verdicts(new)["constraints"]  # held 0.05 s only: may come and go
    new["constraints_activated"][-1]["intervals_s"] = [[3.0, 3.2]]
    assert not _verdicts(new)["constraints"]
    dropped = copy.deepcopy(_base())
    long_held = next(c for c in dropped["constraints_activated"]
                     if any(b - a >= 0.1 for a, b in c["intervals_s"]))
    dropped["constraints_activated"].remove(long_held)
    assert not _verdicts(dropped)["constraints"]


def test_violations_and_final_targets() -> None:
    new = copy.deepcopy(_base())
    new["violations"]["total"] = 1
    new["final"]["ok"] = False
    verdicts = _verdicts(new)
    assert not verdicts["violations"] and not verdicts["final targets"]


def test_main_exits_non_zero_on_a_breach_and_on_a_missing_run(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    payload = json.loads(STORED.read_text())
    assert cf.main([str(STORED), str(STORED)]) == 0
    payload["runs"]["ca3"]["tracking_error_si"]["theta"]["peak"] *= 1.5
    (tmp_path / "summary.json").write_text(json.dumps(payload))
    assert cf.main([str(STORED), str(tmp_path)]) == 1
    assert "BREACH" in capsys.readouterr().out
    del payload["runs"]["pinv"]
    payload["runs"]["ca3"] = json.loads(STORED.read_text())["runs"]["ca3"]
    (tmp_path / "summary.json").write_text(json.dumps(payload))
    assert cf.main([str(STORED), str(tmp_path)]) == 1
    assert cf.main([str(tmp_path / "nothing"), str(tmp_path)]) == 2


def test_strict_priority_runs_hold_x_and_vx_to_ten_percent_and_the_rest_to_one() -> None:
    base = copy.deepcopy(_base())
    base["strict_levels"] = {"samples": 8000}
    new = copy.deepcopy(base)
    new["tracking_error_si"]["x"]["rms"] *= 1.09
    new["tracking_error_si"]["vx"]["peak"] *= 0.91
    verdicts = {r.column: r.ok for r in cf.compare_run(base, new)}
    assert verdicts["x rms"] and verdicts["vx peak"]
    new["tracking_error_si"]["x"]["rms"] = base["tracking_error_si"]["x"]["rms"] * 1.11
    new["tracking_error_si"]["h"]["rms"] *= 1.02
    verdicts = {r.column: r.ok for r in cf.compare_run(base, new)}
    assert not verdicts["x rms"] and not verdicts["h rms"]
    assert not _verdicts(new)["x rms"]  # the same figures against a weighted-priority base: 1 %
