"""plumbing.fcs_settings: fcs.toml's one reader (the FCS's and the ground's). The real files load in SI units, and
every class of bad fcs.toml is refused naming file, key and reason (file-level errors: tests/test_vehicle.py)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plumbing.fcs_settings import FcsConfig, load_fcs_settings
from tests.paths import FCS_TOML as FCS
from tests.toml_files import expect_config_error, mutated, read_toml, write_toml


def test_the_fcs_reads_its_settings_with_the_shared_reader() -> None:
    from fcs.config import load_fcs

    assert isinstance(load_fcs(FCS), FcsConfig)
    assert repr(load_fcs(FCS)) == repr(load_fcs_settings(FCS))  # every table, gains and weights alike


def test_paper_profile_differs_from_the_default_in_the_four_allocator_choices_only() -> None:
    """configs/fcs_paper.toml is the paper as written (issue 12): everything else equal to configs/fcs.toml."""
    default, paper = load_fcs_settings(FCS), load_fcs_settings(FCS.parent / "fcs_paper.toml")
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
    config = load_fcs_settings(FCS)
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
    again = load_fcs_settings(write_toml(tmp_path, read_toml(FCS), "f.toml"))
    assert repr(again) == repr(load_fcs_settings(FCS))


@pytest.mark.parametrize(
    ("edit", "key", "fragment"),
    [
        (lambda d: d["allocation"].__setitem__("method", "ca4"), "allocation.method", "must be one of pinv, ca1, ca2, ca3"),
        (lambda d: d["allocation"].__setitem__("fallback", "my_plugin"), "allocation.fallback", "must be one of pinv, ca1"),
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
        (lambda d: d["timing"].__setitem__("control_period_s", 0.02), "timing.control_period_s",
         "must be 0.01 (the stack's 100 Hz: the plant steps and stamps its states by it; got 0.02)"),
        (lambda d: d["timing"].__setitem__("control_period_s", 0.005), "timing.control_period_s", "got 0.005"),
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
        (lambda d: d["pilot_limits"].pop("altitude_max_m"), "pilot_limits.altitude_max_m", "missing"),
        (lambda d: d["pilot_limits"].__setitem__("pitch_limit_deg", 95.0), "pilot_limits.pitch_limit_deg", "<= 90"),
        (lambda d: d.pop("pilot_limits"), "pilot_limits", "missing"),
        (lambda d: d.__setitem__("plant", {"seed": 1}), "plant", "unknown key"),
        (lambda d: d["estimation"].__setitem__("gps_max_latency_s", 3.0), "estimation.gps_max_latency_s", "<= 2"),
        (lambda d: d["estimation"].__setitem__("estimator", "kalman"), "estimation.estimator", "must be one of"),
        (lambda d: d["estimation"].__setitem__("baro_noise_mm", 1.0), "estimation.baro_noise_mm", "unknown key"),
    ],
)
def test_fcs_errors(tmp_path: Path, edit: Any, key: str, fragment: str) -> None:
    path = write_toml(tmp_path, mutated(FCS, edit))
    expect_config_error(load_fcs_settings, path, key, fragment)


def test_a_misspelt_table_is_named_with_the_likely_one(tmp_path: Path) -> None:
    path = write_toml(tmp_path, mutated(FCS, lambda d: d.__setitem__("pilot_limit", d.pop("pilot_limits"))))
    expect_config_error(load_fcs_settings, path, "pilot_limit", "unknown key")


def test_no_estimation_table_flies_on_truth(tmp_path: Path) -> None:
    assert load_fcs_settings(write_toml(tmp_path, mutated(FCS, lambda d: d.pop("estimation")))).estimation is None


@pytest.mark.parametrize("method", ["pinv", "ca1", "ca2", "ca3"])
def test_every_method_name_is_accepted(tmp_path: Path, method: str) -> None:
    path = write_toml(tmp_path, mutated(FCS, lambda d: d["allocation"].__setitem__("method", method)))
    assert load_fcs_settings(path).allocation.method == method
