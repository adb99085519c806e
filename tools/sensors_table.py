"""ACM 1 and ACM 2 x CA1/CA2/CA3 flown on the plant's sensors (the FCS on its EKF), judged by issue 10's numbers.

For each run: constraint violations (commands and truth), the final targets against twice the ACM's tolerances,
the estimation RMS of x, h, u, w, theta against 0.3 m, 0.2 m, 0.05 m/s, 0.05 m/s, 0.15 deg, the fraction of steps
with the NEES on [x, h, u, w, theta, q] inside [1.24, 14.45] against 90 %, and WRONG declarations (none may
appear in these fault-free runs). ``--mismatch`` adds ACM 1 with configs/plant/mismatch_example.toml.

    python tools/sensors_table.py [--acms acm1,acm2] [--methods ca1,ca2,ca3] [--seed N] [--mismatch] --out DIR

Exit code 0 when every row passes, 1 otherwise. Each run takes about its ACM's duration (lockstep, --speed max).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ground.acm import ACM_DIR
from ground.acm_file import load_acm, resolve_acm
from ground.launch import DEFAULT_SENSORS, SimSettings
from ground.runs import run_one

REPO = Path(__file__).resolve().parents[1]

LIMITS = {"x": 0.3, "h": 0.2, "u": 0.05, "w": 0.05, "theta": math.radians(0.15)}
NEES_MIN = 0.9


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--acms", default="acm1,acm2")
    parser.add_argument("--methods", default="ca1,ca2,ca3")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--mismatch", action="store_true")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    runs = [(acm, method, None) for acm in args.acms.split(",") for method in args.methods.split(",")]
    if args.mismatch:
        runs.append(("acm1", "ca2", REPO / "configs" / "plant" / "mismatch_example.toml"))
    print(f"{'ACM':<6} {'CA':<4} {'truth':<9} {'viol':>4} {'final2x':>7} "
          + " ".join(f"{k + ' rms':>10}" for k in LIMITS) + f" {'NEES in':>8} {'rej':>4} {'WRONG':>5}  verdict")
    all_ok = True
    for acm_name, method, truth in runs:
        acm = load_acm(resolve_acm(acm_name, ACM_DIR))
        settings = SimSettings(progress=False, sensors=DEFAULT_SENSORS, seed=args.seed, truth_override=truth)
        label = "mismatch" if truth else "nominal"
        outcome = run_one(acm, method, args.out / f"{acm_name}_{method}_{label}", settings=settings, figures=False)
        s = outcome.summary
        final2x = all(abs(c.actual - c.target) <= 2.0 * c.tolerance for c in s.final)
        est = s.estimation
        wrong = sum(1 for t in s.statustexts if "WRONG (effectiveness)" in t)
        ok = s.violations_total == 0 and final2x and est is not None and wrong == 0
        cells = []
        for key, limit in LIMITS.items():
            value = math.nan if est is None else est.rms[key]
            ok = ok and value <= limit
            cells.append(f"{math.degrees(value):9.3f}d" if key == "theta" else f"{value:10.4f}")
        inside = math.nan if est is None else est.nees_inside_fraction
        ok = ok and inside >= NEES_MIN
        if truth is not None:  # mismatch runs: judged on flying and on no false alarm only
            ok = s.violations_total == 0 and wrong == 0
        all_ok = all_ok and ok
        print(f"{acm_name:<6} {method:<4} {label:<9} {s.violations_total:>4} {str(final2x):>7} " + " ".join(cells)
              + f" {inside:8.3f} {0 if est is None else est.innovations_rejected:>4} {wrong:>5}  "
              + ("ok" if ok else "FAIL"))
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
