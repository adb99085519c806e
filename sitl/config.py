"""The plant's truth parameters: the vehicle file's values (read by :mod:`plumbing.vehicle`, the one reader) and
the plant-only truth override file applied on top.

The physics built from them is written independently of the FCS's onboard model on purpose (architecture.md §0): a cross
test checks that the two agree when their parameters agree. Reading the same vehicle file is not a model.

The truth override file (``configs/plant/*.toml``, plant only) is read by :mod:`plumbing.plant_files`, which
also gives its format.

A bad vehicle file raises :class:`~plumbing.tables.ConfigError`, a bad override file
:class:`~plumbing.plant_files.PlantConfigError`;
both name the file, the key and the reason; nothing is returned half-built.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from plumbing.arrays import readonly
from plumbing.plant_files import TruthOverride, check_truth_override, load_truth_override
from plumbing.vehicle import VehicleFile, load_vehicle_file

__all__ = [
    "PlantVehicle",
    "load_vehicle",
    "apply_truth_override",
]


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


# ------------------------------------------------------------------------------------------ vehicle file


def _from_file(read: VehicleFile) -> PlantVehicle:
    """The plant's truth parameters as the vehicle file gives them (every thrust scale 1)."""
    values = {field.name: getattr(read, field.name) for field in fields(VehicleFile)}
    return PlantVehicle(**values, thrust_scale=readonly(np.ones(read.n_thrusters)))


def apply_truth_override(vehicle: PlantVehicle, override: TruthOverride) -> PlantVehicle:
    """Return a copy of ``vehicle`` with the override's truth values applied (shapes checked).

    Raises
    ------
    PlantConfigError
        The override names another vehicle, or a per-thruster list does not have n values.
    """
    check_truth_override(override, vehicle)
    return replace(
        vehicle,
        mass_kg=vehicle.mass_kg if override.mass_kg is None else override.mass_kg,
        inertia_yy_kg_m2=(vehicle.inertia_yy_kg_m2 if override.inertia_yy_kg_m2 is None
                          else override.inertia_yy_kg_m2),
        position_x_m=vehicle.position_x_m if override.position_x_m is None else override.position_x_m,
        thrust_scale=vehicle.thrust_scale if override.thrust_scale is None else override.thrust_scale,
        truth_path=override.path,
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
