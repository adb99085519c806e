"""Strict priority: sequential (lexicographic) least squares on the one active-set core (issue 12).

The weighted problem of eqs 55/70 trades the channels against each other through ``Wv``: the priority is soft.
Strict priority solves, in ``strict_order`` (default ``M``, ``F_Z``, ``F_X``; QCAT's sequential least squares
idea, one channel per level)::

    level 1:  a_1 = min |b_1 u - v_1|                      over lo <= u <= hi
    level 2:  a_2 = min |b_2 u - v_2|   with b_1 u = a_1   (the achieved level 1 held)
    level 3:  a_3 = min |b_3 u - v_3|   with b_1 u = a_1, b_2 u = a_2
    effort:         min ||Wu (u - u_pref)||   with every level held

where ``b_j`` is the row of the (linearised) effectiveness for channel j and ``v_j`` its demand.

Every level is one warm-started call of the WLS core (:func:`fcs.allocation.wls.solve_stacked`: the active-set
loop of every allocator, on rows weighted here), the effort term always present: the held levels weighted :data:`HOLD_WEIGHT`,
the current level :data:`LEVEL_WEIGHT` (squared 1e10 and 1e6: inside the range the core is tested for), so the
last level's solve is also the effort level. Weights alone hold a level only approximately (to about
``(LEVEL_WEIGHT / HOLD_WEIGHT)^2`` of the next level's residual) and meet an attainable level to about
``1 / LEVEL_WEIGHT^2`` of its distance; the core's answer is therefore *completed on its own working set*: with the
controls on their bounds fixed, the equality-constrained least-squares problem ``min ||Wu (u_F - u_pref_F)||``
subject to the held levels at their achieved values and the current level at its demand (when the free controls
can still move it with the held ones fixed; otherwise its residual is already its minimum) is one small linear
(KKT) solve. That is the limit the method of weighting with deferred correction converges to (Van Loan 1985),
reached in one step. When it cannot be done on that working set (the held weight let a held level give way a
little to flip a bound), the level is solved again with the held weight raised :data:`RETRY_FACTOR`-fold, and
failing that it keeps the previous level's answer: the levels above stay exact, this one is not improved.

First of all (unless the caller knows the previous sample saturated), one call with every channel at
:data:`LEVEL_WEIGHT`, completed the same way with all three levels as equalities: when that meets every channel
(nothing saturates: the common case in flight) it is already the lexicographic optimum, the minimum effort with
``B u = v``, and costs what the weighted solve costs; its iterations are counted in the first level.

One iteration budget ``i_max`` is shared by all calls, in order; the iterations spent are reported per level
(:attr:`StrictResult.level_iterations`). When the budget runs out the last iterate (feasible) is returned with
``converged = False``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fcs.allocation.wls import solve_stacked

__all__ = ["CHANNELS", "HOLD_WEIGHT", "LEVEL_WEIGHT", "MET_TOL", "StrictResult", "channel_order", "solve_strict"]

CHANNELS: tuple[str, ...] = ("F_X", "F_Z", "M")
"""Channel names in the row order of tau = [F_X, F_Z, M]; ``strict_order`` is a permutation of them."""

LEVEL_WEIGHT = 1.0e3
"""Weight of the level being solved against the effort term (Wu ~ 1): squared 1e6, the paper's gamma."""

HOLD_WEIGHT = 1.0e5
"""Weight of the held levels, 1e2 above the level being solved: squared 1e10."""

RETRY_FACTOR = 1.0e2
"""When the completion fails on the working set the held weight gave (it let a held level give way to flip a
bound), the level is solved once more with the held weight raised by this; failing again, the level keeps the
previous level's answer (its channel then is not improved, the ones above stay exact)."""

MET_TOL = 1e-6
"""The all-channels call meets the demand when every channel's residual is within this (N or N m) before the
completion makes it exact."""

_MOVABLE = 1e-9
"""The current row can still move, the held ones fixed, when its free part off their span exceeds this."""

_BOUND_SLACK = 1e-12
"""The completed answer may pass a bound by this much (rounding); it is then put on the bound."""


def channel_order(strict_order: tuple[str, ...]) -> tuple[int, ...]:
    """Row indices of tau = [F_X, F_Z, M] for channel names in priority order, e.g. (M, F_Z, F_X) -> (2, 1, 0)."""
    return tuple(CHANNELS.index(name) for name in strict_order)


@dataclass(frozen=True, slots=True)
class StrictResult:
    """Result of :func:`solve_strict`: the WLS result's fields plus the iterations spent per level.

    Attributes
    ----------
    u, working_set, iterations, converged
        As :class:`fcs.allocation.wls.WlsResult` (``iterations`` = the sum over every call, at most ``i_max``).
    level_iterations
        Iterations spent on each level, in ``order`` (the first includes the all-channels call, the last the
        effort minimisation); 0 for levels not reached.
    starts
        Where each call ended (the warm starts for the next sample's calls); a call not made keeps its start.
    met
        Every channel met its demand (to :data:`MET_TOL`): nothing saturated.
    """

    u: np.ndarray
    working_set: np.ndarray
    iterations: int
    converged: bool
    level_iterations: tuple[int, ...]
    starts: tuple[tuple[np.ndarray, np.ndarray], ...]
    met: bool


def _movable(rows: np.ndarray, free: np.ndarray) -> bool:
    """Whether the free controls can change the last of ``rows`` with the others (held) unchanged: the last row's
    free part has a component off the span of the held rows' free parts. If not, the level's residual is already
    its minimum (every move that would reduce it is blocked by a bound or by a held level)."""
    last = rows[-1, free]
    held = rows[:-1, free]
    if held.shape[0] and last.size:
        last = last - held.T @ np.linalg.lstsq(held.T, last, rcond=None)[0]
    return float(np.linalg.norm(last)) > _MOVABLE


def _complete(u: np.ndarray, working_set: np.ndarray, rows: np.ndarray, targets: np.ndarray, Wu: np.ndarray,
              u_pref: np.ndarray, umin: np.ndarray, umax: np.ndarray) -> np.ndarray | None:
    """``min ||Wu (u - u_pref)||`` over the free controls of ``working_set`` subject to ``rows u = targets``, the
    others fixed where ``u`` has them; None when that leaves the bounds or the equalities cannot be met."""
    free = working_set == 0
    scale = 1.0 + float(np.max(np.abs(targets)))
    if not free.any():  # a vertex of the box: it meets the equalities or it does not
        return u if np.max(np.abs(rows @ u - targets)) <= 1e-9 * scale else None
    fixed_part = rows[:, ~free] @ u[~free]
    e = rows[:, free]
    wu = Wu[free][:, free]
    wu_inv = np.linalg.inv(wu)
    d_inv = wu_inv @ wu_inv.T
    pref = u_pref[free]
    rhs = targets - fixed_part - e @ pref
    multipliers = np.linalg.lstsq(e @ d_inv @ e.T, rhs, rcond=None)[0]
    candidate = u.copy()
    candidate[free] = pref + d_inv @ e.T @ multipliers
    if np.max(np.abs(rows @ candidate - targets)) > 1e-9 * scale:
        return None  # the free controls cannot meet every equality (dependent rows)
    if np.any(candidate < umin - _BOUND_SLACK) or np.any(candidate > umax + _BOUND_SLACK):
        return None
    return np.minimum(np.maximum(candidate, umin), umax)


class _Budget:
    """The shared iteration budget and the running iterate of one strict solve."""

    def __init__(self, Wu: np.ndarray, u_pref: np.ndarray, umin: np.ndarray, umax: np.ndarray, u0: np.ndarray,
                 W0: np.ndarray, i_max: int) -> None:
        self.Wu, self.u_pref = Wu, u_pref
        self.umin, self.umax = np.asarray(umin, dtype=float), np.asarray(umax, dtype=float)
        self.u = np.asarray(u0, dtype=float)
        self.working_set = np.asarray(W0, dtype=np.int8)
        self.left = int(i_max)
        self.converged = True

    def solve(self, rows: np.ndarray, targets: np.ndarray, weights: np.ndarray) -> int:
        """One warm-started core call on ``weights * (rows u - targets)``; returns the iterations it took."""
        result = solve_stacked(rows * weights[:, None], targets * weights, self.umin, self.umax, Wu=self.Wu,
                               u_pref=self.u_pref, u0=self.u, W0=self.working_set, i_max=self.left)
        self.u = np.asarray(result.u, dtype=float)
        self.working_set = np.asarray(result.working_set, dtype=np.int8)
        self.left -= result.iterations
        self.converged = bool(result.converged)
        return int(result.iterations)


def solve_strict(
    B: np.ndarray,
    v: np.ndarray,
    umin: np.ndarray,
    umax: np.ndarray,
    *,
    order: tuple[int, ...],
    Wu: np.ndarray,
    u_pref: np.ndarray,
    starts: Sequence[tuple[np.ndarray, np.ndarray]],
    i_max: int,
    all_first: bool = True,
) -> StrictResult:
    """Lexicographic least squares over the box ``umin <= u <= umax`` (module docstring).

    Parameters
    ----------
    B
        ``(k, m)`` effectiveness (rows = channels).
    v
        ``(k,)`` demand.
    umin, umax
        ``(m,)`` bounds (``umin == umax`` locks a control).
    order
        Row indices of ``B`` from the highest priority down (e.g. ``(2, 1, 0)`` for M, F_Z, F_X).
    Wu, u_pref
        The effort term ``||Wu (u - u_pref)||`` (the last level).
    starts
        Warm start ``(u, W)`` of each call: the all-channels call, then each level (``len(order) + 1``); pass the
        previous sample's :attr:`StrictResult.starts` (each call's answer) so that each call starts from where the
        same call ended last time (one iteration when nothing changed). The core projects them into the bounds.
    all_first
        Begin with the all-channels call (pass the previous sample's :attr:`StrictResult.met`: while saturated it
        would only spend iterations before the first level).
    i_max
        Iteration budget shared by every call of the core (>= 1).
    """
    B = np.asarray(B, dtype=float)
    v = np.asarray(v, dtype=float)
    Wu = np.asarray(Wu, dtype=float)
    u_pref = np.asarray(u_pref, dtype=float)
    if len(starts) != len(order) + 1:
        raise ValueError(f"solve_strict: {len(order) + 1} warm starts needed (got {len(starts)})")
    ends = list(starts)
    state = _Budget(Wu, u_pref, umin, umax, *starts[0], i_max)
    spent = [0] * len(order)
    rows_all = B[list(order)]
    demand = v[list(order)]
    if all_first:
        spent[0] = state.solve(rows_all, demand, np.full(len(order), LEVEL_WEIGHT))
        ends[0] = (state.u, state.working_set)
        if state.converged and np.all(np.abs(rows_all @ state.u - demand) <= MET_TOL):
            completed = _complete(state.u, state.working_set, rows_all, demand, Wu, u_pref, state.umin, state.umax)
            if completed is not None:
                return StrictResult(completed, state.working_set, i_max - state.left, True, tuple(spent),
                                    tuple(ends), True)
    achieved: list[float] = []
    for level, row in enumerate(order):
        rows = rows_all[: level + 1]
        targets = np.array(achieved + [float(v[row])])
        before = (state.u, state.working_set)
        for attempt, hold in enumerate((HOLD_WEIGHT, HOLD_WEIGHT * RETRY_FACTOR)):
            if state.left <= 0:
                state.converged = False
                break
            state.u, state.working_set = starts[level + 1] if attempt == 0 else before
            spent[level] += state.solve(rows, targets, np.array([hold] * level + [LEVEL_WEIGHT]))
            ends[level + 1] = (state.u, state.working_set)
            if not state.converged:
                break
            equalities = rows if _movable(rows, state.working_set == 0) else rows[:-1]
            completed = state.u if not equalities.shape[0] else _complete(
                state.u, state.working_set, equalities, targets[: equalities.shape[0]], Wu, u_pref, state.umin,
                state.umax)
            if completed is not None:
                state.u = completed
                break
        else:  # the held levels could not be kept on this working set: this level adds nothing
            state.u, state.working_set = before
        if not state.converged:
            break
        achieved.append(float(B[row] @ state.u))
    met = bool(np.all(np.abs(rows_all @ state.u - demand) <= MET_TOL))
    return StrictResult(state.u, state.working_set, i_max - state.left, state.converged, tuple(spent), tuple(ends),
                        met)
