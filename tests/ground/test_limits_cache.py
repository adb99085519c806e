"""vtol-sim's setpoint limits come from the FCS's own loader (``python -m fcs.limits``), cached by content
(ground/limits.py, docs/decisions/ground.md GND-4): the same inputs give the loader's answer
without a process, any change in what the answer depends on runs the loader again, a refused file is never cached."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from ground import limits
from ground.limits import LimitsError, cache_key, from_fcs_config
from tests.paths import FCS_TOML, PAPER_TOML, REPO


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """Every ``python -m fcs.limits`` run from here on (they still run)."""
    runs: list[list[str]] = []
    real = subprocess.run

    def run(argv: list[str], **kwargs: object) -> subprocess.CompletedProcess[str]:
        runs.append(list(argv))
        return real(argv, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(limits.subprocess, "run", run)
    return runs


def _config(tmp_path: Path, name: str, altitude_max_m: float | None = None) -> Path:
    text = FCS_TOML.read_text()
    if altitude_max_m is not None:
        assert "altitude_max_m = 3000.0" in text
        text = text.replace("altitude_max_m = 3000.0", f"altitude_max_m = {altitude_max_m!r}", 1)
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_same_inputs_are_answered_from_the_cache_with_the_loaders_numbers(
        tmp_path: Path, counted: list[list[str]]) -> None:
    cache = tmp_path / "cache"
    config = _config(tmp_path, "fcs.toml")
    first = from_fcs_config(config, PAPER_TOML, cache_dir=cache)
    assert len(counted) == 1 and list(cache.glob("*.json")) == [cache / f"{cache_key(config, PAPER_TOML)}.json"]
    uncached = from_fcs_config(config, PAPER_TOML, cache_dir=None)
    assert len(counted) == 2
    # A copy with the same bytes elsewhere: no process, the loader's numbers, the source named as given.
    copy = tmp_path / "elsewhere" / "fcs.toml"
    copy.parent.mkdir()
    shutil.copy(config, copy)
    again = from_fcs_config(copy, PAPER_TOML, cache_dir=cache)
    assert len(counted) == 2
    assert again.source == str(copy) and again == from_fcs_config(copy, PAPER_TOML, cache_dir=None)
    assert first == uncached and (first.altitude_max_m, first.pitch_limit_deg) == (3000.0, 10.0)


def test_a_changed_config_vehicle_or_fcs_source_runs_the_loader_again(tmp_path: Path,
                                                                      counted: list[list[str]]) -> None:
    cache = tmp_path / "cache"
    config = _config(tmp_path, "fcs.toml")
    from_fcs_config(config, PAPER_TOML, cache_dir=cache)
    changed = _config(tmp_path, "higher.toml", altitude_max_m=3500.0)
    assert from_fcs_config(changed, PAPER_TOML, cache_dir=cache).altitude_max_m == 3500.0
    assert len(counted) == 2
    vehicle = tmp_path / "paper.toml"
    vehicle.write_text(PAPER_TOML.read_text() + "\n# a comment changes the bytes\n")
    assert cache_key(config, vehicle) != cache_key(config, PAPER_TOML)
    # The FCS's sources are part of the key: a copy of the package with one file changed gives another key.
    sources = tmp_path / "fcs"
    shutil.copytree(REPO / "fcs", sources, ignore=shutil.ignore_patterns("__pycache__"))
    assert cache_key(config, PAPER_TOML, sources) == cache_key(config, PAPER_TOML)
    (sources / "config.py").write_text((sources / "config.py").read_text() + "\n")
    assert cache_key(config, PAPER_TOML, sources) != cache_key(config, PAPER_TOML)


def test_a_refused_file_is_not_cached_and_a_damaged_entry_is_replaced(tmp_path: Path,
                                                                      counted: list[list[str]]) -> None:
    cache = tmp_path / "cache"
    bad = tmp_path / "bad.toml"
    bad.write_text(FCS_TOML.read_text().replace("k_u_per_s", "k_uu_per_s", 1))
    for _ in range(2):
        with pytest.raises(LimitsError, match="ndi.k_uu_per_s: unknown key"):
            from_fcs_config(bad, PAPER_TOML, cache_dir=cache)
    assert len(counted) == 2 and not list(cache.glob("*"))
    config = _config(tmp_path, "fcs.toml")
    entry = cache / f"{cache_key(config, PAPER_TOML)}.json"
    cache.mkdir()
    for damaged in ('{"LIM_ALT_MIN_M": -1000.0}', "not json", '{"LIM_ALT_MIN_M": NaN}'):
        entry.write_text(damaged)
        assert from_fcs_config(config, PAPER_TOML, cache_dir=cache).altitude_min_m == -1000.0
        assert limits._cached(entry) is not None  # written again, whole
    assert len(counted) == 5
    assert sorted(p.name for p in cache.iterdir()) == [entry.name]  # no temporary files left behind


def test_a_relative_name_is_the_callers_file_for_the_key_and_the_loader(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """The loader runs in the repository: a relative ``configs/fcs.toml`` given from elsewhere is still the file
    there, not the repository's own of that name (whose 3000 m it would otherwise answer, and cache)."""
    mine = tmp_path / "configs" / "fcs.toml"
    mine.parent.mkdir()
    mine.write_text(_config(tmp_path, "higher.toml", altitude_max_m=3500.0).read_text())
    monkeypatch.chdir(tmp_path)
    relative = Path("configs") / "fcs.toml"
    assert (REPO / relative).is_file()  # the name the loader would have found in its own directory
    assert from_fcs_config(relative, PAPER_TOML, cache_dir=None).altitude_max_m == 3500.0
    cached = from_fcs_config(relative, PAPER_TOML, cache_dir=tmp_path / "cache")
    assert cached.altitude_max_m == 3500.0 and cached.source == str(relative)
    assert from_fcs_config(REPO / relative, PAPER_TOML, cache_dir=tmp_path / "cache").altitude_max_m == 3000.0
