"""``DIR/verdict.json``: which allocator holds best, by how much, and how sure we are (docs/campaign-verdict.md).

From a campaign's table (the rows of ``results.csv``), per metric: each allocator's median, and against the
reference allocator over the draws both flew (same ``acm``, ``seed`` and ``failure``; status ok or check_failed)
the paired median difference with a percentile-bootstrap 95 % interval, the two-sided Wilcoxon signed-rank p-value
and whether it is significant at 5 % after Holm's correction; pooled over every ACM and failure, and per ACM. Per
allocator, its success (status ok) with the Wilson score interval; a ranking per metric and overall.

Every number is recomputed from ``results.csv`` with numpy and scipy alone by the recipe of
docs/campaign-verdict.md; this module is that recipe, written once. numpy, scipy and pandas are imported when a
verdict is computed, not before.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from ground.flightlog import CHANNELS, CHANNEL_SCALE, CHANNEL_UNITS

if TYPE_CHECKING:
    import numpy
    import pandas

__all__ = ["Metric", "METRICS", "DEFAULT_METRICS", "metric", "verdict", "write_verdict", "bootstrap_seed",
           "VERDICT_NAME", "VERSION", "FLOWN", "PAIR_KEYS", "RESAMPLES", "ALPHA", "MIN_PAIRS_FOR_VERDICT"]

VERDICT_NAME = "verdict.json"
VERSION = 1
FLOWN = ("ok", "check_failed")
#: A draw: the same for every allocator (ground.campaign.plan); ``draw_seed`` tells apart two failures of one label
#: at different times.
PAIR_KEYS = ("acm", "failure", "seed", "draw_seed")
RESAMPLES = 10_000
ALPHA = 0.05
#: With this many pairs or fewer, the exact signed-rank test cannot fall below 5 % (its smallest two-sided p with 5
#: pairs is 2 / 2**5 = 0.0625): the report says so instead of printing a verdict.
MIN_PAIRS_FOR_VERDICT = 6


@dataclass(frozen=True)
class Metric:
    """A compared quantity: its name, the results.csv ``column`` it reads, its direction and display unit."""

    name: str
    column: str
    lower_is_better: bool = True
    unit: str = ""
    scale: float = 1.0  # display value = scale x the column's (SI) value (degrees for angles)


def _tracking(channel: str, stat: str) -> Metric:
    return Metric(f"{channel}.{stat}", f"summary.tracking_error_si.{channel}.{stat}", True, CHANNEL_UNITS[channel],
                  CHANNEL_SCALE[channel])


#: The known metrics by name. ``summary.attainable.missed_steps`` is not among them: named in ``[report] metrics``
#: it is read as any other ``summary.*`` column.
METRICS: dict[str, Metric] = {m.name: m for m in (
    *(_tracking(c, s) for c in CHANNELS for s in ("rms", "peak")),
    Metric("moment_error_saturated", "summary.moment_priority.max_error_saturated_nm", True, "N m"),
    Metric("ca_iterations", "summary.max_ca_iterations", True, ""),
)}
DEFAULT_METRICS = tuple(METRICS)


def metric(name: str) -> Metric:
    """A known metric by name, or any ``summary.*`` column of results.csv (lower is better, SI)."""
    if name in METRICS:
        return METRICS[name]
    if name.startswith("summary."):
        return Metric(name, name)
    raise KeyError(name)


def bootstrap_seed(campaign_name: str) -> int:
    """The bootstrap's seed: the first 8 bytes of SHA-256(campaign name, UTF-8) as a big-endian unsigned integer."""
    return int.from_bytes(hashlib.sha256(campaign_name.encode("utf-8")).digest()[:8], "big")


def _num(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _wilson(ok: int, runs: int) -> list[float] | None:
    """The Wilson score interval (95 %, no continuity correction) of ``ok`` successes in ``runs``."""
    from scipy.stats import norm

    if runs == 0:
        return None
    z = float(norm.ppf(0.975))
    p = ok / runs
    centre = (p + z * z / (2 * runs)) / (1 + z * z / runs)
    half = z / (1 + z * z / runs) * math.sqrt(p * (1 - p) / runs + z * z / (4 * runs * runs))
    return [max(0.0, centre - half), min(1.0, centre + half)]


def _pairs(frame: "pandas.DataFrame", allocator: str, reference: str, columns: Sequence[str]) -> "pandas.DataFrame":
    """The draws both ``allocator`` and ``reference`` flew, in PAIR_KEYS order: each of ``columns`` (those of the
    frame) for the allocator and, as ``COLUMN.ref``, for the reference. The pairing is the same for every column:
    one merge serves all of a verdict's metrics."""
    flown = frame[frame["status"].isin(FLOWN)]
    keys = list(PAIR_KEYS)
    read = keys + [c for c in dict.fromkeys(columns) if c in frame.columns and c not in PAIR_KEYS]
    mine = flown[flown["allocator"] == allocator][read]
    ref = flown[flown["allocator"] == reference][read]
    return mine.merge(ref, on=keys, suffixes=("", ".ref")).sort_values(keys, kind="stable")


def _differences(pairs: "pandas.DataFrame", column: str) -> tuple["numpy.ndarray", int]:
    """The differences allocator - reference of ``column`` over :func:`_pairs`; and how many pairs were dropped
    because a value is missing."""
    import numpy as np

    values = pairs[[column, column + ".ref"]].astype(float)
    complete = values.notna().all(axis=1)
    d = (values[column] - values[column + ".ref"])[complete].to_numpy(dtype=float)
    return np.asarray(d), int((~complete).sum())


def _paired(frame: "pandas.DataFrame", column: str, allocator: str, reference: str) -> tuple["numpy.ndarray", int]:
    """The differences allocator - reference over the draws both flew, in PAIR_KEYS order; and how many pairs were
    dropped because a value is missing."""
    return _differences(_pairs(frame, allocator, reference, [column]), column)


def _compare(d: "numpy.ndarray", n_missing: int, seed: int) -> dict[str, object]:
    import numpy as np
    from scipy.stats import wilcoxon

    entry: dict[str, object] = {"n_pairs": int(d.size), "n_missing": n_missing,
                                "paired_median_difference": None, "ci95": None, "wilcoxon_p": None}
    if d.size == 0:
        return entry
    entry["paired_median_difference"] = float(np.median(d))
    rng = np.random.default_rng(seed)
    medians = np.median(d[rng.integers(0, d.size, size=(RESAMPLES, d.size))], axis=1)
    entry["ci95"] = [float(v) for v in np.percentile(medians, [2.5, 97.5])]
    if np.any(d != 0.0):
        p = wilcoxon(d, zero_method="wilcox", correction=False, method="approx").pvalue
        entry["wilcoxon_p"] = float(p)
    return entry


def _holm(entries: list[dict[str, object]]) -> None:
    """``holm_p`` and ``significant`` on every entry with a p-value (one family: all of the campaign's)."""
    tested = sorted((e for e in entries if e["wilcoxon_p"] is not None), key=lambda e: e["wilcoxon_p"])
    m, running = len(tested), 0.0
    for i, entry in enumerate(tested):
        running = max(running, min(1.0, (m - i) * entry["wilcoxon_p"]))
        entry["holm_p"] = running
        entry["significant"] = running <= ALPHA
    for entry in entries:
        entry.setdefault("holm_p", None)
        entry.setdefault("significant", None)
        entry["enough_pairs"] = entry["n_pairs"] >= MIN_PAIRS_FOR_VERDICT


def _ranks(values: dict[str, float | None], lower_is_better: bool) -> dict[str, float]:
    """Ranks 1..n (ties share the mean of their places); a missing value ranks after every present one."""
    from scipy.stats import rankdata

    names = list(values)
    present = [n for n in names if values[n] is not None]
    absent = [n for n in names if values[n] is None]
    sign = 1.0 if lower_is_better else -1.0
    ranks = dict(zip(present, (float(r) for r in rankdata([sign * values[n] for n in present], method="average"))))
    shared = len(present) + (len(absent) + 1) / 2.0
    ranks.update({n: shared for n in absent})
    return ranks


def verdict(frame: "pandas.DataFrame", *, campaign: str, allocators: Sequence[str], reference: str | None = None,
            metrics: Sequence[str] = DEFAULT_METRICS) -> dict[str, object]:
    """The verdict of a campaign's table (the rows of results.csv) as a JSON-ready dict (docs/campaign-verdict.md)."""
    import numpy as np
    import scipy

    allocators = list(allocators)
    reference = reference or allocators[0]
    if reference not in allocators:
        raise ValueError(f"reference {reference!r} is not one of the allocators {allocators}")
    chosen = [metric(name) for name in metrics]
    seed = bootstrap_seed(campaign)
    # Only the columns read below: every selection then copies a few columns, not the table's hundreds (the same
    # rows, values and order; 0.45 s of 0.5 s for 16 runs went into copying the others).
    read = dict.fromkeys(("acm", "allocator", "status", *PAIR_KEYS, *(m.column for m in chosen)))
    frame = frame[[c for c in read if c in frame.columns]]
    acms = list(dict.fromkeys(frame["acm"]))
    flown = frame[frame["status"].isin(FLOWN)]

    def median(rows: "pandas.DataFrame", column: str) -> float | None:
        values = rows[column].dropna().astype(float) if column in rows else []
        return float(np.median(values)) if len(values) else None

    # The selections every metric reads, made once: the rows of all ACMs (None) and of each, the flown rows of
    # each allocator there, and the pairs of each allocator with the reference (one merge for all the metrics).
    # With one ACM its rows are all the rows: the pooled figures are that ACM's, computed once (below).
    subsets = {**({None: frame} if len(acms) != 1 else {}), **{acm: frame[frame["acm"] == acm] for acm in acms}}
    columns = [m.column for m in chosen]
    mine = {(acm, a): rows[(rows["allocator"] == a) & rows["status"].isin(FLOWN)]
            for acm, rows in subsets.items() for a in allocators}
    pairs = {(acm, a): _pairs(rows, a, reference, columns)
             for acm, rows in subsets.items() for a in allocators if a != reference}

    def figures(acm: str | None, m: Metric, allocator: str) -> dict[str, object]:
        entry: dict[str, object] = {"median": median(mine[acm, allocator], m.column)}
        if allocator != reference:
            paired = _differences(pairs[acm, allocator], m.column) if m.column in frame else (np.zeros(0), 0)
            entry.update(_compare(*paired, seed))
        return entry

    results: dict[str, object] = {}
    comparisons: list[dict[str, object]] = []
    for m in chosen:
        per_allocator = {}
        for allocator in allocators:
            per_acm = {acm: figures(acm, m, allocator) for acm in acms}
            pooled = figures(None, m, allocator) if len(acms) != 1 else dict(per_acm[acms[0]])
            pooled["per_acm"] = per_acm
            per_allocator[allocator] = pooled
            if allocator != reference:
                comparisons += [e for e in (pooled, *per_acm.values()) if "n_pairs" in e]
        results[m.name] = per_allocator
    _holm(comparisons)

    success = {}
    for allocator in allocators:
        rows = frame[frame["allocator"] == allocator]
        runs, ok = len(rows), int((rows["status"] == "ok").sum())
        per_acm = {}
        for acm in acms:
            acm_rows = rows[rows["acm"] == acm]
            acm_ok = int((acm_rows["status"] == "ok").sum())
            per_acm[acm] = {"runs": len(acm_rows), "ok": acm_ok, "wilson95": _wilson(acm_ok, len(acm_rows))}
        success[allocator] = {"runs": runs, "ok": ok, "wilson95": _wilson(ok, runs), "per_acm": per_acm}

    ranking: dict[str, object] = {}
    for m in chosen:
        ranks = _ranks({a: results[m.name][a]["median"] for a in allocators}, m.lower_is_better)
        ranking[m.name] = [{"allocator": a, "rank": ranks[a]} for a in sorted(allocators, key=lambda a: ranks[a])]
    mean_rank = {a: sum(next(r["rank"] for r in ranking[m.name] if r["allocator"] == a) for m in chosen) / len(chosen)
                 for a in allocators} if chosen else {a: 1.0 for a in allocators}
    overall_ranks = _ranks(dict(mean_rank), True)
    overall = [{"allocator": a, "mean_rank": mean_rank[a], "rank": overall_ranks[a]}
               for a in sorted(allocators, key=lambda a: (overall_ranks[a], allocators.index(a)))]

    return {
        "format": "vtol-sim campaign verdict", "version": VERSION, "campaign": campaign,
        "scipy": scipy.__version__, "numpy": np.__version__,
        "reference": reference, "allocators": allocators, "acms": acms,
        "runs": int(len(frame)), "flown": int(len(flown)),
        "alpha": ALPHA, "min_pairs_for_verdict": MIN_PAIRS_FOR_VERDICT,
        "bootstrap": {"resamples": RESAMPLES, "seed": seed, "pair_order": list(PAIR_KEYS)},
        "metrics": [{"name": m.name, "column": m.column, "lower_is_better": m.lower_is_better, "unit": m.unit,
                     "scale": m.scale} for m in chosen],
        "results": results, "success": success,
        "ranking": {"per_metric": ranking, "overall": overall},
    }


def write_verdict(out_dir: Path, tree: dict[str, object]) -> Path:
    """``out_dir/verdict.json`` (atomically: a crash leaves the previous one)."""
    from ground.campaign.output import write_text

    path = out_dir / VERDICT_NAME
    write_text(path, json.dumps(tree, indent=1, allow_nan=False) + "\n")
    return path
