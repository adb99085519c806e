"""docs/formats.md against the file readers: every key a reader accepts is documented with a unit (or "-"), and
every documented key is accepted.

The accepted keys come from the readers themselves: the ACM, campaign, truth-override and sensor readers publish
their key tables (``accepted_keys()`` and friends); the fcs.toml and vehicle readers (``plumbing.tables.Table``)
are watched while they read the shipped files, which must name every key they read (each is required, and a file
with a key the reader did not read is refused), and the allowed tuples they pass to ``Table``."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from ground.acm_file import accepted_keys as acm_keys
from ground.campaign.spec import accepted_keys as campaign_keys
from plumbing import tables
from plumbing.fcs_settings import load_fcs_settings
from plumbing.vehicle import load_vehicle_file
from plumbing.plant_files import sensor_file_keys, truth_override_keys
from tests.paths import REPO

PAGE = REPO / "docs" / "formats.md"
# A key's unit suffix -> the unit its row must give (the longest suffix that matches wins).
SUFFIX_UNITS = {"_m": "m", "_s": "s", "_deg": "deg", "_n": "N", "_kg": "kg", "_hz": "Hz", "_m_per_s": "m/s",
                "_deg_per_s": "deg/s", "_rad_per_s": "rad/s", "_n_per_s": "N/s", "_m_per_s2": "m/s^2",
                "_per_s": "1/s", "_per_s2": "1/s^2", "_kg_m2": "kg m^2"}
# Keys whose ending reads like a unit but is not one.
NO_UNIT_SUFFIX = {"wv_fx_fz_m"}  # the weights of F_X, F_Z and M (the moment)


def watched_table_keys(load, path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, set[str]]:
    """The keys ``load(path)`` reads and allows, per table, with the loader's tables watched; the root's entries
    are the tables themselves, not keys. ``thruster[0]`` and its siblings are the one table ``thruster``."""
    seen: dict[str, set[str]] = {}
    original_init, original_raw = tables.Table.__init__, tables.Table.raw

    def name(prefix: str) -> str:
        return re.sub(r"\[\d+\]$", "", prefix)

    def init(self, path_, prefix, data, allowed):
        original_init(self, path_, prefix, data, allowed)
        if prefix:
            seen.setdefault(name(prefix), set()).update(allowed or ())

    def raw(self, key):
        value = original_raw(self, key)
        if self.prefix:
            seen.setdefault(name(self.prefix), set()).add(key)
        return value

    monkeypatch.setattr(tables.Table, "__init__", init)
    monkeypatch.setattr(tables.Table, "raw", raw)
    load(path)
    monkeypatch.undo()
    return seen


def documented() -> dict[str, dict[str, dict[str, str]]]:
    """{page section: {table: {key: unit}}} from the page: a ``## `` heading opens a file's section, a ``### ``
    heading names the table in its first code span (``[[event]]``; with ``kind`` and a second code span:
    ``event.KIND``), and its rows ``| `key` | unit | meaning |`` list the keys."""
    out: dict[str, dict[str, dict[str, str]]] = {}
    section = table = None
    for line in PAGE.read_text().splitlines():
        if line.startswith("## "):
            section, table = line[3:].split(" (")[0], None
            out[section] = {}
        elif line.startswith("### ") and section is not None:
            spans = re.findall(r"`([^`]+)`", line)
            table = spans[0].strip("[]") if spans else None
            if table is not None and " kind " in line:
                table = f"{table}.{spans[1]}"
            if table is not None:
                assert table not in out[section], f"{section}: {table} twice"
                out[section][table] = {}
        elif table is not None and (m := re.match(r"^\| `([a-z0-9_]+)` \| ([^|]*) \|", line)):
            key, unit = m.group(1), m.group(2).strip()
            assert key not in out[section][table], f"{section}: {table}.{key} twice"
            out[section][table][key] = unit
    return out


@pytest.fixture(scope="module")
def page() -> dict[str, dict[str, dict[str, str]]]:
    return documented()


def accepted(section: str, monkeypatch: pytest.MonkeyPatch) -> dict[str, set[str]]:
    if section == "ACM files":
        return {table: set(keys) for table, keys in acm_keys().items()}
    if section == "Campaign files":
        return {table: set(keys) for table, keys in campaign_keys().items()}
    if section == "Truth override files":
        return {table: set(keys) for table, keys in truth_override_keys().items()}
    if section == "Sensor files":
        return {table: set(keys) for table, keys in sensor_file_keys().items()}
    if section == "Vehicle files":
        return watched_table_keys(load_vehicle_file, REPO / "configs" / "vehicles" / "paper.toml", monkeypatch)
    if section == "FCS settings":
        return watched_table_keys(load_fcs_settings, REPO / "configs" / "fcs.toml", monkeypatch)
    raise AssertionError(f"docs/formats.md section {section!r} has no reader in this test")


SECTIONS = ["ACM files", "Vehicle files", "Campaign files", "FCS settings", "Truth override files", "Sensor files"]


def test_the_page_has_a_section_for_every_reader(page) -> None:
    assert set(SECTIONS) <= set(page)
    assert not {s for s, t in page.items() if t} - set(SECTIONS)  # a key table outside a known reader's section


@pytest.mark.parametrize("section", SECTIONS)
def test_every_accepted_key_is_documented_and_every_documented_key_accepted(
        section: str, page, monkeypatch: pytest.MonkeyPatch) -> None:
    want = accepted(section, monkeypatch)
    have = {table: set(keys) for table, keys in page[section].items()}
    assert sum(len(keys) for keys in want.values()) >= 4, want  # the reader was seen reading
    missing = {t: sorted(keys - have.get(t, set())) for t, keys in want.items() if keys - have.get(t, set())}
    extra = {t: sorted(keys - want.get(t, set())) for t, keys in have.items() if keys - want.get(t, set())}
    assert not missing, f"accepted by the reader, not in docs/formats.md: {missing}"
    assert not extra, f"in docs/formats.md, not accepted by the reader: {extra}"


@pytest.mark.parametrize("section", SECTIONS)
def test_every_documented_key_has_a_unit_and_the_unit_its_name_carries(section: str, page) -> None:
    for table, keys in page[section].items():
        for key, unit in keys.items():
            assert unit, f"{section}: {table}.{key} has no unit (write - for none)"
            if key.endswith("_per_sqrt_s"):  # a random-walk density: the quantity's unit per sqrt(s)
                assert unit.endswith("/sqrt(s)"), (section, table, key, unit)
                continue
            suffixes = [s for s in SUFFIX_UNITS if key.endswith(s) and key not in NO_UNIT_SUFFIX]
            if suffixes:
                expected = SUFFIX_UNITS[max(suffixes, key=len)]
                assert unit == expected, (section, table, key, unit, expected)


def test_the_watch_sees_a_key_the_shipped_file_lacks_as_missing(tmp_path: Path, monkeypatch) -> None:
    """The fcs.toml and vehicle readers require every key they read: a shipped file that lacked one would fail to
    load, so watching the shipped files cannot miss an accepted key."""
    text = (REPO / "configs" / "vehicles" / "paper.toml").read_text().replace("thrust_zeta = 1.0\n", "", 1)
    broken = tmp_path / "v.toml"
    broken.write_text(text)
    with pytest.raises(tables.ConfigError, match=r"thruster\[0\]\.thrust_zeta: missing"):
        watched_table_keys(load_vehicle_file, broken, monkeypatch)
