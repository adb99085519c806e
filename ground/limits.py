"""The FCS's setpoint ranges on the ground side: setpoints and ACM files are checked before they are sent.

The FCS still enforces its Table 2 limits (it refuses an out-of-range setpoint with a reason); the ground checks
them first so that a bad setpoint or ACM fails before anything flies, with the reason (docs/decisions/ground.md
GND-27). Where the ranges come from:

- ``vtol-sim``: from the FCS config file it passes to the FCS, read whole by the reader the FCS reads it with
  (:func:`plumbing.fcs_settings.load_fcs_settings`), which refuses a bad key in any of its tables before any
  process starts, worded as the FCS words it;
- ``vtol-gcs``: from the read-only ``LIM_*`` parameters the FCS publishes (:data:`plumbing.pilot_limits.LIMIT_NAMES`).

Rates are not checked: the FCS clips a ramp rate to its limit (with a note) rather than refusing it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ground.acm import Acm, AcmEvent, PitchEvent, PositionEvent, VelocityEvent
from plumbing.fcs_settings import load_fcs_settings
from plumbing.pilot_limits import LIMIT_NAMES, limit_params
from plumbing.tables import ConfigError

__all__ = ["LimitsError", "SetpointLimits", "check_acm", "first_problem", "from_fcs_config", "from_params",
           "setpoint_problem"]

_TOLERANCE = 1e-9  # relative, as the FCS's own range check (a limit given in degrees survives the round trip)


class LimitsError(ValueError):
    """The FCS config could not be read (the reader's one line), or the limits are malformed."""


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
    missing = [name for name in LIMIT_NAMES if name not in values]
    if missing:
        raise LimitsError(f"{source}: no {', '.join(missing)}")
    v = [float(values[name]) for name in LIMIT_NAMES]
    if not all(math.isfinite(x) for x in v):
        raise LimitsError(f"{source}: non-finite limit in {dict(zip(LIMIT_NAMES, v))}")
    return SetpointLimits(*v, source=source)


def from_params(read: Callable[[str], float], source: str = "the FCS's LIM_* parameters") -> SetpointLimits:
    """The limits from the FCS's read-only ``LIM_*`` parameters (``read(name)`` returns a value)."""
    return _from_values({name: read(name) for name in LIMIT_NAMES}, source)


def from_fcs_config(config: str | Path) -> SetpointLimits:
    """The limits of FCS config ``config`` (its ``[pilot_limits]``), the whole file read as the FCS reads it, in this
    process.

    Raises
    ------
    LimitsError
        ``--fcs-config: `` and the reader's one-line reason when it refuses the file (a missing file, invalid TOML,
        an unknown, missing, mistyped or out-of-range key in any table: ``[ndi]``, ``[allocation]``, ...).
    """
    try:
        settings = load_fcs_settings(config)
    except ConfigError as exc:
        raise LimitsError(f"--fcs-config: {exc}") from None
    return _from_values(limit_params(settings.pilot_limits), str(config))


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
        sign = 1.0 if vx >= 0.0 else -1.0  # as the FCS: V = sign(vx) |v|, lambda = atan(-vz / |vx|) (docs/decisions/fcs-loop.md FCS-3)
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
