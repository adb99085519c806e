"""The campaign file (TOML), validated: errors name the file, the key and the reason, as the ACM files do.

::

    [campaign]
    name = "allocators_under_failures"   # letters, digits, '_', '-', '.'
    acms = ["acm1", "acm2"]              # names in configs/acm, or paths (relative to this file)
    allocators = ["ca1", "ca2", "ca3"]   # registered allocators (`vtol-sim allocators`)
    seeds = 4                            # draws per combination: seeds 0..3
    sensors = "none"                     # "none" (the FCS gets the true state), "default" or a sensor file
                                         # (configs/plant/sensors_*.toml, relative to this file): the plant's
                                         # sensors, seeded per run, and the FCS on its EKF
    fcs_config = "../fcs.toml"           # optional, relative to this file (default configs/fcs.toml)
    timeout_s = 600.0                    # optional: wall seconds a run may take (default 120 + 10 x duration)

    [mismatch]                           # optional: [low, high], drawn uniformly per seed into a truth override
    mass_scale = [0.95, 1.05]            # one draw: true mass = scale x the vehicle file's
    inertia_scale = [0.9, 1.1]           # one draw: true I_yy = scale x the vehicle file's
    arm_scale = [0.97, 1.03]             # one draw for all moment arms: true x_i = scale x the file's x_i
    thrust_scale = [0.95, 1.0]           # one draw per thruster: true thrust = scale x actuator thrust

    [[failure]]                          # optional, repeatable: every combination also flies once per failure
    unit = "thrust"                      # the keys of an ACM fail event (ground/acm_file.py): unit, type, instance,
    type = "off"                         # factor (wrong / slow); always physical (the plant's actuator fails)
    instance = 1
    t_s = [5.0, 15.0]                    # a time, or [low, high]: a uniform draw per seed (whole milliseconds)

    [report]                             # optional: the verdict (verdict.json, report.md's ranking)
    reference = "ca1"                    # the allocator the others are compared with (default: allocators[0])
    metrics = ["theta.rms", "x.peak"]    # names of ground.campaign.verdict.METRICS or summary.* columns of
                                         # results.csv (default: every tracking RMS and peak, the moment error
                                         # while saturated, the CA iterations)

An ACM that cannot be read is not an error of the campaign file: each of its runs becomes a failed row naming
the reason (:mod:`ground.campaign.plan`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from ground.acm import ACM_DIR, GPS_NEEDS_SENSORS
from ground.filekeys import FileKeyError, FileKeys, not_a_file
from ground.launch import DEFAULT_SENSORS, FCS_CONFIG, METHODS
from plumbing.plant_files import THRUST_SCALE_MAX, PlantConfigError, load_sensors
from plumbing.tables import toml_float

__all__ = ["CampaignError", "Range", "Mismatch", "FailureScenario", "Campaign", "load_campaign", "MISMATCH_KEYS",
           "accepted_keys"]

#: The scales but the thrust scale (whose bound is the plant's, THRUST_SCALE_MAX): a factor of 10 either way is
#: not mismatch any more.
SCALE_MAX = 10.0
MAX_SEEDS = 10_000
MAX_TIMEOUT_S = 86_400.0
MISMATCH_KEYS = ("mass_scale", "inertia_scale", "arm_scale", "thrust_scale")
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
_TOP_KEYS = {"campaign", "mismatch", "failure", "report"}
_REPORT_KEYS = {"reference", "metrics"}
_CAMPAIGN_KEYS = {"name", "acms", "allocators", "seeds", "sensors", "fcs_config", "timeout_s"}
_FAILURE_KEYS = {"unit", "type", "instance", "factor", "t_s"}


def accepted_keys() -> dict[str, frozenset[str]]:
    """Every key a campaign file may hold, per table (``campaign``, ``mismatch``, ``failure``, ``report``);
    docs/formats.md is checked against it."""
    return {"campaign": frozenset(_CAMPAIGN_KEYS), "mismatch": frozenset(MISMATCH_KEYS),
            "failure": frozenset(_FAILURE_KEYS), "report": frozenset(_REPORT_KEYS)}


class CampaignError(FileKeyError):
    """An invalid campaign file: names the file, the key and the reason."""


@dataclass(frozen=True)
class Range:
    """A closed interval [low, high] drawn uniformly (low == high is a constant)."""

    low: float
    high: float


@dataclass(frozen=True)
class Mismatch:
    """The ``[mismatch]`` table: each range, or None when the key is absent (the vehicle file's value)."""

    mass_scale: Range | None = None
    inertia_scale: Range | None = None
    arm_scale: Range | None = None
    thrust_scale: Range | None = None

    def ranges(self) -> dict[str, Range]:
        """The keys given, in MISMATCH_KEYS order."""
        return {key: getattr(self, key) for key in MISMATCH_KEYS if getattr(self, key) is not None}


@dataclass(frozen=True)
class FailureScenario:
    """One ``[[failure]]``: an ACM fail event whose time may be drawn per seed."""

    index: int
    unit: str
    type: str
    instance: int
    factor: float | None
    t_s: float | Range

    @property
    def label(self) -> str:
        """``unit:type:instance[:factor]`` (the ``--fail`` spelling without the time)."""
        text = f"{self.unit}:{self.type}:{self.instance}"
        return text + (f":{self.factor:g}" if self.factor is not None else "")

    def event_keys(self, t_s: float) -> dict[str, object]:
        """The keys of the ACM fail event at ``t_s`` (for :func:`ground.acm_file.failure_event`)."""
        keys: dict[str, object] = {"t_s": t_s, "unit": self.unit, "type": self.type, "instance": self.instance}
        if self.factor is not None:
            keys["factor"] = self.factor
        return keys

    def fail_option(self, t_s: float) -> str:
        """The ``vtol-sim run --fail`` value at ``t_s``: ``T:UNIT:TYPE:INSTANCE[:FACTOR]``."""
        text = f"{t_s!r}:{self.unit}:{self.type}:{self.instance}"
        return text + (f":{self.factor!r}" if self.factor is not None else "")


@dataclass(frozen=True)
class Campaign:
    """A validated campaign file.

    ``acms`` are the references as written; ``acm_paths`` where each resolves to (which may not exist).
    """

    name: str
    path: Path
    acms: tuple[str, ...]
    acm_paths: tuple[Path, ...]
    allocators: tuple[str, ...]
    seeds: int
    sensors: str
    sensors_file: Path | None
    fcs_config: Path
    timeout_s: float | None
    mismatch: Mismatch
    failures: tuple[FailureScenario, ...]
    reference: str = ""                  # [report] reference: the allocators' first unless given
    metrics: tuple[str, ...] = ()        # [report] metrics: ground.campaign.verdict.DEFAULT_METRICS unless given

    @property
    def n_runs(self) -> int:
        """acms x allocators x seeds x (1 + failures)."""
        return len(self.acms) * len(self.allocators) * self.seeds * (1 + len(self.failures))


def load_campaign(path: str | Path) -> Campaign:
    """Parse and validate a campaign file.

    Raises
    ------
    CampaignError
        Naming file, key (``failure[1].t_s``) and reason: invalid TOML, unknown or missing keys, wrong types,
        out-of-range values, duplicates.
    """
    path = Path(path)
    check = _Checker(path)
    doc, head = check.document(_TOP_KEYS, "campaign", _CAMPAIGN_KEYS)
    name = check.typed(head, "campaign", "name", str)
    if not _NAME.match(name):
        raise CampaignError(path, "campaign.name", f"must be letters, digits, '_', '-' or '.' (got {name!r})")
    acms = check.names(head, "campaign", "acms")
    acm_paths = tuple(resolve_acm_reference(ref, path.parent) for ref in acms)
    stems = [p.stem for p in acm_paths]
    for i, stem in enumerate(stems):
        if stem in stems[:i]:
            raise CampaignError(path, f"campaign.acms[{i}]", f"names the same ACM file name {stem!r} as "
                                f"acms[{stems.index(stem)}] (run ids would clash)")
    allocators = check.names(head, "campaign", "allocators")
    for i, method in enumerate(allocators):
        if method not in METHODS:
            raise CampaignError(path, f"campaign.allocators[{i}]",
                                f"must be one of {', '.join(METHODS)} (got {method!r})")
    seeds = check.typed(head, "campaign", "seeds", int)
    if not 1 <= seeds <= MAX_SEEDS:
        raise CampaignError(path, "campaign.seeds", f"must be in 1..{MAX_SEEDS} (got {seeds})")
    sensors = check.typed(head, "campaign", "sensors", str) if "sensors" in head else "none"
    sensors_file = None
    if sensors != "none":
        sensors_file = DEFAULT_SENSORS if sensors == "default" else _relative(path.parent, sensors)
        if (problem := not_a_file(sensors_file)) is not None:
            raise CampaignError(path, "campaign.sensors", f"must be 'none', 'default' or a sensor file ({problem})")
        try:  # read as the plant reads it: a bad file fails here, not in every run
            load_sensors(sensors_file)
        except PlantConfigError as exc:
            raise CampaignError(path, "campaign.sensors", f"the sensor file cannot be used: {exc}") from None
    fcs_config = FCS_CONFIG
    if "fcs_config" in head:
        fcs_config = _relative(path.parent, check.typed(head, "campaign", "fcs_config", str))
        if (problem := not_a_file(fcs_config)) is not None:
            raise CampaignError(path, "campaign.fcs_config", problem)
    timeout_s = None
    if "timeout_s" in head:
        timeout_s = check.number(head, "campaign", "timeout_s", 0.0, MAX_TIMEOUT_S, low_open=True)
    mismatch = _mismatch(check, doc["mismatch"]) if "mismatch" in doc else Mismatch()
    failures = _failures(check, doc["failure"]) if "failure" in doc else ()
    for failure in failures:
        if failure.unit == "gps" and sensors_file is None:
            raise CampaignError(path, f"failure[{failure.index}].unit", f"a GPS failure {GPS_NEEDS_SENSORS}: set "
                                "campaign.sensors to 'default' or a sensor file")
    reference, metrics = _report(check, doc["report"] if "report" in doc else {}, allocators)
    return Campaign(name=name, path=path, acms=acms, acm_paths=acm_paths, allocators=allocators, seeds=seeds,
                    sensors=sensors, sensors_file=sensors_file, fcs_config=fcs_config, timeout_s=timeout_s,
                    mismatch=mismatch, failures=failures, reference=reference, metrics=metrics)


def _report(check: "_Checker", raw: object, allocators: tuple[str, ...]) -> tuple[str, tuple[str, ...]]:
    from ground.campaign.verdict import DEFAULT_METRICS, metric

    check.checked_table(raw, "report", _REPORT_KEYS)
    reference = check.typed(raw, "report", "reference", str) if "reference" in raw else allocators[0]
    if reference not in allocators:
        raise CampaignError(check.path, "report.reference",
                            f"must be one of campaign.allocators ({', '.join(allocators)}) (got {reference!r})")
    metrics = check.names(raw, "report", "metrics") if "metrics" in raw else DEFAULT_METRICS
    for i, name in enumerate(metrics):
        try:
            metric(name)
        except KeyError:
            raise CampaignError(check.path, f"report.metrics[{i}]", f"must be a known metric or a summary.* column "
                                                                    f"of results.csv (got {name!r})") from None
    return reference, tuple(metrics)


def resolve_acm_reference(reference: str, base_dir: Path) -> Path:
    """A name of ``configs/acm/<name>.toml``, or a path (``*.toml`` or containing a ``/``) relative to ``base_dir``."""
    if reference.endswith(".toml") or "/" in reference:
        return _relative(base_dir, reference)
    return ACM_DIR / f"{reference}.toml"


def _relative(base_dir: Path, reference: str) -> Path:
    candidate = Path(reference)
    return candidate if candidate.is_absolute() else (base_dir / candidate).resolve()


def _mismatch(check: "_Checker", raw: object) -> Mismatch:
    check.checked_table(raw, "mismatch", set(MISMATCH_KEYS))
    ranges = {}
    for key in raw:
        high = THRUST_SCALE_MAX if key == "thrust_scale" else SCALE_MAX
        ranges[key] = check.range(raw, "mismatch", key, 0.0, high)
    return Mismatch(**ranges)


def _failures(check: "_Checker", raw: object) -> tuple[FailureScenario, ...]:
    if not isinstance(raw, list) or not all(isinstance(item, dict) for item in raw):
        raise CampaignError(check.path, "failure", "must be an array of [[failure]] tables")
    scenarios = []
    for i, table in enumerate(raw):
        where = f"failure[{i}]"
        check.only(table, where, _FAILURE_KEYS)
        for key in ("unit", "type", "instance", "t_s"):
            check.present(table, f"{where}.{key}", key)
        t_raw = table["t_s"]
        t_s: float | Range
        if isinstance(t_raw, list):
            t_s = check.range(table, where, "t_s", 0.0, math.inf, low_open=False)
        else:
            t_s = check.number(table, where, "t_s", 0.0, math.inf)
        scenarios.append(FailureScenario(
            index=i,
            unit=check.typed(table, where, "unit", str),
            type=check.typed(table, where, "type", str),
            instance=check.typed(table, where, "instance", int),
            factor=check.number(table, where, "factor", -math.inf, math.inf) if "factor" in table else None,
            t_s=t_s,
        ))
    labels = [s.label for s in scenarios]
    for i, label in enumerate(labels):
        if label in labels[:i] and scenarios[i].t_s == scenarios[labels.index(label)].t_s:
            raise CampaignError(check.path, f"failure[{i}]", f"repeats failure[{labels.index(label)}]")
    return tuple(scenarios)


class _Checker(FileKeys):
    """Typed access to the tables of one campaign file, raising :class:`CampaignError` with the full key (the
    checks worded as in every ground file come from :class:`ground.filekeys.FileKeys`)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, CampaignError)

    def typed(self, table: dict, where: str, key: str, kind: type) -> object:
        full = f"{where}.{key}"
        value = self.present(table, full, key)
        if kind is int:
            return self.integer(full, value)
        if kind is str and (not isinstance(value, str) or not value.strip()):
            raise CampaignError(self.path, full, f"must be a non-empty string (got {value!r})")
        return value

    def number(self, table: dict, where: str, key: str, low: float, high: float, *, low_open: bool = False) -> float:
        full = f"{where}.{key}"
        value = self.present(table, full, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(toml_float(value)):
            raise CampaignError(self.path, full, f"must be a finite number (got {value!r})")
        return float(self.in_range(full, value, low, high, low_open=low_open))

    def range(self, table: dict, where: str, key: str, low: float, high: float, *, low_open: bool = True) -> Range:
        full = f"{where}.{key}"
        value = table[key]
        if not isinstance(value, list) or len(value) != 2:
            raise CampaignError(self.path, full, f"must be [low, high] (got {value!r})")
        pair = {"low": value[0], "high": value[1]}
        lo = self.number(pair, full, "low", low, high, low_open=low_open)
        hi = self.number(pair, full, "high", low, high, low_open=low_open)
        if lo > hi:
            raise CampaignError(self.path, full, f"low must not exceed high (got [{lo:g}, {hi:g}])")
        return Range(lo, hi)

    def names(self, table: dict, where: str, key: str) -> tuple[str, ...]:
        full = f"{where}.{key}"
        value = self.present(table, full, key)
        if not isinstance(value, list) or not value:
            raise CampaignError(self.path, full, f"must be a non-empty list of strings (got {value!r})")
        for i, item in enumerate(value):
            if not isinstance(item, str) or not item.strip():
                raise CampaignError(self.path, f"{full}[{i}]", f"must be a non-empty string (got {item!r})")
            if item in value[:i]:
                raise CampaignError(self.path, f"{full}[{i}]", f"repeats {item!r}")
        return tuple(value)
