"""The FCS's setpoint ranges on the ground side: setpoints and ACM files are checked before they are sent.

The FCS still enforces its Table 2 limits (it refuses an out-of-range setpoint with a reason); the ground checks
them first so that a bad setpoint or ACM fails before anything flies, with the reason (docs/decisions.md,
"Setpoint limits on the ground side"). Where the ranges come from:

- ``vtol-sim``: from the FCS config file it passes to the FCS, read by the FCS's own loader
  (``python -m fcs.limits``, a process: the packages never import one another), which also refuses a bad
  ``--fcs-config`` before any process starts;
- ``vtol-gcs``: from the read-only ``LIM_*`` parameters the FCS publishes.

Rates are not checked: the FCS clips a ramp rate to its limit (with a note) rather than refusing it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ground.acm import Acm, AcmEvent, PitchEvent, PositionEvent, VelocityEvent

__all__ = ["LIMIT_PARAMS", "LimitsError", "SetpointLimits", "check_acm", "first_problem", "from_fcs_config",
           "from_params", "setpoint_problem"]

LIMIT_PARAMS = ("LIM_ALT_MIN_M", "LIM_ALT_MAX_M", "LIM_PITCH_DEG", "LIM_V_MIN", "LIM_V_MAX", "LIM_FPA_MIN_DEG",
                "LIM_FPA_MAX_DEG")
"""The read-only parameters the FCS publishes its setpoint ranges under (fcs/limits.py)."""

_REPO = Path(__file__).resolve().parent.parent
_TOLERANCE = 1e-9  # relative, as the FCS's own range check (a limit given in degrees survives the round trip)


class LimitsError(ValueError):
    """The FCS config could not be read (the message is the FCS's one line), or the limits are malformed."""


@dataclass(frozen=True)
class SetpointLimits:
    """The FCS's setpoint ranges (Table 2), and where they were read."""

    altitude_min_m: float
    altitude_max_m: float
    pitch_limit_deg: float
    airspeed_min_m_per_s: float
    airspeed_max_m_per_s: float
    flight_path_min_deg: float
    flight_path_max_deg: float
    source: str


def _from_values(values: dict[str, float], source: str) -> SetpointLimits:
    missing = [name for name in LIMIT_PARAMS if name not in values]
    if missing:
        raise LimitsError(f"{source}: no {', '.join(missing)}")
    v = [float(values[name]) for name in LIMIT_PARAMS]
    if not all(math.isfinite(x) for x in v):
        raise LimitsError(f"{source}: non-finite limit in {dict(zip(LIMIT_PARAMS, v))}")
    return SetpointLimits(*v, source=source)


def from_params(read: Callable[[str], float], source: str = "the FCS's LIM_* parameters") -> SetpointLimits:
    """The limits from the FCS's read-only ``LIM_*`` parameters (``read(name)`` returns a value)."""
    return _from_values({name: read(name) for name in LIMIT_PARAMS}, source)


def from_fcs_config(config: Path, vehicle: Path, *, timeout_s: float = 60.0) -> SetpointLimits:
    """The limits of FCS config ``config``, read by the FCS's loader (``python -m fcs.limits``).

    Raises
    ------
    LimitsError
        With the FCS's one-line reason when it refuses the file (an unknown key, a missing file, ...).
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_REPO) + os.pathsep + env.get("PYTHONPATH", "")
    done = subprocess.run([sys.executable, "-m", "fcs.limits", "--config", str(config), "--vehicle", str(vehicle)],
                          capture_output=True, text=True, timeout=timeout_s, env=env, cwd=_REPO, check=False)
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        raise LimitsError(f"--fcs-config: {lines[-1]}" if lines else f"python -m fcs.limits exited {done.returncode}")
    try:
        values = json.loads(done.stdout)
    except json.JSONDecodeError as exc:
        raise LimitsError(f"python -m fcs.limits printed no JSON: {exc}") from None
    return _from_values(values, str(config))


def _outside(value: float, low: float, high: float) -> bool:
    tol = _TOLERANCE * max(abs(low), abs(high), 1.0)
    return value < low - tol or value > high + tol


def setpoint_problem(limits: SetpointLimits, event: AcmEvent) -> str | None:
    """Why the FCS would refuse setpoint ``event`` (None when it is within the limits)."""
    src = limits.source
    if isinstance(event, PositionEvent) and event.h_m is not None:
        if _outside(event.h_m, limits.altitude_min_m, limits.altitude_max_m):
            return (f"altitude {event.h_m:g} m outside [{limits.altitude_min_m:g}, {limits.altitude_max_m:g}] m "
                    f"({src})")
    elif isinstance(event, PitchEvent):
        theta_deg = math.degrees(event.theta_rad)
        if _outside(theta_deg, -limits.pitch_limit_deg, limits.pitch_limit_deg):
            return f"pitch {theta_deg:g} deg outside [-{limits.pitch_limit_deg:g}, {limits.pitch_limit_deg:g}] deg ({src})"
    elif isinstance(event, VelocityEvent):
        vx, vz = event.vx_m_per_s, event.vz_m_per_s
        if vx == 0.0 and vz == 0.0:
            return None
        sign = 1.0 if vx >= 0.0 else -1.0  # as the FCS: V = sign(vx) |v|, lambda = atan(-vz / |vx|) (decisions.md)
        airspeed = sign * math.hypot(vx, vz)
        flight_path_deg = math.degrees(math.atan2(-vz * sign, abs(vx)))
        if _outside(airspeed, limits.airspeed_min_m_per_s, limits.airspeed_max_m_per_s):
            return (f"airspeed {airspeed:g} m/s outside [{limits.airspeed_min_m_per_s:g}, "
                    f"{limits.airspeed_max_m_per_s:g}] m/s ({src})")
        if _outside(flight_path_deg, limits.flight_path_min_deg, limits.flight_path_max_deg):
            return (f"flight-path angle {flight_path_deg:g} deg outside [{limits.flight_path_min_deg:g}, "
                    f"{limits.flight_path_max_deg:g}] deg ({src})")
    return None


def check_acm(acm: Acm, limits: SetpointLimits) -> list[str]:
    """Every setpoint event of ``acm`` the FCS would refuse: ``event[i] (kind at t s): reason`` lines."""
    problems: list[str] = []
    for i, event in enumerate(acm.events):
        reason = setpoint_problem(limits, event)
        if reason is not None:
            kind = type(event).__name__.removesuffix("Event").lower()
            problems.append(f"{acm.path}: event[{i}] ({kind} at t = {event.t_s:g} s): {reason}")
    return problems


def first_problem(acm: Acm, limits: SetpointLimits) -> str | None:
    """The first line of :func:`check_acm` and how many more, or None."""
    problems: Sequence[str] = check_acm(acm, limits)
    if not problems:
        return None
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return problems[0] + more
