"""Every reader of the stack's TOML files (vehicle, FCS settings, truth override, sensors, ACM, campaign) refuses a
file that is not UTF-8 text, a number written as an integer too large for any float, and an integer too long for
Python to convert, with its own error naming the file, the key (the file as a whole where it cannot be parsed) and
the reason: never a traceback."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Callable

import pytest

from ground.acm_file import load_acm
from ground.campaign.spec import load_campaign
from ground.filekeys import FileKeyError
from plumbing.fcs_settings import load_fcs_settings
from plumbing.plant_files import load_sensors, load_truth_override
from plumbing.tables import ConfigError, toml_float
from plumbing.vehicle import load_vehicle_file
from tests.paths import CONFIGS, PAPER_TOML

HUGE = "1" + "0" * 400  # a TOML integer beyond the largest float (1.8e308)
TOO_LONG = "1" * 5000  # beyond the 4 300 digits Python converts from text


def _truth_text() -> str:
    return "[truth]\nmass_kg = 1.0\n"


def _acm_text() -> str:
    text = (CONFIGS / "acm" / "climb_step.toml").read_text()
    return text.replace('"../vehicles/paper.toml"', f'"{PAPER_TOML}"')


def _campaign_text() -> str:
    return '[campaign]\nname = "x"\nacms = ["climb_step"]\nallocators = ["ca2"]\nseeds = 2\n\n' \
           "[mismatch]\nmass_scale = [0.95, 1.05]\n"


# name, the file's text, its reader, the number key edited (as the regex finds it, and as the error names it)
READERS: list[tuple[str, Callable[[], str], Callable[[Path], object], str, str]] = [
    ("vehicle", lambda: PAPER_TOML.read_text(), load_vehicle_file, "mass_kg", "vehicle.mass_kg"),
    ("fcs", lambda: (CONFIGS / "fcs.toml").read_text(), load_fcs_settings, "control_period_s",
     "timing.control_period_s"),
    ("truth", _truth_text, load_truth_override, "mass_kg", "truth.mass_kg"),
    ("sensors", lambda: (CONFIGS / "plant" / "sensors_default.toml").read_text(), load_sensors, "noise_m",
     "barometer.noise_m"),
    ("acm", _acm_text, load_acm, "duration_s", "acm.duration_s"),
    ("campaign", _campaign_text, load_campaign, "mass_scale", "mismatch.mass_scale.low"),
]
ERRORS = (ConfigError, FileKeyError)


def _refused(reader: Callable[[Path], object], path: Path) -> ConfigError | FileKeyError:
    with pytest.raises(ERRORS) as info:
        reader(path)
    assert str(info.value).startswith(f"{path}: "), str(info.value)
    return info.value


@pytest.mark.parametrize("name,text,reader,key,full_key", READERS, ids=[r[0] for r in READERS])
def test_the_shipped_file_is_read(tmp_path: Path, name: str, text: Callable[[], str],
                                  reader: Callable[[Path], object], key: str, full_key: str) -> None:
    """The edits below are the only fault: the file as written is accepted."""
    path = tmp_path / f"{name}.toml"
    path.write_text(text())
    reader(path)


@pytest.mark.parametrize("name,text,reader,key,full_key", READERS, ids=[r[0] for r in READERS])
def test_a_file_that_is_not_utf8_is_refused_as_a_whole(tmp_path: Path, name: str, text: Callable[[], str],
                                                       reader: Callable[[Path], object], key: str,
                                                       full_key: str) -> None:
    path = tmp_path / f"{name}.toml"
    path.write_bytes(text().encode() + b"\n# caf\xe9 (Latin-1)\n")
    error = _refused(reader, path)
    assert error.key == "" and "not UTF-8 text" in error.reason, str(error)


@pytest.mark.parametrize("name,text,reader,key,full_key", READERS, ids=[r[0] for r in READERS])
def test_an_integer_beyond_any_float_is_refused_as_not_finite(tmp_path: Path, name: str, text: Callable[[], str],
                                                              reader: Callable[[Path], object], key: str,
                                                              full_key: str) -> None:
    path = tmp_path / f"{name}.toml"
    edited, count = re.subn(rf"(^{key}\s*=\s*\[?)[0-9.]+", rf"\g<1>{HUGE}", text(), count=1, flags=re.M)
    assert count == 1
    path.write_text(edited)
    error = _refused(reader, path)
    assert error.key == full_key and "finite" in error.reason, str(error)


@pytest.mark.parametrize("name,text,reader,key,full_key", READERS, ids=[r[0] for r in READERS])
def test_an_integer_python_cannot_convert_is_refused_as_not_toml(tmp_path: Path, name: str,
                                                                 text: Callable[[], str],
                                                                 reader: Callable[[Path], object], key: str,
                                                                 full_key: str) -> None:
    path = tmp_path / f"{name}.toml"
    path.write_text(text() + f"\nlong_integer = {TOO_LONG}\n")
    error = _refused(reader, path)
    assert error.key == "" and "4300 digits" in error.reason, str(error)


def test_toml_float_is_float_where_float_can_be() -> None:
    """Oracle: ``float`` itself, and +-inf only where ``float`` overflows."""
    for value in (0, -0.0, 1, -7, 2**53 + 1, 10**308, 1.5, -1e308, float("inf"), float("-inf")):
        assert toml_float(value) == float(value) and type(toml_float(value)) is float
    assert toml_float(int(HUGE)) == float("inf") and toml_float(-int(HUGE)) == float("-inf")
