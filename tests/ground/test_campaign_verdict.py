"""verdict.json on synthetic result tables with known answers, checked against scipy and closed forms (not against
the verdict's own code): paired differences with ties and zeros, pairs with a missing value dropped and counted,
an allocator that fails every run, the Wilson interval, Holm's correction and the shared ranks."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from ground.campaign.ranking import failure_cause, failure_lines, ranking_lines
from ground.campaign.verdict import bootstrap_seed, verdict, write_verdict

COLUMN = "summary.tracking_error_si.theta.rms"
ITER = "summary.max_ca_iterations"
REF = np.array([0.10, 0.12, 0.08, 0.15, 0.11, 0.09, 0.13, 0.14, 0.10, 0.12])
#: ca2 - ca1 per seed: one zero, and |d| tied in pairs (0.01 twice, 0.02 three times with both signs).
DIFF = np.array([-0.01, -0.02, 0.0, -0.03, -0.01, 0.02, -0.02, -0.04, -0.05, -0.06])


def row(allocator: str, seed: int, status: str, value: float, iterations: float, acm: str = "acm1",
        failure: str = "none") -> dict:
    return {"run_id": f"{acm}-{allocator}-s{seed}-{failure}", "acm": acm, "allocator": allocator, "seed": seed,
            "failure": failure, "draw_seed": 1000 + seed, "status": status, "error": "" if status == "ok" else "boom", COLUMN: value,
            ITER: iterations}


def table() -> pd.DataFrame:
    rows = []
    for seed, (ref, d) in enumerate(zip(REF, DIFF)):
        rows.append(row("ca1", seed, "ok", ref, 4))
        rows.append(row("ca2", seed, "ok" if seed != 3 else "check_failed", ref + d, 4))
        rows.append(row("ca3", seed, "failed", math.nan, math.nan))  # fails every run
        rows.append(row("pinv", seed, "ok", ref, 4))  # equal to the reference in every draw
    return pd.DataFrame(rows)


def wilcoxon_by_hand(d: np.ndarray) -> float:
    """The two-sided signed-rank p by the normal approximation, zeros dropped, tie-corrected, no continuity."""
    d = d[d != 0]
    n = d.size
    ranks = stats.rankdata(np.abs(d))
    r_plus, r_minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    _, counts = np.unique(np.abs(d), return_counts=True)
    var = n * (n + 1) * (2 * n + 1) / 24 - (counts ** 3 - counts).sum() / 48
    z = (min(r_plus, r_minus) - n * (n + 1) / 4) / math.sqrt(var)
    return 2 * stats.norm.cdf(z)


def compute(frame: pd.DataFrame, **kw) -> dict:
    tree = verdict(frame, campaign="synthetic", allocators=["ca1", "ca2", "ca3", "pinv"],
                   metrics=("theta.rms", "ca_iterations"), **kw)
    return json.loads(json.dumps(tree, allow_nan=False))  # what verdict.json holds


def test_paired_comparison_against_scipy_and_by_hand() -> None:
    tree = compute(table())
    assert tree["version"] == 1 and tree["reference"] == "ca1" and tree["scipy"] == __import__("scipy").__version__
    ca2 = tree["results"]["theta.rms"]["ca2"]
    d = (REF + DIFF) - REF  # the differences as the table's floats give them
    assert ca2["n_pairs"] == 10 and ca2["n_missing"] == 0  # check_failed runs pair too
    assert ca2["median"] == pytest.approx(np.median(REF + DIFF), abs=1e-15)
    assert ca2["paired_median_difference"] == pytest.approx(-0.02, abs=1e-12)
    scipy_p = stats.wilcoxon(d, zero_method="wilcox", correction=False, method="approx").pvalue
    assert ca2["wilcoxon_p"] == pytest.approx(scipy_p, rel=1e-12)
    assert ca2["wilcoxon_p"] == pytest.approx(wilcoxon_by_hand(d), rel=1e-9)
    lo, hi = ca2["ci95"]
    assert lo <= -0.02 <= hi and -0.06 <= lo and hi <= 0.0
    rng = np.random.default_rng(int(hashlib.sha256(b"synthetic").hexdigest()[:16], 16))
    boot = [np.median(d[rng.integers(0, d.size, d.size)]) for _ in range(10_000)]
    assert [lo, hi] == pytest.approx(list(np.percentile(boot, [2.5, 97.5])), abs=1e-15)
    assert tree["bootstrap"]["seed"] == bootstrap_seed("synthetic") == int.from_bytes(
        hashlib.sha256(b"synthetic").digest()[:8], "big")
    assert tree["results"]["theta.rms"]["ca2"]["per_acm"]["acm1"]["wilcoxon_p"] == ca2["wilcoxon_p"]


def test_zero_differences_have_no_p_value_and_no_verdict() -> None:
    tree = compute(table())
    pinv = tree["results"]["theta.rms"]["pinv"]
    assert pinv["n_pairs"] == 10 and pinv["paired_median_difference"] == 0.0 and pinv["ci95"] == [0.0, 0.0]
    assert pinv["wilcoxon_p"] is None and pinv["holm_p"] is None and pinv["significant"] is None
    ca2_iter = tree["results"]["ca_iterations"]["ca2"]
    assert ca2_iter["wilcoxon_p"] is None  # iterations equal in every draw


def test_an_allocator_failing_every_run() -> None:
    tree = compute(table())
    ca3 = tree["results"]["theta.rms"]["ca3"]
    assert ca3["median"] is None and ca3["n_pairs"] == 0 and ca3["paired_median_difference"] is None
    assert ca3["ci95"] is None and ca3["wilcoxon_p"] is None
    s = tree["success"]["ca3"]
    assert (s["runs"], s["ok"]) == (10, 0)
    ci = stats.binomtest(0, 10).proportion_ci(0.95, method="wilson")
    assert s["wilson95"] == pytest.approx([ci.low, ci.high], abs=1e-12) and s["wilson95"][0] == 0.0
    ranks = {r["allocator"]: r["rank"] for r in tree["ranking"]["per_metric"]["theta.rms"]}
    assert ranks == {"ca2": 1.0, "ca1": 2.5, "pinv": 2.5, "ca3": 4.0}  # equal medians share; no median: last
    iters = {r["allocator"]: r["rank"] for r in tree["ranking"]["per_metric"]["ca_iterations"]}
    assert iters == {"ca1": 2.0, "ca2": 2.0, "pinv": 2.0, "ca3": 4.0}
    overall = tree["ranking"]["overall"]
    assert [(r["allocator"], r["mean_rank"], r["rank"]) for r in overall] == [
        ("ca2", 1.5, 1.0), ("ca1", 2.25, 2.5), ("pinv", 2.25, 2.5), ("ca3", 4.0, 4.0)]


def test_wilson_intervals_match_scipy() -> None:
    tree = compute(table())
    for allocator, ok in (("ca1", 10), ("ca2", 9), ("pinv", 10)):
        s = tree["success"][allocator]
        ci = stats.binomtest(ok, 10).proportion_ci(0.95, method="wilson")
        assert s["ok"] == ok and s["wilson95"] == pytest.approx([ci.low, ci.high], abs=1e-12)


def test_missing_values_are_dropped_and_counted_and_unflown_draws_do_not_pair() -> None:
    frame = table()
    ca2 = frame["allocator"] == "ca2"
    frame.loc[ca2 & (frame["seed"] == 0), COLUMN] = math.nan  # flown, value missing: dropped, counted
    frame.loc[ca2 & (frame["seed"] == 1), "status"] = "timeout"  # not flown: no pair
    frame = frame.sample(frac=1.0, random_state=3)  # the table's row order does not matter
    entry = compute(frame)["results"]["theta.rms"]["ca2"]
    d = DIFF[2:]
    assert entry["n_pairs"] == 8 and entry["n_missing"] == 1
    assert entry["paired_median_difference"] == pytest.approx(np.median(d), abs=1e-12)
    p = stats.wilcoxon((REF[2:] + d) - REF[2:], zero_method="wilcox", correction=False,
                       method="approx").pvalue
    assert entry["wilcoxon_p"] == pytest.approx(p, rel=1e-9)


def test_holm_over_every_comparison_with_a_p_value_pooled_and_per_acm() -> None:
    frames = []
    for acm in ("acm1", "acm2"):
        part = table().assign(acm=acm)
        part.loc[part["allocator"] == "pinv", COLUMN] += np.linspace(-0.01, 0.03, 10)
        frames.append(part)
    frame = pd.concat(frames, ignore_index=True)
    tree = compute(frame)
    entries = []
    for name in ("theta.rms", "ca_iterations"):
        for allocator in ("ca2", "ca3", "pinv"):
            e = tree["results"][name][allocator]
            entries += [e, *e["per_acm"].values()]
    tested = sorted((e for e in entries if e["wilcoxon_p"] is not None), key=lambda e: e["wilcoxon_p"])
    assert len(tested) == 6  # ca2 and pinv on theta.rms, pooled and per ACM
    m = len(tested)
    adjusted = np.maximum.accumulate([min(1.0, (m - i) * e["wilcoxon_p"]) for i, e in enumerate(tested)])
    for e, a in zip(tested, adjusted):
        assert e["holm_p"] == pytest.approx(a, rel=1e-12) and e["significant"] == (a <= 0.05)
    assert tree["results"]["theta.rms"]["ca2"]["n_pairs"] == 20
    text = "\n".join(ranking_lines(tree))  # pooled rows, then the same per ACM
    pooled = tree["results"]["theta.rms"]["ca2"]
    assert "| ca2 | 1 | 5.73 | -1.15 [" in text and "| 20 (0) | " in text
    assert "| ca2 on acm2 |  | 5.73 | -1.15 [" in text and "| 10 (0) | " in text
    assert "| ca1 on acm1 |  | 6.59 | reference" in text and "| ca3 on acm2 |  | - | - | 0 (0) | - | no pairs |" in text
    assert pooled["significant"] is True and "| significant |" in text


def test_one_acm_pools_its_own_figures_and_holm_counts_both_entries() -> None:
    """With one ACM the pooled figures are that ACM's (computed once) and both entries stay in Holm's family."""
    tree = compute(table())
    entries = []
    for name in ("theta.rms", "ca_iterations"):
        for allocator in ("ca2", "ca3", "pinv"):
            pooled = tree["results"][name][allocator]
            (only,) = pooled["per_acm"].values()
            assert {k: v for k, v in pooled.items() if k != "per_acm"} == only
            entries += [pooled, only]
    ca2 = tree["results"]["theta.rms"]["ca2"]
    paired = DIFF  # seed 3's ca2 run is check_failed: flown, so it pairs too
    assert ca2["n_pairs"] == 10 and ca2["paired_median_difference"] == pytest.approx(np.median(paired))
    p = stats.wilcoxon(paired, zero_method="wilcox", correction=False, method="approx").pvalue
    assert ca2["wilcoxon_p"] == pytest.approx(p, rel=1e-12)
    tested = [e for e in entries if e["wilcoxon_p"] is not None]
    assert len(tested) == 2  # ca2 on theta.rms, pooled and per ACM; pinv's differences are all zero
    assert all(e["holm_p"] == pytest.approx(min(1.0, 2 * p), rel=1e-12) for e in tested)


def test_too_few_pairs_get_no_verdict_in_the_report() -> None:
    frame = table()
    frame = frame[frame["seed"] < 5]
    tree = compute(frame)
    ca2 = tree["results"]["theta.rms"]["ca2"]
    assert ca2["n_pairs"] == 5 and ca2["enough_pairs"] is False
    text = "\n".join(ranking_lines(tree))
    assert "too few pairs for a verdict" in text and "| ca2 | 1 | " in text
    assert text.startswith("## Ranking") and "ca2 (1.50)" in text
    assert "### theta.rms [deg]" in text and "| ca1 | 2.5 | 6.3 | reference |" in text  # 0.11 rad in degrees
    assert "| ca2 | 1 | 5.73 | -0.573 [" in text  # median 0.1 rad; paired median -0.01 rad


def test_reference_is_chosen_and_checked() -> None:
    tree = compute(table(), reference="pinv")
    assert tree["reference"] == "pinv" and "n_pairs" not in tree["results"]["theta.rms"]["pinv"]
    assert tree["results"]["theta.rms"]["ca1"]["wilcoxon_p"] is None  # ca1 equals pinv in every draw
    with pytest.raises(ValueError, match="reference"):
        compute(table(), reference="ca9")


def test_failures_attributed_to_causes_and_draws() -> None:
    error = "--check failed: final theta = 2.5 deg, target 0 deg +- 1 deg; 3 constraint violation(s)"
    assert failure_cause("check_failed", error) == ["final theta outside its tolerance",
                                                    "constraint violations (a limit)"]
    assert failure_cause("failed", "x\nerror: no such file\n") == ["failed: error: no such file"]
    frame = table()
    frame.loc[frame["seed"] == 4, ["status", "error"]] = ["check_failed", error]
    lines = "\n".join(failure_lines(frame))
    assert "| final theta outside its tolerance | 4 | ca1, ca2, ca3, pinv | acm1 / 4 / none |" in lines
    assert "| failed: boom | 9 | ca3 |" in lines
    assert "Failed by every allocator" in lines and "acm1 / seed 4 / none" in lines
    assert "acm1 / seed 3" not in lines


def test_written_atomically(tmp_path: Path) -> None:
    tree = compute(table())
    path = write_verdict(tmp_path, tree)
    assert json.loads(path.read_text()) == tree and [p.name for p in tmp_path.iterdir()] == ["verdict.json"]


CAMPAIGN = """
[campaign]
name = "unit"
acms = ["acm1"]
allocators = ["ca1", "ca3"]
seeds = 2
"""


@pytest.mark.parametrize("table_text, key, reason", [
    ('reference = "ca2"', "report.reference", "must be one of campaign.allocators (ca1, ca3)"),
    ('metrics = ["theta.mean"]', "report.metrics[0]", "known metric or a summary.* column"),
    ('metrics = []', "report.metrics", "non-empty list"),
    ('order = "median"', "report.order", "unknown key"),
])
def test_bad_report_table_names_file_key_and_reason(tmp_path: Path, table_text: str, key: str, reason: str) -> None:
    from ground.campaign.spec import CampaignError, load_campaign

    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN + "[report]\n" + table_text + "\n")
    with pytest.raises(CampaignError) as info:
        load_campaign(path)
    assert info.value.key == key and reason in info.value.reason, str(info.value)


def test_report_table_defaults_and_choices(tmp_path: Path) -> None:
    from ground.campaign.spec import load_campaign
    from ground.campaign.verdict import DEFAULT_METRICS

    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN)
    campaign = load_campaign(path)
    assert campaign.reference == "ca1" and campaign.metrics == DEFAULT_METRICS and len(DEFAULT_METRICS) == 14
    path.write_text(CAMPAIGN + '[report]\nreference = "ca3"\nmetrics = ["q.peak", "summary.samples"]\n')
    campaign = load_campaign(path)
    assert campaign.reference == "ca3" and campaign.metrics == ("q.peak", "summary.samples")


def test_one_colour_per_allocator_from_its_name_and_integer_counts() -> None:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure

    from ground.campaign.report import _box_axes, _iteration_axes
    from ground.styles import FALLBACK_COLOURS, METHOD_STYLES, allocator_colour

    assert allocator_colour("ca2") == METHOD_STYLES["ca2"].colour == "tab:green"
    assert allocator_colour("my_plugin") == FALLBACK_COLOURS[__import__("zlib").crc32(b"my_plugin") % 6]
    frame = table()
    frame.loc[frame["allocator"] == "ca3", ["status", ITER]] = ["ok", 7]
    frame.loc[frame["allocator"] == "ca3", COLUMN] = 0.2
    for order in (["ca1", "ca2", "ca3", "pinv"], ["pinv", "ca3", "ca2", "ca1"]):  # not from a list's position
        shuffled = pd.concat([frame[frame["allocator"] == a] for a in order], ignore_index=True)
        ax = Figure().add_subplot()
        _iteration_axes(ax, shuffled)
        bars = {c.get_label(): c.patches[0].get_facecolor() for c in ax.containers}
        assert bars == {a: to_rgba(allocator_colour(a)) for a in order}
        heights = sorted({p.get_height() for c in ax.containers for p in c.patches})
        assert heights == [0, 10]  # every run of an allocator in one integer bin
        ticks = ax.yaxis.get_major_locator().tick_values(0, 3)
        assert all(float(t).is_integer() for t in ticks)
        assert list(ax.get_xticks()) == list(range(8))
        ax = Figure().add_subplot()
        _box_axes(ax, shuffled, COLUMN, 1.0)
        faces = [p.get_facecolor()[:3] for p in ax.patches]
        assert faces == [to_rgba(allocator_colour(a))[:3] for a in order]


def test_the_progress_bar_counts_failures_and_check_failures_as_they_happen() -> None:
    import io

    from tqdm import tqdm

    from ground.campaign.execute import advance, progress_counts

    stream = io.StringIO()
    rows: list[dict] = [{"status": "failed"}]  # a planning failure, there before anything flies
    bar = tqdm(total=4, initial=1, file=stream, mininterval=0, miniters=1, postfix=progress_counts(rows))
    shown = []
    for status in ("check_failed", "ok", "timeout"):
        rows.append({"status": status})
        advance(bar, rows)
        shown.append(stream.getvalue().rsplit("\r", 1)[-1])
    bar.close()
    assert "failed=1, check_failed=1" in shown[0] and "2/4" in shown[0]
    assert "failed=1, check_failed=1" in shown[1] and "3/4" in shown[1]
    assert "failed=2, check_failed=1" in shown[2] and "4/4" in shown[2]


def test_two_failures_of_one_label_pair_by_their_draw_not_crosswise() -> None:
    rows = []
    for k, (ref, d) in enumerate(((0.10, 0.01), (0.30, 0.02))):  # tilt:stuck:2 at two drawn times
        for allocator, value in (("ca1", ref), ("ca2", ref + d)):
            rows.append({**row(allocator, 0, "ok", value, 3, failure="tilt:stuck:2"), "draw_seed": 7 + k})
    tree = verdict(pd.DataFrame(rows), campaign="c", allocators=["ca1", "ca2"], metrics=("theta.rms",))
    entry = tree["results"]["theta.rms"]["ca2"]
    assert entry["n_pairs"] == 2  # a cross product would make 4, with differences -0.19 and 0.21
    assert entry["paired_median_difference"] == pytest.approx(0.015, abs=1e-12)


def test_a_value_missing_in_one_metric_leaves_the_pairs_of_the_others() -> None:
    """The pairing is made once for every metric (verdict._pairs): a value missing in one column drops that pair
    there only; a run not flown drops its pair from every metric."""
    frame = table()
    ca2 = frame["allocator"] == "ca2"
    frame.loc[ca2 & (frame["seed"] == 0), COLUMN] = math.nan
    frame.loc[ca2 & (frame["seed"] == 1), "status"] = "timeout"
    results = compute(frame)["results"]
    theta, iterations = results["theta.rms"]["ca2"], results["ca_iterations"]["ca2"]
    assert (theta["n_pairs"], theta["n_missing"]) == (8, 1)
    assert (iterations["n_pairs"], iterations["n_missing"]) == (9, 0)
    assert iterations["paired_median_difference"] == 0.0 and iterations["wilcoxon_p"] is None
    assert theta["per_acm"]["acm1"]["n_pairs"] == 8 and iterations["per_acm"]["acm1"]["n_pairs"] == 9


def test_a_campaign_where_no_run_flew_ranks_nobody_in_the_report() -> None:
    """Every run failed (a mistyped ACM): the allocators share every place in verdict.json (docs/campaign-verdict.md),
    which the report must not print as a ranking; one measured allocator brings the ranking back."""
    frame = table()
    failed = frame.assign(status="failed", **{COLUMN: math.nan, ITER: math.nan})
    text = "\n".join(ranking_lines(compute(failed)))
    assert "Overall: no ranking: no allocator has a value in any metric (no run flew to its end)." in text, text
    assert "Overall (mean rank" not in text and "| ca1 | - | - | reference |" in text and "| 1.5 |" not in text, text
    one = failed.copy()
    one.loc[one["allocator"] == "pinv", ["status", COLUMN, ITER]] = ["ok", 0.1, 4]
    text = "\n".join(ranking_lines(compute(one)))
    assert "Overall (mean rank over the 2 metrics below" in text and "1. pinv (1.00)" in text, text
