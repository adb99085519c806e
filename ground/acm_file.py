"""The ACM file reader: parse and validate an ACM timeline file, and check it against its vehicle.

An ACM file (``configs/acm/*.toml``) is written by hand::

    [acm]
    name = "acm1"
    description = "..."
    vehicle_file = "paper"                     # a vehicle name (configs/vehicles/<name>.toml) or a path
    duration_s = 80.0                          # simulated seconds

    [initial]                                  # optional: the plant's initial state (default: its trimmed hover)
    h_m = 1000.0                               # required in [initial]; u_m_per_s, w_m_per_s, q_rad_per_s,
                                               # theta_deg, x_m default to 0

    [[event]]                                  # in time order (equal times allowed)
    t_s = 5.0
    kind = "position"                          # position | velocity | pitch | mode | fail | clear | param
    h_m = 1050.0
    h_rate_m_per_s = 4.0

    [final]                                    # targets checked at the end of the run, each with a tolerance
    h_m = 1000.0
    h_tol_m = 0.5

Event kinds and their keys (every key carries its unit):

- ``position``: ``x_m`` and/or ``h_m`` (altitude, h = -z); ``x_rate_m_per_s`` / ``h_rate_m_per_s`` the ramp rate
  (magnitude) to approach each at (optional, needs its target).
- ``velocity``: velocity mode with an inertial velocity target, either ``vx_m_per_s`` and ``vz_m_per_s`` (NED: vz
  positive down) or ``v_m_per_s`` (signed airspeed, < 0 flies backwards) and ``lambda_deg`` (flight-path angle,
  climb positive): vx = V cos(lambda), vz = -V sin(lambda).
- ``pitch``: ``theta_deg``, optional ramp rate ``rate_rad_per_s`` or ``rate_deg_per_s``.
- ``mode``: ``mode`` = "position" | "velocity" (only at t_s = 0: MAV_CMD_DO_SET_MODE carries no effect time).
- ``fail``: ``unit`` = "thrust" | "tilt", ``type`` = "off" | "stuck" | "wrong" | "slow", ``instance`` (1-based
  thruster number, 0 = all), ``factor`` (required for wrong: effectiveness factor in [0, 2], the plant's range;
  slow: rate-limit factor in (0, 1]), ``target`` = "physical" (default: the plant) | "fcs" (declare in the FCS only).
  ``unit`` = "gps" (a plant with sensors): ``type`` "off" (no fixes) or "wrong" (``factor`` = north offset in m,
  +-1e4), ``instance`` 0 or 1.
- ``clear``: ``unit``, ``instance``, optional ``target``: the failure type OK.
- ``param``: ``name``, ``value`` (only at t_s = 0: PARAM_SET carries no effect time).

``vehicle_file`` is a vehicle name (``six_fan`` = ``configs/vehicles/six_fan.toml``) or a path, absolute or
relative to the ACM file's directory; a relative path that does not exist there falls back to the vehicle of that
file name in ``configs/vehicles/`` (an ACM copied out of ``configs/acm/`` keeps its ``../vehicles/paper.toml``).

Errors name the file, the key (``event[2].h_m``) and the reason.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Union

from plumbing.failure_factors import SLOW_FACTOR_MAX, WRONG_FACTOR_MAX
from plumbing.param_specs import PARAM_BY_NAME, ParamError, check_set
from plumbing.vehicle import VehicleFile
from ground.acm import (
    Acm,
    AcmError,
    AcmEvent,
    CUSTOM_MODES,
    FAILURE_TARGETS,
    FAILURE_TYPES,
    FAILURE_UNITS,
    FailureEvent,
    FinalTarget,
    GPS_OFFSET_MAX_M,
    InitialState,
    MAX_ABS_H_M,
    MAX_ABS_X_M,
    MAX_DURATION_S,
    MAX_PITCH_RATE_RAD_PER_S,
    MAX_RATE_M_PER_S,
    MAX_SPEED_M_PER_S,
    ModeEvent,
    ParamEvent,
    VEHICLE_DIR,
    PitchEvent,
    PositionEvent,
    VelocityEvent,
    _choice,
    _keys,
    _number,
    _typed,
    load_vehicle_limits,
)
from plumbing.float32 import as_float32


# ---------------------------------------------------------------------------------------------- parsing
_TOP_KEYS = {"acm", "initial", "event", "final"}
_ACM_KEYS = {"name", "description", "vehicle_file", "duration_s"}
_INITIAL_KEYS = {"u_m_per_s", "w_m_per_s", "q_rad_per_s", "theta_deg", "x_m", "h_m"}
# Final channels: ACM key -> (channel, tolerance key, conversion to SI).
_FINAL_KEYS = {
    "h_m": ("h", "h_tol_m", 1.0),
    "x_m": ("x", "x_tol_m", 1.0),
    "theta_deg": ("theta", "theta_tol_deg", math.pi / 180.0),
    "vx_m_per_s": ("vx", "vx_tol_m_per_s", 1.0),
    "vz_m_per_s": ("vz", "vz_tol_m_per_s", 1.0),
}


def load_acm(path: str | Path) -> Acm:
    """Parse and validate an ACM file, and check it against its vehicle file.

    Raises
    ------
    AcmError
        Naming file, key (``event[i].key``) and reason: invalid TOML, unknown or missing keys, wrong types,
        unknown kinds, times that go backwards or lie outside [0, duration_s], out-of-range values.
    """
    path = Path(path)
    doc, head = _keys(path).document(_TOP_KEYS, "acm", _ACM_KEYS)
    name = _typed(path, "acm.name", head, "name", str)
    if not name.strip():
        raise AcmError(path, "acm.name", "must not be empty")
    description = _typed(path, "acm.description", head, "description", str) if "description" in head else ""
    vehicle_ref = _typed(path, "acm.vehicle_file", head, "vehicle_file", str)
    try:
        vehicle_file = resolve_vehicle(vehicle_ref, path.parent)
    except ValueError as exc:
        raise AcmError(path, "acm.vehicle_file", str(exc)) from None
    vehicle = load_vehicle_limits(vehicle_file)
    duration_s = _number(path, "acm.duration_s", head, "duration_s", low=0.0, high=MAX_DURATION_S, low_open=True)

    initial = _parse_initial(path, doc["initial"]) if "initial" in doc else None

    raw_events = doc["event"] if "event" in doc else []
    if not isinstance(raw_events, list):
        raise AcmError(path, "event", "must be an array of [[event]] tables")
    events: list[AcmEvent] = []
    last_t = 0.0
    for i, raw in enumerate(raw_events):
        where = f"event[{i}]"
        if not isinstance(raw, dict):
            raise AcmError(path, where, "must be a table")
        event = _parse_event(path, where, raw, duration_s, vehicle)
        if event.t_s < last_t:
            raise AcmError(path, f"{where}.t_s", f"times must not decrease (got {event.t_s} after {last_t})")
        last_t = event.t_s
        events.append(event)

    final = _parse_final(path, doc["final"]) if "final" in doc else ()
    return Acm(
        name=name,
        description=description,
        path=path,
        vehicle_file=vehicle_file,
        duration_s=duration_s,
        initial=initial,
        events=tuple(events),
        final=final,
    )


def resolve_vehicle(ref: str, base_dir: Path, vehicle_dir: Path = VEHICLE_DIR) -> Path:
    """A vehicle file given as a name (``six_fan`` -> ``vehicle_dir/six_fan.toml``) or a path (absolute, or relative
    to ``base_dir``, falling back to ``vehicle_dir`` / its file name when it does not exist there).

    Raises
    ------
    ValueError
        Empty, or neither the path nor the name exists (the message lists the known names).
    """
    if not ref.strip():
        raise ValueError("must be a vehicle name or a file path (got an empty string)")
    given = Path(ref)
    is_name = not given.suffix and len(given.parts) == 1
    if is_name:
        candidates = [vehicle_dir / f"{ref}.toml"]
    elif given.is_absolute():
        candidates = [given]
    else:
        candidates = [Path(os.path.normpath(base_dir / given)), vehicle_dir / given.name]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    known = ", ".join(sorted(p.stem for p in vehicle_dir.glob("*.toml")))
    if is_name:
        raise ValueError(f"no vehicle named {ref!r} (no file {candidates[0]}; known names: {known})")
    raise ValueError(f"no such file {' nor '.join(str(c) for c in candidates)} (or give a vehicle name: {known})")


def resolve_acm(name_or_path: str, acm_dir: Path) -> Path:
    """An ACM given as a file path, or as a name of ``acm_dir/<name>.toml``.

    Raises
    ------
    AcmError
        When neither exists.
    """
    candidate = Path(name_or_path)
    if candidate.suffix or len(candidate.parts) > 1 or candidate.is_file():  # a path, not a name
        if not candidate.is_file():
            hint = ""
            if candidate.with_suffix(".toml").is_file():
                hint = f" (did you mean {candidate.with_suffix('.toml')}?)"
            elif candidate.suffix != ".toml":
                hint = " (ACM files end in .toml)"
            raise AcmError(candidate, "", f"no such ACM file{hint}")
        return candidate
    named = acm_dir / f"{name_or_path}.toml"
    if not named.is_file():
        known = ", ".join(sorted(p.stem for p in acm_dir.glob("*.toml")))
        raise AcmError(named, "", f"no ACM named {name_or_path!r} (known: {known})")
    return named


def failure_event(source: str | Path, where: str, keys: dict, acm: Acm, vehicle: VehicleFile) -> FailureEvent:
    """A ``fail`` event given outside an ACM file (``vtol-sim run --fail``, a campaign's ``[[failure]]``).

    ``keys`` are those of an ACM ``fail`` event (``t_s``, ``unit``, ``type``, ``instance``, ``factor``, ``target``);
    they are checked exactly as in a file: time within [0, duration_s] in whole milliseconds, an instance of
    ``vehicle``, the factor its type needs.

    Raises
    ------
    AcmError
        Naming ``source``, the key (``<where>.instance``) and the reason.
    """
    event = _parse_event(Path(source), where, {**keys, "kind": "fail"}, acm.duration_s, vehicle)
    assert isinstance(event, FailureEvent)
    return event


def _parse_initial(path: Path, raw: object) -> InitialState:
    _keys(path).checked_table(raw, "initial", _INITIAL_KEYS)
    _keys(path).present(raw, "initial.h_m", "h_m")

    def opt(key: str, high: float) -> float:
        return _number(path, f"initial.{key}", raw, key, low=-high, high=high) if key in raw else 0.0

    return InitialState(
        u_m_per_s=opt("u_m_per_s", MAX_SPEED_M_PER_S),
        w_m_per_s=opt("w_m_per_s", MAX_SPEED_M_PER_S),
        q_rad_per_s=opt("q_rad_per_s", MAX_PITCH_RATE_RAD_PER_S),
        theta_rad=math.radians(opt("theta_deg", 90.0)),
        x_m=opt("x_m", MAX_ABS_X_M),
        h_m=_number(path, "initial.h_m", raw, "h_m", low=-MAX_ABS_H_M, high=MAX_ABS_H_M),
    )


@dataclass(frozen=True)
class _Num:
    """A number key: its range (``low_open``: low excluded) and the factor to SI (degrees -> rad)."""

    low: float
    high: float
    low_open: bool = False
    to_si: float = 1.0


_Spec = Union[_Num, dict, type, None]
"""How a key is read: a number (:class:`_Num`), a choice (name -> code), a type (``str``, ``int``), or ``None``:
read by the kind's builder (a range that depends on other keys, e.g. a failure's factor)."""


@dataclass(frozen=True)
class _EventReader:
    """One event being read: the file, where (``event[i]``), the raw table and its time; for the builders."""

    path: Path
    where: str
    raw: dict
    t_s: float
    vehicle: VehicleFile

    def error(self, key: str | None, reason: str) -> AcmError:
        return AcmError(self.path, f"{self.where}.{key}" if key else self.where, reason)

    def num(self, key: str, spec: _Num) -> float:
        value = _number(self.path, f"{self.where}.{key}", self.raw, key, low=spec.low, high=spec.high,
                        low_open=spec.low_open)
        return value * spec.to_si

    def read(self, key: str, spec: _Spec) -> object:
        if isinstance(spec, _Num):
            return self.num(key, spec)
        if isinstance(spec, dict):
            return _choice(self.path, f"{self.where}.{key}", self.raw, key, spec)
        return _typed(self.path, f"{self.where}.{key}", self.raw, key, spec)

    def need(self, *keys: str) -> None:
        for key in keys:
            if key not in self.raw:
                raise self.error(key, "missing key")

    def exclusive(self, first: tuple[str, ...], second: tuple[str, ...], reason: str) -> bool:
        """Whether a key of ``first`` is given; both groups at once is an error (``reason``)."""
        a, b = (any(key in self.raw for key in group) for group in (first, second))
        if a and b:
            raise self.error(None, reason)
        return a


@dataclass(frozen=True)
class _EventKind:
    """What an event kind allows (key -> how it is read), which keys it needs, whether it must be at t = 0 (and
    why), and the builder that applies the rules between keys and makes the event from the values read."""

    keys: dict[str, _Spec]
    required: tuple[str, ...]
    build: Callable[[_EventReader, dict[str, object]], AcmEvent]
    at_zero_only: str = ""


def _build_position(r: _EventReader, v: dict[str, object]) -> AcmEvent:
    if v["x_m"] is None and v["h_m"] is None:
        raise r.error(None, "a position event needs x_m and/or h_m")
    for rate, target in (("x_rate_m_per_s", "x_m"), ("h_rate_m_per_s", "h_m")):
        if v[rate] is not None and v[target] is None:
            raise r.error(rate, f"given without {target}")
    return PositionEvent(t_s=r.t_s, x_m=v["x_m"], h_m=v["h_m"], x_rate_m_per_s=v["x_rate_m_per_s"],
                         h_rate_m_per_s=v["h_rate_m_per_s"])


def _build_velocity(r: _EventReader, v: dict[str, object]) -> AcmEvent:
    cartesian = r.exclusive(("vx_m_per_s", "vz_m_per_s"), ("v_m_per_s", "lambda_deg"),
                            "give either vx_m_per_s/vz_m_per_s or v_m_per_s/lambda_deg, not both")
    if cartesian:
        r.need("vx_m_per_s", "vz_m_per_s")
        return VelocityEvent(t_s=r.t_s, vx_m_per_s=v["vx_m_per_s"], vz_m_per_s=v["vz_m_per_s"])
    r.need("v_m_per_s", "lambda_deg")
    vx, vz = velocity_from_polar(v["v_m_per_s"], v["lambda_deg"])
    return VelocityEvent(t_s=r.t_s, vx_m_per_s=vx, vz_m_per_s=vz)


def _build_pitch(r: _EventReader, v: dict[str, object]) -> AcmEvent:
    r.exclusive(("rate_rad_per_s",), ("rate_deg_per_s",), "give rate_rad_per_s or rate_deg_per_s, not both")
    rate = v["rate_rad_per_s"] if v["rate_deg_per_s"] is None else v["rate_deg_per_s"]
    return PitchEvent(t_s=r.t_s, theta_rad=v["theta_deg"], rate_rad_per_s=rate)


def _build_param(r: _EventReader, v: dict[str, object]) -> AcmEvent:
    name = v["name"]
    if not 0 < len(name) <= 16 or not name.isascii():
        raise r.error("name", f"must be 1..16 ASCII characters (got {name!r})")
    try:  # the FCS's own table (plumbing/param_specs.py): refused here, not by the FCS after the launch
        check_set(name, v["value"])
    except ParamError as exc:
        raise r.error("name" if name not in PARAM_BY_NAME else "value", f"{exc}: the FCS would refuse it") from None
    return ParamEvent(t_s=r.t_s, name=name, value=v["value"])


def _failure_target(r: _EventReader, v: dict[str, object]) -> tuple[int, int, int]:
    """unit, instance (checked against the vehicle, or 0/1 for the GPS) and target of a fail / clear event."""
    unit, instance = v["unit"], v["instance"]
    if unit == FAILURE_UNITS["gps"] and instance not in (0, 1):
        raise r.error("instance", f"must be 0 or 1 for the GPS (got {instance})")
    if unit != FAILURE_UNITS["gps"] and not 0 <= instance <= r.vehicle.n_thrusters:
        raise r.error("instance", f"must be 0 (all) or a thruster number 1..{r.vehicle.n_thrusters} of "
                                  f"{r.vehicle.name} (got {instance})")
    return unit, instance, (0 if v["target"] is None else v["target"])


# The factor each failure type needs (none: the key is refused); the GPS's WRONG factor is an offset in m.
_FACTORS = {"wrong": _Num(0.0, WRONG_FACTOR_MAX), "slow": _Num(0.0, SLOW_FACTOR_MAX, low_open=True)}  # the plant's
_GPS_FACTORS = {"wrong": _Num(-GPS_OFFSET_MAX_M, GPS_OFFSET_MAX_M)}


def factor_problem(kind: str, factor: float, *, gps: bool = False) -> str | None:
    """Why ``factor`` cannot be the factor of a ``kind`` failure ("wrong" or "slow"; ``gps``: the GPS's north
    offset), or None: its range, checked on the value MAV_CMD_INJECT_FAILURE's 32-bit parameter carries (1e-50
    travels as 0, outside a slow failure's (0, 1])."""
    spec = (_GPS_FACTORS if gps else _FACTORS)[kind]
    sent = as_float32(factor)
    above_low = sent > spec.low if spec.low_open else sent >= spec.low
    if above_low and sent <= spec.high:
        return None
    as_sent = f"{factor:g}, {sent:g} as the command's 32-bit float"
    got = f"{factor:g}" if sent == factor or math.isnan(factor) else as_sent
    return f"must be in {'(' if spec.low_open else '['}{spec.low:g}, {spec.high:g}] (got {got})"


def _build_fail(r: _EventReader, v: dict[str, object]) -> AcmEvent:
    unit, instance, target = _failure_target(r, v)
    kind = {code: name for name, code in FAILURE_TYPES.items()}[v["type"]]
    gps = unit == FAILURE_UNITS["gps"]
    if gps and kind not in ("off", "wrong"):
        raise r.error("type", "a GPS failure is off or wrong (factor = north offset in m)")
    factors = _GPS_FACTORS if gps else _FACTORS
    if kind in factors:
        if "factor" not in r.raw:
            raise r.error("factor", f"missing key (required for type {kind})")
        factor = r.read("factor", float)
        problem = factor_problem(kind, factor, gps=gps)  # the range, on the value the command carries
        if problem is not None:
            raise r.error("factor", problem)
    elif "factor" in r.raw:
        raise r.error("factor", "only meaningful for type wrong or slow")
    else:
        factor = 0.0
    return FailureEvent(t_s=r.t_s, unit=unit, failure_type=v["type"], instance=instance, factor=factor, target=target)


def _build_clear(r: _EventReader, v: dict[str, object]) -> AcmEvent:
    unit, instance, target = _failure_target(r, v)
    return FailureEvent(t_s=r.t_s, unit=unit, failure_type=FAILURE_TYPES["ok"], instance=instance, factor=0.0,
                        target=target)


_DEG = math.pi / 180.0
FLIGHT_PATH_LIMIT_DEG = 90.0  # |lambda_deg| of a velocity event (vtol-gcs setpoint velocity --lambda-deg too)
_RATE = _Num(0.0, MAX_RATE_M_PER_S, low_open=True)
_SPEED = _Num(-MAX_SPEED_M_PER_S, MAX_SPEED_M_PER_S)
_FAILURE_KEYS: dict[str, _Spec] = {"unit": FAILURE_UNITS, "instance": int, "target": FAILURE_TARGETS}
_EVENT_KINDS: dict[str, _EventKind] = {
    "position": _EventKind({"x_m": _Num(-MAX_ABS_X_M, MAX_ABS_X_M), "h_m": _Num(-MAX_ABS_H_M, MAX_ABS_H_M),
                            "x_rate_m_per_s": _RATE, "h_rate_m_per_s": _RATE}, (), _build_position),
    "velocity": _EventKind({"vx_m_per_s": _SPEED, "vz_m_per_s": _SPEED, "v_m_per_s": _SPEED,
                            "lambda_deg": _Num(-FLIGHT_PATH_LIMIT_DEG, FLIGHT_PATH_LIMIT_DEG, to_si=_DEG)},
                           (), _build_velocity),
    "pitch": _EventKind({"theta_deg": _Num(-90.0, 90.0, to_si=_DEG),
                         "rate_rad_per_s": _Num(0.0, MAX_PITCH_RATE_RAD_PER_S, low_open=True),
                         "rate_deg_per_s": _Num(0.0, math.degrees(MAX_PITCH_RATE_RAD_PER_S), low_open=True,
                                                to_si=_DEG)},
                        ("theta_deg",), _build_pitch),
    "mode": _EventKind({"mode": CUSTOM_MODES}, ("mode",), lambda r, v: ModeEvent(t_s=r.t_s, mode=v["mode"]),
                       at_zero_only="mode events are only allowed at t_s = 0 (DO_SET_MODE is not timed)"),
    "fail": _EventKind({**_FAILURE_KEYS, "type": {k: c for k, c in FAILURE_TYPES.items() if k != "ok"},
                        "factor": None}, ("unit", "instance", "type"), _build_fail),
    "clear": _EventKind(_FAILURE_KEYS, ("unit", "instance"), _build_clear),
    "param": _EventKind({"name": str, "value": _Num(-1.0e9, 1.0e9)}, ("name", "value"), _build_param,
                        at_zero_only="param events are only allowed at t_s = 0 (PARAM_SET is not timed)"),
}
"""Every ACM event kind: its keys and how each is read, the keys it needs, and its builder (module docstring)."""


def accepted_keys() -> dict[str, frozenset[str]]:
    """Every key an ACM file may hold, per table: ``acm``, ``initial``, ``final``, ``event`` (the keys of every
    event) and ``event.KIND`` (the keys of that kind); docs/formats.md is checked against it."""
    keys = {"acm": frozenset(_ACM_KEYS), "initial": frozenset(_INITIAL_KEYS),
            "final": frozenset(set(_FINAL_KEYS) | {tol for _, tol, _ in _FINAL_KEYS.values()}),
            "event": frozenset({"t_s", "kind"})}
    keys.update({f"event.{name}": frozenset(kind.keys) for name, kind in _EVENT_KINDS.items()})
    return keys


def _parse_event(path: Path, where: str, raw: dict, duration_s: float, vehicle: VehicleFile) -> AcmEvent:
    """One ``[[event]]`` table, read by its kind's entry in :data:`_EVENT_KINDS`."""
    name = _typed(path, f"{where}.kind", raw, "kind", str)
    if name not in _EVENT_KINDS:
        raise AcmError(path, f"{where}.kind", f"unknown kind {name!r} (known: {', '.join(_EVENT_KINDS)})")
    kind = _EVENT_KINDS[name]
    _keys(path).only(raw, where, set(kind.keys) | {"t_s", "kind"})
    t_s = _number(path, f"{where}.t_s", raw, "t_s", low=0.0, high=duration_s)
    if abs(t_s * 1000.0 - round(t_s * 1000.0)) > 1e-6:
        raise AcmError(path, f"{where}.t_s", f"must be a whole number of milliseconds (got {t_s})")
    if kind.at_zero_only and t_s != 0.0:
        raise AcmError(path, f"{where}.t_s", kind.at_zero_only)
    reader = _EventReader(path, where, raw, t_s, vehicle)
    reader.need(*kind.required)
    values = {key: reader.read(key, spec) if key in raw and spec is not None else None
              for key, spec in kind.keys.items()}
    return kind.build(reader, values)


def _parse_final(path: Path, raw: object) -> tuple[FinalTarget, ...]:
    allowed = set(_FINAL_KEYS) | {tol for _, tol, _ in _FINAL_KEYS.values()}
    _keys(path).checked_table(raw, "final", allowed)
    targets: list[FinalTarget] = []
    for key, (channel, tol_key, scale) in _FINAL_KEYS.items():
        if key not in raw and tol_key not in raw:
            continue
        if key not in raw:
            raise AcmError(path, f"final.{tol_key}", f"given without final.{key}")
        if tol_key not in raw:
            raise AcmError(path, f"final.{key}", f"needs a tolerance final.{tol_key}")
        value = _number(path, f"final.{key}", raw, key, low=-MAX_ABS_X_M, high=MAX_ABS_X_M)
        tol = _number(path, f"final.{tol_key}", raw, tol_key, low=0.0, high=MAX_ABS_X_M, low_open=True)
        targets.append(FinalTarget(channel=channel, value=value * scale, tolerance=tol * scale))
    return tuple(targets)


def velocity_from_polar(v_m_per_s: float, lambda_rad: float) -> tuple[float, float]:
    """Inertial NED velocity of airspeed V along flight-path angle lambda: vx = V cos, vz = -V sin."""
    return v_m_per_s * math.cos(lambda_rad), -v_m_per_s * math.sin(lambda_rad)
