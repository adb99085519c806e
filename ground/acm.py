"""Aircraft control manoeuvres (ACM): the timeline model (events, initial state, final targets) and its codes.

The file reader is :mod:`ground.acm_file`; the wire messages of a timeline are :mod:`ground.acm_messages`.
This module also holds the ground station's own small reader of ``configs/vehicles/*.toml`` (the limits it
checks commands against) and the key checks both readers share; ground/ never imports fcs/ or sitl/.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence, Union

import numpy as np

from ground.filekeys import FileKeyError, FileKeys
from ground.mav import mavlink2

REPO_ROOT = Path(__file__).resolve().parent.parent
#: Where an ACM given by its name is found (``vtol-sim run acm1``, ``vtol-gcs acm run acm1``; :func:`resolve_acm`).
ACM_DIR = REPO_ROOT / "configs" / "acm"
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
@dataclass(frozen=True)
class VehicleLimits:
    """What the ground station needs of a vehicle file (SI, ordered as u = [T_1..T_n, Gamma_1..Gamma_n])."""

    name: str
    path: Path
    thruster_names: tuple[str, ...]
    position_x_m: np.ndarray   # (n,)
    u_min: np.ndarray          # (2n,)
    u_max: np.ndarray          # (2n,)
    rate_limit: np.ndarray     # (2n,) N/s and rad/s

    @property
    def n_thrusters(self) -> int:
        """Number of thrusters n."""
        return len(self.thruster_names)

    @property
    def actuator_names(self) -> tuple[str, ...]:
        """Names of the 2n actuators: "T_<thruster>" then "Gamma_<thruster>"."""
        return tuple(f"T_{n}" for n in self.thruster_names) + tuple(f"Gamma_{n}" for n in self.thruster_names)


_VEHICLE_KEYS = {"name": str, "mass_kg": float, "gravity_m_per_s2": float, "inertia_yy_kg_m2": float}
_THRUSTER_KEYS = {
    "name": str,
    "position_x_m": float,
    "thrust_min_n": float,
    "thrust_max_n": float,
    "thrust_rate_limit_n_per_s": float,
    "tilt_min_deg": float,
    "tilt_max_deg": float,
    "tilt_rate_limit_deg_per_s": float,
    "thrust_omega_n_rad_per_s": float,
    "thrust_zeta": float,
    "tilt_omega_n_rad_per_s": float,
    "tilt_zeta": float,
}


def load_vehicle_limits(path: str | Path) -> VehicleLimits:
    """Read a vehicle file (docs/architecture.md §2) for its actuator limits.

    Raises
    ------
    AcmError
        Missing file, invalid TOML, unknown/missing/wrong-typed keys, min >= max, non-positive rate limits.
    """
    path = Path(path)
    keys = _keys(path)
    doc, vehicle = keys.document({"vehicle", "thruster"}, "vehicle", set(_VEHICLE_KEYS))
    for key, kind in _VEHICLE_KEYS.items():
        _typed(path, f"vehicle.{key}", vehicle, key, kind)
    if "thruster" not in doc or not isinstance(doc["thruster"], list) or not doc["thruster"]:
        raise AcmError(path, "thruster", "missing [[thruster]] tables")
    names: list[str] = []
    x_m: list[float] = []
    t_min: list[float] = []
    t_max: list[float] = []
    t_rate: list[float] = []
    g_min: list[float] = []
    g_max: list[float] = []
    g_rate: list[float] = []
    for i, thruster in enumerate(doc["thruster"]):
        where = f"thruster[{i}]"
        keys.checked_table(thruster, where, set(_THRUSTER_KEYS))
        values = {key: _typed(path, f"{where}.{key}", thruster, key, kind) for key, kind in _THRUSTER_KEYS.items()}
        if not values["thrust_min_n"] < values["thrust_max_n"]:
            raise AcmError(path, f"{where}.thrust_min_n", f"must be < thrust_max_n (got {values['thrust_min_n']})")
        if not values["tilt_min_deg"] < values["tilt_max_deg"]:
            raise AcmError(path, f"{where}.tilt_min_deg", f"must be < tilt_max_deg (got {values['tilt_min_deg']})")
        for key in ("thrust_rate_limit_n_per_s", "tilt_rate_limit_deg_per_s"):
            if not values[key] > 0.0:
                raise AcmError(path, f"{where}.{key}", f"must be > 0 (got {values[key]})")
        names.append(values["name"])
        x_m.append(values["position_x_m"])
        t_min.append(values["thrust_min_n"])
        t_max.append(values["thrust_max_n"])
        t_rate.append(values["thrust_rate_limit_n_per_s"])
        g_min.append(math.radians(values["tilt_min_deg"]))
        g_max.append(math.radians(values["tilt_max_deg"]))
        g_rate.append(math.radians(values["tilt_rate_limit_deg_per_s"]))
    return VehicleLimits(
        name=vehicle["name"],
        path=path,
        thruster_names=tuple(names),
        position_x_m=_frozen(x_m),
        u_min=_frozen(t_min + g_min),
        u_max=_frozen(t_max + g_max),
        rate_limit=_frozen(t_rate + g_rate),
    )


def _frozen(values: list[float]) -> np.ndarray:
    array = np.array(values, dtype=float)
    array.flags.writeable = False
    return array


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
        if not math.isfinite(value):
            raise AcmError(path, full_key, f"must be finite (got {value!r})")
        return float(value)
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
