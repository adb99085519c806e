"""Pilot-command shaping: limits and rate limits of Table 2 ([pilot_limits] of configs/fcs.toml).

Every shaped reference is a :class:`Ramp`: a value that moves towards its target at a constant rate and
stops exactly on it. A command sets a new target and rate; the target must lie inside the Table 2 limits
(otherwise :class:`SetpointRejected`, and nothing changes); a requested rate above the limit is clipped to
the limit and a note says so. Without a requested rate the ramp runs at the limit.

Limits (docs/decisions/errata.md for how Table 2 is read): altitude ``altitude_min_m..altitude_max_m``, climb at
most ``climb_rate_max_m_per_s`` and descent at most ``descent_rate_max_m_per_s``; pitch within
``+-pitch_limit_rad`` at most ``pitch_rate_limit_rad_per_s``; x ramps at most ``x_rate_limit_m_per_s``
(x itself is unlimited); airspeed V (signed, V < 0 flies backwards) within
``airspeed_min_m_per_s..airspeed_max_m_per_s`` at ``airspeed_rate_limit_m_per_s2``; flight-path angle
lambda within ``flight_path_min_rad..flight_path_max_rad`` at ``flight_path_rate_limit_rad_per_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

from fcs.config import PilotLimits
from fcs.control.kernels import ramp_advanced_value, ramp_rate_now

__all__ = [
    "LIMIT_RELATIVE_TOLERANCE",
    "LOW_SPEED_FLIGHT_PATH_M_PER_S",
    "Ramp",
    "SetpointRejected",
    "airspeed_flight_path_from_velocity",
    "altitude_ramp",
    "clamp_reference",
    "flight_path_ramps_from_velocity_demand",
    "pitch_ramp",
    "velocity_targets",
    "x_ramp",
]

LIMIT_RELATIVE_TOLERANCE = 1e-9
"""A requested value or rate this close (relative) to a limit counts as on the limit: it is set exactly
to the limit without a note (a degree -> radian round trip must not produce "0.4 exceeds 0.4")."""

LOW_SPEED_FLIGHT_PATH_M_PER_S = 0.05
"""Below this speed the flight-path angle of a velocity demand is noise (a hover's few mm/s of vertical demand
point it anywhere, 89.6 deg was seen); it is taken as 0 when velocity-mode references are initialised from a
velocity demand, without a note (bump at most 0.05 m/s in the velocity demand, about one 10 ms step of the
4 m/s^2 airspeed ramp). docs/decisions/fcs-loop.md FCS-2."""


class SetpointRejected(ValueError):
    """A pilot command is non-finite or outside the Table 2 limits; the controller did not change.

    Parameters
    ----------
    reason
        Human-readable reason, naming the quantity, the value and the limit.
    """

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True)
class Ramp:
    """A shaped reference: ``value`` moves towards ``target`` at ``rate_per_s`` (> 0) and stops on it.

    Units are those of the quantity shaped (m, rad, m/s); ``rate_per_s`` is in those units per second.
    """

    value: float
    target: float
    rate_per_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.value) and math.isfinite(self.target)):
            raise ValueError(f"ramp value and target must be finite (got {self.value}, {self.target})")
        if not (math.isfinite(self.rate_per_s) and self.rate_per_s > 0):
            raise ValueError(f"ramp rate must be finite and > 0 (got {self.rate_per_s})")

    @staticmethod
    def hold(value: float, rate_per_s: float) -> Ramp:
        """A ramp standing still at ``value`` (target = value)."""
        return Ramp(value=value, target=value, rate_per_s=rate_per_s)

    @property
    def moving(self) -> bool:
        """True while the value has not reached the target."""
        return self.value != self.target

    @property
    def rate_now_per_s(self) -> float:
        """The ramp's current rate (its right derivative): +-rate while moving, 0 on the target
        (:func:`fcs.control.kernels.ramp_rate_now`)."""
        return ramp_rate_now(self.value, self.target, self.rate_per_s)

    def advanced(self, dt_s: float) -> Ramp:
        """The ramp ``dt_s`` later: moved by at most ``rate_per_s * dt_s``, landing exactly on the target.

        A ramp on its target (the same float, sign of zero included) is its own successor; a moving one needs no
        new checks (its target and rate are this ramp's, its value a finite step from a finite one). The step is
        :func:`fcs.control.kernels.ramp_advanced_value`'s."""
        value, target = self.value, self.target
        if value == target and math.copysign(1.0, value) == math.copysign(1.0, target):
            return self
        ramp = object.__new__(Ramp)
        object.__setattr__(ramp, "value", ramp_advanced_value(value, target, self.rate_per_s, dt_s))
        object.__setattr__(ramp, "target", target)
        object.__setattr__(ramp, "rate_per_s", self.rate_per_s)
        return ramp

    def retargeted(self, target: float, rate_per_s: float) -> Ramp:
        """The same value heading for a new target at a new rate."""
        return Ramp(value=self.value, target=target, rate_per_s=rate_per_s)


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise SetpointRejected(f"{name} must be a number (got {type(value).__name__} {value!r}): rejected")
    number = float(value)
    if not math.isfinite(number):
        raise SetpointRejected(f"{name} must be finite (got {number}): rejected")
    return number


def _flight_path_limits(limits: PilotLimits) -> tuple[float, float, float, str]:
    """The flight-path angle's limits as the checks take them: low, high (rad), display scale and unit (deg)."""
    return limits.flight_path_min_rad, limits.flight_path_max_rad, 180.0 / math.pi, "deg"


def _in_range(name: str, value: float, low: float, high: float, scale: float, unit: str) -> float:
    """Check low <= value <= high (within LIMIT_RELATIVE_TOLERANCE) and return value clamped exactly into it."""
    tolerance = LIMIT_RELATIVE_TOLERANCE * max(abs(low), abs(high), 1.0)
    if value < low - tolerance or value > high + tolerance:
        raise SetpointRejected(
            f"{name} {value * scale:.6g} {unit} outside [{low * scale:.6g}, {high * scale:.6g}] {unit}: rejected"
        )
    return min(max(value, low), high)


def _ramp_rate(
    name: str, requested: float | None, limit: float, scale: float, unit: str, notes: list[str]
) -> float:
    """The ramp rate for a requested magnitude: the limit when None, clipped to the limit with a note."""
    if requested is None:
        return limit
    magnitude = abs(_finite(f"{name} rate", requested))
    if magnitude == 0.0:
        raise SetpointRejected(f"{name} rate must be > 0 (got {requested}): rejected")
    if magnitude > limit * (1.0 + LIMIT_RELATIVE_TOLERANCE):
        notes.append(
            f"{name} rate {magnitude * scale:.3g} {unit}/s exceeds the {limit * scale:.3g} {unit}/s limit: limited"
        )
    return min(magnitude, limit)


def altitude_ramp(
    limits: PilotLimits, ramp: Ramp, h_m: object, h_rate_m_per_s: object | None
) -> tuple[Ramp, list[str]]:
    """Retarget the altitude ramp: h within the altitude limits, climb/descent rate within their limits.

    The direction (climb or descent) is taken from the shaped reference to the target.

    Returns
    -------
    tuple
        The new ramp and the notes of the limits applied.

    Raises
    ------
    SetpointRejected
        For a non-finite or out-of-range altitude, or a non-finite or zero rate.
    """
    target = _in_range("altitude", _finite("altitude", h_m), limits.altitude_min_m, limits.altitude_max_m, 1.0, "m")
    rate = None if h_rate_m_per_s is None else _finite("altitude rate", h_rate_m_per_s)
    notes: list[str] = []
    if target >= ramp.value:
        rate_limit, name = limits.climb_rate_max_m_per_s, "climb"
    else:
        rate_limit, name = limits.descent_rate_max_m_per_s, "descent"
    rate_per_s = _ramp_rate(name, rate, rate_limit, 1.0, "m", notes if target != ramp.value else [])
    return ramp.retargeted(target, rate_per_s), notes


def x_ramp(limits: PilotLimits, ramp: Ramp, x_m: object, x_rate_m_per_s: object | None) -> tuple[Ramp, list[str]]:
    """Retarget the x-position ramp (x unlimited, ramp rate at most ``x_rate_limit_m_per_s``)."""
    target = _finite("x position", x_m)
    rate = None if x_rate_m_per_s is None else _finite("x rate", x_rate_m_per_s)
    notes: list[str] = []
    rate_per_s = _ramp_rate("x", rate, limits.x_rate_limit_m_per_s, 1.0, "m", notes if target != ramp.value else [])
    return ramp.retargeted(target, rate_per_s), notes


def pitch_ramp(
    limits: PilotLimits, ramp: Ramp, theta_rad: object, rate_rad_per_s: object | None
) -> tuple[Ramp, list[str]]:
    """Retarget the pitch ramp: |theta| <= pitch limit, rate at most the pitch-rate limit (Table 2)."""
    deg = 180.0 / math.pi
    limit = limits.pitch_limit_rad
    target = _in_range("pitch", _finite("pitch", theta_rad), -limit, limit, deg, "deg")
    rate = None if rate_rad_per_s is None else _finite("pitch rate", rate_rad_per_s)
    notes: list[str] = []
    rate_per_s = _ramp_rate(
        "pitch", rate, limits.pitch_rate_limit_rad_per_s, deg, "deg", notes if target != ramp.value else []
    )
    return ramp.retargeted(target, rate_per_s), notes


def airspeed_flight_path_from_velocity(vx_m_per_s: float, vz_m_per_s: float) -> tuple[float, float]:
    """Invert vx = V cos(lambda), vz = -V sin(lambda) with |lambda| < 90 deg (so sign(V) = sign(vx)).

    Returns ``(V, lambda)``; zero velocity gives (0, 0); vx = 0 with vz != 0 gives lambda = +-90 deg.
    """
    if vx_m_per_s == 0.0 and vz_m_per_s == 0.0:
        return 0.0, 0.0
    sign = 1.0 if vx_m_per_s >= 0.0 else -1.0
    airspeed = sign * math.hypot(vx_m_per_s, vz_m_per_s)
    flight_path = math.atan2(-vz_m_per_s * sign, abs(vx_m_per_s))
    return airspeed, flight_path


def velocity_targets(limits: PilotLimits, vx_m_per_s: object, vz_m_per_s: object) -> tuple[float, float]:
    """Velocity-mode targets (V, lambda) for an inertial NED velocity, checked against Table 2.

    Raises
    ------
    SetpointRejected
        For non-finite components, or a V or lambda outside the limits (e.g. a vertical velocity).
    """
    vx = _finite("vx", vx_m_per_s)
    vz = _finite("vz", vz_m_per_s)
    airspeed, flight_path = airspeed_flight_path_from_velocity(vx, vz)
    airspeed = _in_range(
        "airspeed", airspeed, limits.airspeed_min_m_per_s, limits.airspeed_max_m_per_s, 1.0, "m/s"
    )
    flight_path = _in_range("flight-path angle", flight_path, *_flight_path_limits(limits))
    return airspeed, flight_path


def clamp_reference(name: str, value: float, low: float, high: float, scale: float, unit: str) -> tuple[float, list[str]]:
    """Clamp an initial reference (taken from the state) into its limits; a note when it had to move."""
    clamped = min(max(value, low), high)
    if clamped != value:
        return clamped, [
            f"{name} {value * scale:.4g} {unit} at initialisation is outside "
            f"[{low * scale:.4g}, {high * scale:.4g}] {unit}: reference clamped to {clamped * scale:.4g} {unit}"
        ]
    return clamped, []


def flight_path_ramps_from_velocity_demand(
    limits: PilotLimits, vx_m_per_s: float, vz_m_per_s: float
) -> tuple[Ramp, Ramp, list[str]]:
    """Velocity-mode ramps (V, lambda) standing at a given inertial velocity demand (bumpless switch).

    V and lambda are clamped into their limits (with a note); below LOW_SPEED_FLIGHT_PATH_M_PER_S lambda
    is taken as 0, since the flight path of a vehicle at rest is undefined.
    """
    airspeed, flight_path = airspeed_flight_path_from_velocity(vx_m_per_s, vz_m_per_s)
    if math.hypot(vx_m_per_s, vz_m_per_s) < LOW_SPEED_FLIGHT_PATH_M_PER_S:
        flight_path = 0.0
    airspeed, notes_v = clamp_reference(
        "airspeed", airspeed, limits.airspeed_min_m_per_s, limits.airspeed_max_m_per_s, 1.0, "m/s"
    )
    flight_path, notes_fp = clamp_reference("flight-path angle", flight_path, *_flight_path_limits(limits))
    v_ramp = Ramp.hold(airspeed, limits.airspeed_rate_limit_m_per_s2)
    fp_ramp = Ramp.hold(flight_path, limits.flight_path_rate_limit_rad_per_s)
    return v_ramp, fp_ramp, notes_v + notes_fp
