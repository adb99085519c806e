"""sitl.config: both vehicles' truth is the vehicle file read; the truth override applies; bad override files give named errors
(the vehicle file's errors: tests/test_vehicle.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plumbing.vehicle import VehicleFile
from plumbing.plant_files import PlantConfigError, load_truth_override
from sitl.config import apply_truth_override, load_vehicle
from tests.paths import CONFIGS
from tests.paths import PAPER_TOML as PAPER
from tests.paths import SIX_FAN_TOML as SIX_FAN
from tests.toml_files import write_toml

MISMATCH = CONFIGS / "plant" / "mismatch_example.toml"


# ------------------------------------------------------------------------------------------ good files


def test_without_override_the_truth_is_the_vehicle_file_read() -> None:
    """The values themselves: tests/test_vehicle.py (the FCS, the plant and the ground take the file's values)."""
    for path, n in ((PAPER, 2), (SIX_FAN, 6)):
        vehicle = load_vehicle(path)
        assert isinstance(vehicle, VehicleFile) and vehicle.source_path == str(path) and vehicle.truth_path is None
        np.testing.assert_array_equal(vehicle.thrust_scale, np.ones(n))
        with pytest.raises(ValueError):
            vehicle.thrust_scale[0] = 2.0


def test_mismatch_example_applies_on_top() -> None:
    nominal = load_vehicle(PAPER)
    truth = load_vehicle(PAPER, MISMATCH)
    np.testing.assert_allclose(truth.position_x_m, 1.1 * nominal.position_x_m, rtol=1e-15)
    np.testing.assert_array_equal(truth.thrust_scale, [1.0, 0.95])
    assert truth.mass_kg == nominal.mass_kg and truth.inertia_yy_kg_m2 == nominal.inertia_yy_kg_m2
    np.testing.assert_array_equal(truth.u_max, nominal.u_max)
    assert truth.truth_path == str(MISMATCH)


def test_override_mass_and_inertia(tmp_path: Path) -> None:
    path = write_toml(tmp_path, {"truth": {"mass_kg": 1.2, "inertia_yy_kg_m2": 2}}, "truth.toml")
    truth = load_vehicle(PAPER, path)
    assert truth.mass_kg == 1.2 and truth.inertia_yy_kg_m2 == 2.0
    np.testing.assert_array_equal(truth.position_x_m, [1.0, -1.0])


def test_empty_override_changes_nothing(tmp_path: Path) -> None:
    path = write_toml(tmp_path, {"truth": {}}, "truth.toml")
    truth = load_vehicle(SIX_FAN, path)
    nominal = load_vehicle(SIX_FAN)
    np.testing.assert_array_equal(truth.position_x_m, nominal.position_x_m)
    np.testing.assert_array_equal(truth.thrust_scale, np.ones(6))


# ----------------------------------------------------------------------------------- bad truth overrides


BAD_TRUTHS = [
    ("too many arms", {"truth": {"position_x_m": [1.0, -1.0, 0.5]}}, "truth.position_x_m", "3 values"),
    ("too few scales", {"truth": {"thrust_scale": [1.0]}}, "truth.thrust_scale", "1 values"),
    ("unknown key", {"truth": {"noise_std": 0.1}}, "truth.noise_std", "unknown key"),
    ("scale zero", {"truth": {"thrust_scale": [0.0, 1.0]}}, "truth.thrust_scale[0]", "must be in (0, 2]"),
    ("scale too big", {"truth": {"thrust_scale": [1.0, 2.5]}}, "truth.thrust_scale[1]", "must be in (0, 2]"),
    ("string in list", {"truth": {"position_x_m": [1.0, "a"]}}, "truth.position_x_m[1]", "must be a number"),
    ("scalar for list", {"truth": {"position_x_m": 1.0}}, "truth.position_x_m", "must be an array"),
    ("empty list", {"truth": {"thrust_scale": []}}, "truth.thrust_scale", "must not be empty"),
    ("negative mass", {"truth": {"mass_kg": -1.0}}, "truth.mass_kg", "must be > 0"),
    ("bool inertia", {"truth": {"inertia_yy_kg_m2": False}}, "truth.inertia_yy_kg_m2", "must be a number"),
    ("other vehicle", {"truth": {"vehicle": "six_fan"}}, "truth.vehicle", "defines 'paper'"),
    ("no truth table", {"other": {"mass_kg": 1.0}}, "other", "unknown key"),
    ("truth not a table", {"truth": 3}, "truth", "must be a table"),
]


@pytest.mark.parametrize(("document", "key", "reason"), [case[1:] for case in BAD_TRUTHS],
                         ids=[case[0] for case in BAD_TRUTHS])
def test_bad_truth_override_is_named(tmp_path: Path, document: dict[str, object], key: str, reason: str) -> None:
    path = write_toml(tmp_path, document, "truth.toml")
    with pytest.raises(PlantConfigError) as caught:
        load_vehicle(PAPER, path)
    assert caught.value.path == str(path)
    assert caught.value.key == key
    assert reason in caught.value.reason


def test_missing_truth_table(tmp_path: Path) -> None:
    path = tmp_path / "truth.toml"
    path.write_text("# nothing\n")
    with pytest.raises(PlantConfigError) as caught:
        load_truth_override(path)
    assert (caught.value.key, caught.value.reason) == ("truth", "missing")


def test_override_shape_checked_against_the_vehicle() -> None:
    """The paper override has 2 values: valid for the paper vehicle, named error for six_fan."""
    override = load_truth_override(MISMATCH)
    apply_truth_override(load_vehicle(PAPER), override)
    six_fan = load_vehicle(SIX_FAN)
    with pytest.raises(PlantConfigError) as caught:
        apply_truth_override(six_fan, override)
    assert caught.value.path == str(MISMATCH)
    assert caught.value.key == "truth.vehicle"  # it names the paper vehicle
