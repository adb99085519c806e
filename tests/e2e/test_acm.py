"""End to end in lockstep: ACM 1 and ACM 2 of the paper (§6) flown by the real plant and FCS processes through the
ground station, with CA1, CA2 and CA3. Each ACM x method runs once per session (a module-scoped fixture over one
flight shared by the xdist workers, tests/shared.py); vtol-sim stops the processes whatever happens.

Asserted: no position or rate violation in the commands (tlog) nor in the plant's truth; at most 10 CA
iterations; the ACM's final targets (altitude and x within 0.5 m, pitch within 0.2 deg; ACM 2: velocity instead
of x); the allocator did saturate (else the priority checks below would be empty); and, while saturated, the
pitch moment keeps priority.

Pitch priority is asserted in the two forms that are true of a WLS allocator:
- with the paper's Wv = diag(1, 2, 10) (gamma = 1e6) the priority is soft: on the saturated steps where the moment
  alone was attainable, |M_c - M_a| stays below (w_Z/w_M)^2 |F_Z shortfall| + (w_X/w_M)^2 |F_X shortfall|
  + 1e-3 N m. Measured max |M_c - M_a|: ACM 1 0.045 / 0.040 / 0.050 N m (ca1 / ca2 / ca3) beside F_Z shortfalls of
  12 N (both thrusts at their limits in the climb); ACM 2 1.4e-4 / 3.4e-4 / 0.012 N m. The absolute 1e-3 N m of
  the task does not hold for these weights;
- with strict priority (configs/acm/acm1_strict.toml, CA_PRIORITY = 1: M first, then F_Z, then F_X, each level
  minimised with the ones before held; fcs/allocation/priority.py): |M_c - M_a| <= 1e-3 N m on every such step,
  for CA1, CA2 and CA3. (The earlier stand-in, the moment weight raised to 1000 in acm1_strict_pitch.toml, gave
  1.3e-4 / 1.2e-4 N m for CA2 / CA3 and 3.3e-4 N m for CA1.)
Run pytest with -s to see every run's numbers.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest

from ground.acm_file import load_acm
from ground.launch import SimSettings
from ground.runs import RunOutcome, run_one
from tests.shared import session_value
from tools.compare_flights import compare_run, format_rows, load_runs

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[2]
ACM_DIR = ROOT / "configs" / "acm"
CASES = [(acm, method) for acm in ("acm1", "acm2") for method in ("ca1", "ca2", "ca3")]
STRICT_CASES = [("acm1_strict", method) for method in ("ca1", "ca2", "ca3")]
I_MAX = 10  # configs/fcs.toml
MOMENT_BOUND_NM = 1e-3
WV_FX_FZ_M = (1.0, 2.0, 10.0)  # configs/fcs.toml, the paper's eq (82)


@pytest.fixture(scope="module", params=CASES, ids=[f"{a}-{m}" for a, m in CASES])
def outcome(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    return _fly(*request.param, tmp_path_factory)


@pytest.fixture(scope="module", params=STRICT_CASES, ids=[f"{a}-{m}" for a, m in STRICT_CASES])
def strict_outcome(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    return _fly(*request.param, tmp_path_factory)


def _fly(acm_name: str, method: str, tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    """Each ACM x method is flown once per session, whichever xdist worker asks first; the fixtures and the
    cross-method test share it (tests/shared.py)."""
    return session_value(tmp_path_factory, f"acm-{acm_name}-{method}",
                         lambda: _fly_once(acm_name, method, tmp_path_factory))


def _fly_once(acm_name: str, method: str, tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    out = tmp_path_factory.mktemp(f"{acm_name}_{method}")
    acm = load_acm(ACM_DIR / f"{acm_name}.toml")
    result = run_one(acm, method, out, settings=SimSettings(progress=False), figures=False, stderr=io.StringIO())
    s = result.summary
    print(f"\n[{acm_name}/{method}] {result.record.sim_s:.2f} s sim in {result.record.wall_s:.1f} s wall; "
          f"max iter {s.max_ca_iterations}; violations tlog {s.violations_tlog_commands.total} "
          f"truth cmd {s.violations_truth_commands.total} truth pos {s.violations_truth_positions.total}; "
          f"lost {s.lost_packets}, missing steps {s.missing_steps}")
    print(f"[{acm_name}/{method}] final: " + ", ".join(
        f"{c.channel} {c.actual:.4f} (target {c.target:g} +- {c.tolerance:.4g}) {'ok' if c.ok else 'MISS'}"
        for c in s.final))
    m = s.moment
    print(f"[{acm_name}/{method}] moment priority: {m.saturated_samples} saturated steps, {m.attainable_samples} with "
          f"M_c attainable; max |M_c - M_a| attainable {m.max_error_attainable_nm:.3g} N m "
          f"(rms {m.rms_error_attainable_nm:.3g}), all saturated {m.max_error_saturated_nm:.3g} N m; "
          f"max F_Z shortfall {m.max_fz_error_saturated_n:.3g} N, F_X {m.max_fx_error_saturated_n:.3g} N")
    print(f"[{acm_name}/{method}] constraints: " + ", ".join(c.label for c in s.constraints))
    return result


TABLE5_89CEF61 = ROOT / "tests" / "data" / "table5_89cef61.json"


@pytest.mark.parametrize("method", ["ca1", "ca2", "ca3"])
def test_table5_agrees_with_89cef61_within_the_stated_tolerances(method: str,
                                                                 tmp_path_factory: pytest.TempPathFactory) -> None:
    """ACM 1's Table 5 figures (``vtol-sim compare acm1``, stored from commit 89cef61) within the tolerances of
    tools/compare_flights.py: 1 % (with a small absolute floor) on every RMS and peak, iterations +-1, the same
    activated constraints outside intervals shorter than 0.1 s, no violation added, final targets met. A change of
    arithmetic moves a flight by far more than its last digits; these are what must not move. The session's own
    ACM 1 flights (:func:`_fly`), no new one; pinv's stored row is compared by the tool, not flown here."""
    summary = _fly("acm1", method, tmp_path_factory).summary
    base = load_runs(TABLE5_89CEF61)[("acm1", method)]
    rows = compare_run(base, summary.to_json())
    assert len(rows) == 17 and all(r.ok for r in rows), format_rows(rows)  # 6 channels x 2, 5 more columns


def test_no_constraint_violations(outcome: RunOutcome) -> None:
    s = outcome.summary
    assert s.violations_tlog_commands.position == 0 and s.violations_tlog_commands.rate == 0, s.violations_tlog_commands
    assert s.violations_truth_commands.total == 0, s.violations_truth_commands
    assert s.violations_truth_positions.total == 0, s.violations_truth_positions


def test_every_step_recorded(outcome: RunOutcome) -> None:
    s = outcome.summary
    acm_steps = round(load_acm(ACM_DIR / f"{s.acm}.toml").duration_s / 0.01)
    assert s.missing_steps == 0 and s.samples >= acm_steps - 1
    assert s.lost_packets == 0


def test_iterations_within_budget(outcome: RunOutcome) -> None:
    assert 1 <= outcome.summary.max_ca_iterations <= 10


def test_final_targets(outcome: RunOutcome) -> None:
    checks = outcome.summary.final
    assert checks, "the ACM defines final targets"
    missed = [c for c in checks if not c.ok]
    assert not missed, missed
    channels = {c.channel for c in checks}
    assert {"h", "theta"} <= channels
    assert ("x" in channels) if outcome.summary.acm == "acm1" else ({"vx", "vz"} <= channels)
    theta = next(c for c in checks if c.channel == "theta")
    assert theta.tolerance == pytest.approx(math.radians(0.2))


def test_allocator_saturates(outcome: RunOutcome) -> None:
    s = outcome.summary
    assert s.constraints, "the paper's ACMs drive the allocator into its limits"
    assert s.moment.saturated_samples > 0


def test_pitch_moment_keeps_soft_priority_while_saturated(outcome: RunOutcome) -> None:
    m = outcome.summary.moment
    if m.attainable_samples == 0:
        pytest.skip("no saturated step with an attainable moment demand")
    w_x, w_z, w_m = WV_FX_FZ_M
    bound = (w_z / w_m) ** 2 * m.max_fz_error_saturated_n + (w_x / w_m) ** 2 * m.max_fx_error_saturated_n
    assert m.max_error_attainable_nm <= bound + MOMENT_BOUND_NM, (
        f"max |M_c - M_a| = {m.max_error_attainable_nm:.3g} N m over {m.attainable_samples} saturated steps where the "
        f"moment alone was attainable; soft-priority bound {bound + MOMENT_BOUND_NM:.3g} N m (F_Z shortfall up to "
        f"{m.max_fz_error_saturated_n:.3g} N, F_X up to {m.max_fx_error_saturated_n:.3g} N)"
    )


def test_strict_priority_meets_the_moment_while_saturated(strict_outcome: RunOutcome) -> None:
    """ACM 1 with CA_PRIORITY = 1 (configs/acm/acm1_strict.toml): |M_c - M_a| <= 1e-3 N m on every saturated step
    where the moment alone was attainable, no violation, the iteration budget never exceeded (the steps that reach
    it are counted and printed with the iterations spent per level)."""
    s = strict_outcome.summary
    m = s.moment
    levels = s.level_iterations
    print(f"[{s.acm}/{s.method}] strict: max |M_c - M_a| attainable {m.max_error_attainable_nm:.3g} N m over "
          f"{m.attainable_samples} steps (all saturated {m.max_error_saturated_nm:.3g}); max iter {s.max_ca_iterations}, "
          f"steps at i_max {s.ca_iteration_limit_samples}; per level max {levels.max_iterations} mean "
          f"{tuple(round(x, 2) for x in levels.mean_iterations)} share {tuple(round(x, 2) for x in levels.share)}")
    assert m.attainable_samples > 0, "ACM 1 saturates the thrusts in the climb"
    assert m.max_error_attainable_nm <= MOMENT_BOUND_NM, (
        f"max |M_c - M_a| = {m.max_error_attainable_nm:.3g} N m over {m.attainable_samples} saturated steps "
        f"(bound {MOMENT_BOUND_NM} N m); F_Z shortfall up to {m.max_fz_error_saturated_n:.3g} N"
    )
    assert s.violations_tlog_commands.total == 0 and s.violations_truth_commands.total == 0
    assert s.violations_truth_positions.total == 0
    assert 1 <= s.max_ca_iterations <= I_MAX
    assert levels is not None and levels.samples >= s.samples - 1 and max(levels.max_iterations) <= I_MAX
    assert all(c.ok for c in s.final), s.final


def test_ca1_keeps_its_priority_as_well_as_ca2(tmp_path_factory: pytest.TempPathFactory) -> None:
    """ACM 1, default weights: CA1's largest |M_c - M_a| over the saturated steps is no larger than CA2's (measured
    0.0784 vs 0.0787 N m; 0.091 vs 0.079 N m measured while CA1 clipped its cartesian answer back into the polar
    box unprioritised)."""
    ca1 = _fly("acm1", "ca1", tmp_path_factory).summary.moment
    ca2 = _fly("acm1", "ca2", tmp_path_factory).summary.moment
    assert ca1.saturated_samples > 500 and ca2.saturated_samples > 500
    assert ca1.max_error_saturated_nm <= ca2.max_error_saturated_nm, (ca1, ca2)


def test_summary_json_written(outcome: RunOutcome) -> None:
    payload = json.loads((outcome.record.out_dir / "summary.json").read_text())
    assert payload["method"] == outcome.method
    assert payload["max_ca_iterations"] == outcome.summary.max_ca_iterations
    assert payload["violations"]["total"] == outcome.summary.violations_total
