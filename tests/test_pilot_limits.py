"""plumbing/pilot_limits.py: fcs.toml's [pilot_limits] as the LIM_* parameters (the bad tables:
tests/test_fcs_settings.py)."""

from __future__ import annotations

import math

import pytest

from plumbing.fcs_settings import load_fcs_settings
from plumbing.pilot_limits import LIMIT_NAMES, LIMIT_PARAMS, PILOT_LIMIT_KEYS, limit_params
from tests.paths import FCS_TOML as FCS


def test_the_fcs_and_the_ground_read_the_same_limits_and_publish_them_in_degrees() -> None:
    from fcs.config import load_fcs

    limits = load_fcs_settings(FCS).pilot_limits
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


def test_the_keys_are_thirteen_and_distinct() -> None:
    assert len(PILOT_LIMIT_KEYS) == len(set(PILOT_LIMIT_KEYS)) == 13
