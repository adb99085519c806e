"""Sensors in the loop, end to end: the plant sends HIL_SENSOR / HIL_GPS, the FCS flies on its EKF, vtol-sim
judges the estimate and the tracking against the truth log.

One flight of a short ACM 1 (paper vehicle, CA2, default sensors, seed 7) with a 50 m GPS jump from 6 s to 9 s is
shared by the assertions (module fixture); a second, 2.5 s flight of the same ACM and seed checks determinism. The full ACM 1
and ACM 2 x CA1/CA2/CA3 table is ``tools/sensors_table.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ground.acm import load_vehicle_limits
from ground.acm_file import load_acm
from ground.flightlog import read_flight_log
from ground.launch import DEFAULT_SENSORS, SimSettings
from ground.runs import RunOutcome, run_one
from tests.paths import PAPER_TOML, SIX_FAN_TOML
from tools.short_acm import hover_acm, short_acm1

pytestmark = pytest.mark.e2e

JUMP = """
[[event]]
t_s = 6.0
kind = "fail"
unit = "gps"
type = "wrong"
instance = 0
factor = 50.0
[[event]]
t_s = 9.0
kind = "clear"
unit = "gps"
instance = 0
"""
FINAL = "h_m = 1050.0\nh_tol_m = 60.0\n"


def _fly(tmp: Path, name: str, duration_s: float) -> RunOutcome:
    acm_file = tmp / f"{name}.toml"
    acm_file.write_text(short_acm1(name, duration_s=duration_s, start_s=2.0) + (JUMP if duration_s > 9.0 else ""))
    acm = load_acm(acm_file)
    settings = SimSettings(progress=False, sensors=DEFAULT_SENSORS, seed=7)
    return run_one(acm, "ca2", tmp / name, settings=settings, figures=name == "first")


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunOutcome, RunOutcome]:
    tmp = tmp_path_factory.mktemp("sensors")
    return _fly(tmp, "first", 14.0), _fly(tmp, "again", 2.5)  # the same ACM up to 2.5 s (the jump comes later)


def test_flies_on_the_estimate_within_the_issue_numbers(flights: tuple[RunOutcome, RunOutcome]) -> None:
    summary = flights[0].summary
    assert summary.violations_total == 0
    assert summary.tracking_source == "truth"
    est = summary.estimation
    assert est is not None and est.samples >= 1200  # 14 s; control starts once x, h, theta are known well
    assert est.rms["x"] <= 0.3 and est.rms["h"] <= 0.2
    assert est.rms["u"] <= 0.05 and est.rms["w"] <= 0.05
    assert math.degrees(est.rms["theta"]) <= 0.15
    assert est.nees_inside_fraction >= 0.9
    assert (flights[0].record.out_dir / "estimation.png").is_file()
    assert not any("WRONG" in t for t in summary.statustexts)  # no effectiveness false alarm (fault-free)


def test_the_50_m_gps_jump_is_rejected_flagged_and_not_flown(flights: tuple[RunOutcome, RunOutcome]) -> None:
    outcome = flights[0]
    summary = outcome.summary
    # fixes sent from 6.0 s to 8.9 s carry the offset: 30 rejected, then fixes pass again
    assert summary.estimation is not None and summary.estimation.innovations_rejected == 30
    assert any(t.startswith("FAULT SET ESTIMATE_REJECTED") for t in summary.statustexts)
    assert any(t.startswith("FAULT CLEARED ESTIMATE_REJECTED") for t in summary.statustexts)
    truth = outcome.data.truth
    assert truth is not None
    assert np.max(np.abs(truth.state[:, 4])) < 0.5  # x: the vehicle never chased the 50 m


def _no_plant_texts(outcome: RunOutcome) -> list[str]:
    """The FCS's "no plant on the simulation link yet" refusals in the run's summary.json (vtol-sim waits for the
    plant before it uploads failures the FCS forwards, so there are none; before, about half the runs had one)."""
    texts = json.loads((outcome.record.out_dir / "summary.json").read_text())["statustexts"]
    assert texts, "no STATUSTEXT in summary.json at all"
    return [text for text in texts if "no plant on the simulation link" in text]


def test_the_gps_failure_is_uploaded_once_the_fcs_hears_the_plant(flights: tuple[RunOutcome, RunOutcome]) -> None:
    assert _no_plant_texts(flights[0]) == []


def test_the_thrust_failures_are_uploaded_once_the_fcs_hears_the_plant(
        wrong_flights: tuple[RunOutcome, RunOutcome]) -> None:
    assert [_no_plant_texts(outcome) for outcome in wrong_flights] == [[], []]


def test_same_seed_same_commands(flights: tuple[RunOutcome, RunOutcome]) -> None:
    vehicle = load_vehicle_limits(PAPER_TOML)
    a, b = (read_flight_log(o.record.tlog, 2 * vehicle.n_thrusters) for o in flights)
    k = b.step.size
    assert k >= 240 and np.array_equal(a.step[:k], b.step)
    np.testing.assert_array_equal(a.u_cmd[:k], b.u_cmd)
    assert a.estimate is not None and b.estimate is not None
    np.testing.assert_array_equal(a.estimate.value[:k], b.estimate.value)


def _hover_wrong(tmp: Path, name: str, vehicle: Path, instance: int, factor: float, duration_s: float) -> RunOutcome:
    acm_file = tmp / f"{name}.toml"
    acm_file.write_text(hover_acm(name, duration_s=duration_s, vehicle=vehicle, events=f"""[[event]]
t_s = 2.5
kind = "fail"
unit = "thrust"
type = "wrong"
instance = {instance}
factor = {factor}
"""))
    settings = SimSettings(progress=False, sensors=DEFAULT_SENSORS, seed=3)
    return run_one(load_acm(acm_file), "ca2", tmp / name, settings=settings, figures=False)


def _declared_at(outcome: RunOutcome, index: int) -> float | None:
    flight = outcome.data.flight
    bit = (flight.faults >= 0) & (((flight.faults >> (16 + index)) & 1) == 1)
    return float(flight.t_s[np.flatnonzero(bit)[0]]) if bit.any() else None


@pytest.fixture(scope="module")
def wrong_flights(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunOutcome, RunOutcome]:
    tmp = tmp_path_factory.mktemp("wrong")
    return (_hover_wrong(tmp, "six_fan_wing_wrong", SIX_FAN_TOML, 3, 0.6, 11.0),
            _hover_wrong(tmp, "paper_wing_wrong", PAPER_TOML, 2, 0.9, 6.0))


def test_six_fan_wing_fan_at_0_6_is_isolated_declared_within_2_s_and_the_hover_held(
        wrong_flights: tuple[RunOutcome, RunOutcome]) -> None:
    outcome = wrong_flights[0]
    declared = _declared_at(outcome, 2)  # thruster 3 = T3, the first wing fan
    assert declared is not None and declared - 2.5 <= 2.0
    assert [t for t in outcome.summary.statustexts if "WRONG" in t] == [
        t for t in outcome.summary.statustexts if t.startswith("FAULT SET ACTUATOR_2_FAILED") and "WRONG" in t]
    assert any(t.startswith("probing T3, T4, T5, T6") for t in outcome.summary.statustexts)
    assert outcome.summary.violations_total == 0
    truth = outcome.data.truth
    assert truth is not None
    u, w, q, theta, x, z = truth.state[-1]
    assert abs(-z - 1000.0) <= 0.5 and abs(x) <= 0.5 and abs(math.degrees(theta)) <= 0.5


def test_paper_wing_fan_at_0_9_is_declared_and_the_hover_held(wrong_flights: tuple[RunOutcome, RunOutcome]) -> None:
    outcome = wrong_flights[1]
    declared = _declared_at(outcome, 1)  # the wing fan's thrust
    assert declared is not None and declared - 2.5 <= 2.0
    assert _declared_at(outcome, 0) is None
    assert outcome.summary.violations_total == 0
    truth = outcome.data.truth
    assert truth is not None
    assert abs(-truth.state[-1, 5] - 1000.0) <= 0.5
