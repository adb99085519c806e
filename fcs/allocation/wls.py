"""The one active-set weighted-least-squares (WLS) control-allocation solver.

Every allocator (CA1, CA2, CA3) hands its linear(ised) problem to :func:`solve_wls`. The problem is the
paper's eq. (55) (absolute, CA1) or eq. (70) (incremental, CA2/CA3)::

    minimise  ||Wu (u - u_pref)||^2 + gamma ||Wv (B u - v)||^2   subject to  umin <= u <= umax,

solved as QCAT's ``wls_alloc`` (Härkegård) solves it, as the bounded least-squares problem
``min ||A u - b||`` with (Algorithm 1 step 2, eqs. (56)-(57) read with the erratum of DESIGN §4:
sqrt(gamma), not gamma)::

    A = [sqrt(gamma) Wv B; Wu],   b = [sqrt(gamma) Wv v; Wu u_pref],

by the primal active-set method of Algorithms 2 and 4 in WLS form (DESIGN §4: the sub-problem is an
unconstrained least-squares solve over the free controls; "Bp = 0" belongs to SLS and is not used).

Algorithm, as implemented
-------------------------
1. Project the warm start (DESIGN §4): ``u = clip(u0, umin, umax)``; every control with ``W0 != 0`` is put
   exactly on that bound; a locked control (``umin == umax``) is fixed whatever ``W0`` says.
2. Each iteration is one pass of the loop body, counted as QCAT counts ``iter`` (an already-optimal warm
   start takes 1): solve the unconstrained least-squares problem over the free controls (``W == 0``)
   with the others held on their bounds. If its solution is feasible, accept it and compute the
   multipliers ``lambda = W .* (A^T d)``, ``d = b - A u``; stop (converged) when none is negative,
   otherwise free the control with the most negative one. If it is infeasible, take the largest
   feasible step towards it and add the blocking bound to ``W``.
3. After ``i_max`` iterations without convergence the current iterate (always feasible) is returned with
   ``converged = False``; ``i_max = 0`` returns the projected warm start.

One deviation from QCAT: controls that *tie exactly* (the same step length to their bound, or bit-equal
most negative multipliers) join or leave ``W`` together. Exact ties come from identical actuators with
identical states (the six-fan vehicle's fans); QCAT would spend one iteration per fan. Otherwise ties are
measure-zero events and the behaviour is QCAT's.

Sign convention of the multipliers (QCAT's, checked): with ``d = b - A u``, ``A^T d`` is minus half the
gradient of the cost. At a lower bound (``W = -1``) the point is optimal in that coordinate when the cost
does not decrease for increasing ``u_i``: gradient ``>= 0``, i.e. ``lambda_i = -(A^T d)_i >= 0``. At an
upper bound (``W = +1``) when the gradient is ``<= 0``: ``lambda_i = (A^T d)_i >= 0``.

Multipliers and tolerance
-------------------------
The multipliers are formed from the sub-problem's own scaled residual ``y`` (``d = [y; Wu (u_pref - u)]``)
rather than by recomputing ``b - A u`` from the rounded ``u``, which cancels terms of size
sqrt(gamma) |Wv v|. ``G^T y`` is a per-row product with ``G^T`` stored row by row (formed entry by entry,
not by BLAS), so identical columns of B give bit-identical multipliers: the direction along a duplicate
pair, whose curvature is only Wu^2 while gradients are ~gamma, is then resolved exactly.

QCAT stops when ``lambda >= -eps`` (absolute). Multipliers scale with gamma, and in degenerate problems
(duplicate columns, unreachable demand) multipliers of order Wu^2 decide the answer while their rounding
scale is of order gamma: no fixed relative threshold is right for both. So by default (``tol = 0``) every
negative multiplier is acted upon, and rounding noise is recognised by its effect: in exact arithmetic,
freeing a control with a negative multiplier gives a step into the box, so a control freed earlier that
leaves through the same bound with a zero-length step had a noise multiplier; it is pinned to that bound
for the rest of the solve (no add/free cycling). ``tol > 0`` additionally ignores multipliers with
``lambda_i >= -tol * s_i``, ``s_i = (|G|^T |y| + |Wu|^T |Wu| (|u_pref| + |u|))_i`` the size of the terms
that form ``(A^T d)_i``: fewer iterations near degenerate points, at some loss of optimality.

Numerics of the free sub-problem (diagonal Wu)
----------------------------------------------
With ``z = Wu_F (u_F - u_pref_F)`` and ``M = sqrt(gamma) Wv B_F Wu_F^{-1}`` the sub-problem is
``min ||z||^2 + ||M z - r||^2`` with ``r = sqrt(gamma) Wv (v - B w)``, ``w`` = the fixed controls on their
bounds and the free ones at ``u_pref``. It is solved in the smaller of two forms, never through the normal
equations of ``A`` (condition number ~gamma |B|^2 / Wu^2):

* dual (more free controls than rows, the common case): ``(I + M M^T) y = r``, ``z = M^T y``; a k x k
  solve, well conditioned (~cond(M)^2, independent of gamma) while M has full row rank, and ``y`` is the
  residual computed directly;
* primal (as many or fewer free controls than rows): ``(I + M^T M) z = M^T r``.

Both matrices are I + (positive semi-definite): every Cholesky pivot is >= 1 and the factorisation
cannot break down. When the pivots reveal near rank deficiency (zero or duplicate columns of B, two nearly
parallel tilt columns at hover, the six-fan thrust columns spanning only F_Z-M, gamma large) the answer
is refined iteratively in u-space with the exact-structure gradient ``G_F^T (c - G u) + Wu_F^2 (u_pref_F
- u_F)``, corrections applied through the same factor (through the k x k dual factor by the Woodbury
identity). A full (non-diagonal) Wu takes a general path: a thin QR of ``Wu[:, F]`` turns the
sub-problem into the same reduced form.

Two kernels, one algorithm
--------------------------
Below a few dozen numbers a numpy call costs more than the arithmetic it does, so for k = 3, diagonal
weights, ``tol = 0`` and up to :data:`_SMALL_M` controls (the paper vehicle) the loop runs on Python floats
(:func:`_active_set_k3`, 3x3 Cholesky unrolled); larger problems run on arrays. When the scalar kernel
meets a sub-problem that needs refinement it hands its state over and the array path carries on from
that iteration. Both are held to the same oracle tests (``tests/fcs/allocation/test_wls.py``: agreement
with ``scipy.optimize.lsq_linear(method="bvls")`` to 1e-8 for gamma from 1e2 to 1e10) and to each other.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_TOL", "WlsResult", "solve_wls"]

DEFAULT_TOL: float = 0.0
"""Default relative multiplier tolerance of :func:`solve_wls` (see the module docstring)."""

_COND_REFINE: float = 1e5
"""Pivot-ratio estimate of the sub-problem matrix's condition number above which it is treated as nearly
rank deficient: its solution is then refined with exact-structure gradients."""

_MAX_REFINE_STEPS: int = 4

_F64 = np.dtype(np.float64)
_I8 = np.dtype(np.int8)


@dataclass(frozen=True, slots=True)
class WlsResult:
    """Result of :func:`solve_wls`.

    Attributes
    ----------
    u : numpy.ndarray
        (m,) the allocated controls; always inside ``[umin, umax]`` (exactly, no tolerance).
    working_set : numpy.ndarray
        (m,) int8: -1 at the lower bound, +1 at the upper bound, 0 free. A locked control
        (``umin == umax``) is reported, when converged, on the side the cost pushes against (+1 if the
        cost would have it larger, -1 otherwise), else as projected (``W0``'s sign, -1 if that was 0).
    iterations : int
        Passes of the active-set loop body (QCAT's ``iter``): 1 when the warm start is already optimal,
        ``i_max`` when the budget ran out, 0 when ``i_max == 0``.
    converged : bool
        True when no multiplier is negative (within ``tol``); False when ``i_max`` ran out first.
    """

    u: np.ndarray
    working_set: np.ndarray
    iterations: int
    converged: bool


@dataclass(frozen=True, slots=True)
class _Handover:
    """Where the scalar kernel stopped: the start of an iteration whose sub-problem needs refinement."""

    u: list[float]
    W: list[int]
    iterations_done: int
    freed_from: list[int]
    pinned: list[int]


# ----------------------------------------------------------------------------------------------------
# input checks (cheap: shapes are attribute checks, finiteness one sum or dot product over all floats)
# ----------------------------------------------------------------------------------------------------


def _as_float(name: str, x: object, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``x`` as a float64 array of the given shape, or raise ValueError naming ``name``."""
    if type(x) is np.ndarray and x.dtype is _F64:
        a = x
    else:
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"solve_wls: {name} must be a real array of shape {shape}: {exc}") from None
    if a.shape != shape:
        raise ValueError(f"solve_wls: {name} must have shape {shape}, got {a.shape}")
    return a


def _as_matrix(x: object) -> np.ndarray:
    """Return ``B`` as a non-empty float64 (k, m) array, or raise ValueError."""
    if type(x) is np.ndarray and x.dtype is _F64:
        a = x
    else:
        try:
            a = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"solve_wls: B must be a real (k, m) matrix: {exc}") from None
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"solve_wls: B must be a non-empty (k, m) matrix, got shape {a.shape}")
    return a


def _working_set_entries(x: object, m: int) -> list[int]:
    """The warm-start working set as a fresh list of ints, checked to hold only -1, 0, +1."""
    a = np.asarray(x)
    if a.shape != (m,):
        raise ValueError(f"solve_wls: W0 must have shape ({m},), got {a.shape}")
    if a.dtype.kind not in "iu":
        if a.dtype.kind != "f" or not np.array_equal(a, np.round(a)):
            raise ValueError(f"solve_wls: W0 must hold the integers -1, 0, +1, got dtype {a.dtype}")
        a = a.astype(np.int64)
    entries = a.tolist()
    if min(entries) < -1 or max(entries) > 1:
        raise ValueError(f"solve_wls: W0 entries must be -1, 0 or +1, got {entries}")
    return entries


def _raise_if_nonfinite(named: tuple[tuple[str, np.ndarray], ...]) -> None:
    """Slow path of the finiteness check: name the offending input (or return if all are finite)."""
    for name, arr in named:
        finite = np.isfinite(arr)
        if not finite.all():
            raise ValueError(f"solve_wls: {name} must be finite, non-finite at {np.argwhere(~finite).tolist()}")


# ----------------------------------------------------------------------------------------------------
# small SPD solves of (I + K) x = rhs, K symmetric positive semi-definite
# ----------------------------------------------------------------------------------------------------


def _factor_identity_plus(K: np.ndarray) -> tuple[object, float]:
    """Cholesky factor of ``I + K`` and a pivot-ratio estimate of its condition number.

    Every pivot of ``I + K`` (K PSD) is >= 1 in exact arithmetic (a Schur complement of I + PSD is itself
    I + PSD), so computed pivots below 1 are rounding and are lifted to 1: the factorisation cannot
    break down. Sizes up to 3 are unrolled in Python scalars; larger ones use LAPACK.

    Returns
    -------
    factor : object
        Opaque factor for :func:`_solve_factored`.
    cond_estimate : float
        Largest diagonal entry of ``I + K`` over the smallest pivot (a lower estimate of its condition).
    """
    n = K.shape[0]
    if n == 3:
        (a00, _, _), (a10, a11, _), (a20, a21, a22) = K.tolist()
        a00 += 1.0
        a11 += 1.0
        a22 += 1.0
        l00 = math.sqrt(a00)
        l10 = a10 / l00
        l20 = a20 / l00
        d1 = a11 - l10 * l10
        if d1 < 1.0:
            d1 = 1.0
        l11 = math.sqrt(d1)
        l21 = (a21 - l20 * l10) / l11
        d2 = a22 - l20 * l20 - l21 * l21
        if d2 < 1.0:
            d2 = 1.0
        return (3, l00, l10, l20, l11, l21, math.sqrt(d2)), max(a00, a11, a22) / min(a00, d1, d2)
    if n == 2:
        (a00, _), (a10, a11) = K.tolist()
        a00 += 1.0
        a11 += 1.0
        l00 = math.sqrt(a00)
        l10 = a10 / l00
        d1 = a11 - l10 * l10
        if d1 < 1.0:
            d1 = 1.0
        return (2, l00, l10, math.sqrt(d1)), max(a00, a11) / min(a00, d1)
    if n == 1:
        return (1, float(K[0, 0]) + 1.0), 1.0
    Kp = K + np.eye(n)
    L = np.linalg.cholesky(Kp)  # lower triangular; solved through np.linalg.solve (rare, larger sizes)
    return L, float(np.max(np.diagonal(Kp)) / np.min(np.diagonal(L) ** 2))


def _solve_factored(factor: object, rhs: np.ndarray) -> np.ndarray:
    """Solve ``(I + K) x = rhs`` with a factor from :func:`_factor_identity_plus`."""
    if type(factor) is tuple:
        size = factor[0]
        if size == 3:
            _, l00, l10, l20, l11, l21, l22 = factor
            r0, r1, r2 = rhs.tolist()
            t0 = r0 / l00
            t1 = (r1 - l10 * t0) / l11
            x2 = (r2 - l20 * t0 - l21 * t1) / l22 / l22
            x1 = (t1 - l21 * x2) / l11
            return np.array(((t0 - l10 * x1 - l20 * x2) / l00, x1, x2))
        if size == 2:
            _, l00, l10, l11 = factor
            r0, r1 = rhs.tolist()
            t0 = r0 / l00
            x1 = (r1 - l10 * t0) / l11 / l11
            return np.array(((t0 - l10 * x1) / l00, x1))
        return rhs / factor[1]
    return np.linalg.solve(factor.T, np.linalg.solve(factor, rhs))


def _column_sums(P: np.ndarray) -> np.ndarray:
    """Sum the rows of ``P`` in a fixed order per column (identical columns give identical sums)."""
    if P.shape[0] == 3:
        return P[0] + P[1] + P[2]
    return np.add.reduce(P, axis=0)


# ----------------------------------------------------------------------------------------------------
# the free sub-problem
# ----------------------------------------------------------------------------------------------------


def _dual_solve(M: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Solve ``min ||z||^2 + ||M z - r||^2`` in the dual form ``(I + M M^T) y = r``, ``z = M^T y``.

    Returns ``(z, y)`` with ``y = r - M z`` the scaled primary residual, computed directly (not by
    cancellation); None when the pivots show M to be nearly row-rank deficient (then the residual may be
    large and ``M^T y`` would lose accuracy to cancellation).
    """
    factor, cond = _factor_identity_plus(M @ M.T)
    if cond > _COND_REFINE:
        return None
    y = _solve_factored(factor, r)
    return y @ M, y


def _primal_solve(M: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Solve ``min ||z||^2 + ||M z - r||^2`` as ``(I + M^T M) z = M^T r``.

    Returns ``(z, y, refined)`` with ``y = r - M z``. When the pivots show near rank deficiency the solution
    is refined with the gradient ``M^T (r - M z) - z`` accumulated column by column.
    """
    factor, cond = _factor_identity_plus(M.T @ M)
    z = _solve_factored(factor, r @ M)
    if cond <= _COND_REFINE:
        return z, r - M @ z, False
    for _ in range(_MAX_REFINE_STEPS):
        dz = _solve_factored(factor, _column_sums(M * (r - M @ z)[:, None]) - z)
        z = z + dz
        if not np.any(np.abs(dz) > 1e-15 * np.abs(z)):
            break
    return z, r - M @ z, True


def _dual_step_diag(
    GT: np.ndarray,
    ST: np.ndarray,
    c: np.ndarray,
    r: np.ndarray,
    wu_sq: np.ndarray,
    inv_wu: np.ndarray,
    u_pref: np.ndarray,
    w: np.ndarray,
    free: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Free sub-problem (diagonal Wu, more free controls than rows) in the dual form.

    ``(I + M M^T) y = r``, ``z = M^T y`` with ``M^T = ST * free`` (fixed rows zeroed). When the pivots show
    M to be nearly row-rank deficient (e.g. the six-fan vehicle with its tilts on their bounds: the
    thrust columns span only the F_Z-M plane) the residual ``y`` may be large and ``M^T y`` loses accuracy
    to cancellation; the answer is then refined in u-space with the gradient
    ``G_F^T (c - G u) + Wu_F^2 (u_pref_F - u_F)`` (rows of ``GT``: identical columns of B give identical
    entries), each correction applied through the same k x k factor by the Woodbury identity
    ``(I + M^T M)^{-1} g = g - M^T (I + M M^T)^{-1} M g``.

    Returns
    -------
    u, y
        The sub-problem solution and its scaled primary residual ``c - G u``.
    """
    free_col = free[:, None]
    MT = ST * free_col
    factor, cond = _factor_identity_plus(MT.T @ MT)
    y = _solve_factored(factor, r)
    u = w + (MT @ y) * inv_wu
    if cond <= _COND_REFINE:
        return u, y
    GT_f = GT * free_col
    wu_sq_f = wu_sq * free
    for _ in range(_MAX_REFINE_STEPS):
        gz = (GT_f @ (c - u @ GT) + wu_sq_f * (u_pref - u)) * inv_wu
        du = (gz - MT @ _solve_factored(factor, gz @ MT)) * inv_wu
        u = u + du
        if not np.any(np.abs(du) > 1e-15 * np.abs(u)):
            break
    return u, c - u @ GT


def _primal_step_diag(
    GT: np.ndarray,
    ST: np.ndarray,
    c: np.ndarray,
    r: np.ndarray,
    wu_sq: np.ndarray,
    inv_wu: np.ndarray,
    u_pref: np.ndarray,
    w: np.ndarray,
    free: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Free sub-problem (diagonal Wu) in the primal form ``(I + M^T M) z = M^T r``, ``M^T = ST[free]``.

    When the pivots show near rank deficiency (zero or duplicate columns of B, two nearly parallel tilt
    columns at hover, gamma large) the answer is refined in u-space with the gradient
    ``G_F^T (c - G u) + Wu_F^2 (u_pref_F - u_F)`` (rows of ``GT``: identical columns of B give
    bit-identical entries, so the direction along a duplicate pair, whose curvature is only Wu^2, is
    resolved to rounding).

    Returns
    -------
    u, y
        The sub-problem solution (fixed controls as in ``w``) and ``y = c - G u``.
    """
    MT = ST[free]
    factor, cond = _factor_identity_plus(MT @ MT.T)
    z = _solve_factored(factor, MT @ r)
    u = w.copy()
    inv_wu_f = inv_wu[free]
    u[free] += z * inv_wu_f
    if cond <= _COND_REFINE:
        return u, r - z @ MT
    GT_f = GT[free]
    wu_sq_f = wu_sq[free]
    u_pref_f = u_pref[free]
    for _ in range(_MAX_REFINE_STEPS):
        grad = GT_f @ (c - u @ GT) + wu_sq_f * (u_pref_f - u[free])
        du = _solve_factored(factor, grad * inv_wu_f) * inv_wu_f
        u[free] += du
        if not np.any(np.abs(du) > 1e-15 * np.abs(u[free])):
            break
    return u, c - u @ GT


def _free_step_general(
    G: np.ndarray,
    c: np.ndarray,
    Wu: np.ndarray,
    u_pref: np.ndarray,
    u: np.ndarray,
    free: np.ndarray,
    dual: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Free sub-problem for a full (nonsingular) Wu, the fixed controls held at ``u``.

    With the thin QR ``Wu[:, F] = Q R`` and ``e = Wu (u_pref - u_X)`` (u_X: u with the free entries
    zeroed), ``||Wu (u - u_pref)||^2 = ||R u_F - Q^T e||^2 + const``; substituting ``z = R u_F - Q^T e``
    gives the reduced problem ``min ||z||^2 + ||M z - r||^2`` of the diagonal path with
    ``M = G_F R^{-1}``, ``r = c - G u_X - M Q^T e``.

    Returns
    -------
    u, y
        The sub-problem solution and its scaled primary residual.
    """
    idx = free.nonzero()[0]
    u_fix = np.where(free, 0.0, u)
    Q, R = np.linalg.qr(Wu[:, idx])
    qe = Q.T @ (Wu @ (u_pref - u_fix))
    M = np.linalg.solve(R.T, G[:, idx].T).T
    r = c - G @ u_fix - M @ qe
    solved = _dual_solve(M, r) if dual else None
    if solved is None:
        z, y, _ = _primal_solve(M, r)
    else:
        z, y = solved
    u_fix[idx] = np.linalg.solve(R, z + qe)
    return u_fix, y


def _blocking_step(
    u: list[float], u_opt: list[float], lo: list[float], hi: list[float], candidates: Iterable[int]
) -> tuple[float, list[tuple[int, int]]]:
    """The largest feasible step ``alpha < 1`` from ``u`` towards ``u_opt`` and the bounds reached at it.

    QCAT adds the one blocking bound with the smallest step (the first on a tie). Here every control that
    reaches its bound at exactly that step joins W in the same iteration: identical actuators (the six-fan
    vehicle's fans) saturate together, and adding them one per iteration spent one iteration per fan.
    Fixed controls have ``u_opt == u`` and never block.

    Returns
    -------
    alpha, blocking
        The step and ``(control, side)`` pairs, side -1 for the lower bound, +1 for the upper.
    """
    alpha = 1.0
    blocking: list[tuple[int, int]] = []
    for j in candidates:
        p = u_opt[j] - u[j]
        if p < 0.0:
            d, side = (lo[j] - u[j]) / p, -1
        elif p > 0.0:
            d, side = (hi[j] - u[j]) / p, 1
        else:
            continue
        if d < alpha:
            alpha, blocking = d, [(j, side)]
        elif d == alpha and blocking:
            blocking.append((j, side))
    return alpha, blocking


# ----------------------------------------------------------------------------------------------------
# the scalar kernel: k = 3 and a few controls (the paper vehicle), on Python floats
# ----------------------------------------------------------------------------------------------------

_SMALL_M: int = 8
"""Largest m handled by :func:`_active_set_k3` (k = 3, diagonal weights): below this size a numpy call
costs more than the arithmetic it does, so the loop runs on Python floats (same algorithm, same numerics
as the array path; sub-problems that need refinement are handed to the array path)."""


def _chol3_solve(
    a00: float, a10: float, a11: float, a20: float, a21: float, a22: float, r0: float, r1: float, r2: float
) -> tuple[float, float, float, float]:
    """Solve the 3x3 SPD system (lower triangle given) whose pivots are >= 1; return x and a cond estimate."""
    l00 = math.sqrt(a00)
    l10 = a10 / l00
    l20 = a20 / l00
    d1 = a11 - l10 * l10
    if d1 < 1.0:
        d1 = 1.0
    l11 = math.sqrt(d1)
    l21 = (a21 - l20 * l10) / l11
    d2 = a22 - l20 * l20 - l21 * l21
    if d2 < 1.0:
        d2 = 1.0
    t0 = r0 / l00
    t1 = (r1 - l10 * t0) / l11
    x2 = (r2 - l20 * t0 - l21 * t1) / d2
    x1 = (t1 - l21 * x2) / l11
    return (t0 - l10 * x1 - l20 * x2) / l00, x1, x2, max(a00, a11, a22) / min(a00, d1, d2)


def _active_set_k3(
    gcols: list[list[float]],
    scols: list[list[float]],
    c: list[float],
    u_pref: list[float],
    lo: list[float],
    hi: list[float],
    wu_sq: list[float],
    inv_wu: list[float],
    u: list[float],
    W: list[int],
    locked: list[bool] | None,
    i_max: int,
) -> tuple[list[float], list[int], int, bool] | _Handover:
    """The active-set loop of :func:`solve_wls` for k = 3, diagonal Wu and Wv, ``tol = 0``, on floats.

    ``gcols[j]`` is column j of G = sqrt(gamma) Wv B, ``scols[j]`` that column divided by ``Wu_jj``. ``u``
    and ``W`` (the projected warm start) are updated in place; ``locked`` flags the controls with
    ``umin == umax`` (None: there are none). Returns ``(u, W, iterations, converged)``, or a
    :class:`_Handover` when a sub-problem is nearly rank deficient: the array path, which refines, then
    carries on from that iteration.
    """
    m = len(u)
    c0, c1, c2 = c
    freed_from = [0] * m
    pinned = [False] * m
    converged = False
    iterations = 0
    y0 = y1 = y2 = 0.0
    for iterations in range(1, i_max + 1):
        free = [j for j in range(m) if W[j] == 0]
        n_free = len(free)
        # r = c - G w, w = the fixed controls on their bounds and the free ones at u_pref
        r0, r1, r2 = c0, c1, c2
        for j in range(m):
            x = u_pref[j] if W[j] == 0 else u[j]
            g0, g1, g2 = gcols[j]
            r0 -= g0 * x
            r1 -= g1 * x
            r2 -= g2 * x
        u_opt = u[:]
        if n_free > 3:  # dual form (I + M M^T) y = r, z = M^T y
            a00 = a10 = a11 = a20 = a21 = a22 = 0.0
            for j in free:
                s0, s1, s2 = scols[j]
                a00 += s0 * s0
                a10 += s1 * s0
                a11 += s1 * s1
                a20 += s2 * s0
                a21 += s2 * s1
                a22 += s2 * s2
            y0, y1, y2, cond = _chol3_solve(a00 + 1.0, a10, a11 + 1.0, a20, a21, a22 + 1.0, r0, r1, r2)
            if cond > _COND_REFINE:
                return _Handover(u, W, iterations - 1, freed_from, [j for j in range(m) if pinned[j]])
            for j in free:
                s0, s1, s2 = scols[j]
                u_opt[j] = u_pref[j] + (s0 * y0 + s1 * y1 + s2 * y2) * inv_wu[j]
        elif n_free == 3:  # primal form (I + M^T M) z = M^T r
            i, j, l = free
            p0, p1, p2 = scols[i]
            q0, q1, q2 = scols[j]
            s0, s1, s2 = scols[l]
            za, zb, zc, cond = _chol3_solve(
                1.0 + p0 * p0 + p1 * p1 + p2 * p2,
                q0 * p0 + q1 * p1 + q2 * p2,
                1.0 + q0 * q0 + q1 * q1 + q2 * q2,
                s0 * p0 + s1 * p1 + s2 * p2,
                s0 * q0 + s1 * q1 + s2 * q2,
                1.0 + s0 * s0 + s1 * s1 + s2 * s2,
                p0 * r0 + p1 * r1 + p2 * r2,
                q0 * r0 + q1 * r1 + q2 * r2,
                s0 * r0 + s1 * r1 + s2 * r2,
            )
            if cond > _COND_REFINE:
                return _Handover(u, W, iterations - 1, freed_from, [j for j in range(m) if pinned[j]])
            u_opt[i] = u_pref[i] + za * inv_wu[i]
            u_opt[j] = u_pref[j] + zb * inv_wu[j]
            u_opt[l] = u_pref[l] + zc * inv_wu[l]
            y0 = r0 - (p0 * za + q0 * zb + s0 * zc)
            y1 = r1 - (p1 * za + q1 * zb + s1 * zc)
            y2 = r2 - (p2 * za + q2 * zb + s2 * zc)
        elif n_free == 2:
            i, j = free
            p0, p1, p2 = scols[i]
            q0, q1, q2 = scols[j]
            a00 = 1.0 + p0 * p0 + p1 * p1 + p2 * p2
            a10 = q0 * p0 + q1 * p1 + q2 * p2
            a11 = 1.0 + q0 * q0 + q1 * q1 + q2 * q2
            d1 = a11 - a10 * a10 / a00
            if d1 < 1.0:
                d1 = 1.0
            if max(a00, a11) / min(a00, d1) > _COND_REFINE:
                return _Handover(u, W, iterations - 1, freed_from, [j for j in range(m) if pinned[j]])
            ha = p0 * r0 + p1 * r1 + p2 * r2
            hb = q0 * r0 + q1 * r1 + q2 * r2
            zb = (hb - a10 / a00 * ha) / d1
            za = (ha - a10 * zb) / a00
            u_opt[i] = u_pref[i] + za * inv_wu[i]
            u_opt[j] = u_pref[j] + zb * inv_wu[j]
            y0 = r0 - (p0 * za + q0 * zb)
            y1 = r1 - (p1 * za + q1 * zb)
            y2 = r2 - (p2 * za + q2 * zb)
        elif n_free == 1:
            (i,) = free
            p0, p1, p2 = scols[i]
            za = (p0 * r0 + p1 * r1 + p2 * r2) / (1.0 + p0 * p0 + p1 * p1 + p2 * p2)
            u_opt[i] = u_pref[i] + za * inv_wu[i]
            y0, y1, y2 = r0 - p0 * za, r1 - p1 * za, r2 - p2 * za
        else:
            y0, y1, y2 = r0, r1, r2

        for j in free:
            if u_opt[j] < lo[j] or u_opt[j] > hi[j]:
                break
        else:
            j = -1
        if j >= 0:  # infeasible: the largest feasible step; the bound(s) reached at it join W
            alpha, blocking = _blocking_step(u, u_opt, lo, hi, free)
            for j in free:
                x = u[j] + alpha * (u_opt[j] - u[j])
                u[j] = lo[j] if x < lo[j] else (hi[j] if x > hi[j] else x)
            for j, side in blocking:
                if alpha == 0.0 and freed_from[j] == side:
                    pinned[j] = True  # its multiplier was rounding noise (see the module docstring)
                u[j] = lo[j] if side < 0 else hi[j]
                W[j] = side
            continue

        u[:] = u_opt
        if n_free == m:
            converged = True
            break
        # multipliers lambda_j = W_j (G^T y + Wu^2 (u_pref - u))_j of the controls on a bound
        best = 0.0
        leaving: list[int] = []  # the most negative multiplier, with its exact ties (identical actuators)
        for j in range(m):
            side = W[j]
            if side == 0 or pinned[j] or (locked is not None and locked[j]):
                continue
            g0, g1, g2 = gcols[j]
            g = g0 * y0 + g1 * y1 + g2 * y2 + wu_sq[j] * (u_pref[j] - u[j])
            lam = g if side > 0 else -g
            if lam < best:
                best, leaving = lam, [j]
            elif lam == best and leaving:
                leaving.append(j)
        if not leaving:
            converged = True
            break
        for j in leaving:
            freed_from[j] = W[j]
            W[j] = 0
    if converged and locked is not None:
        for j in range(m):
            if locked[j]:  # reported on the side the cost pushes against (see WlsResult)
                g0, g1, g2 = gcols[j]
                g = g0 * y0 + g1 * y1 + g2 * y2 + wu_sq[j] * (u_pref[j] - u[j])
                W[j] = 1 if g > 0.0 else -1
    return u, W, iterations, converged


def _solve_small(
    B: np.ndarray,
    v: np.ndarray,
    umin: np.ndarray,
    umax: np.ndarray,
    wv: list[float],
    wu: list[float],
    u_pref: np.ndarray,
    sqrt_gamma: float,
    u0: np.ndarray,
    W_entries: list[int],
    i_max: int,
) -> WlsResult | _Handover | None:
    """:func:`solve_wls` for k = 3, diagonal Wu and Wv, ``tol = 0``: set-up and loop on Python floats.

    Returns the result; or a :class:`_Handover` when a sub-problem needs refinement (the array path
    carries on); or None when an input is non-finite, ``umin > umax`` somewhere or a Wu entry is not
    positive (the array path's checks then raise the error that names it).
    """
    lo = umin.tolist()
    hi = umax.tolist()
    u0_list = u0.tolist()
    pref = u_pref.tolist()
    w0, w1, w2 = wv
    w0 *= sqrt_gamma
    w1 *= sqrt_gamma
    w2 *= sqrt_gamma
    v0, v1, v2 = v.tolist()
    c = [w0 * v0, w1 * v1, w2 * v2]
    gcols = [[w0 * b0, w1 * b1, w2 * b2] for b0, b1, b2 in B.T.tolist()]
    # finiteness of every input in one sum (nan/inf propagate through the products, 0 * inf is nan)
    probe = sum(lo) + sum(hi) + sum(u0_list) + sum(pref) + sum(c) + sum(wu) + sum(map(sum, gcols))
    if not math.isfinite(probe) or min(wu) <= 0.0 or any(map(float.__gt__, lo, hi)):
        return None
    m = len(lo)
    if wu.count(1.0) == m:  # Wu = I
        scols, wu_sq, inv_wu = gcols, wu, wu
    else:
        inv_wu = [1.0 / x for x in wu]
        wu_sq = [x * x for x in wu]
        scols = [[g0 * iw, g1 * iw, g2 * iw] for (g0, g1, g2), iw in zip(gcols, inv_wu)]
    # projection of the warm start (DESIGN §4)
    u = [lo_j if x < lo_j else (hi_j if x > hi_j else x) for x, lo_j, hi_j in zip(u0_list, lo, hi)]
    W = W_entries  # a fresh list, owned here
    flags = list(map(float.__eq__, lo, hi))
    locked = flags if True in flags else None
    if locked is not None or any(W):
        for j in range(m):
            side = W[j]
            if locked is not None and locked[j] and side == 0:
                W[j] = side = -1
            if side:
                u[j] = lo[j] if side < 0 else hi[j]
    solved = _active_set_k3(gcols, scols, c, pref, lo, hi, wu_sq, inv_wu, u, W, locked, i_max)
    if type(solved) is _Handover:
        return solved
    u, W, iterations, converged = solved
    return WlsResult(np.array(u), np.array(W, np.int8), iterations, converged)


# ----------------------------------------------------------------------------------------------------
# the solver
# ----------------------------------------------------------------------------------------------------


def solve_wls(
    B: np.ndarray,
    v: np.ndarray,
    umin: np.ndarray,
    umax: np.ndarray,
    *,
    Wv: np.ndarray,
    Wu: np.ndarray,
    u_pref: np.ndarray,
    gamma: float,
    u0: np.ndarray,
    W0: np.ndarray,
    i_max: int,
    tol: float = DEFAULT_TOL,
) -> WlsResult:
    """Solve the box-constrained WLS allocation problem by the active-set method (Algorithms 1-4).

    Minimises ``||Wu (u - u_pref)||^2 + gamma ||Wv (B u - v)||^2`` over ``umin <= u <= umax``
    (eqs. (55) and (70)) as ``min ||A u - b||`` with ``A = [sqrt(gamma) Wv B; Wu]`` and
    ``b = [sqrt(gamma) Wv v; Wu u_pref]`` (eqs. (56)-(57), sqrt(gamma) per DESIGN §4), warm-started from
    ``(u0, W0)`` after projecting them onto the bounds. See the module docstring for the algorithm.

    Parameters
    ----------
    B : numpy.ndarray
        (k, m) control effectiveness.
    v : numpy.ndarray
        (k,) virtual control demand.
    umin, umax : numpy.ndarray
        (m,) bounds, ``umin <= umax``; ``umin == umax`` locks a control.
    Wv : numpy.ndarray
        (k, k) virtual-control weighting (any matrix; usually diagonal).
    Wu : numpy.ndarray
        (m, m) control weighting: diagonal with positive entries (fast path) or any nonsingular matrix.
    u_pref : numpy.ndarray
        (m,) preferred controls.
    gamma : float
        Weight of the primary objective, > 0 (the paper uses 1e6).
    u0 : numpy.ndarray
        (m,) warm-start point (need not be feasible: it is projected).
    W0 : numpy.ndarray
        (m,) warm-start working set, integers in {-1, 0, +1} (the previous result's ``working_set``).
    i_max : int
        Iteration budget, >= 0.
    tol : float
        Relative multiplier tolerance, >= 0; 0 (the default) acts on every negative multiplier.

    Returns
    -------
    WlsResult
        The feasible iterate, its working set, the iterations used and whether it is optimal.

    Raises
    ------
    ValueError
        On a shape mismatch, non-finite input, ``umin > umax``, ``gamma <= 0``, a negative or non-integer
        ``i_max``, a negative ``tol``, a ``W0`` entry outside {-1, 0, +1} or a singular ``Wu``.
    """
    # ---- checks (float64 arrays of the right shape pass by attribute checks alone) -------------------
    ndarray, f64 = np.ndarray, _F64
    if not (type(B) is ndarray and B.dtype is f64 and B.ndim == 2 and B.size):
        B = _as_matrix(B)
    k, m = B.shape
    vec, mat_k, mat_m = (m,), (k, k), (m, m)
    if not (type(v) is ndarray and v.dtype is f64 and v.shape == (k,)):
        v = _as_float("v", v, (k,))
    if not (type(umin) is ndarray and umin.dtype is f64 and umin.shape == vec):
        umin = _as_float("umin", umin, vec)
    if not (type(umax) is ndarray and umax.dtype is f64 and umax.shape == vec):
        umax = _as_float("umax", umax, vec)
    if not (type(u_pref) is ndarray and u_pref.dtype is f64 and u_pref.shape == vec):
        u_pref = _as_float("u_pref", u_pref, vec)
    if not (type(u0) is ndarray and u0.dtype is f64 and u0.shape == vec):
        u0 = _as_float("u0", u0, vec)
    if not (type(Wv) is ndarray and Wv.dtype is f64 and Wv.shape == mat_k):
        Wv = _as_float("Wv", Wv, mat_k)
    if not (type(Wu) is ndarray and Wu.dtype is f64 and Wu.shape == mat_m):
        Wu = _as_float("Wu", Wu, mat_m)
    if type(W0) is ndarray and W0.dtype is _I8 and W0.shape == vec:  # the previous result's working set
        W_entries = W0.tolist()
        if min(W_entries) < -1 or max(W_entries) > 1:
            raise ValueError(f"solve_wls: W0 entries must be -1, 0 or +1, got {W_entries}")
    else:
        W_entries = _working_set_entries(W0, m)
    if not (type(gamma) is float and 0.0 < gamma < math.inf):
        if isinstance(gamma, (bool, np.bool_)) or not (isinstance(gamma, (int, float, np.number)) and gamma > 0):
            raise ValueError(f"solve_wls: gamma must be a number > 0, got {gamma!r}")
        if not math.isfinite(gamma):
            raise ValueError(f"solve_wls: gamma must be finite, got {gamma!r}")
    if not (type(i_max) is int and i_max >= 0):
        if isinstance(i_max, (bool, np.bool_)) or not isinstance(i_max, (int, np.integer)) or i_max < 0:
            raise ValueError(f"solve_wls: i_max must be an integer >= 0, got {i_max!r}")
    if not (type(tol) is float and tol == 0.0):
        if not (isinstance(tol, (int, float, np.floating)) and 0.0 <= tol < math.inf):
            raise ValueError(f"solve_wls: tol must be a finite number >= 0, got {tol!r}")
    handover = None
    if k == 3 and m <= _SMALL_M and tol == 0.0 and i_max > 0:
        Wv_list = Wv.ravel().tolist()
        Wu_list = Wu.ravel().tolist()
        # diagonal weights with nonzero diagonals (a zero or non-finite one is left to the array path)
        if Wv_list.count(0.0) == 6 and Wu_list.count(0.0) == m * m - m:
            small = _solve_small(
                B, v, umin, umax, Wv_list[::4], Wu_list[:: m + 1], u_pref, math.sqrt(gamma), u0, W_entries, i_max
            )
            if type(small) is WlsResult:
                return small
            # else: a sub-problem that needs refinement (the array path carries on from there), or unusual
            # input (non-finite, umin > umax, Wu <= 0: the checks below say which)
            handover = small
    wu = Wu.diagonal()
    wv = Wv.diagonal()
    diagonal = np.count_nonzero(Wu) == np.count_nonzero(wu)
    diagonal_v = np.count_nonzero(Wv) == np.count_nonzero(wv)
    # finiteness of every float input in one product (nan/inf propagate; a huge but finite input may
    # overflow the probe, then the slow path re-checks element-wise and finds nothing)
    probe = np.concatenate((B.ravel(), v, umin, umax, u_pref, u0, Wv.ravel(), wu if diagonal else Wu.ravel()))
    if not math.isfinite(probe.dot(probe)):
        _raise_if_nonfinite(
            (("B", B), ("v", v), ("umin", umin), ("umax", umax), ("Wv", Wv), ("Wu", Wu), ("u_pref", u_pref),
             ("u0", u0)),
        )
    lo = umin.tolist()
    hi = umax.tolist()
    bad = [j for j in range(m) if lo[j] > hi[j]]
    if bad:
        raise ValueError(f"solve_wls: umin must be <= umax, violated at controls {bad}")
    wu_list = wu.tolist()
    if diagonal and min(wu_list) <= 0.0:
        raise ValueError("solve_wls: a diagonal Wu must have positive diagonal entries")
    if not diagonal and np.linalg.cond(Wu) * np.finfo(np.float64).eps >= 1.0:
        raise ValueError("solve_wls: Wu must be nonsingular")

    # ---- the stacked problem ----------------------------------------------------------------------
    sqrt_gamma = math.sqrt(gamma)
    # GT = G^T, G = sqrt(gamma) Wv B the primary rows of A, as an (m, k) C-ordered array: row j is column j
    # of G, formed entry by entry, and products GT @ x are per-row dot products, so identical columns of B
    # give bit-identical entries of G and of G^T x (the exactness the degenerate cases rely on)
    if diagonal_v:
        wv = wv * sqrt_gamma
        GT = np.multiply(B.T, wv, order="C")
        c = wv * v
    else:
        sWv = Wv * sqrt_gamma
        GT = np.ascontiguousarray(_column_sums(sWv.T[:, :, None] * B[:, None, :]).T)
        c = sWv @ v
    if diagonal:
        if wu_list.count(1.0) == m:  # Wu = I, the common case: z = u - u_pref
            inv_wu = wu_sq = wu
            ST = GT
        else:
            inv_wu = 1.0 / wu
            ST = GT * inv_wu[:, None]  # the sub-problem's M^T = ST[free]
            wu_sq = wu * wu
    else:
        WuTWu = Wu.T @ Wu

    # ---- projection of the warm start (DESIGN §4) -----------------------------------------------
    lock_idx = [j for j in range(m) if lo[j] == hi[j]]
    freed_from = [0] * m  # the bound each control was freed from during this solve (0: never)
    pinned: list[int] = []  # controls whose negative multiplier proved to be rounding noise
    iterations = 0
    if handover is None:
        u_list = [lo[j] if x < lo[j] else (hi[j] if x > hi[j] else x) for j, x in enumerate(u0.tolist())]
        for j in lock_idx:
            if W_entries[j] == 0:
                W_entries[j] = -1  # a locked control is on a bound whatever W0 says
        for j, side in enumerate(W_entries):
            if side:
                u_list[j] = lo[j] if side < 0 else hi[j]
    else:  # carry on where the scalar kernel stopped
        u_list, W_entries, iterations = handover.u, handover.W, handover.iterations_done
        freed_from, pinned = handover.freed_from, handover.pinned

    u = np.array(u_list)
    W = np.array(W_entries, dtype=np.int8)
    free = W == 0
    n_free = W_entries.count(0)

    # ---- active-set iterations (Algorithms 2 and 4, WLS form) -------------------------------------
    converged = False
    grad = None
    for iterations in range(iterations + 1, i_max + 1):
        if n_free == 0:
            u_opt = u
            y = c - u @ GT
        elif diagonal:
            w = np.where(free, u_pref, u)
            r = c - w @ GT
            step = _dual_step_diag if n_free > k else _primal_step_diag
            u_opt, y = step(GT, ST, c, r, wu_sq, inv_wu, u_pref, w, free)
        else:
            u_opt, y = _free_step_general(GT.T, c, Wu, u_pref, u, free, n_free > k)

        opt_list = u_opt.tolist()
        for j in range(m):
            if opt_list[j] < lo[j] or opt_list[j] > hi[j]:
                break
        else:
            j = -1
        if j >= 0:
            # infeasible: the largest feasible step (alpha < 1) towards u_opt; the bound(s) reached at it join W
            alpha, blocking = _blocking_step(u_list, opt_list, lo, hi, range(m))
            for j in range(m):
                x = u_list[j] + alpha * (opt_list[j] - u_list[j])
                u_list[j] = lo[j] if x < lo[j] else (hi[j] if x > hi[j] else x)
            for j, side in blocking:
                if alpha == 0.0 and freed_from[j] == side:
                    # freed earlier, now leaving through the same bound with no progress: its multiplier
                    # was rounding noise (a negative one gives an inward step); keep it on this bound
                    pinned.append(j)
                u_list[j] = lo[j] if side < 0 else hi[j]
                W[j] = side
                free[j] = False
                n_free -= 1
            u = np.array(u_list)
            continue

        u, u_list = u_opt, opt_list
        if n_free == m:  # nothing on a bound: no multipliers
            converged = True
            break
        # multipliers lambda = W .* (A^T d), d = b - A u = [y; Wu (u_pref - u)], y from the sub-problem
        grad = GT @ y + (wu_sq * (u_pref - u) if diagonal else WuTWu @ (u_pref - u))
        lam = W * grad
        if lock_idx:
            lam[lock_idx] = 0.0  # a locked control never leaves its bound
        if pinned:
            lam[pinned] = 0.0
        i_free = int(lam.argmin())
        if lam[i_free] >= 0.0:
            converged = True
            break
        if tol > 0.0:
            abs_u = np.abs(u)
            abs_GT = np.abs(GT)
            if diagonal:
                scale = abs_GT @ np.abs(y) + wu_sq * (np.abs(u_pref) + abs_u)
            else:
                abs_Wu = np.abs(Wu)
                scale = abs_GT @ np.abs(y) + (abs_Wu @ (np.abs(u_pref) + abs_u)) @ abs_Wu
            violated = lam < -tol * scale
            if True not in violated.tolist():
                converged = True
                break
            i_free = int(np.where(violated, lam, 0.0).argmin())
        # the most negative multiplier leaves W, with its exact ties (identical actuators leave together)
        for j in (lam == lam[i_free]).nonzero()[0].tolist():
            freed_from[j] = int(W[j])
            W[j] = 0
            free[j] = True
            n_free += 1

    if converged and lock_idx and grad is not None:
        # report a locked control on the side the cost pushes against (A^T d > 0: it wants to be larger)
        W[lock_idx] = np.where(grad[lock_idx] > 0.0, 1, -1)
    return WlsResult(u=u, working_set=W, iterations=iterations, converged=converged)
