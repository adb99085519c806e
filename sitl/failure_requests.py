"""Failure injection requests as the plant takes them (MAV_CMD_INJECT_FAILURE forwarded by the FCS): checked
into :class:`FailureRequest` (actuator units and the GPS), and queued until their effect time
(:class:`FailureQueue`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl import failures
from sitl.failures import FailureKind
from plumbing.dialect import mavlink2

GPS_UNIT = mavlink2.FAILURE_UNIT_SENSOR_GPS  # 4
GPS_KINDS = (FailureKind.OK, FailureKind.OFF, FailureKind.WRONG)
GPS_OFFSET_MAX_M = 1e5


@dataclass(frozen=True)
class FailureRequest:
    """A validated failure injection (MAV_CMD_INJECT_FAILURE or ``--fail``).

    ``unit`` is ``"thrust"`` or ``"tilt"``; ``kind`` the MAVLink FAILURE_TYPE (0 OK, 1 OFF, 2 STUCK, 4 WRONG,
    5 SLOW); ``effect_time_usec`` the simulation time it takes effect, ``None`` for at once.
    """

    unit: str
    kind: FailureKind
    instance: int
    factor: float
    effect_time_usec: int | None

    def __str__(self) -> str:
        when = "at once" if self.effect_time_usec is None else f"at t = {self.effect_time_usec * 1e-6:g} s"
        who = "every thruster" if self.instance == 0 else f"thruster {self.instance}"
        return f"{self.unit} {self.kind.name} on {who} (factor {self.factor:g}) {when}"


class FailureRequestError(ValueError):
    """A failure request that cannot be accepted; ``result`` is the MAV_RESULT to answer with."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result


def _integral(value: float) -> int | None:
    if not math.isfinite(value) or value != math.floor(value):
        return None
    return int(value)


def make_failure_request(
    unit_code: float,
    type_code: float,
    instance: float,
    factor: float,
    effect_time_s: float,
    u_min: np.ndarray,
    u_max: np.ndarray,
    gps_available: bool = False,
) -> FailureRequest:
    """Validate MAV_CMD_INJECT_FAILURE parameters (docs/architecture.md §5) into a :class:`FailureRequest`.

    The request is checked exactly as the plant will apply it, by a dry run of
    :func:`sitl.failures.inject` on a scratch healthy table (nothing of the plant is touched).

    Parameters
    ----------
    unit_code, type_code, instance, factor, effect_time_s : float
        param1..param5 of the command (unit 101/102, FAILURE_TYPE, 1-based instance or 0 = all,
        WRONG/SLOW factor, effect time in simulation seconds: NaN for at once).
    u_min, u_max : numpy.ndarray
        (2n,) actuator limits of the plant.
    gps_available : bool
        The plant runs with sensors: FAILURE_UNIT_SENSOR_GPS (4) with OK / OFF / WRONG (param4 = north offset
        in m) is accepted as unit ``"gps"``; otherwise it is unsupported.

    Raises
    ------
    FailureRequestError
        MAV_RESULT_UNSUPPORTED for an unsupported unit or type, MAV_RESULT_DENIED for a bad instance,
        factor or effect time.
    """
    unit_int = _integral(unit_code)
    if unit_int is None:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, f"unsupported failure unit {unit_code!r}")
    type_int = _integral(type_code)
    if type_int is None:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, f"unsupported failure type {type_code!r}")
    instance_int = _integral(instance)
    if instance_int is None:
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, f"instance must be an integer, got {instance!r}")
    if math.isnan(effect_time_s):
        effect_usec: int | None = None
    elif not math.isfinite(effect_time_s):
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, f"effect time must be finite or NaN, got {effect_time_s!r}")
    else:
        effect_usec = max(0, round(effect_time_s * 1e6))
    if unit_int == GPS_UNIT:
        return _gps_request(type_int, instance_int, float(factor), effect_usec, gps_available)
    n_actuators = u_min.shape[0]
    try:
        unit = failures.parse_unit(unit_int)
        kind = failures.parse_kind(type_int)
        failures.inject(
            failures.FailureTable.healthy(n_actuators // 2),
            unit,
            kind,
            instance_int,
            float(factor),
            np.array(u_min, dtype=float),
            np.zeros(n_actuators),
            np.array(u_min, dtype=float),  # healthy: the physical values are the readings
        )
    except failures.UnsupportedFailureError as exc:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, str(exc)) from exc
    except failures.FailureError as exc:
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, str(exc)) from exc
    factor_value = float(factor) if kind in (FailureKind.WRONG, FailureKind.SLOW) else 0.0
    return FailureRequest(unit.name.lower(), kind, instance_int, factor_value, effect_usec)


def _gps_request(type_int: int, instance: int, offset_m: float, effect_usec: int | None,
                 gps_available: bool) -> FailureRequest:
    if not gps_available:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, "GPS failure: the plant runs without sensors")
    if type_int not in [int(kind) for kind in GPS_KINDS]:
        raise FailureRequestError(mavlink2.MAV_RESULT_UNSUPPORTED, f"GPS failure type {type_int} unsupported "
                                                                   "(OK 0, OFF 1, WRONG 4)")
    if instance not in (0, 1):
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED, f"GPS instance must be 0 or 1, got {instance}")
    kind = FailureKind(type_int)
    if kind == FailureKind.WRONG and not (math.isfinite(offset_m) and abs(offset_m) <= GPS_OFFSET_MAX_M):
        raise FailureRequestError(mavlink2.MAV_RESULT_DENIED,
                                  f"GPS offset must be finite and within +-{GPS_OFFSET_MAX_M:g} m, got {offset_m!r}")
    return FailureRequest("gps", kind, instance, offset_m if kind == FailureKind.WRONG else 0.0, effect_usec)


@dataclass
class FailureQueue:
    """Accepted failure requests waiting for their effect time (simulation microseconds)."""

    pending: list[FailureRequest] = field(default_factory=list)

    def push(self, request: FailureRequest) -> None:
        """Queue ``request`` (kept in arrival order)."""
        self.pending.append(request)

    def pop_due(self, step_time_usec: int) -> list[FailureRequest]:
        """Remove and return, in arrival order, the requests due at a step starting at ``step_time_usec``
        (effect time None or <= the step's start time)."""
        if not self.pending:
            return []
        due: list[FailureRequest] = []
        waiting: list[FailureRequest] = []
        for request in self.pending:
            is_due = request.effect_time_usec is None or request.effect_time_usec <= step_time_usec
            (due if is_due else waiting).append(request)
        self.pending = waiting
        return due
