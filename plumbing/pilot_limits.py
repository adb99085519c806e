"""fcs.toml's pilot limits (Table 2 of the paper): their reader, and the read-only ``LIM_*`` parameters they become.

The FCS enforces these setpoint ranges (it refuses a setpoint outside them, with the reason) and publishes them as
read-only parameters (:data:`LIMIT_PARAMS`: names, ranges and what each is, written here once). The ground station
checks setpoints and ACM files against the same ranges before it sends anything: ``vtol-sim`` reads them from the
``--fcs-config`` it passes to the FCS (:func:`plumbing.fcs_settings.load_fcs_settings`, refusing a bad file before
any process starts), ``vtol-gcs`` from the FCS's ``LIM_*`` parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plumbing.tables import Table

__all__ = ["PilotLimits", "PILOT_LIMIT_KEYS", "read_pilot_limits", "LimitParam", "LIMIT_PARAMS",
           "LIMIT_NAMES", "limit_params"]

PILOT_LIMIT_KEYS = ("airspeed_min_m_per_s", "airspeed_max_m_per_s", "airspeed_rate_limit_m_per_s2",
                     "flight_path_min_deg", "flight_path_max_deg", "flight_path_rate_limit_deg_per_s",
                     "pitch_limit_deg", "pitch_rate_limit_deg_per_s", "altitude_min_m", "altitude_max_m",
                     "climb_rate_max_m_per_s", "descent_rate_max_m_per_s", "x_rate_limit_m_per_s")


@dataclass(frozen=True)
class PilotLimits:
    """The ``[pilot_limits]`` table; ``*_deg`` keys are converted to ``*_rad`` fields here."""

    airspeed_min_m_per_s: float
    airspeed_max_m_per_s: float
    airspeed_rate_limit_m_per_s2: float
    flight_path_min_rad: float
    flight_path_max_rad: float
    flight_path_rate_limit_rad_per_s: float
    pitch_limit_rad: float
    pitch_rate_limit_rad_per_s: float
    altitude_min_m: float
    altitude_max_m: float
    climb_rate_max_m_per_s: float
    descent_rate_max_m_per_s: float
    x_rate_limit_m_per_s: float


def read_pilot_limits(table: Table) -> PilotLimits:
    """The ``[pilot_limits]`` table ``table`` (allowed keys :data:`PILOT_LIMIT_KEYS`) as :class:`PilotLimits`."""
    airspeed_min = table.number("airspeed_min_m_per_s")
    airspeed_max = table.number("airspeed_max_m_per_s")
    table.less_than("airspeed_min_m_per_s", airspeed_min, "airspeed_max_m_per_s", airspeed_max)
    fp_min = table.number("flight_path_min_deg", ge=-90.0, le=90.0)
    fp_max = table.number("flight_path_max_deg", ge=-90.0, le=90.0)
    table.less_than("flight_path_min_deg", fp_min, "flight_path_max_deg", fp_max)
    altitude_min = table.number("altitude_min_m")
    altitude_max = table.number("altitude_max_m")
    table.less_than("altitude_min_m", altitude_min, "altitude_max_m", altitude_max)
    limits = PilotLimits(
        airspeed_min_m_per_s=airspeed_min,
        airspeed_max_m_per_s=airspeed_max,
        airspeed_rate_limit_m_per_s2=table.number("airspeed_rate_limit_m_per_s2", gt=0.0),
        flight_path_min_rad=math.radians(fp_min),
        flight_path_max_rad=math.radians(fp_max),
        flight_path_rate_limit_rad_per_s=math.radians(table.number("flight_path_rate_limit_deg_per_s", gt=0.0)),
        pitch_limit_rad=math.radians(table.number("pitch_limit_deg", gt=0.0, le=90.0)),
        pitch_rate_limit_rad_per_s=math.radians(table.number("pitch_rate_limit_deg_per_s", gt=0.0)),
        altitude_min_m=altitude_min,
        altitude_max_m=altitude_max,
        climb_rate_max_m_per_s=table.number("climb_rate_max_m_per_s", gt=0.0),
        descent_rate_max_m_per_s=table.number("descent_rate_max_m_per_s", gt=0.0),
        x_rate_limit_m_per_s=table.number("x_rate_limit_m_per_s", gt=0.0),
    )
    table.finish()
    return limits


@dataclass(frozen=True)
class LimitParam:
    """One read-only ``LIM_*`` parameter: its name, the range a PARAM_VALUE of it may take, and what it is."""

    name: str
    min_value: float
    max_value: float
    description: str


LIMIT_PARAMS: tuple[LimitParam, ...] = (
    LimitParam("LIM_ALT_MIN_M", -1.0e6, 1.0e6, "lowest altitude setpoint (m)"),
    LimitParam("LIM_ALT_MAX_M", -1.0e6, 1.0e6, "highest altitude setpoint (m)"),
    LimitParam("LIM_PITCH_DEG", 0.0, 90.0, "largest |pitch| setpoint (deg)"),
    LimitParam("LIM_V_MIN", -1.0e6, 1.0e6, "lowest airspeed setpoint (m/s)"),
    LimitParam("LIM_V_MAX", -1.0e6, 1.0e6, "highest airspeed setpoint (m/s)"),
    LimitParam("LIM_FPA_MIN_DEG", -90.0, 90.0, "lowest flight-path angle (deg)"),
    LimitParam("LIM_FPA_MAX_DEG", -90.0, 90.0, "highest flight-path angle (deg)"),
)
#: The ``LIM_*`` names, in :data:`LIMIT_PARAMS` order.
LIMIT_NAMES: tuple[str, ...] = tuple(param.name for param in LIMIT_PARAMS)


def limit_params(limits: PilotLimits) -> dict[str, float]:
    """The setpoint ranges as the ``LIM_*`` parameters: altitude (m), pitch (deg), airspeed (m/s), flight-path angle
    (deg)."""
    deg = 180.0 / math.pi
    values = (limits.altitude_min_m, limits.altitude_max_m, limits.pitch_limit_rad * deg, limits.airspeed_min_m_per_s,
              limits.airspeed_max_m_per_s, limits.flight_path_min_rad * deg, limits.flight_path_max_rad * deg)
    return {name: float(value) for name, value in zip(LIMIT_NAMES, values, strict=True)}
