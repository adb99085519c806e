"""The FCS's parameters as a table of names, ranges and kinds (docs/architecture.md §5), and the check of a value.

Here, in the shared package, so that the ground station judges a PARAM_SET (``vtol-gcs param set``, an ACM's
``param`` event) with the FCS's own rules before it sends anything: the FCS holds the values and answers the
PARAM_* protocol (:mod:`fcs.params`, :mod:`fcs.mavlink.param_service`) and stays the authority.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plumbing.float32 import as_float32
from plumbing.methods import CODE_LIMIT, METHOD_BY_CODE, METHOD_CODES, METHOD_NAMES
from plumbing.pilot_limits import LIMIT_PARAMS

__all__ = ["ParamError", "ParamSpec", "PARAM_SPECS", "PARAM_BY_NAME", "method_code", "method_name",
           "checked_value", "check_set"]


def method_code(method: str) -> int:
    """CA_METHOD code of an allocator method name (:mod:`plumbing.methods`)."""
    if method not in METHOD_CODES:
        raise ParamError(f"unknown allocator method {method!r} (one of {', '.join(METHOD_NAMES)})")
    return METHOD_CODES[method]


def method_name(code: float) -> str:
    """Allocator method name of a CA_METHOD code (:mod:`plumbing.methods`)."""
    i = int(code)
    if i != code or i not in METHOD_BY_CODE:
        known = ", ".join(f"{c} {name}" for c, name in METHOD_BY_CODE.items())
        raise ParamError(f"CA_METHOD must be the code of a registered allocator ({known}) (got {code:g})")
    return METHOD_BY_CODE[i]


class ParamError(ValueError):
    """A parameter request was refused; the message is the reason (fits a STATUSTEXT)."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), inclusive range, integer-valued or not, read-only or not."""

    name: str
    min_value: float
    max_value: float
    integer: bool = False
    read_only: bool = False
    description: str = ""


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("CA_METHOD", 0, CODE_LIMIT - 1, integer=True,
              description="allocator: " + ", ".join(f"{code} {name}" for code, name in METHOD_BY_CODE.items())),
    ParamSpec("CA_IMAX", 1, 100, integer=True, description="active-set iteration budget i_max"),
    ParamSpec("CA_GAMMA", 1.0, 1.0e9, description="primary-objective weight gamma"),
    ParamSpec("CA_WV_FX", 1.0e-3, 1.0e3, description="Wv entry of F_X"),
    ParamSpec("CA_WV_FZ", 1.0e-3, 1.0e3, description="Wv entry of F_Z"),
    ParamSpec("CA_WV_M", 1.0e-3, 1.0e3, description="Wv entry of the pitch moment M"),
    ParamSpec("CA_CF_GAIN", 0.0, 1.0, description="CA2/CA3 complementary-filter gain"),
    ParamSpec("CA_PRIORITY", 0, 1, integer=True, description="priority: 0 weighted (Wv), 1 strict (strict_order)"),
    ParamSpec("NDI_K_U", 0.01, 20.0, description="NDI gain on u (1/s)"),
    ParamSpec("NDI_K_W", 0.01, 20.0, description="NDI gain on w (1/s)"),
    ParamSpec("NDI_K_Q", 0.01, 20.0, description="NDI gain on q (1/s)"),
    ParamSpec("OUT_K_HP", 1.0e-4, 20.0, description="altitude P gain (1/s)"),
    ParamSpec("OUT_K_HI", 1.0e-4, 10.0, description="altitude I gain (1/s^2)"),
    ParamSpec("OUT_K_THP", 1.0e-4, 20.0, description="pitch P gain (1/s)"),
    ParamSpec("OUT_K_XP", 1.0e-4, 20.0, description="x-position P gain (1/s)"),
    ParamSpec("OUT_K_XI", 1.0e-4, 10.0, description="x-position I gain (1/s^2)"),
    ParamSpec("FS_GCS_TIMEOUT_S", 0.5, 3600.0,
              description="ground link lost after this long without a ground HEARTBEAT (s; fcs.failsafe)"),
    ParamSpec("SP_QUEUED", 0, 1.0e6, integer=True, read_only=True, description="setpoints waiting"),
    # The Table 2 setpoint ranges in force (configs/fcs.toml), published so a ground station can check first.
    *(ParamSpec(p.name, p.min_value, p.max_value, read_only=True, description=p.description) for p in LIMIT_PARAMS),
)
"""Every parameter, in PARAM_VALUE index order."""

PARAM_BY_NAME: dict[str, ParamSpec] = {spec.name: spec for spec in PARAM_SPECS}


def checked_value(spec: ParamSpec, value: float, *, registered_methods: bool = True) -> float:
    """``value`` for ``spec`` as it would be stored: finite, an integer where one is needed, inside the range (a
    value that rounds to a bound in float32, as the wire carries it, is the bound), CA_METHOD a registered
    allocator's code (of this process's registry; not checked without ``registered_methods``). Raises
    :class:`ParamError` with the reason."""
    v = float(value)
    if not math.isfinite(v):
        raise ParamError(f"{spec.name}: must be finite (got {value})")
    if spec.integer:
        if v != round(v):
            raise ParamError(f"{spec.name}: must be an integer (got {value})")
        v = float(round(v))
    # The wire carries REAL32: accept a value that rounds to a bound in float32.
    lo = as_float32(spec.min_value)
    hi = as_float32(spec.max_value)
    if not (min(lo, spec.min_value) <= v <= max(hi, spec.max_value)):
        raise ParamError(f"{spec.name}: must be in [{spec.min_value:g}, {spec.max_value:g}] (got {value:g})")
    if spec.name == "CA_METHOD" and registered_methods:
        method_name(v)  # a registered allocator's code (plumbing.methods), not any integer of the range
    return min(max(v, spec.min_value), spec.max_value)


def check_set(name: str, value: float, specs: dict[str, ParamSpec] = PARAM_BY_NAME, *,
              registered_methods: bool = True) -> float:
    """Validate a PARAM_SET of ``name`` to ``value``, judged as the wire carries it (:func:`as_float32`: what the
    FCS receives, so a received value is judged as it is); the value that would be stored. ``registered_methods=False`` leaves CA_METHOD's code to the FCS (its
    plug-ins may not be this process's).

    Raises
    ------
    ParamError
        Unknown name, read-only, non-finite, non-integer where an integer is needed, or out of range.
    """
    spec = specs.get(name)
    if spec is None:
        raise ParamError(f"unknown parameter {name!r}")
    if spec.read_only:
        raise ParamError(f"{name}: read-only")
    checked = checked_value(spec, as_float32(value), registered_methods=registered_methods)
    if name == "CA_METHOD" and registered_methods:
        method_name(checked)  # a code inside the range that names no method is refused too
    return checked
