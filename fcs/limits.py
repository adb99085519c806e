"""The Table 2 setpoint ranges the FCS enforces, under the names it publishes them (read-only ``LIM_*`` parameters).

``python -m fcs.limits --config FILE --vehicle FILE`` loads both files exactly as ``vtol-fcs`` does and prints
these ranges as one JSON object (exit 0), or the one-line configuration error (exit 2): ``vtol-sim`` runs it
before it starts any process, so a bad ``--fcs-config`` is refused up front and an ACM outside the limits is
refused before it flies (docs/decisions/ground.md GND-3).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from fcs.config import ConfigError, PilotLimits, load_fcs, load_vehicle

__all__ = ["limit_params", "main"]

_ROOT = Path(__file__).resolve().parent.parent


def limit_params(limits: PilotLimits) -> dict[str, float]:
    """The setpoint ranges as parameters: altitude (m), pitch (deg), airspeed (m/s), flight-path angle (deg)."""
    deg = 180.0 / math.pi
    return {
        "LIM_ALT_MIN_M": float(limits.altitude_min_m),
        "LIM_ALT_MAX_M": float(limits.altitude_max_m),
        "LIM_PITCH_DEG": float(limits.pitch_limit_rad * deg),
        "LIM_V_MIN": float(limits.airspeed_min_m_per_s),
        "LIM_V_MAX": float(limits.airspeed_max_m_per_s),
        "LIM_FPA_MIN_DEG": float(limits.flight_path_min_rad * deg),
        "LIM_FPA_MAX_DEG": float(limits.flight_path_max_rad * deg),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the limits of ``--config`` as JSON (exit 0), or the configuration error (exit 2)."""
    parser = argparse.ArgumentParser(prog="python -m fcs.limits")
    parser.add_argument("--config", type=Path, default=_ROOT / "configs" / "fcs.toml")
    parser.add_argument("--vehicle", type=Path, default=_ROOT / "configs" / "vehicles" / "paper.toml")
    args = parser.parse_args(argv)
    try:
        load_vehicle(args.vehicle)
        config = load_fcs(args.config)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(json.dumps(limit_params(config.pilot_limits)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
