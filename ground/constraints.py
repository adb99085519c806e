"""Which bounds the allocator held, when, and their names in the paper's notation (Table 5, eqs 39-54).

Two working sets reach the ground (docs/architecture.md §5): ``CA_WSET`` / ``CA_WRATE`` in actuator terms
(every method: T_i / Gamma_i at a position or a rate bound, upper or lower) and, for CA1, ``CA_WSETC``: its
solver's own working set over ``[Tx_1..Tx_n, Tz_1..Tz_n]`` with CA_WSET's bit layout (2 bits per control, 01 upper,
10 lower). The cartesian bounds are the combined position+rate box of eqs 39-42, so they have no rate/position kind.

Notation (docs/decisions/errata.md ERR-7): an upper bound is barred, a lower one underlined,
a rate bound dotted (eqs 51-54: ``\\dot{\\bar{T}}``); the subscript names the thruster ``f`` (fore, x > 0) or ``r``
(rear, x < 0), numbered in actuator order when a side has several (six_fan: f1, f2, r1..r4), preceded by the axis
for CA1's cartesian controls. So the paper's ``\\bar{T}_{z,f}`` is CA1's upper Tz bound of the canard fan, and
``\\bar{T}_f`` the canard thrust at its upper position limit. Each activation lists the time intervals it was
held, runs of consecutive samples closer than :data:`MERGE_GAP_S` merged (rate bounds chatter on and off).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from plumbing.control_period import CONTROL_PERIOD_S  # one telemetry sample per control step

__all__ = [
    "MERGE_GAP_S",
    "ConstraintActivation",
    "active_intervals",
    "constraints_activated",
    "paper_symbol",
    "thruster_tags",
    "unpack_bounds",
    "working_set_status",
]

MERGE_GAP_S = 0.1
"""Activations of one bound separated by less than this are one interval."""


_LATEX_ACCENT = {"upper": "\\bar", "lower": "\\underline"}
_TEXT_ACCENT = {"upper": "\u0304", "lower": "\u0332"}  # combining macron / low line
_TEXT_DOT = "\u0307"  # combining dot above


@dataclass(frozen=True)
class ConstraintActivation:
    """One bound that the allocator's working set held at some step."""

    actuator: int           # index in u (space "actuator") or in [Tx_1..Tx_n, Tz_1..Tz_n] (space "cartesian")
    name: str               # e.g. "T_canard", "Gamma_wing", "Tz_canard"
    side: str               # "upper" | "lower"
    kind: str               # "position" | "rate" | "box" (CA1's cartesian position+rate box)
    samples: int
    first_t_s: float
    last_t_s: float
    symbol: str = ""        # the paper's notation, LaTeX, e.g. "\\bar{T}_{z,f}", "\\dot{\\underline{\\Gamma}}_r"
    symbol_text: str = ""   # the same in plain Unicode for a terminal, e.g. "T̄_z,f"
    intervals: tuple[tuple[float, float], ...] = ()
    space: str = "actuator"  # "actuator" | "cartesian"

    @property
    def label(self) -> str:
        """Compact label, e.g. "T_canard max", "Gamma_wing min rate", "Tz_canard max"."""
        side = "max" if self.side == "upper" else "min"
        return f"{self.name} {side}" + (" rate" if self.kind == "rate" else "")

    def intervals_text(self, limit: int = 4) -> str:
        """``"5.00-10.21, 21.90-22.03 s"``; beyond ``limit`` intervals ``"(+k more)"``."""
        shown = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in self.intervals[:limit])
        more = len(self.intervals) - limit
        return shown + " s" + (f" (+{more} more)" if more > 0 else "")


def thruster_tags(position_x_m: Sequence[float]) -> tuple[str, ...]:
    """The paper's thruster subscripts: ``f`` (fore, x > 0) / ``r`` (rear, x <= 0), numbered when a side has several."""
    sides = ["f" if float(x) > 0.0 else "r" for x in position_x_m]
    counts = {side: sides.count(side) for side in set(sides)}
    seen = {side: 0 for side in counts}
    tags = []
    for side in sides:
        seen[side] += 1
        tags.append(side if counts[side] == 1 else f"{side}{seen[side]}")
    return tuple(tags)


def paper_symbol(base: str, side: str, kind: str, subscript: str) -> tuple[str, str]:
    """``(LaTeX, Unicode)`` of one bound: ``base`` "T" or "Gamma", ``kind`` "position" | "rate" | "box"."""
    latex_base = "\\Gamma" if base == "Gamma" else base
    text_base = "\u0393" if base == "Gamma" else base
    latex = f"{_LATEX_ACCENT[side]}{{{latex_base}}}"
    text = text_base + _TEXT_ACCENT[side]
    if kind == "rate":
        latex = f"\\dot{{{latex}}}"
        text += _TEXT_DOT
    return f"{latex}_{{{subscript}}}", f"{text}_{subscript}"


def unpack_bounds(word: np.ndarray, count: int) -> np.ndarray:
    """(K, count) int8 from packed working sets (2 bits per control: 01 upper -> +1, 10 lower -> -1);
    missing samples (-1) give 0."""
    word = np.asarray(word, dtype=np.int64)
    valid = word >= 0
    status = np.zeros((word.shape[0], count), dtype=np.int8)
    for i in range(count):
        upper = valid & (((word >> (2 * i)) & 0b01) != 0)
        lower = valid & (((word >> (2 * i)) & 0b10) != 0)
        status[:, i] = np.where(upper, 1, np.where(lower, -1, 0))
    return status


def working_set_status(wset: np.ndarray, wrate: np.ndarray, n_actuators: int) -> tuple[np.ndarray, np.ndarray]:
    """Unpack CA_WSET / CA_WRATE (docs/architecture.md §5) into (K, 2n) status W_i (-1 lower, +1 upper, 0 free)
    and (K, 2n) bool "that bound is the rate bound". Missing samples (-1) give 0 / False."""
    status = unpack_bounds(wset, n_actuators)
    wrate = np.asarray(wrate, dtype=np.int64)
    valid_rate = wrate >= 0
    rate = np.zeros(status.shape, dtype=bool)
    for i in range(n_actuators):
        rate[:, i] = valid_rate & (((wrate >> i) & 1) != 0) & (status[:, i] != 0)
    return status, rate


def active_intervals(t_s: np.ndarray, hit: np.ndarray, merge_gap_s: float = MERGE_GAP_S) -> tuple[tuple[float, float], ...]:
    """Time intervals ``(first, last)`` of the samples where ``hit``; runs closer than ``merge_gap_s`` joined."""
    times = np.asarray(t_s, dtype=float)[np.asarray(hit, dtype=bool)]
    if times.size == 0:
        return ()
    breaks = np.flatnonzero(np.diff(times) > merge_gap_s + 0.5 * CONTROL_PERIOD_S)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [times.size - 1]])
    return tuple((float(times[a]), float(times[b])) for a, b in zip(starts, ends))


def constraints_activated(
    t_s: np.ndarray,
    wset: np.ndarray,
    wrate: np.ndarray,
    thruster_names: Sequence[str],
    position_x_m: Sequence[float],
    wsetc: np.ndarray | None = None,
) -> tuple[tuple[ConstraintActivation, ...], tuple[ConstraintActivation, ...]]:
    """Every bound held, ``(actuator space, cartesian space)``, each in control order then upper/lower.

    ``wsetc`` is CA1's CA_WSETC per sample (-1 where absent); the cartesian tuple is empty without it.
    """
    n = len(thruster_names)
    tags = thruster_tags(position_x_m)
    t_s = np.asarray(t_s, dtype=float)
    status, rate = working_set_status(wset, wrate, 2 * n)
    actuator: list[ConstraintActivation] = []
    for i in range(2 * n):
        base = "T" if i < n else "Gamma"
        thruster = i % n
        for side, value in (("upper", 1), ("lower", -1)):
            for kind, is_rate in (("position", False), ("rate", True)):
                hit = (status[:, i] == value) & (rate[:, i] == is_rate)
                if hit.any():
                    latex, text = paper_symbol(base, side, kind, tags[thruster])
                    actuator.append(_activation(i, f"{base}_{thruster_names[thruster]}", side, kind, t_s, hit,
                                                latex, text, "actuator"))
    cartesian: list[ConstraintActivation] = []
    if wsetc is not None and np.any(np.asarray(wsetc) >= 0):
        cstatus = unpack_bounds(wsetc, 2 * n)
        for i in range(2 * n):
            axis = "x" if i < n else "z"
            thruster = i % n
            for side, value in (("upper", 1), ("lower", -1)):
                hit = cstatus[:, i] == value
                if hit.any():
                    latex, text = paper_symbol("T", side, "box", f"{axis},{tags[thruster]}")
                    cartesian.append(_activation(i, f"T{axis}_{thruster_names[thruster]}", side, "box", t_s, hit,
                                                 latex, text, "cartesian"))
    return tuple(actuator), tuple(cartesian)


def _activation(index: int, name: str, side: str, kind: str, t_s: np.ndarray, hit: np.ndarray, latex: str,
                text: str, space: str) -> ConstraintActivation:
    times = t_s[hit]
    return ConstraintActivation(index, name, side, kind, int(hit.sum()), float(times[0]), float(times[-1]),
                                symbol=latex, symbol_text=text, intervals=active_intervals(t_s, hit), space=space)
