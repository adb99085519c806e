"""The plant's truth parameters: the vehicle file's values (read by :mod:`plumbing.vehicle`, the one reader) and
the plant-only truth override file applied on top.

The physics built from them is written independently of the FCS's onboard model on purpose (architecture.md §0): a cross
test checks that the two agree when their parameters agree. Reading the same vehicle file is not a model.

Truth override file (``configs/plant/*.toml``, plant only; the FCS never reads it), every key optional::

    [truth]
    vehicle = "paper"                 # if given, must equal the vehicle's name
    mass_kg = 1.0                     # > 0
    inertia_yy_kg_m2 = 2.0            # > 0
    position_x_m = [1.1, -1.1]        # one finite value per thruster (the true signed moment arms)
    thrust_scale = [1.0, 0.95]        # one value per thruster in (0, 2]: true thrust = scale * actuator thrust

A bad vehicle file raises :class:`~plumbing.tables.ConfigError`, a bad override file :class:`PlantConfigError`;
both name the file, the key and the reason; nothing is returned half-built.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from plumbing.tables import ConfigError
from plumbing.vehicle import VehicleFile, load_vehicle_file
from plumbing.arrays import readonly

__all__ = [
    "PlantConfigError",
    "PlantVehicle",
    "TruthOverride",
    "load_vehicle",
    "load_truth_override",
    "apply_truth_override",
    "THRUST_SCALE_MAX",
    "truth_override_keys",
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
class PlantVehicle(VehicleFile):
    """The plant's truth parameters: the vehicle file's values (:class:`~plumbing.vehicle.VehicleFile`: SI units,
    read-only arrays, actuators ordered as u = [T_1..T_n, Gamma_1..Gamma_n]) with a truth override applied on top.

    Attributes
    ----------
    mass_kg, inertia_yy_kg_m2, position_x_m
        Truth: the override may change them (the true signed moment arms of docs/architecture.md §0, eqs (6)-(8)).
    thrust_scale
        (n,) true thrust per unit actuator thrust (1 unless overridden): force = scale * actuator thrust.
    truth_path
        The override file applied on top, or None.
    """

    thrust_scale: np.ndarray
    truth_path: str | None = None

    @property
    def source_path(self) -> str:
        """The vehicle file."""
        return str(self.path)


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
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except OSError as error:
        raise PlantConfigError(path, "", f"cannot read: {error.strerror or error}") from error
    except tomllib.TOMLDecodeError as error:
        raise PlantConfigError(path, "", f"not valid TOML: {error}") from error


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
    number = float(value)
    if not math.isfinite(number):
        raise PlantConfigError(path, key, f"must be finite (got {number})")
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


# ------------------------------------------------------------------------------------------ vehicle file


def _from_file(read: VehicleFile) -> PlantVehicle:
    """The plant's truth parameters as the vehicle file gives them (every thrust scale 1)."""
    values = {field.name: getattr(read, field.name) for field in fields(VehicleFile)}
    return PlantVehicle(**values, thrust_scale=readonly(np.ones(read.n_thrusters)))


# --------------------------------------------------------------------------------------- truth override


def _number_list(path: Path, key: str, value: object) -> np.ndarray:
    if not isinstance(value, list):
        raise PlantConfigError(path, key, f"must be an array of numbers (got {type(value).__name__} {value!r})")
    if not value:
        raise PlantConfigError(path, key, "must not be empty")
    return readonly([_number(path, f"{key}[{index}]", item) for index, item in enumerate(value)], float)


def load_truth_override(path: str | Path) -> TruthOverride:
    """Parse a plant-only truth override file (format in the module docstring).

    Shapes are checked against a vehicle by :func:`apply_truth_override`.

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


def apply_truth_override(vehicle: PlantVehicle, override: TruthOverride) -> PlantVehicle:
    """Return a copy of ``vehicle`` with the override's truth values applied (shapes checked).

    Raises
    ------
    PlantConfigError
        The override names another vehicle, or a per-thruster list does not have n values.
    """
    path = override.path
    if override.vehicle is not None and override.vehicle != vehicle.name:
        raise PlantConfigError(path, "truth.vehicle",
                               f"is {override.vehicle!r} but the vehicle file {vehicle.source_path} "
                               f"defines {vehicle.name!r}")
    n = vehicle.n_thrusters
    for key, values in (("position_x_m", override.position_x_m), ("thrust_scale", override.thrust_scale)):
        if values is not None and values.shape != (n,):
            raise PlantConfigError(path, f"truth.{key}",
                                   f"has {values.size} values but vehicle {vehicle.name!r} has {n} thrusters")
    return replace(
        vehicle,
        mass_kg=vehicle.mass_kg if override.mass_kg is None else override.mass_kg,
        inertia_yy_kg_m2=(vehicle.inertia_yy_kg_m2 if override.inertia_yy_kg_m2 is None
                          else override.inertia_yy_kg_m2),
        position_x_m=vehicle.position_x_m if override.position_x_m is None else override.position_x_m,
        thrust_scale=vehicle.thrust_scale if override.thrust_scale is None else override.thrust_scale,
        truth_path=path,
    )


def load_vehicle(path: str | Path, truth_path: str | Path | None = None) -> PlantVehicle:
    """Read a vehicle file, and optionally a truth override applied on top.

    Parameters
    ----------
    path
        ``configs/vehicles/*.toml`` (docs/architecture.md §2).
    truth_path
        Optional ``configs/plant/*.toml`` truth override (module docstring).

    Returns
    -------
    PlantVehicle
        SI units, tilt angles in rad, read-only arrays.

    Raises
    ------
    ConfigError
        A bad vehicle file (:mod:`plumbing.vehicle`), naming the file, the key and the reason.
    PlantConfigError
        A bad override file, naming the file, the key and the reason.
    """
    vehicle = _from_file(load_vehicle_file(path))
    if truth_path is None:
        return vehicle
    return apply_truth_override(vehicle, load_truth_override(truth_path))
