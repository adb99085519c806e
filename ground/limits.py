"""The FCS's setpoint ranges on the ground side: setpoints and ACM files are checked before they are sent.

The FCS still enforces its Table 2 limits (it refuses an out-of-range setpoint with a reason); the ground checks
them first so that a bad setpoint or ACM fails before anything flies, with the reason (docs/decisions/ground.md
GND-3). Where the ranges come from:

- ``vtol-sim``: from the FCS config file it passes to the FCS, read by the FCS's own loader
  (``python -m fcs.limits``, a process: the packages never import one another), which also refuses a bad
  ``--fcs-config`` before any process starts. Its answer for a good file is cached by content
  (:func:`cache_key`: the two files, the FCS's sources, the interpreter), so the loader runs once per distinct
  input, not once per run (docs/decisions/ground.md GND-4);
- ``vtol-gcs``: from the read-only ``LIM_*`` parameters the FCS publishes.

Rates are not checked: the FCS clips a ramp rate to its limit (with a note) rather than refusing it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

from ground.acm import Acm, AcmEvent, PitchEvent, PositionEvent, VelocityEvent

__all__ = ["CACHE_DIR", "LIMIT_PARAMS", "LimitsError", "SetpointLimits", "cache_key", "check_acm", "first_problem",
           "from_fcs_config", "from_params", "setpoint_problem"]

LIMIT_PARAMS = ("LIM_ALT_MIN_M", "LIM_ALT_MAX_M", "LIM_PITCH_DEG", "LIM_V_MIN", "LIM_V_MAX", "LIM_FPA_MIN_DEG",
                "LIM_FPA_MAX_DEG")
"""The read-only parameters the FCS publishes its setpoint ranges under (fcs/limits.py)."""

_REPO = Path(__file__).resolve().parent.parent
CACHE_DIR = Path(__file__).resolve().parent / "__pycache__" / "fcs_limits"
"""Where :func:`from_fcs_config` keeps the loader's answers, one JSON file per :func:`cache_key`."""
_TOLERANCE = 1e-9  # relative, as the FCS's own range check (a limit given in degrees survives the round trip)


class LimitsError(ValueError):
    """The FCS config could not be read (the message is the FCS's one line), or the limits are malformed."""


@dataclass(frozen=True)
class SetpointLimits:
    """The FCS's setpoint ranges (Table 2), and where they were read."""

    altitude_min_m: float
    altitude_max_m: float
    pitch_limit_deg: float
    airspeed_min_m_per_s: float
    airspeed_max_m_per_s: float
    flight_path_min_deg: float
    flight_path_max_deg: float
    source: str


def _from_values(values: dict[str, float], source: str) -> SetpointLimits:
    missing = [name for name in LIMIT_PARAMS if name not in values]
    if missing:
        raise LimitsError(f"{source}: no {', '.join(missing)}")
    v = [float(values[name]) for name in LIMIT_PARAMS]
    if not all(math.isfinite(x) for x in v):
        raise LimitsError(f"{source}: non-finite limit in {dict(zip(LIMIT_PARAMS, v))}")
    return SetpointLimits(*v, source=source)


def from_params(read: Callable[[str], float], source: str = "the FCS's LIM_* parameters") -> SetpointLimits:
    """The limits from the FCS's read-only ``LIM_*`` parameters (``read(name)`` returns a value)."""
    return _from_values({name: read(name) for name in LIMIT_PARAMS}, source)


def cache_key(config: Path, vehicle: Path, sources: Path = _REPO / "fcs") -> str:
    """What the FCS's loader answers for ``config`` and ``vehicle`` depends on: the bytes of both files, every
    Python source of the FCS package under ``sources`` (name and bytes), and the interpreter that runs it; the
    SHA-256 of all of them, in hex. Raises OSError when a file cannot be read."""
    digest = hashlib.sha256()
    for part in (sys.executable, sys.version, config.read_bytes(), vehicle.read_bytes()):
        data = part.encode() if isinstance(part, str) else part
        digest.update(len(data).to_bytes(8, "little") + data)
    for path in sorted(sources.rglob("*.py")):
        for data in (path.relative_to(sources).as_posix().encode(), path.read_bytes()):
            digest.update(len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


def _cached(path: Path) -> dict[str, float] | None:
    """The values stored at ``path``, or None when there are none or they are not a complete set of finite limits
    (then the loader runs and the file is written again)."""
    try:
        values = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(values, dict) or set(values) != set(LIMIT_PARAMS):
        return None
    if not all(isinstance(values[name], float) and math.isfinite(values[name]) for name in LIMIT_PARAMS):
        return None
    return values


def _store(path: Path, values: dict[str, float]) -> None:
    """Write ``values`` to ``path`` atomically (a temporary file renamed over it, so a reader never sees half of
    it); a cache that cannot be written is only a cache: nothing is raised."""
    temporary: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.stem, suffix=".tmp")
        with os.fdopen(fd, "w") as stream:
            json.dump(values, stream)
        os.replace(temporary, path)
    except OSError:
        if temporary is not None:
            with contextlib.suppress(OSError):
                os.unlink(temporary)


def from_fcs_config(config: Path, vehicle: Path, *, timeout_s: float = 60.0,
                    cache_dir: Path | None = CACHE_DIR) -> SetpointLimits:
    """The limits of FCS config ``config``, read by the FCS's loader (``python -m fcs.limits``).

    A good file's answer is kept in ``cache_dir`` under its :func:`cache_key` and read from there while nothing it
    depends on changes (None: always run the loader). A file the loader refuses is never cached.

    Raises
    ------
    LimitsError
        With the FCS's one-line reason when it refuses the file (an unknown key, a missing file, ...).
    """
    source = str(config)
    # The loader runs in the repository (cwd): a relative name is the caller's, so both are resolved here, for the
    # key and for the loader alike
    config, vehicle = Path(config).resolve(), Path(vehicle).resolve()
    stored: Path | None = None
    if cache_dir is not None:
        try:
            stored = cache_dir / f"{cache_key(config, vehicle)}.json"
        except OSError:
            stored = None  # an unreadable file: the loader says what is wrong with it
        values = _cached(stored) if stored is not None else None
        if values is not None:
            return _from_values(values, source)
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_REPO) + os.pathsep + env.get("PYTHONPATH", "")
    done = subprocess.run([sys.executable, "-m", "fcs.limits", "--config", str(config), "--vehicle", str(vehicle)],
                          capture_output=True, text=True, timeout=timeout_s, env=env, cwd=_REPO, check=False)
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        raise LimitsError(f"--fcs-config: {lines[-1]}" if lines else f"python -m fcs.limits exited {done.returncode}")
    try:
        values = json.loads(done.stdout)
    except json.JSONDecodeError as exc:
        raise LimitsError(f"python -m fcs.limits printed no JSON: {exc}") from None
    limits = _from_values(values, source)
    if stored is not None:
        _store(stored, {name: float(values[name]) for name in LIMIT_PARAMS})
    return limits


def _outside(value: float, low: float, high: float) -> bool:
    tol = _TOLERANCE * max(abs(low), abs(high), 1.0)
    return value < low - tol or value > high + tol


def setpoint_problem(limits: SetpointLimits, event: AcmEvent) -> str | None:
    """Why the FCS would refuse setpoint ``event`` (None when it is within the limits)."""
    src = limits.source
    if isinstance(event, PositionEvent) and event.h_m is not None:
        if _outside(event.h_m, limits.altitude_min_m, limits.altitude_max_m):
            return (f"altitude {event.h_m:g} m outside [{limits.altitude_min_m:g}, {limits.altitude_max_m:g}] m "
                    f"({src})")
    elif isinstance(event, PitchEvent):
        theta_deg = math.degrees(event.theta_rad)
        if _outside(theta_deg, -limits.pitch_limit_deg, limits.pitch_limit_deg):
            return f"pitch {theta_deg:g} deg outside [-{limits.pitch_limit_deg:g}, {limits.pitch_limit_deg:g}] deg ({src})"
    elif isinstance(event, VelocityEvent):
        vx, vz = event.vx_m_per_s, event.vz_m_per_s
        if vx == 0.0 and vz == 0.0:
            return None
        sign = 1.0 if vx >= 0.0 else -1.0  # as the FCS: V = sign(vx) |v|, lambda = atan(-vz / |vx|) (docs/decisions/fcs-loop.md FCS-3)
        airspeed = sign * math.hypot(vx, vz)
        flight_path_deg = math.degrees(math.atan2(-vz * sign, abs(vx)))
        if _outside(airspeed, limits.airspeed_min_m_per_s, limits.airspeed_max_m_per_s):
            return (f"airspeed {airspeed:g} m/s outside [{limits.airspeed_min_m_per_s:g}, "
                    f"{limits.airspeed_max_m_per_s:g}] m/s ({src})")
        if _outside(flight_path_deg, limits.flight_path_min_deg, limits.flight_path_max_deg):
            return (f"flight-path angle {flight_path_deg:g} deg outside [{limits.flight_path_min_deg:g}, "
                    f"{limits.flight_path_max_deg:g}] deg ({src})")
    return None


def check_acm(acm: Acm, limits: SetpointLimits) -> list[str]:
    """Every setpoint event of ``acm`` the FCS would refuse: ``event[i] (kind at t s): reason`` lines."""
    problems: list[str] = []
    for i, event in enumerate(acm.events):
        reason = setpoint_problem(limits, event)
        if reason is not None:
            kind = type(event).__name__.removesuffix("Event").lower()
            problems.append(f"{acm.path}: event[{i}] ({kind} at t = {event.t_s:g} s): {reason}")
    return problems


def first_problem(acm: Acm, limits: SetpointLimits) -> str | None:
    """The first line of :func:`check_acm` and how many more, or None."""
    problems: Sequence[str] = check_acm(acm, limits)
    if not problems:
        return None
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return problems[0] + more
