"""Setpoints from the ground and the timed queue that holds them until their effect time.

Setpoints carry their effect time in FCS time (docs/architecture.md §5: ``time_boot_ms``, 0 = at once). The
queue releases them in effect-time order, ties in arrival order. A setpoint that is malformed (non-finite
field, nothing to do) is refused when it is built or pushed, and refusing changes nothing. Range checks
against the pilot-command limits belong to the control laws, which apply a setpoint when it is due.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from typing import Callable, Generic, TypeVar, Union

from fcs.control import ControlMode

__all__ = [
    "SetpointError",
    "PositionSetpoint",
    "VelocitySetpoint",
    "PitchSetpoint",
    "ModeRequest",
    "Setpoint",
    "Timed",
    "TimedQueue",
    "MAX_EFFECT_AHEAD_S",
]

MAX_EFFECT_AHEAD_S = 3600.0
"""How far ahead of the FCS's time an uploaded effect time may lie (s); later ones are refused on receipt."""


class SetpointError(ValueError):
    """A setpoint or queue entry was refused; the reason is the message. Nothing was changed."""


def _finite_or_none(name: str, value: float | None) -> None:
    if value is not None and not math.isfinite(value):
        raise SetpointError(f"{name} must be finite (got {value})")


def _nonneg_or_none(name: str, value: float | None) -> None:
    _finite_or_none(name, value)
    if value is not None and value < 0.0:
        raise SetpointError(f"{name} is a magnitude and must be >= 0 (got {value})")


@dataclass(frozen=True)
class PositionSetpoint:
    """Position-mode target: x and/or altitude, optionally the ramp rate to approach each at (magnitudes)."""

    x_m: float | None = None
    h_m: float | None = None
    x_rate_m_per_s: float | None = None
    h_rate_m_per_s: float | None = None

    def __post_init__(self) -> None:
        _finite_or_none("x_m", self.x_m)
        _finite_or_none("h_m", self.h_m)
        _nonneg_or_none("x_rate_m_per_s", self.x_rate_m_per_s)
        _nonneg_or_none("h_rate_m_per_s", self.h_rate_m_per_s)
        if self.x_m is None and self.h_m is None:
            raise SetpointError("position setpoint with neither x nor altitude")
        if self.x_m is None and self.x_rate_m_per_s is not None:
            raise SetpointError("x ramp rate given without an x target")
        if self.h_m is None and self.h_rate_m_per_s is not None:
            raise SetpointError("altitude ramp rate given without an altitude target")


@dataclass(frozen=True)
class VelocitySetpoint:
    """Velocity-mode target: inertial velocity (NED x-z plane: vz positive down)."""

    vx_m_per_s: float
    vz_m_per_s: float

    def __post_init__(self) -> None:
        _finite_or_none("vx_m_per_s", self.vx_m_per_s)
        _finite_or_none("vz_m_per_s", self.vz_m_per_s)


@dataclass(frozen=True)
class PitchSetpoint:
    """Pitch target, optionally the ramp rate (magnitude) to approach it at."""

    theta_rad: float
    rate_rad_per_s: float | None = None

    def __post_init__(self) -> None:
        _finite_or_none("theta_rad", self.theta_rad)
        _nonneg_or_none("rate_rad_per_s", self.rate_rad_per_s)


Setpoint = Union[PositionSetpoint, VelocitySetpoint, PitchSetpoint]


@dataclass(frozen=True)
class ModeRequest:
    """MAV_CMD_DO_SET_MODE: switch at the next step (the state then is the new reference)."""

    mode: ControlMode

T = TypeVar("T")


@dataclass(frozen=True, order=True)
class Timed(Generic[T]):
    """A queued item with its effect time (FCS seconds) and arrival number (tie-break)."""

    effect_time_s: float
    seq: int
    item: T = field(compare=False)


class TimedQueue(Generic[T]):
    """Items waiting for their effect time, released in (effect time, arrival) order.

    Parameters
    ----------
    capacity
        Most items the ground may have waiting at once; a push beyond it is refused.
    reserve
        Further slots only the FCS's own items (``own=True``: the failsafe's position hold) may take, so a
        queue the ground has filled never refuses them.
    """

    def __init__(self, capacity: int = 4096, reserve: int = 4) -> None:
        if capacity < 1 or reserve < 0:
            raise ValueError(f"capacity must be >= 1 and reserve >= 0 (got {capacity}, {reserve})")
        self._capacity = capacity
        self._reserve = reserve
        self._heap: list[Timed[T]] = []
        self._seq = 0

    @property
    def capacity(self) -> int:
        """Most items the ground may have waiting at once."""
        return self._capacity

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, effect_time_s: float, item: T, *, own: bool = False) -> Timed[T]:
        """Queue ``item`` for ``effect_time_s`` (FCS s; <= now means at the next step).

        ``own`` marks the FCS's own items, which may also take the reserved slots.

        Raises
        ------
        SetpointError
            Non-finite or negative effect time, or the queue is full. The queue is unchanged.
        """
        if not math.isfinite(effect_time_s) or effect_time_s < 0.0:
            raise SetpointError(f"effect time must be finite and >= 0 s (got {effect_time_s})")
        bound = self._capacity + (self._reserve if own else 0)
        if len(self._heap) >= bound:
            raise SetpointError(f"setpoint queue full ({len(self._heap)} waiting)")
        entry = Timed(float(effect_time_s), self._seq, item)
        self._seq += 1
        heapq.heappush(self._heap, entry)
        return entry

    def pop_due(self, now_s: float) -> list[Timed[T]]:
        """Remove and return every item with effect time <= ``now_s``, in order."""
        due: list[Timed[T]] = []
        while self._heap and self._heap[0].effect_time_s <= now_s:
            due.append(heapq.heappop(self._heap))
        return due

    def count(self, predicate: Callable[[T], bool], due_by_s: float = math.inf) -> int:
        """How many waiting items satisfy ``predicate`` (of those due at or before ``due_by_s``)."""
        return sum(1 for entry in self._heap if entry.effect_time_s <= due_by_s and predicate(entry.item))

    def peek_times_s(self) -> list[float]:
        """Effect times of the waiting items, in release order."""
        return [e.effect_time_s for e in sorted(self._heap)]

    def drop(self, predicate: Callable[[T], bool]) -> int:
        """Drop the waiting items that satisfy ``predicate``; how many went (the others keep their order)."""
        kept = [entry for entry in self._heap if not predicate(entry.item)]
        dropped = len(self._heap) - len(kept)
        heapq.heapify(kept)
        self._heap = kept
        return dropped
