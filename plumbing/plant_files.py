"""The plant-only files, read: the truth override (model mismatch) and the sensor models' file.

Read here, in the shared package, so that the plant and the ground station read them with one reader: the plant
(:mod:`sitl.config`, :mod:`sitl.sensors`) flies with what it returns, and ``vtol-sim`` checks a ``--truth`` or
``--sensors`` file before it starts a process (docs/decisions/build.md BLD-17). The FCS never reads either file.

Truth override file (``configs/plant/*.toml``, plant only; the FCS never reads it), every key optional::

    [truth]
    vehicle = "paper"                 # if given, must equal the vehicle's name
    mass_kg = 1.0                     # > 0
    inertia_yy_kg_m2 = 2.0            # > 0
    position_x_m = [1.1, -1.1]        # one finite value per thruster (the true signed moment arms)
    thrust_scale = [1.0, 0.95]        # one value per thruster in (0, 2]: true thrust = scale * actuator thrust

Sensor file (``configs/plant/sensors_*.toml``, plant only), every key required (defaults live in the file, not in
the code)::

    [sensors]        seed                                   integer >= 0 (``vtol-sitl --seed`` overrides it)
    [accelerometer]  noise_m_per_s2                         1-sigma white noise per 10 ms sample, each axis
                     initial_bias_max_m_per_s2              initial bias drawn uniformly in +-this, each axis
                     bias_random_walk_m_per_s2_per_sqrt_s   bias random walk density
    [gyro]           noise_deg_per_s, initial_bias_max_deg_per_s, bias_random_walk_deg_per_s_per_sqrt_s
    [barometer]      noise_m                                1-sigma white noise on the pressure altitude
                     lag_s                                  first-order lag time constant (0 = none)
    [gps]            rate_hz                                fix rate; must divide 100 Hz
                     latency_steps                          10 ms steps between a fix's validity and its sending
                     position_noise_horizontal_m, position_noise_vertical_m, velocity_noise_m_per_s

A bad file raises :class:`PlantConfigError` naming the file, the key and the reason; nothing is returned
half-built. A truth override's shapes and vehicle name are checked against a vehicle by :func:`check_truth_override`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plumbing.arrays import readonly
from plumbing.control_period import STEPS_PER_S
from plumbing.tables import ConfigError, read_toml, toml_float
from plumbing.vehicle import VehicleFile

__all__ = [
    "PlantConfigError",
    "TruthOverride",
    "load_truth_override",
    "check_truth_override",
    "truth_override_keys",
    "THRUST_SCALE_MAX",
    "AccelerometerConfig",
    "GyroConfig",
    "BarometerConfig",
    "GpsConfig",
    "SensorConfig",
    "load_sensors",
    "sensor_file_keys",
]

#: Largest accepted truth thrust scale (a fan twice as strong as modelled is already absurd).
THRUST_SCALE_MAX = 2.0
_TRUTH_KEYS = ("vehicle", "mass_kg", "inertia_yy_kg_m2", "position_x_m", "thrust_scale")


def truth_override_keys() -> dict[str, tuple[str, ...]]:
    """Every key a truth override file may hold, per table; docs/formats.md is checked against it."""
    return {"truth": _TRUTH_KEYS}


class PlantConfigError(ConfigError):
    """A plant-only file (truth override, sensor config) is unreadable or invalid: file, key and reason as
    :class:`~plumbing.tables.ConfigError` words them; the key is dotted (``truth.thrust_scale[0]``), or empty
    when the file as a whole is at fault (unreadable, not TOML)."""


@dataclass(frozen=True, eq=False)
class TruthOverride:
    """A parsed ``[truth]`` table; None means "keep the vehicle file's value"."""

    path: str
    vehicle: str | None = None
    mass_kg: float | None = None
    inertia_yy_kg_m2: float | None = None
    position_x_m: np.ndarray | None = None
    thrust_scale: np.ndarray | None = None


# ----------------------------------------------------------------------------------------------- helpers


def _read_toml(path: Path) -> dict[str, object]:
    return read_toml(path, PlantConfigError)


def _check_keys(path: Path, where: str, table: dict[str, object], allowed: tuple[str, ...],
                required: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            raise PlantConfigError(path, f"{where}{key}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
    for key in required:
        if key not in table:
            raise PlantConfigError(path, f"{where}{key}", "missing")


def _number(path: Path, key: str, value: object) -> float:
    # bool is an int subclass in Python: a bool is never a number here.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PlantConfigError(path, key, f"must be a number (got {type(value).__name__} {value!r})")
    number = toml_float(value)
    if not math.isfinite(number):
        raise PlantConfigError(path, key, f"must be finite (got {value!r})")
    return number


def _positive(path: Path, key: str, value: object) -> float:
    number = _number(path, key, value)
    if number <= 0.0:
        raise PlantConfigError(path, key, f"must be > 0 (got {number})")
    return number


def _name(path: Path, key: str, value: object) -> str:
    if not isinstance(value, str):
        raise PlantConfigError(path, key, f"must be a string (got {type(value).__name__} {value!r})")
    if not value.strip():
        raise PlantConfigError(path, key, "must not be empty")
    return value


def _table(path: Path, key: str, value: object) -> dict[str, object]:
    if not isinstance(value, dict):
        raise PlantConfigError(path, key, f"must be a table (got {type(value).__name__})")
    return value


def _number_list(path: Path, key: str, value: object) -> np.ndarray:
    if not isinstance(value, list):
        raise PlantConfigError(path, key, f"must be an array of numbers (got {type(value).__name__} {value!r})")
    if not value:
        raise PlantConfigError(path, key, "must not be empty")
    return readonly([_number(path, f"{key}[{index}]", item) for index, item in enumerate(value)], float)


def load_truth_override(path: str | Path) -> TruthOverride:
    """Parse a plant-only truth override file (format in the module docstring).

    Shapes and the vehicle's name are checked against a vehicle by :func:`check_truth_override`.

    Raises
    ------
    PlantConfigError
        Unreadable file, missing ``[truth]`` table, unknown, wrong-typed or out-of-range key.
    """
    file_path = Path(path)
    document = _read_toml(file_path)
    _check_keys(file_path, "", document, ("truth",), ("truth",))
    truth = _table(file_path, "truth", document["truth"])
    _check_keys(file_path, "truth.", truth, _TRUTH_KEYS, ())
    vehicle = _name(file_path, "truth.vehicle", truth["vehicle"]) if "vehicle" in truth else None
    mass = _positive(file_path, "truth.mass_kg", truth["mass_kg"]) if "mass_kg" in truth else None
    inertia = (_positive(file_path, "truth.inertia_yy_kg_m2", truth["inertia_yy_kg_m2"])
               if "inertia_yy_kg_m2" in truth else None)
    position = (_number_list(file_path, "truth.position_x_m", truth["position_x_m"])
                if "position_x_m" in truth else None)
    scale = None
    if "thrust_scale" in truth:
        scale = _number_list(file_path, "truth.thrust_scale", truth["thrust_scale"])
        for index, value in enumerate(scale):
            if not 0.0 < value <= THRUST_SCALE_MAX:
                raise PlantConfigError(file_path, f"truth.thrust_scale[{index}]",
                                       f"must be in (0, {THRUST_SCALE_MAX:g}] (got {value})")
    return TruthOverride(path=str(file_path), vehicle=vehicle, mass_kg=mass, inertia_yy_kg_m2=inertia,
                         position_x_m=position, thrust_scale=scale)


def check_truth_override(override: TruthOverride, vehicle: VehicleFile) -> None:
    """Raise :class:`PlantConfigError` when ``override`` names another vehicle than ``vehicle`` or a per-thruster
    list does not have one value per thruster of it."""
    path = override.path
    if override.vehicle is not None and override.vehicle != vehicle.name:
        raise PlantConfigError(path, "truth.vehicle",
                               f"is {override.vehicle!r} but the vehicle file {vehicle.path} "
                               f"defines {vehicle.name!r}")
    n = vehicle.n_thrusters
    for key, values in (("position_x_m", override.position_x_m), ("thrust_scale", override.thrust_scale)):
        if values is not None and values.shape != (n,):
            raise PlantConfigError(path, f"truth.{key}",
                                   f"has {values.size} values but vehicle {vehicle.name!r} has {n} thrusters")


# ------------------------------------------------------------------------------------------ sensor file


@dataclass(frozen=True)
class AccelerometerConfig:
    noise_m_per_s2: float
    initial_bias_max_m_per_s2: float
    bias_random_walk_m_per_s2_per_sqrt_s: float


@dataclass(frozen=True)
class GyroConfig:
    noise_rad_per_s: float
    initial_bias_max_rad_per_s: float
    bias_random_walk_rad_per_s_per_sqrt_s: float


@dataclass(frozen=True)
class BarometerConfig:
    noise_m: float
    lag_s: float


@dataclass(frozen=True)
class GpsConfig:
    rate_hz: float
    latency_steps: int
    position_noise_horizontal_m: float
    position_noise_vertical_m: float
    velocity_noise_m_per_s: float

    @property
    def period_steps(self) -> int:
        """Steps between fixes."""
        return round(STEPS_PER_S / self.rate_hz)


@dataclass(frozen=True)
class SensorConfig:
    """A parsed sensor file (SI units: degrees converted here)."""

    path: str
    seed: int
    accelerometer: AccelerometerConfig
    gyro: GyroConfig
    barometer: BarometerConfig
    gps: GpsConfig

    def with_seed(self, seed: int) -> SensorConfig:
        """The same sensors with another seed."""
        return SensorConfig(self.path, int(seed), self.accelerometer, self.gyro, self.barometer, self.gps)


_TABLES = {
    "sensors": ("seed",),
    "accelerometer": ("noise_m_per_s2", "initial_bias_max_m_per_s2", "bias_random_walk_m_per_s2_per_sqrt_s"),
    "gyro": ("noise_deg_per_s", "initial_bias_max_deg_per_s", "bias_random_walk_deg_per_s_per_sqrt_s"),
    "barometer": ("noise_m", "lag_s"),
    "gps": ("rate_hz", "latency_steps", "position_noise_horizontal_m", "position_noise_vertical_m",
            "velocity_noise_m_per_s"),
}


def sensor_file_keys() -> dict[str, tuple[str, ...]]:
    """Every key a sensor file holds (all required), per table; docs/formats.md is checked against it."""
    return dict(_TABLES)


def _nonnegative(path: Path, key: str, value: object) -> float:
    number = _number(path, key, value)
    if number < 0.0:
        raise PlantConfigError(path, key, f"must be >= 0 (got {number})")
    return number


def _integer(path: Path, key: str, value: object, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PlantConfigError(path, key, f"must be an integer (got {type(value).__name__} {value!r})")
    if not low <= value <= high:
        raise PlantConfigError(path, key, f"must be in {low}..{high} (got {value})")
    return int(value)


def load_sensors(path: str | Path) -> SensorConfig:
    """Read a sensor file (format in the module docstring).

    Raises
    ------
    PlantConfigError
        Unreadable file, a missing or unknown table or key, a wrong type, or an out-of-range value.
    """
    file_path = Path(path)
    document = _read_toml(file_path)
    _check_keys(file_path, "", document, tuple(_TABLES), tuple(_TABLES))
    tables = {}
    for name, keys in _TABLES.items():
        table = _table(file_path, name, document[name])
        _check_keys(file_path, f"{name}.", table, keys, keys)
        tables[name] = table
    seed = _integer(file_path, "sensors.seed", tables["sensors"]["seed"], 0, 2**63 - 1)

    def nonneg(table: str, key: str) -> float:
        return _nonnegative(file_path, f"{table}.{key}", tables[table][key])

    accel = AccelerometerConfig(nonneg("accelerometer", "noise_m_per_s2"),
                                nonneg("accelerometer", "initial_bias_max_m_per_s2"),
                                nonneg("accelerometer", "bias_random_walk_m_per_s2_per_sqrt_s"))
    gyro = GyroConfig(math.radians(nonneg("gyro", "noise_deg_per_s")),
                      math.radians(nonneg("gyro", "initial_bias_max_deg_per_s")),
                      math.radians(nonneg("gyro", "bias_random_walk_deg_per_s_per_sqrt_s")))
    baro = BarometerConfig(nonneg("barometer", "noise_m"), nonneg("barometer", "lag_s"))
    rate = _number(file_path, "gps.rate_hz", tables["gps"]["rate_hz"])
    if not (rate > 0.0 and abs(STEPS_PER_S / rate - round(STEPS_PER_S / rate)) < 1e-9):
        raise PlantConfigError(file_path, "gps.rate_hz", f"must divide {STEPS_PER_S} Hz (got {rate:g})")
    gps = GpsConfig(rate, _integer(file_path, "gps.latency_steps", tables["gps"]["latency_steps"], 0, 1000),
                    nonneg("gps", "position_noise_horizontal_m"), nonneg("gps", "position_noise_vertical_m"),
                    nonneg("gps", "velocity_noise_m_per_s"))
    return SensorConfig(str(file_path), seed, accel, gyro, baro, gps)
