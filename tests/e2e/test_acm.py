"""End to end in lockstep: ACM 1 and ACM 2 of the paper (§6) flown by the real plant and FCS processes through the
ground station, with CA1, CA2 and CA3. Each ACM x method runs once (module-scoped fixture); vtol-sim stops the
processes whatever happens.

Asserted: no position or rate violation in the commands (tlog) nor in the plant's truth; at most 10 CA
iterations; the ACM's final targets (altitude and x within 0.5 m, pitch within 0.2 deg; ACM 2: velocity instead
of x); the allocator did saturate (else the priority check below would be empty); and, while saturated, the
pitch moment keeps priority: |M_c - M_achieved| <= 1e-3 N m on every saturated step where the moment alone was
attainable. WLS priority is soft (Wv = diag(1, 2, 10), gamma = 1e6): the measured numbers are printed (run
pytest with -s) whether or not that last assertion holds.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest

from ground.acm import load_acm
from ground.sim import RunOutcome, SimSettings, run_one

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[2]
ACM_DIR = ROOT / "configs" / "acm"
CASES = [(acm, method) for acm in ("acm1", "acm2") for method in ("ca1", "ca2", "ca3")]
MOMENT_BOUND_NM = 1e-3


@pytest.fixture(scope="module", params=CASES, ids=[f"{a}-{m}" for a, m in CASES])
def outcome(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> RunOutcome:
    acm_name, method = request.param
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


def test_pitch_moment_keeps_priority_while_saturated(outcome: RunOutcome) -> None:
    m = outcome.summary.moment
    if m.attainable_samples == 0:
        pytest.skip("no saturated step with an attainable moment demand")
    assert m.max_error_attainable_nm <= MOMENT_BOUND_NM, (
        f"max |M_c - M_a| = {m.max_error_attainable_nm:.3g} N m over {m.attainable_samples} saturated steps where the "
        f"moment alone was attainable (bound {MOMENT_BOUND_NM} N m); F_Z shortfall up to "
        f"{m.max_fz_error_saturated_n:.3g} N"
    )


def test_summary_json_written(outcome: RunOutcome) -> None:
    payload = json.loads((outcome.record.out_dir / "summary.json").read_text())
    assert payload["method"] == outcome.method
    assert payload["max_ca_iterations"] == outcome.summary.max_ca_iterations
    assert payload["violations"]["total"] == outcome.summary.violations_total
