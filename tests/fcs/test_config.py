"""fcs.config: both vehicles and fcs.toml load; every class of bad input is rejected naming file, key, reason."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w

from fcs.config import ConfigError, FcsConfig, VehicleConfig, load_fcs, load_vehicle
from tests.paths import FCS_TOML as FCS
from tests.paths import PAPER_TOML as PAPER
from tests.paths import SIX_FAN_TOML as SIX_FAN
from tests.toml_files import mutated, read_toml, write_toml


def _expect(loader: Any, path: Path, key: str, fragment: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loader(path)
    error = info.value
    assert error.path == str(path)
    assert error.key == key
    assert fragment in error.reason, error.reason
    assert str(error).startswith(f"{path}: {key}: " if key else f"{path}: ")
    return error


# ---------------------------------------------------------------- the real files


def test_paper_vehicle_loads_in_si_units() -> None:
    vehicle = load_vehicle(PAPER)
    assert isinstance(vehicle, VehicleConfig)
    assert vehicle.name == "paper"
    assert vehicle.n_thrusters == 2
    assert vehicle.thruster_names == ("canard", "wing")
    np.testing.assert_allclose(vehicle.position_x_m, [1.0, -1.0])
    np.testing.assert_allclose(vehicle.u_min, [0.0, 0.0, math.radians(-30.0), 0.0])
    np.testing.assert_allclose(vehicle.u_max, [5.7, 5.7, math.radians(100.0), math.radians(100.0)])
    np.testing.assert_allclose(vehicle.rate_limit, [4.0, 4.0, math.radians(30.0), math.radians(30.0)])
    np.testing.assert_allclose(vehicle.omega_n_rad_per_s, [25.0, 25.0, 20.0, 20.0])
    np.testing.assert_allclose(vehicle.zeta, [1.0] * 4)
    assert vehicle.mass_kg == 1.0 and vehicle.gravity_m_per_s2 == 9.81 and vehicle.inertia_yy_kg_m2 == 2.0
    np.testing.assert_allclose(vehicle.hover_trim(), [4.905, 4.905, math.pi / 2, math.pi / 2], atol=1e-12)


def test_six_fan_loads_and_hover_trim_is_1_635_n_per_fan() -> None:
    vehicle = load_vehicle(SIX_FAN)
    assert vehicle.n_thrusters == 6
    assert vehicle.u_min.shape == (12,) and vehicle.u_max.shape == (12,) and vehicle.rate_limit.shape == (12,)
    trim = vehicle.hover_trim()
    np.testing.assert_allclose(trim[:6], 1.635, atol=1e-12)
    np.testing.assert_allclose(trim[6:], math.pi / 2, atol=1e-15)
    # zero force and moment residual at hover
    assert abs(trim[:6].sum() - 9.81) < 1e-12
    assert abs(float(vehicle.position_x_m @ trim[:6])) < 1e-12


def test_vehicle_arrays_are_read_only_and_config_frozen() -> None:
    vehicle = load_vehicle(PAPER)
    with pytest.raises(ValueError):
        vehicle.u_max[0] = 10.0
    with pytest.raises(AttributeError):
        vehicle.mass_kg = 2.0  # type: ignore[misc]


def test_paper_profile_differs_from_the_default_in_the_four_allocator_choices_only() -> None:
    """configs/fcs_paper.toml is the paper as written (issue 12): everything else equal to configs/fcs.toml."""
    default, paper = load_fcs(FCS), load_fcs(FCS.parent / "fcs_paper.toml")
    a = paper.allocation
    assert (a.ca2_jacobian, a.incremental_line_search, a.ca3_weighting, a.complementary_filter) == (
        "finite_difference", False, "paper", "after_wls")
    changed = {"ca2_jacobian", "incremental_line_search", "ca3_weighting", "complementary_filter"}
    for name in dataclasses.asdict(default.allocation):
        if name not in changed:
            np.testing.assert_array_equal(getattr(a, name), getattr(default.allocation, name), err_msg=name)
    for field in dataclasses.fields(default):
        if field.name != "allocation":
            assert getattr(paper, field.name) == getattr(default, field.name), field.name


def test_fcs_toml_loads() -> None:
    config = load_fcs(FCS)
    assert isinstance(config, FcsConfig)
    assert config.control_period_s == 0.01
    a = config.allocation
    assert a.method == "ca2" and a.gamma == 1e6 and a.i_max == 10
    np.testing.assert_allclose(a.wv, [1.0, 2.0, 10.0])
    assert not a.wv.flags.writeable
    assert a.wu_thrust == 1.0 and a.wu_tilt == 1.0 and a.complementary_gain == 0.95
    assert a.ca2_jacobian == "analytic"
    assert a.incremental_line_search is True and a.ca3_weighting == "cartesian"
    assert a.complementary_filter == "before_wls"
    assert config.ndi.k_q_per_s == 1.5
    assert config.outer.k_x_i_per_s2 == 0.005
    assert config.pilot_limits.pitch_limit_rad == pytest.approx(math.radians(10.0))
    assert config.pilot_limits.pitch_rate_limit_rad_per_s == pytest.approx(math.radians(0.4))
    assert config.pilot_limits.flight_path_min_rad == pytest.approx(math.radians(-2.0))
    assert config.pilot_limits.altitude_max_m == 3000.0


def test_roundtrip_writer_reproduces_the_files(tmp_path: Path) -> None:
    # the mutation tests below rely on this writer: unmodified data must load to the same values
    vehicle = load_vehicle(write_toml(tmp_path, read_toml(SIX_FAN)))
    np.testing.assert_array_equal(vehicle.u_max, load_vehicle(SIX_FAN).u_max)
    assert load_fcs(write_toml(tmp_path, read_toml(FCS), "f.toml")).pilot_limits == load_fcs(FCS).pilot_limits


# ---------------------------------------------------------------- file-level errors


def test_missing_file(tmp_path: Path) -> None:
    _expect(load_vehicle, tmp_path / "nope.toml", "", "cannot read")


def test_invalid_toml(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[vehicle\nname = 1\n")
    _expect(load_vehicle, path, "", "invalid TOML")
    _expect(load_fcs, path, "", "invalid TOML")


# ---------------------------------------------------------------- vehicle errors


@pytest.mark.parametrize(
    ("edit", "key", "fragment"),
    [
        # unknown keys
        (lambda d: d["vehicle"].__setitem__("mass_lb", 2.0), "vehicle.mass_lb", "unknown key"),
        (lambda d: d["thruster"][1].__setitem__("tilt_max_rad", 1.0), "thruster[1].tilt_max_rad", "unknown key"),
        (lambda d: d.__setitem__("extra", {"a": 1}), "extra", "unknown key"),
        # missing keys
        (lambda d: d["vehicle"].pop("mass_kg"), "vehicle.mass_kg", "missing"),
        (lambda d: d["thruster"][0].pop("thrust_rate_limit_n_per_s"), "thruster[0].thrust_rate_limit_n_per_s", "missing"),
        (lambda d: d.pop("vehicle"), "vehicle", "missing"),
        (lambda d: d.pop("thruster"), "thruster", "missing"),
        # wrong types (bool is not a number; strings are not numbers)
        (lambda d: d["vehicle"].__setitem__("mass_kg", True), "vehicle.mass_kg", "must be a number"),
        (lambda d: d["thruster"][0].__setitem__("thrust_max_n", "5.7"), "thruster[0].thrust_max_n", "must be a number"),
        (lambda d: d["thruster"][1].__setitem__("name", 3), "thruster[1].name", "must be a string"),
        (lambda d: d.__setitem__("vehicle", 3), "vehicle", "must be a table"),
        # out of range
        (lambda d: d["vehicle"].__setitem__("mass_kg", 0.0), "vehicle.mass_kg", "must be > 0"),
        (lambda d: d["vehicle"].__setitem__("mass_kg", -1.0), "vehicle.mass_kg", "must be > 0"),
        (lambda d: d["vehicle"].__setitem__("inertia_yy_kg_m2", 0), "vehicle.inertia_yy_kg_m2", "must be > 0"),
        (lambda d: d["vehicle"].__setitem__("gravity_m_per_s2", float("nan")), "vehicle.gravity_m_per_s2", "finite"),
        (lambda d: d["thruster"][0].__setitem__("position_x_m", float("inf")), "thruster[0].position_x_m", "finite"),
        (lambda d: d["thruster"][1].__setitem__("tilt_min_deg", 120.0), "thruster[1].tilt_min_deg", "must be < tilt_max_deg"),
        (lambda d: d["thruster"][0].__setitem__("thrust_min_n", 5.7), "thruster[0].thrust_min_n", "must be < thrust_max_n"),
        (lambda d: d["thruster"][0].__setitem__("thrust_min_n", -1.0), "thruster[0].thrust_min_n", "must be >= 0"),
        (lambda d: d["thruster"][0].__setitem__("tilt_max_deg", 270.0), "thruster[0].tilt_max_deg", "must be <= 180"),
        (lambda d: d["thruster"][0].__setitem__("thrust_rate_limit_n_per_s", 0.0), "thruster[0].thrust_rate_limit_n_per_s", "> 0"),
        (lambda d: d["thruster"][1].__setitem__("tilt_rate_limit_deg_per_s", -30.0), "thruster[1].tilt_rate_limit_deg_per_s", "> 0"),
        (lambda d: d["thruster"][0].__setitem__("thrust_zeta", 0.0), "thruster[0].thrust_zeta", "> 0"),
        (lambda d: d["thruster"][1].__setitem__("tilt_omega_n_rad_per_s", 0.0), "thruster[1].tilt_omega_n_rad_per_s", "> 0"),
        # inconsistent shapes
        (lambda d: d.__setitem__("thruster", []), "thruster", "at least one thruster"),
        (lambda d: d["thruster"][1].__setitem__("name", "canard"), "thruster[1].name", "duplicate"),
        (lambda d: d["thruster"][1].__setitem__("name", "  "), "thruster[1].name", "empty"),
    ],
)
def test_vehicle_errors(tmp_path: Path, edit: Any, key: str, fragment: str) -> None:
    path = write_toml(tmp_path, mutated(PAPER, edit))
    _expect(load_vehicle, path, key, fragment)


def test_thruster_not_an_array_of_tables(tmp_path: Path) -> None:
    path = tmp_path / "v.toml"
    path.write_text("thruster = 3\n" + tomli_w.dumps({"vehicle": read_toml(PAPER)["vehicle"]}))
    _expect(load_vehicle, path, "thruster", "array of tables")


def test_error_message_format(tmp_path: Path) -> None:
    path = write_toml(tmp_path, mutated(PAPER, lambda d: d["thruster"][1].__setitem__("tilt_min_deg", 120.0)))
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    assert str(info.value) == f"{path}: thruster[1].tilt_min_deg: must be < tilt_max_deg (got 120.0 >= 100.0)"


def test_ints_are_accepted_for_floats(tmp_path: Path) -> None:
    data = mutated(PAPER, lambda d: d["vehicle"].__setitem__("mass_kg", 2))
    vehicle = load_vehicle(write_toml(tmp_path, data))
    assert vehicle.mass_kg == 2.0 and isinstance(vehicle.mass_kg, float)


def test_single_thruster_vehicle_loads(tmp_path: Path) -> None:
    data = mutated(PAPER, lambda d: d.__setitem__("thruster", d["thruster"][:1]))
    vehicle = load_vehicle(write_toml(tmp_path, data))
    assert vehicle.n_thrusters == 1 and vehicle.u_min.shape == (2,)


def test_hover_trim_outside_limits_raises(tmp_path: Path) -> None:
    data = mutated(PAPER, lambda d: d["vehicle"].__setitem__("mass_kg", 2.0))  # needs 9.81 N per fan > 5.7
    vehicle = load_vehicle(write_toml(tmp_path, data))
    with pytest.raises(ValueError, match="outside the position limits"):
        vehicle.hover_trim()


# ---------------------------------------------------------------- fcs.toml errors


@pytest.mark.parametrize(
    ("edit", "key", "fragment"),
    [
        (lambda d: d["allocation"].__setitem__("method", "ca4"), "allocation.method", "must be one of pinv, ca1, ca2, ca3"),
        (lambda d: d["allocation"].__setitem__("ca2_jacobian", "numeric"), "allocation.ca2_jacobian", "must be one of"),
        (lambda d: d["allocation"].__setitem__("gamma", 0.0), "allocation.gamma", "> 0"),
        (lambda d: d["allocation"].__setitem__("i_max", 0), "allocation.i_max", ">= 1"),
        (lambda d: d["allocation"].__setitem__("i_max", 10.0), "allocation.i_max", "must be an integer"),
        (lambda d: d["allocation"].__setitem__("i_max", True), "allocation.i_max", "must be an integer"),
        (lambda d: d["allocation"].__setitem__("wv_fx_fz_m", [1.0, 2.0]), "allocation.wv_fx_fz_m", "length 3"),
        (lambda d: d["allocation"].__setitem__("wv_fx_fz_m", [1.0, 0.0, 10.0]), "allocation.wv_fx_fz_m", "element 1"),
        (lambda d: d["allocation"].__setitem__("wv_fx_fz_m", [1.0, True, 10.0]), "allocation.wv_fx_fz_m", "element 1 must be a number"),
        (lambda d: d["allocation"].__setitem__("wv_fx_fz_m", 1.0), "allocation.wv_fx_fz_m", "array of 3"),
        (lambda d: d["allocation"].__setitem__("wu_tilt", -1.0), "allocation.wu_tilt", "> 0"),
        (lambda d: d["allocation"].__setitem__("wu_thrust", 0.0), "allocation.wu_thrust", "> 0"),
        (lambda d: d["allocation"].__setitem__("complementary_gain", 1.5), "allocation.complementary_gain", "<= 1"),
        (lambda d: d["allocation"].__setitem__("complementary_gain", -0.1), "allocation.complementary_gain", ">= 0"),
        (lambda d: d["allocation"].__setitem__("gama", 1.0), "allocation.gama", "unknown key"),
        (lambda d: d["allocation"].__setitem__("incremental_line_search", 1), "allocation.incremental_line_search", "true or false"),
        (lambda d: d["allocation"].pop("incremental_line_search"), "allocation.incremental_line_search", "missing"),
        (lambda d: d["allocation"].__setitem__("ca3_weighting", "polar"), "allocation.ca3_weighting", "must be one of cartesian, paper"),
        (lambda d: d["allocation"].__setitem__("complementary_filter", "after"), "allocation.complementary_filter",
         "must be one of before_wls, after_wls"),
        (lambda d: d["allocation"].pop("complementary_filter"), "allocation.complementary_filter", "missing"),
        (lambda d: d["allocation"].pop("gamma"), "allocation.gamma", "missing"),
        (lambda d: d["timing"].__setitem__("control_period_s", 0.0), "timing.control_period_s", "> 0"),
        (lambda d: d["timing"].__setitem__("control_period_s", False), "timing.control_period_s", "must be a number"),
        (lambda d: d.pop("ndi"), "ndi", "missing"),
        (lambda d: d["ndi"].__setitem__("k_q_per_s", 0.0), "ndi.k_q_per_s", "> 0"),
        (lambda d: d["outer"].__setitem__("k_h_i_per_s2", -0.2), "outer.k_h_i_per_s2", ">= 0"),
        (lambda d: d["outer"].__setitem__("k_theta_p_per_s", "1.5"), "outer.k_theta_p_per_s", "must be a number"),
        (lambda d: d["pilot_limits"].__setitem__("airspeed_min_m_per_s", 90.0), "pilot_limits.airspeed_min_m_per_s", "must be < airspeed_max_m_per_s"),
        (lambda d: d["pilot_limits"].__setitem__("flight_path_min_deg", 5.0), "pilot_limits.flight_path_min_deg", "must be < flight_path_max_deg"),
        (lambda d: d["pilot_limits"].__setitem__("altitude_max_m", -2000.0), "pilot_limits.altitude_min_m", "must be < altitude_max_m"),
        (lambda d: d["pilot_limits"].__setitem__("pitch_rate_limit_deg_per_s", 0.0), "pilot_limits.pitch_rate_limit_deg_per_s", "> 0"),
        (lambda d: d["pilot_limits"].__setitem__("climb_rate_max_m_per_s", -5.0), "pilot_limits.climb_rate_max_m_per_s", "> 0"),
        (lambda d: d["pilot_limits"].__setitem__("pitch_limit_deg", 0.0), "pilot_limits.pitch_limit_deg", "> 0"),
        (lambda d: d["pilot_limits"].__setitem__("pitch_limit_rad", 0.1), "pilot_limits.pitch_limit_rad", "unknown key"),
        (lambda d: d.__setitem__("plant", {"seed": 1}), "plant", "unknown key"),
    ],
)
def test_fcs_errors(tmp_path: Path, edit: Any, key: str, fragment: str) -> None:
    path = write_toml(tmp_path, mutated(FCS, edit))
    _expect(load_fcs, path, key, fragment)


@pytest.mark.parametrize("method", ["pinv", "ca1", "ca2", "ca3"])
def test_every_method_name_is_accepted(tmp_path: Path, method: str) -> None:
    path = write_toml(tmp_path, mutated(FCS, lambda d: d["allocation"].__setitem__("method", method)))
    assert load_fcs(path).allocation.method == method


def test_unknown_key_named_with_the_allowed_ones(tmp_path: Path) -> None:
    """A typo'd key is named as unknown, with the allowed keys (the plant and the ground station word it so too)."""
    text = Path("configs/vehicles/paper.toml").read_text().replace("thrust_max_n = 5.7", "thrust_max_nn = 5.7", 1)
    bad = tmp_path / "typo.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=r"thruster\[0\]\.thrust_max_nn: unknown key \(allowed: name, position_x_m, thrust_max_n, "):
        load_vehicle(bad)
