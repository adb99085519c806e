"""plumbing/pilot_limits.py: fcs.toml's [pilot_limits] read as the FCS reads them, and the LIM_* parameters."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from plumbing.pilot_limits import LIMIT_NAMES, LIMIT_PARAMS, PILOT_LIMIT_KEYS, limit_params, load_pilot_limits
from plumbing.tables import ConfigError
from tests.paths import FCS_TOML as FCS
from tests.toml_files import mutated, write_toml


def test_the_fcs_and_the_ground_read_the_same_limits_and_publish_them_in_degrees() -> None:
    from fcs.config import load_fcs

    limits = load_pilot_limits(FCS)
    assert limits == load_fcs(FCS).pilot_limits
    values = limit_params(limits)
    assert tuple(values) == LIMIT_NAMES == tuple(p.name for p in LIMIT_PARAMS)
    # configs/fcs.toml: altitude -1000..3000 m, pitch 10 deg, airspeed -5..80 m/s, flight path -2..4 deg
    assert values == pytest.approx({"LIM_ALT_MIN_M": -1000.0, "LIM_ALT_MAX_M": 3000.0, "LIM_PITCH_DEG": 10.0,
                                    "LIM_V_MIN": -5.0, "LIM_V_MAX": 80.0, "LIM_FPA_MIN_DEG": -2.0,
                                    "LIM_FPA_MAX_DEG": 4.0}, rel=1e-15, abs=1e-12)
    assert limits.pitch_limit_rad == pytest.approx(math.radians(10.0), rel=1e-15)
    for param, value in zip(LIMIT_PARAMS, values.values()):
        assert param.min_value <= value <= param.max_value, param.name


def test_the_fcs_publishes_every_limit_under_its_one_name() -> None:
    from fcs.params import PARAM_SPECS

    published = [spec for spec in PARAM_SPECS if spec.name.startswith("LIM_")]
    assert [(s.name, s.min_value, s.max_value, s.read_only) for s in published] == [
        (p.name, p.min_value, p.max_value, True) for p in LIMIT_PARAMS]


@pytest.mark.parametrize(
    ("edit", "key", "fragment"),
    [
        (lambda d: d.pop("pilot_limits"), "pilot_limits", "missing"),
        (lambda d: d.__setitem__("pilot_limit", d.pop("pilot_limits")), "pilot_limit", "did you mean 'pilot_limits'"),
        (lambda d: d["pilot_limits"].__setitem__("pitch_limit_rad", 0.1), "pilot_limits.pitch_limit_rad",
         "unknown key"),
        (lambda d: d["pilot_limits"].pop("altitude_max_m"), "pilot_limits.altitude_max_m", "missing"),
        (lambda d: d["pilot_limits"].__setitem__("pitch_limit_deg", 95.0), "pilot_limits.pitch_limit_deg", "<= 90"),
        (lambda d: d["pilot_limits"].__setitem__("airspeed_min_m_per_s", 90.0), "pilot_limits.airspeed_min_m_per_s",
         "must be < airspeed_max_m_per_s"),
    ],
)
def test_bad_pilot_limits_are_named(tmp_path: Path, edit, key: str, fragment: str) -> None:
    path = write_toml(tmp_path, mutated(FCS, edit), "fcs.toml")
    with pytest.raises(ConfigError) as info:
        load_pilot_limits(path)
    assert (info.value.path, info.value.key) == (str(path), key) and fragment in info.value.reason, str(info.value)


def test_the_other_tables_are_the_fcss_to_judge(tmp_path: Path) -> None:
    path = write_toml(tmp_path, mutated(FCS, lambda d: d["ndi"].__setitem__("k_uu_per_s", 1.0)), "fcs.toml")
    assert load_pilot_limits(path) == load_pilot_limits(FCS)
    assert len(PILOT_LIMIT_KEYS) == len(set(PILOT_LIMIT_KEYS)) == 13
