"""Compare two sets of flights column by column of Table 5, within stated tolerances.

::

    python tools/compare_flights.py BASE_DIR NEW_DIR

Each directory (or a single JSON file of the same form) is searched for ``summary.json`` files (a ``vtol-sim run`` writes one run, a ``compare`` one per method
and one holding them all); runs are matched by (ACM, method). A change of arithmetic (a sum in another order, a
library's rounding) moves a flight by far more than its own size in the last digits, so the comparison is not
bit for bit but column by column:

- tracking error RMS and peak per channel: ``|new - base| <= max(REL_TOL |base|, ABS_FLOOR[channel])``
  (strict-priority runs: x and vx to :data:`STRICT_REL_TOL`);
- maximum CA iterations: within +-1 (:data:`ITERATION_TOL`);
- activated constraints: the sets equal, except for constraints held only in intervals shorter than
  :data:`SHORT_INTERVAL_S` (a bound touched for a few samples may come or go);
- violations: none added; final targets: every target still met (``final.ok``) where the base met it.

Prints one row per (ACM, method, column) and exits 1 when any breaches its tolerance (2 on unusable input).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REL_TOL = 0.01
"""Tracking-error RMS and peaks agree within 1 % of the base figure ..."""

ABS_FLOOR = {"x": 1e-4, "h": 1e-4, "vx": 1e-4, "vz": 1e-4, "theta": 1e-5, "q": 1e-5}
"""... or within this (SI: m, m/s, rad, rad/s), whichever is larger: errors near zero (a channel held still) move by
more than 1 % of themselves for a rounding change; 1e-4 m, 1e-4 m/s and 1e-5 rad (5.7e-4 deg) are below every digit
Table 5 prints for the ACMs here."""

STRICT_REL_TOL = {"x": 0.10, "vx": 0.10}
"""Strict priority (a run whose summary has ``strict_levels``): F_X is the last level, what the saturated levels above
leave of it, and the x / vx tracking it gives is ill-conditioned: the same code flew ACM 1 strict with CA3 to an x RMS
of 0.561 m or 0.603 m depending only on which OpenBLAS kernel ran (OPENBLAS_CORETYPE unset or Haswell), 7.5 % apart.
These two columns of strict runs are held to 10 %; every other column of them to :data:`REL_TOL`."""

ITERATION_TOL = 1
"""Maximum CA iterations may differ by one."""

SHORT_INTERVAL_S = 0.1
"""A constraint held only in intervals shorter than this may be present in one flight and absent in the other."""


@dataclass(frozen=True)
class Row:
    """One compared figure."""

    acm: str
    method: str
    column: str
    base: str
    new: str
    tolerance: str
    ok: bool


def load_runs(location: Path) -> dict[tuple[str, str], dict]:
    """(ACM, method) -> run summary (``RunSummary.to_json()``) of every ``summary.json`` under ``location``, or of
    the one JSON file ``location`` (e.g. tests/data/table5_89cef61.json)."""
    runs: dict[tuple[str, str], dict] = {}
    location = Path(location)
    for path in [location] if location.is_file() else sorted(location.rglob("summary.json")):
        payload = json.loads(path.read_text())
        for run in payload["runs"].values() if "runs" in payload else [payload]:
            runs[(run["acm"], run["method"])] = run
    return runs


def _figure_ok(base: float | None, new: float | None, rel: float, floor: float) -> tuple[bool, float]:
    if base is None or new is None:
        return base is None and new is None, math.nan
    tol = max(rel * abs(base), floor)
    return abs(new - base) <= tol, tol


def _significant(constraints: Iterable[Mapping]) -> set[tuple[str, str]]:
    """Constraints held in at least one interval of :data:`SHORT_INTERVAL_S` or longer."""
    return {(c["kind"], c["label"]) for c in constraints if any(b - a >= SHORT_INTERVAL_S for a, b in c["intervals_s"])}


def _labels(constraints: Iterable[Mapping]) -> set[tuple[str, str]]:
    return {(c["kind"], c["label"]) for c in constraints}


def compare_run(base: Mapping, new: Mapping) -> list[Row]:
    """The rows of one run (Table 5's columns and the checks listed in the module docstring)."""
    acm, method = base["acm"], base["method"]
    rows = []
    strict = base["strict_levels"] is not None
    for channel, figures in base["tracking_error_si"].items():
        other = new["tracking_error_si"][channel]
        rel = STRICT_REL_TOL.get(channel, REL_TOL) if strict else REL_TOL
        for kind in ("rms", "peak"):
            ok, tol = _figure_ok(figures[kind], other[kind], rel, ABS_FLOOR[channel])
            rows.append(Row(acm, method, f"{channel} {kind}", f"{figures[kind]:.6g}" if figures[kind] is not None
                            else "-", f"{other[kind]:.6g}" if other[kind] is not None else "-", f"{tol:.2g}", ok))
    b_iter, n_iter = int(base["max_ca_iterations"]), int(new["max_ca_iterations"])
    rows.append(Row(acm, method, "max CA iterations", str(b_iter), str(n_iter), f"+-{ITERATION_TOL}",
                    abs(b_iter - n_iter) <= ITERATION_TOL))
    for key, column in (("constraints_activated", "constraints"), ("cartesian_constraints_activated",
                                                                     "cartesian constraints")):
        b_all, n_all = _labels(base[key]), _labels(new[key])
        missing = _significant(base[key]) - n_all
        added = _significant(new[key]) - b_all
        text = "equal" if b_all == n_all else "; ".join(
            [f"-{label}" for _, label in sorted(b_all - n_all)] + [f"+{label}" for _, label in sorted(n_all - b_all)])
        rows.append(Row(acm, method, column, str(len(b_all)), text, f"< {SHORT_INTERVAL_S} s",
                        not missing and not added))
    b_viol, n_viol = int(base["violations"]["total"]), int(new["violations"]["total"])
    rows.append(Row(acm, method, "violations", str(b_viol), str(n_viol), "none added", n_viol <= b_viol))
    b_final, n_final = bool(base["final"]["ok"]), bool(new["final"]["ok"])
    rows.append(Row(acm, method, "final targets", "ok" if b_final else "MISS", "ok" if n_final else "MISS",
                    "met as before", n_final or not b_final))
    return rows


def compare_runs(base: Mapping[tuple[str, str], Mapping], new: Mapping[tuple[str, str], Mapping],
                 keys: Sequence[tuple[str, str]] | None = None) -> list[Row]:
    """Rows of every run of ``keys`` (default: every run in ``base``); a run missing from ``new`` is a breach."""
    rows: list[Row] = []
    for key in keys if keys is not None else sorted(base):
        if key not in new:
            rows.append(Row(key[0], key[1], "run", "flown", "missing", "present", False))
            continue
        rows.extend(compare_run(base[key], new[key]))
    return rows


def format_rows(rows: Sequence[Row]) -> str:
    """A text table of the rows, breaches marked."""
    header = f"{'ACM':<12} {'CA':<5} {'column':<22} {'base':>12} {'new':>12} {'tolerance':>10}  verdict"
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r.acm:<12} {r.method:<5} {r.column:<22} {r.base:>12} {r.new:>12} {r.tolerance:>10}  "
                     f"{'ok' if r.ok else 'BREACH'}")
    breaches = sum(not r.ok for r in rows)
    lines.append(f"{len(rows)} figures compared, {breaches} outside their tolerance")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("base", type=Path, help="directory of the base flights (summary.json files), or one JSON file")
    parser.add_argument("new", type=Path, help="directory of the new flights, or one JSON file")
    args = parser.parse_args(argv)
    base, new = load_runs(args.base), load_runs(args.new)
    if not base:
        print(f"error: no summary.json under {args.base}", file=sys.stderr)
        return 2
    rows = compare_runs(base, new)
    print(format_rows(rows))
    return 0 if all(r.ok for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
