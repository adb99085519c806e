"""An ACM timeline as MAVLink messages: timed setpoints (their effect time in ``time_boot_ms``, FCS time,
docs/architecture.md §5) and failures (MAV_CMD_INJECT_FAILURE, effect time in param5), so the whole timeline is
uploaded before arming and two runs are identical."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ground.acm import Acm, FCS_COMPID, FCS_SYSID, FailureEvent, PitchEvent, PositionEvent, VelocityEvent
from plumbing.dialect import mavlink2


# SET_POSITION_TARGET_LOCAL_NED type_mask bits (POSITION_TARGET_TYPEMASK).
_IGNORE_X = mavlink2.POSITION_TARGET_TYPEMASK_X_IGNORE
_IGNORE_Y = mavlink2.POSITION_TARGET_TYPEMASK_Y_IGNORE
_IGNORE_Z = mavlink2.POSITION_TARGET_TYPEMASK_Z_IGNORE
_IGNORE_VX = mavlink2.POSITION_TARGET_TYPEMASK_VX_IGNORE
_IGNORE_VY = mavlink2.POSITION_TARGET_TYPEMASK_VY_IGNORE
_IGNORE_VZ = mavlink2.POSITION_TARGET_TYPEMASK_VZ_IGNORE
_IGNORE_ACCEL = (
    mavlink2.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink2.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
_IGNORE_YAW = mavlink2.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink2.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# SET_ATTITUDE_TARGET type_mask: roll rate, yaw rate and throttle ignored; attitude (q) and pitch rate used.
ATTITUDE_TYPE_MASK = (
    mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
)


# ---------------------------------------------------------------------------------------------- wire messages
def position_target_message(
    *,
    time_boot_ms: int,
    x_m: float | None,
    h_m: float | None,
    x_rate_m_per_s: float | None = None,
    h_rate_m_per_s: float | None = None,
) -> object:
    """SET_POSITION_TARGET_LOCAL_NED for a position-mode target (docs/architecture.md §5).

    Position fields x and/or z used (z = -h); vx / vz given with a position are its ramp rate (magnitude).
    """
    if x_m is None and h_m is None:
        raise ValueError("a position target needs x_m and/or h_m")
    if x_rate_m_per_s is not None and x_m is None:
        raise ValueError("x_rate_m_per_s given without x_m")
    if h_rate_m_per_s is not None and h_m is None:
        raise ValueError("h_rate_m_per_s given without h_m")
    for label, value in (("x_rate_m_per_s", x_rate_m_per_s), ("h_rate_m_per_s", h_rate_m_per_s)):
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{label} must be finite and > 0 (got {value})")
    for label, value in (("x_m", x_m), ("h_m", h_m)):
        if value is not None and not math.isfinite(value):
            raise ValueError(f"{label} must be finite (got {value})")
    mask = _IGNORE_Y | _IGNORE_VY | _IGNORE_ACCEL | _IGNORE_YAW
    if x_m is None:
        mask |= _IGNORE_X
    if h_m is None:
        mask |= _IGNORE_Z
    if x_rate_m_per_s is None:
        mask |= _IGNORE_VX
    if h_rate_m_per_s is None:
        mask |= _IGNORE_VZ
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        _check_ms(time_boot_ms), FCS_SYSID, FCS_COMPID, mavlink2.MAV_FRAME_LOCAL_NED, mask,
        x_m if x_m is not None else 0.0, 0.0, -h_m if h_m is not None else 0.0,
        x_rate_m_per_s if x_rate_m_per_s is not None else 0.0, 0.0,
        h_rate_m_per_s if h_rate_m_per_s is not None else 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0,
    )


def velocity_target_message(*, time_boot_ms: int, vx_m_per_s: float, vz_m_per_s: float) -> object:
    """SET_POSITION_TARGET_LOCAL_NED, velocity only (positions ignored): velocity mode, inertial NED target."""
    for label, value in (("vx_m_per_s", vx_m_per_s), ("vz_m_per_s", vz_m_per_s)):
        if not math.isfinite(value):
            raise ValueError(f"{label} must be finite (got {value})")
    mask = _IGNORE_X | _IGNORE_Y | _IGNORE_Z | _IGNORE_VY | _IGNORE_ACCEL | _IGNORE_YAW
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        _check_ms(time_boot_ms), FCS_SYSID, FCS_COMPID, mavlink2.MAV_FRAME_LOCAL_NED, mask,
        0.0, 0.0, 0.0, vx_m_per_s, 0.0, vz_m_per_s, 0.0, 0.0, 0.0, 0.0, 0.0,
    )


def pitch_target_message(*, time_boot_ms: int, theta_rad: float, rate_rad_per_s: float | None) -> object:
    """SET_ATTITUDE_TARGET: q is the pitch target, body_pitch_rate the ramp rate (rad/s).

    Without a rate the pitch-rate field is flagged ignored in type_mask (the FCS then ramps at its limit).
    """
    if not math.isfinite(theta_rad):
        raise ValueError(f"theta_rad must be finite (got {theta_rad})")
    if rate_rad_per_s is not None and not (math.isfinite(rate_rad_per_s) and rate_rad_per_s > 0.0):
        raise ValueError(f"rate_rad_per_s must be finite and > 0 (got {rate_rad_per_s})")
    q = [math.cos(theta_rad / 2.0), 0.0, math.sin(theta_rad / 2.0), 0.0]
    mask = ATTITUDE_TYPE_MASK
    if rate_rad_per_s is None:
        mask |= mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    rate = rate_rad_per_s if rate_rad_per_s is not None else 0.0
    return mavlink2.MAVLink_set_attitude_target_message(
        _check_ms(time_boot_ms), FCS_SYSID, FCS_COMPID, mask, q, 0.0, rate, 0.0, 0.0
    )


def failure_params(event: FailureEvent) -> tuple[float, ...]:
    """MAV_CMD_INJECT_FAILURE params 1..7: unit, type, instance, factor, effect time (s), target, 0."""
    return (float(event.unit), float(event.failure_type), float(event.instance), float(event.factor),
            float(event.t_s), float(event.target), 0.0)


MAX_TIME_BOOT_MS = 0xFFFFFFFF  # time_boot_ms is a uint32
MAX_EFFECT_TIME_S = MAX_TIME_BOOT_MS // 1000  # the latest effect time a time_boot_ms carries, in whole s: ~49.7 days


def _check_ms(time_boot_ms: int) -> int:
    if not isinstance(time_boot_ms, int) or not 0 <= time_boot_ms <= MAX_TIME_BOOT_MS:
        raise ValueError(f"time_boot_ms must be an integer in 0..2^32-1 (got {time_boot_ms!r})")
    return time_boot_ms


def effect_time_ms(t_s: float) -> int:
    """The time_boot_ms of an event at ``t_s`` (0 = at once)."""
    return int(round(t_s * 1000.0))


@dataclass(frozen=True)
class TimedSetpoint:
    """A setpoint message of the timeline, with the event it came from.

    ``queued`` is True when the FCS holds it until its effect time (t_s > 0; at t_s = 0 it applies at once and
    does not count in SP_QUEUED).
    """

    event_index: int
    t_s: float
    message: object
    description: str

    @property
    def queued(self) -> bool:
        """Whether the FCS queues it (effect time in the future)."""
        return effect_time_ms(self.t_s) > 0


def setpoint_messages(acm: Acm, *, time_offset_s: float = 0.0) -> list[TimedSetpoint]:
    """The timeline's setpoints as wire messages (time_boot_ms = effect time), in time order.

    ``time_offset_s`` shifts every effect time (for an FCS whose clock already runs); ``TimedSetpoint.t_s`` is
    the shifted time.
    """
    if not (math.isfinite(time_offset_s) and time_offset_s >= 0.0):
        raise ValueError(f"time_offset_s must be finite and >= 0 (got {time_offset_s})")
    out: list[TimedSetpoint] = []
    for i, raw_event in enumerate(acm.events):
        if not isinstance(raw_event, (PositionEvent, VelocityEvent, PitchEvent)):
            continue
        t_s = raw_event.t_s + time_offset_s
        event = raw_event
        ms = effect_time_ms(t_s)
        if isinstance(event, PositionEvent):
            msg = position_target_message(
                time_boot_ms=ms, x_m=event.x_m, h_m=event.h_m,
                x_rate_m_per_s=event.x_rate_m_per_s, h_rate_m_per_s=event.h_rate_m_per_s,
            )
            parts = []
            if event.x_m is not None:
                parts.append(f"x {event.x_m:g} m" + (f" at {event.x_rate_m_per_s:g} m/s" if event.x_rate_m_per_s else ""))
            if event.h_m is not None:
                parts.append(f"h {event.h_m:g} m" + (f" at {event.h_rate_m_per_s:g} m/s" if event.h_rate_m_per_s else ""))
            out.append(TimedSetpoint(i, t_s, msg, "position " + ", ".join(parts)))
        elif isinstance(event, VelocityEvent):
            msg = velocity_target_message(time_boot_ms=ms, vx_m_per_s=event.vx_m_per_s, vz_m_per_s=event.vz_m_per_s)
            out.append(TimedSetpoint(i, t_s, msg, f"velocity vx {event.vx_m_per_s:g}, vz {event.vz_m_per_s:g} m/s"))
        elif isinstance(event, PitchEvent):
            msg = pitch_target_message(time_boot_ms=ms, theta_rad=event.theta_rad, rate_rad_per_s=event.rate_rad_per_s)
            rate = f" at {event.rate_rad_per_s:g} rad/s" if event.rate_rad_per_s is not None else ""
            out.append(TimedSetpoint(i, t_s, msg, f"pitch {math.degrees(event.theta_rad):g} deg{rate}"))
    return out
