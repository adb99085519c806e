"""The sections report.md leads with: the ranking and its per-metric tables (from verdict.json's tree, in the units
users read: degrees for angles), the success rates with their Wilson intervals, and the failures attributed to
their causes (which final target, limit or error, which draw), a draw that failed every allocator called out as a
problem of the draw or the ACM rather than of an allocator."""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

from ground.campaign.verdict import FLOWN, MIN_PAIRS_FOR_VERDICT

if TYPE_CHECKING:
    import pandas

__all__ = ["ranking_lines", "failure_lines", "failure_cause"]

CHECK_PREFIX = "--check failed: "
_FINAL = re.compile(r"^final (\S+) = ")


def _g(value: float | None, scale: float = 1.0) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value * scale:.3g}"


def _unit(m: dict) -> str:
    return f" [{m['unit']}]" if m["unit"] else ""


def _verdict_cell(entry: dict) -> str:
    if entry["n_pairs"] == 0:
        return "no pairs"
    if entry["wilcoxon_p"] is None:
        return "no difference (every pair equal)"
    if entry["n_pairs"] < MIN_PAIRS_FOR_VERDICT:
        return f"too few pairs for a verdict (<= {MIN_PAIRS_FOR_VERDICT - 1})"
    return "significant" if entry["significant"] else "not significant"


def _row(label: str, rank: str, entry: dict, reference: bool, scale: float) -> str:
    if reference:
        return f"| {label} | {rank} | {_g(entry['median'], scale)} | reference | | | |"
    ci = entry["ci95"]
    interval = f" [{_g(ci[0], scale)}, {_g(ci[1], scale)}]" if ci else ""
    return (f"| {label} | {rank} | {_g(entry['median'], scale)} | {_g(entry['paired_median_difference'], scale)}"
            f"{interval} | {entry['n_pairs']} ({entry['n_missing']}) | {_g(entry['wilcoxon_p'])} | "
            f"{_verdict_cell(entry)} |")


def ranking_lines(tree: dict) -> list[str]:
    """The "Ranking" section: the overall ranking, then per metric a table against the reference, then success."""
    reference = tree["reference"]
    overall = tree["ranking"]["overall"]
    measured = any(tree["results"][m["name"]][a]["median"] is not None for m in tree["metrics"]
                   for a in tree["allocators"])
    if measured:
        head = (f"Overall (mean rank over the {len(tree['metrics'])} metrics below, by each allocator's median, ties "
                f"shared): " + ", ".join(f"{_g(r['rank'])}. {r['allocator']} ({r['mean_rank']:.2f})" for r in overall)
                + ".")
    else:  # the ranks' shared places would read as a tie between allocators that were never measured
        head = "Overall: no ranking: no allocator has a value in any metric (no run flew to its end)."
    lines = ["## Ranking", "", head, "",
             f"Each table compares an allocator with the reference, {reference}, over the draws both flew (same ACM, "
             f"seed and failure): the median of the paired differences (allocator - {reference}; negative is lower), "
             f"its 95 % bootstrap interval, the two-sided Wilcoxon signed-rank p and whether it is significant at "
             f"5 % after Holm's correction over every comparison of the campaign. With {MIN_PAIRS_FOR_VERDICT - 1} "
             f"pairs or fewer no p-value can honestly fall below 5 %: no verdict is given. Every number is in "
             f"`verdict.json` (docs/campaign-verdict.md says how to recompute it from `results.csv`).", ""]
    for m in tree["metrics"]:
        direction = "lower is better" if m["lower_is_better"] else "higher is better"
        per = tree["results"][m["name"]]
        ranked = any(per[a]["median"] is not None for a in tree["allocators"])  # else no place means anything
        ranks = {r["allocator"]: _g(r["rank"]) if ranked else "-" for r in tree["ranking"]["per_metric"][m["name"]]}
        lines += [f"### {m['name']}{_unit(m)} ({direction}; `{m['column']}`)", "",
                  f"| allocator | rank | median | vs {reference}: paired median difference [95 % CI] | pairs "
                  f"(missing) | p | Holm 5 % |", "|---|---|---|---|---|---|---|"]
        for allocator in tree["allocators"]:
            lines.append(_row(allocator, ranks[allocator], per[allocator], allocator == reference, m["scale"]))
        if len(tree["acms"]) > 1:  # the same figures per ACM
            for acm in tree["acms"]:
                lines += [_row(f"{allocator} on {acm}", "", per[allocator]["per_acm"][acm], allocator == reference,
                               m["scale"]) for allocator in tree["allocators"]]
        lines.append("")
    lines += ["### Success", "", "status ok per allocator (every ACM, seed and failure), with the Wilson score "
              "interval (95 %):", "", "| allocator | runs | ok | success | Wilson 95 % |", "|---|---|---|---|---|"]
    for allocator in tree["allocators"]:
        s = tree["success"][allocator]
        rate = f"{100.0 * s['ok'] / s['runs']:.0f} %" if s["runs"] else "-"
        ci = s["wilson95"]
        interval = f"{100.0 * ci[0]:.0f} - {100.0 * ci[1]:.0f} %" if ci else "-"
        lines.append(f"| {allocator} | {s['runs']} | {s['ok']} | {rate} | {interval} |")
    return lines + [""]


def failure_cause(status: str, error: object) -> list[str]:
    """The causes of one run's failure: each missed final target, the limits, the rejections, or the error's line."""
    text = error if isinstance(error, str) else ""
    if status == "check_failed" and text.startswith(CHECK_PREFIX):
        causes = []
        for reason in text[len(CHECK_PREFIX):].split("; "):
            match = _FINAL.match(reason)
            if match:
                causes.append(f"final {match.group(1)} outside its tolerance")
            elif "constraint violation" in reason:
                causes.append("constraint violations (a limit)")
            elif "rejected" in reason:
                causes.append("setpoints rejected")
            else:
                causes.append(reason)
        return causes or ["--check failed"]
    first = next((line for line in text.splitlines() if "error" in line.lower()), text.splitlines()[0] if text else "")
    return [f"{status}: {first.strip()}" if first else status]


def failure_lines(frame: "pandas.DataFrame") -> list[str]:
    """The "Failures" section: runs not ok grouped by cause with their draws; draws that failed every allocator."""
    bad = frame[frame["status"] != "ok"]
    lines = ["## Failures", ""]
    if bad.empty:
        return lines + ["Every run ended ok.", ""]
    allocators = list(dict.fromkeys(frame["allocator"]))
    causes: dict[str, list] = {}
    for _, row in bad.iterrows():
        for cause in failure_cause(str(row["status"]), row["error"]):
            causes.setdefault(cause, []).append(row)
    lines += ["The runs that did not end ok, by cause (a run may have several); a draw is an ACM, a seed and a "
              "failure, flown by every allocator.", "", "| cause | runs | allocators | draws (ACM / seed / failure) |",
              "|---|---|---|---|"]
    for cause, rows in sorted(causes.items(), key=lambda kv: (-len(kv[1]), kv[0])):
        allocs = ", ".join(a for a in allocators if any(r["allocator"] == a for r in rows))
        draws = list(dict.fromkeys(f"{r['acm']} / {r['seed']} / {r['failure']}" for r in rows))
        shown = "; ".join(draws[:6]) + (f"; ... ({len(draws)} draws)" if len(draws) > 6 else "")
        lines.append(f"| {cause} | {len(rows)} | {allocs} | {shown} |")
    lines.append("")
    everyone = []
    for (acm, seed, failure), rows in frame.groupby(["acm", "seed", "failure"], sort=True):
        if len(allocators) > 1 and set(rows["allocator"]) == set(allocators) and (rows["status"] != "ok").all():
            flown = rows["status"].isin(FLOWN).any()
            everyone.append(f"{acm} / seed {seed} / {failure}" + ("" if flown else " (nothing flew)"))
    if everyone:
        lines += ["Failed by every allocator, so a problem of the draw or the ACM (its tolerances, its file), not of "
                  "an allocator: " + "; ".join(everyone) + ".", ""]
    return lines
