"""Aircraft control manoeuvres (ACM): the timeline model (events, initial state, final targets) and its codes.

The file reader is :mod:`ground.acm_file`; the wire messages of a timeline are :mod:`ground.acm_messages`.
The vehicle file (the limits commands are checked against) is read by :mod:`plumbing.vehicle`; ground/ never
imports fcs/ or sitl/.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence, Union

from ground.filekeys import FileKeyError, FileKeys
from plumbing.dialect import mavlink2
from plumbing.tables import ConfigError, toml_float
from plumbing.vehicle import VehicleFile, load_vehicle_file

REPO_ROOT = Path(__file__).resolve().parent.parent
#: Where an ACM given by its name is found (``vtol-sim run acm1``, ``vtol-gcs acm run acm1``; :func:`resolve_acm`).
ACM_DIR = REPO_ROOT / "configs" / "acm"
#: Where a vehicle given by its name is found (an ACM's ``vehicle_file = "six_fan"``, ``vtol-sim --vehicle six_fan``).
VEHICLE_DIR = REPO_ROOT / "configs" / "vehicles"
FCS_SYSID = 1
FCS_COMPID = 1
MAX_DURATION_S = 3600.0
MAX_ABS_X_M = 1.0e5
MAX_ABS_H_M = 1.0e4
MAX_RATE_M_PER_S = 50.0
MAX_SPEED_M_PER_S = 100.0
MAX_PITCH_RATE_RAD_PER_S = 1.0

FAILURE_UNITS = {"thrust": mavlink2.FAILURE_UNIT_SYSTEM_MOTOR, "tilt": mavlink2.FAILURE_UNIT_SYSTEM_SERVO,
                 "gps": mavlink2.FAILURE_UNIT_SENSOR_GPS}
GPS_OFFSET_MAX_M = 1.0e4  # a GPS "wrong" failure's factor is its north offset in m
FAILURE_TYPES = {
    "ok": mavlink2.FAILURE_TYPE_OK,
    "off": mavlink2.FAILURE_TYPE_OFF,
    "stuck": mavlink2.FAILURE_TYPE_STUCK,
    "wrong": mavlink2.FAILURE_TYPE_WRONG,
    "slow": mavlink2.FAILURE_TYPE_SLOW,
}
FAILURE_TARGETS = {"physical": 0, "fcs": 1}
CUSTOM_MODES = {"position": 0, "velocity": 1}


class AcmError(FileKeyError):
    """An invalid ACM or vehicle file: names the file, the key and the reason."""


# ---------------------------------------------------------------------------------------------- vehicle limits
def load_vehicle_limits(path: str | Path) -> VehicleFile:
    """Read a vehicle file (:mod:`plumbing.vehicle`, the one reader) for its actuator limits.

    Raises
    ------
    AcmError
        Missing file, invalid TOML, unknown/missing/wrong-typed keys, min >= max, non-positive rate limits
        (the reader's file, key and reason).
    """
    try:
        return load_vehicle_file(path)
    except ConfigError as exc:
        raise AcmError(exc.path, exc.key, exc.reason) from None


# ---------------------------------------------------------------------------------------------- ACM model
@dataclass(frozen=True)
class PositionEvent:
    """Position-mode target (x and/or altitude) with optional ramp rates."""

    t_s: float
    x_m: float | None
    h_m: float | None
    x_rate_m_per_s: float | None
    h_rate_m_per_s: float | None


@dataclass(frozen=True)
class VelocityEvent:
    """Velocity-mode inertial velocity target (NED: vz positive down)."""

    t_s: float
    vx_m_per_s: float
    vz_m_per_s: float


@dataclass(frozen=True)
class PitchEvent:
    """Pitch-attitude target with an optional ramp rate."""

    t_s: float
    theta_rad: float
    rate_rad_per_s: float | None


@dataclass(frozen=True)
class ModeEvent:
    """Control-mode switch (HEARTBEAT custom_mode: 0 position, 1 velocity)."""

    t_s: float
    mode: int


@dataclass(frozen=True)
class FailureEvent:
    """MAV_CMD_INJECT_FAILURE (a ``clear`` event is failure_type 0 = OK)."""

    t_s: float
    unit: int            # FAILURE_UNIT_SYSTEM_MOTOR (thrust) or FAILURE_UNIT_SYSTEM_SERVO (tilt)
    failure_type: int    # FAILURE_TYPE_*
    instance: int        # 1-based thruster number, 0 = all
    factor: float
    target: int          # 0 physical (forwarded to the plant), 1 FCS only


@dataclass(frozen=True)
class ParamEvent:
    """PARAM_SET before arming."""

    t_s: float
    name: str
    value: float


AcmEvent = Union[PositionEvent, VelocityEvent, PitchEvent, ModeEvent, FailureEvent, ParamEvent]


@dataclass(frozen=True)
class InitialState:
    """The plant's initial state (body velocities, pitch rate, pitch, position), SI."""

    u_m_per_s: float
    w_m_per_s: float
    q_rad_per_s: float
    theta_rad: float
    x_m: float
    h_m: float


@dataclass(frozen=True)
class FinalTarget:
    """A final-state target with its tolerance, SI. Channels: h, x, theta, vx, vz (inertial NED)."""

    channel: str
    value: float
    tolerance: float


@dataclass(frozen=True)
class Acm:
    """A validated ACM timeline."""

    name: str
    description: str
    path: Path
    vehicle_file: Path
    duration_s: float
    initial: InitialState | None
    events: tuple[AcmEvent, ...]
    final: tuple[FinalTarget, ...]


def plant_failures(acm: Acm) -> tuple[FailureEvent, ...]:
    """The ``fail`` / ``clear`` events the FCS forwards to the plant (target physical; not the FCS-only ones)."""
    return tuple(e for e in acm.events if isinstance(e, FailureEvent) and e.target == FAILURE_TARGETS["physical"])


GPS_NEEDS_SENSORS = ("needs the plant's sensors (without them the FCS flies on the plant's true state and refuses "
                     "a GPS failure)")
"""Why a GPS failure cannot fly without a sensor file: said by ``vtol-sim`` and a campaign before anything starts."""


def gps_without_sensors(acm: Acm) -> str | None:
    """Why ``acm`` cannot fly without the plant's sensors (its first GPS ``fail`` / ``clear`` event, named by its
    time), or None."""
    gps = next((e for e in acm.events if isinstance(e, FailureEvent) and e.unit == FAILURE_UNITS["gps"]), None)
    return None if gps is None else f"the GPS failure at t = {gps.t_s:g} s {GPS_NEEDS_SENSORS}"


def with_events(acm: Acm, extra: Sequence[AcmEvent]) -> Acm:
    """``acm`` with ``extra`` merged into its timeline in time order (at equal times the file's events first)."""
    return replace(acm, events=tuple(sorted(acm.events + tuple(extra), key=lambda event: event.t_s)))


# ---------------------------------------------------------------------------------------------- TOML helpers
def _keys(path: Path) -> FileKeys:
    return FileKeys(path, AcmError)


def _typed(path: Path, full_key: str, table: dict, key: str, kind: type) -> object:
    keys = _keys(path)
    value = keys.present(table, full_key, key)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise AcmError(path, full_key, f"must be a number (got {value!r})")
        number = toml_float(value)
        if not math.isfinite(number):
            raise AcmError(path, full_key, f"must be finite (got {value!r})")
        return number
    if kind is int:
        return keys.integer(full_key, value)
    if not isinstance(value, kind):
        raise AcmError(path, full_key, f"must be a {kind.__name__} (got {value!r})")
    return value


def _number(
    path: Path, full_key: str, table: dict, key: str, *, low: float, high: float, low_open: bool = False
) -> float:
    value = _typed(path, full_key, table, key, float)
    return _keys(path).in_range(full_key, value, low, high, low_open=low_open)


def _choice(path: Path, full_key: str, table: dict, key: str, choices: dict[str, int]) -> int:
    value = _typed(path, full_key, table, key, str)
    if value not in choices:
        raise AcmError(path, full_key, f"must be one of {', '.join(choices)} (got {value!r})")
    return choices[value]
