"""Physical actuator failures: OFF / STUCK / WRONG / SLOW per actuator, OK to clear.

Codes are MAVLink's FAILURE_TYPE (OK 0, OFF 1, STUCK 2, WRONG 4, SLOW 5); units are MAVLink's
FAILURE_UNIT_SYSTEM_MOTOR (101, a thrust) and FAILURE_UNIT_SYSTEM_SERVO (102, a tilt); the instance is the
1-based thruster number, 0 = all thrusters. Actuators are ordered as u = [T_1..T_n, Gamma_1..Gamma_n].

Each actuator has an internal state (the actuator's own position and rate, stepped by ``sitl.actuators``);
that position is what the plant *measures* and reports (ACTUATOR_OUTPUT_STATUS). The *physical* value the rigid
body feels is derived from it by the plant's kernel (:func:`sitl.step_kernel.physical_rows`, from this table's code,
factor and anchor). What each failure does:

OFF, thrust
    The fan produces 0 N and its measured thrust reads 0: its state is set to 0 (rate 0) and held there.
OFF, tilt
    The servo is unpowered: it behaves as STUCK at its current position (the code still reads OFF).
STUCK
    The actuator holds the position it has at the moment of injection (rate 0), whatever it is commanded.
WRONG (factor k >= 0)
    Effectiveness scaled, the feedback unaware (MAVLink's "unit reports wrong values": the reading is the
    actuator's nominal output, the physics differs). Thrust: force = k * measured thrust. Tilt: the achieved
    angle change is scaled about the position at injection, Gamma_phys = Gamma_0 + k (Gamma - Gamma_0) (clipped
    into the tilt limits), Gamma the measured servo position: a slipping linkage downstream of the servo's
    sensor. Position and rate limits keep acting on the measured servo position.
SLOW (factor k in (0, 1])
    The rate limit is multiplied by k.
OK
    Clears the failure; the actuator resumes from where it physically is. For a tilt leaving WRONG that means
    its state is first moved to the physical angle (and its rate scaled by k), so the physics is continuous and
    the reading jumps to the truth; a fan leaving OFF spins up from 0; a STUCK actuator moves on from where it
    stuck. Any new injection replaces the previous failure of that actuator with the same "from where it
    physically is" rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

import numpy as np

from plumbing.arrays import readonly
from plumbing.failure_factors import SLOW_FACTOR_MAX, WRONG_FACTOR_MAX

__all__ = [
    "FailureKind",
    "FailureUnit",
    "FailureError",
    "UnsupportedFailureError",
    "FailureInstanceError",
    "FailureFactorError",
    "FailureTable",
    "WRONG_FACTOR_MAX",
    "parse_unit",
    "parse_kind",
    "target_indices",
    "inject",
]

class FailureKind(IntEnum):
    """MAVLink FAILURE_TYPE values the plant supports."""

    OK = 0
    OFF = 1
    STUCK = 2
    WRONG = 4
    SLOW = 5


class FailureUnit(IntEnum):
    """MAVLink FAILURE_UNIT values the plant supports."""

    THRUST = 101  # FAILURE_UNIT_SYSTEM_MOTOR
    TILT = 102    # FAILURE_UNIT_SYSTEM_SERVO


_OFF = int(FailureKind.OFF)
_STUCK = int(FailureKind.STUCK)
_SLOW = int(FailureKind.SLOW)


class FailureError(ValueError):
    """An injection request the plant refuses (nothing is changed)."""


class UnsupportedFailureError(FailureError):
    """Unknown or unsupported unit or failure type (MAV_RESULT_UNSUPPORTED)."""


class FailureInstanceError(FailureError):
    """Instance outside 0..n (MAV_RESULT_DENIED)."""


class FailureFactorError(FailureError):
    """WRONG / SLOW factor out of range or not finite (MAV_RESULT_DENIED)."""


UNIT_NAMES = {unit.name.lower(): unit for unit in FailureUnit}  # "thrust", "tilt"
KIND_NAMES = {kind.name.lower(): kind for kind in FailureKind}  # "ok", "off", "stuck", "wrong", "slow"


def failure_label(unit: int, kind: int) -> str:
    """``UNIT:TYPE`` as a user writes it (``tilt:stuck``), a number where the code has no name."""

    def name(enum: type[IntEnum], code: int) -> str:
        try:
            return enum(code).name.lower()
        except ValueError:
            return str(code)

    return f"{name(FailureUnit, unit)}:{name(FailureKind, kind)}"


def parse_unit(unit: str | int) -> FailureUnit:
    """``"thrust"`` / ``"tilt"`` (any case) or 101 / 102 -> :class:`FailureUnit`."""
    if isinstance(unit, str):
        key = unit.strip().lower()
        if key in UNIT_NAMES:
            return UNIT_NAMES[key]
        raise UnsupportedFailureError(f"unknown failure unit {unit!r} (thrust, tilt, 101 or 102)")
    if isinstance(unit, bool) or not isinstance(unit, (int, np.integer)):
        raise UnsupportedFailureError(f"failure unit must be a name or an integer (got {unit!r})")
    try:
        return FailureUnit(int(unit))
    except ValueError as error:
        raise UnsupportedFailureError(f"unsupported failure unit {unit} (101 thrust, 102 tilt)") from error


def parse_kind(kind: str | int) -> FailureKind:
    """A :class:`FailureKind`, its name (any case) or its MAVLink number -> :class:`FailureKind`."""
    if isinstance(kind, str):
        try:
            return FailureKind[kind.strip().upper()]
        except KeyError as error:
            raise UnsupportedFailureError(f"unknown failure type {kind!r} (ok, off, stuck, wrong, slow)") from error
    if isinstance(kind, bool) or not isinstance(kind, (int, np.integer)):
        raise UnsupportedFailureError(f"failure type must be a name or an integer (got {kind!r})")
    try:
        return FailureKind(int(kind))
    except ValueError as error:
        raise UnsupportedFailureError(
            f"unsupported failure type {kind} (0 OK, 1 OFF, 2 STUCK, 4 WRONG, 5 SLOW)") from error


def target_indices(unit: FailureUnit, instance: int, n_thrusters: int) -> np.ndarray:
    """Actuator indices (ordered as u) addressed by a unit and a 1-based instance (0 = all thrusters)."""
    if isinstance(instance, bool) or not isinstance(instance, (int, np.integer)):
        raise FailureInstanceError(f"instance must be an integer (got {instance!r})")
    if not 0 <= instance <= n_thrusters:
        raise FailureInstanceError(f"instance must be 0 (all) or 1..{n_thrusters} (got {instance})")
    offset = 0 if unit is FailureUnit.THRUST else n_thrusters
    if instance == 0:
        return np.arange(offset, offset + n_thrusters)
    return np.array([offset + int(instance) - 1])


def _check_factor(kind: FailureKind, factor: float) -> float:
    if kind not in (FailureKind.WRONG, FailureKind.SLOW):
        return 1.0
    if isinstance(factor, bool) or not isinstance(factor, (int, float, np.floating, np.integer)):
        raise FailureFactorError(f"factor must be a number (got {factor!r})")
    value = float(factor)
    if not math.isfinite(value):
        raise FailureFactorError(f"factor must be finite (got {value})")
    if kind is FailureKind.WRONG and not 0.0 <= value <= WRONG_FACTOR_MAX:
        raise FailureFactorError(f"WRONG factor must be in [0, {WRONG_FACTOR_MAX:g}] (got {value})")
    if kind is FailureKind.SLOW and not 0.0 < value <= SLOW_FACTOR_MAX:
        raise FailureFactorError(f"SLOW factor must be in (0, {SLOW_FACTOR_MAX:g}] (got {value})")
    return value


@dataclass(frozen=True, eq=False)
class FailureTable:
    """The failure of every actuator (immutable; :func:`inject` returns a new table).

    Attributes
    ----------
    n_thrusters
        n; the table has 2n entries ordered as u.
    code
        (2n,) int8 MAVLink FAILURE_TYPE per actuator (0 = healthy).
    factor
        (2n,) WRONG / SLOW factor (1 where unused).
    anchor
        (2n,) measured position at the moment of injection (the WRONG tilt's pivot).
    """

    n_thrusters: int
    code: np.ndarray
    factor: np.ndarray
    anchor: np.ndarray

    @classmethod
    def healthy(cls, n_thrusters: int) -> FailureTable:
        """No failure on any of the 2n actuators."""
        if n_thrusters < 1:
            raise ValueError(f"n_thrusters must be >= 1 (got {n_thrusters})")
        m = 2 * n_thrusters
        return cls(n_thrusters, readonly(np.zeros(m, dtype=np.int8)), readonly(np.ones(m)),
                   readonly(np.zeros(m)))

    @cached_property
    def _hold(self) -> np.ndarray:
        return readonly((self.code == _STUCK) | (self.code == _OFF))

    @cached_property
    def _rate_scale(self) -> np.ndarray:
        return readonly(np.where(self.code == _SLOW, self.factor, 1.0))

    def hold_mask(self) -> np.ndarray:
        """(2n,) bool, read-only: actuators that hold their position (STUCK, and OFF of either unit)."""
        return self._hold

    def rate_scale(self) -> np.ndarray:
        """(2n,) read-only factor on the rate limit (SLOW), 1 elsewhere."""
        return self._rate_scale


def inject(
    table: FailureTable,
    unit: str | int,
    kind: str | int,
    instance: int,
    factor: float,
    position: np.ndarray,
    velocity: np.ndarray,
    physical: np.ndarray,
) -> tuple[FailureTable, np.ndarray, np.ndarray, np.ndarray]:
    """Apply one injection request (module docstring) and return the new failure table and actuator state.

    Parameters
    ----------
    table
        Current failures.
    unit, kind, instance, factor
        The request: unit ``"thrust"``/``"tilt"``/101/102, FAILURE_TYPE (number, name or FailureKind),
        1-based thruster (0 = all), WRONG / SLOW factor (ignored for other types).
    position, velocity
        (2n,) current measured actuator state.
    physical
        (2n,) the physical values of ``position`` under ``table`` (:func:`sitl.step_kernel.physical_rows`): where a
        WRONG tilt resumes from.

    Returns
    -------
    (table, position, velocity, indices)
        The new table, the new actuator state (copies) and the indices addressed.

    Raises
    ------
    UnsupportedFailureError, FailureInstanceError, FailureFactorError
        Bad request; nothing is changed.
    """
    unit_value = parse_unit(unit)
    kind_value = parse_kind(kind)
    indices = target_indices(unit_value, instance, table.n_thrusters)
    factor_value = _check_factor(kind_value, factor)
    # Resume from where the actuator physically is (only a WRONG tilt differs from its reading).
    physical_now = np.asarray(physical, dtype=float)
    new_position = np.array(position, dtype=float)
    new_velocity = np.array(velocity, dtype=float)
    code = table.code.copy()
    factors = table.factor.copy()
    anchor = table.anchor.copy()
    for j in indices:
        if j >= table.n_thrusters and code[j] == FailureKind.WRONG:
            new_position[j] = physical_now[j]
            new_velocity[j] *= factors[j]
        if kind_value is FailureKind.OFF and j < table.n_thrusters:
            new_position[j] = 0.0
        if kind_value in (FailureKind.OFF, FailureKind.STUCK):
            new_velocity[j] = 0.0
        code[j] = int(kind_value)
        factors[j] = factor_value
        anchor[j] = new_position[j]
    new_table = FailureTable(table.n_thrusters, readonly(code), readonly(factors), readonly(anchor))
    return new_table, new_position, new_velocity, indices
