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
2. Each iteration (one pass of the loop body; iterations are counted as QCAT counts ``iter``, so an
   already-optimal warm start takes 1): solve the unconstrained least-squares problem over the free
   controls (``W == 0``) with the others held on their bounds. If its solution is feasible, accept it and
   compute the multipliers ``lambda = W .* (A^T d)``, ``d = b - A u``; stop (converged) when none is
   negative, otherwise free the control with the most negative one. If it is infeasible, take the
   largest feasible step towards it and add the blocking bound to ``W``.
3. After ``i_max`` iterations without convergence the current iterate (always feasible) is returned with
   ``converged = False``; ``i_max = 0`` returns the projected warm start.

Sign convention of the multipliers (QCAT's, checked): with ``d = b - A u``, ``A^T d`` is minus half the
gradient of the cost. At a lower bound (``W = -1``) the point is optimal in that coordinate when the cost
does not decrease for increasing ``u_i``: gradient ``>= 0``, i.e. ``lambda_i = -(A^T d)_i >= 0``. At an
upper bound (``W = +1``) when the gradient is ``<= 0``: ``lambda_i = (A^T d)_i >= 0``.

Multipliers and tolerance
-------------------------
The multipliers are formed from the sub-problem's own scaled residual ``y`` (``d = [y; Wu (u_pref - u)]``),
not by recomputing ``b - A u`` from the rounded ``u``: the latter cancels terms of size
sqrt(gamma) |Wv v| and has an error ~gamma |B|^2 |du|, 1e-2 at gamma = 1e6, which hides real multipliers.

QCAT stops when ``lambda >= -eps`` (absolute). Multipliers scale with gamma, and in degenerate problems
(duplicate columns, unreachable demand) multipliers of order Wu^2 decide the answer while their rounding
scale is of order gamma: no fixed relative threshold is right for both. So by default (``tol = 0``) every
negative multiplier is acted upon, and rounding noise is recognised by its effect instead: in exact
arithmetic freeing a control with a negative multiplier gives a step into the box, so a control freed
earlier that immediately leaves through the same bound with a zero-length step had a noise multiplier;
it is pinned to that bound for the rest of the solve (no add/free cycling). ``tol > 0`` additionally
ignores multipliers with ``lambda_i >= -tol * s_i``, ``s_i = (|A|^T (|d_y| + |Wu| |u|...))_i`` the size of
the terms that form ``(A^T d)_i``: fewer iterations near degenerate points, at some loss of optimality.

Numerics of the free sub-problem (diagonal Wu, the fast path)
-------------------------------------------------------------
With ``z = Wu_F (u_F - u_pref_F)`` and ``M = sqrt(gamma) Wv B_F Wu_F^{-1}`` the sub-problem is
``min ||z||^2 + ||M z - r||^2`` with ``r = sqrt(gamma) Wv (v - B w)``, ``w`` = the fixed controls on their
bounds and the free ones at ``u_pref``. It is solved in the smaller of two forms, never through the normal
equations of ``A`` (condition number ~gamma |B|^2 / Wu^2):

* dual (more free controls than rows, the common case): ``(I + M M^T) y = r``, ``z = M^T y``; a k x k
  solve, well conditioned (~cond(M)^2, independent of gamma) while M has full row rank; ``y`` is then the
  residual computed directly, which is what makes the multipliers accurate;
* primal (as many or fewer free controls than rows, or M nearly row-rank deficient):
  ``(I + M^T M) z = M^T r``.

Both matrices are I + (positive semi-definite): every Cholesky pivot is >= 1 and the factorisation
cannot break down. When the pivots reveal near rank deficiency (zero or duplicate columns of B with gamma
large) the answer is refined iteratively in u-space with the gradient ``G_F^T (c - G u) + Wu_F^2 (u_pref_F
- u_F)`` accumulated column by column, ``G = sqrt(gamma) Wv B`` formed entry by entry too, so identical
columns of B give bit-identical gradient entries and the direction along a duplicate pair (curvature
only Wu^2) is resolved to rounding. Sizes up to 3 are factorised in unrolled Python scalars: at this size
that is far cheaper than a LAPACK call through numpy. Accuracy is established by the oracle tests
(``tests/fcs/allocation/test_wls.py``) for gamma from 1e2 to 1e10.

A full (non-diagonal) Wu takes a slower general path: a thin QR of ``Wu[:, F]`` turns the sub-problem
into the same reduced form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_TOL", "WlsResult", "solve_wls"]

DEFAULT_TOL: float = 0.0
"""Default relative multiplier tolerance of :func:`solve_wls` (see the module docstring)."""

_COND_REFINE: float = 1e5
"""Pivot-ratio estimate of the sub-problem matrix's condition number above which it is treated as nearly
rank deficient: dual form abandoned, primal form iteratively refined."""

_MAX_REFINE_STEPS: int = 4

_F64 = np.dtype(np.float64)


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


# ----------------------------------------------------------------------------------------------------
# input checks (cheap: shapes are attribute checks, finiteness one dot product over all floats)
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


def _as_working_set(x: object, m: int) -> tuple[np.ndarray, list[int]]:
    """Return a fresh int8 copy of the warm-start working set (and its entries as a list), checked."""
    a = np.asarray(x)
    if a.shape != (m,):
        raise ValueError(f"solve_wls: W0 must have shape ({m},), got {a.shape}")
    if a.dtype.kind not in "iu":
        if a.dtype.kind != "f" or not np.array_equal(a, np.round(a)):
            raise ValueError(f"solve_wls: W0 must hold the integers -1, 0, +1, got dtype {a.dtype}")
    entries = a.tolist()
    if min(entries) < -1 or max(entries) > 1:
        raise ValueError(f"solve_wls: W0 entries must be -1, 0 or +1, got {entries}")
    return a.astype(np.int8), entries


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


def _primal_step_diag(
    G: np.ndarray,
    S: np.ndarray,
    c: np.ndarray,
    r: np.ndarray,
    wu: np.ndarray,
    inv_wu: np.ndarray,
    u_pref: np.ndarray,
    w: np.ndarray,
    free: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Free sub-problem (diagonal Wu) in the primal form ``(I + M^T M) z = M^T r``, M = S[:, free].

    When the pivots show near rank deficiency the answer is refined in u-space with the gradient
    ``G_F^T (c - G u) + Wu_F^2 (u_pref_F - u_F)`` accumulated column by column: identical columns of B
    (hence of G) give bit-identical entries, so the direction along a duplicate pair, whose curvature is
    only Wu^2, is resolved to rounding.

    Returns
    -------
    u, y, refined
        The sub-problem solution (fixed controls as in ``w``), ``y = c - G u`` and whether it was refined.
    """
    idx = free.nonzero()[0]
    M = S[:, idx]
    factor, cond = _factor_identity_plus(M.T @ M)
    z = _solve_factored(factor, r @ M)
    u = w.copy()
    inv_wu_f = inv_wu[idx]
    u[idx] += z * inv_wu_f
    if cond <= _COND_REFINE:
        return u, r - M @ z, False
    G_f = G[:, idx]
    wu_sq_f = wu[idx] ** 2
    u_pref_f = u_pref[idx]
    for _ in range(_MAX_REFINE_STEPS):
        grad = _column_sums(G_f * (c - G @ u)[:, None]) + wu_sq_f * (u_pref_f - u[idx])
        du = _solve_factored(factor, grad * inv_wu_f) * inv_wu_f
        u[idx] += du
        if not np.any(np.abs(du) > 1e-15 * np.abs(u[idx])):
            break
    return u, c - G @ u, True


def _free_step_general(
    G: np.ndarray,
    c: np.ndarray,
    Wu: np.ndarray,
    u_pref: np.ndarray,
    u: np.ndarray,
    free: np.ndarray,
    dual: bool,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Free sub-problem for a full (nonsingular) Wu, the fixed controls held at ``u``.

    With the thin QR ``Wu[:, F] = Q R`` and ``e = Wu (u_pref - u_X)`` (u_X: u with the free entries
    zeroed), ``||Wu (u - u_pref)||^2 = ||R u_F - Q^T e||^2 + const``; substituting ``z = R u_F - Q^T e``
    gives the reduced problem ``min ||z||^2 + ||M z - r||^2`` of the diagonal path with
    ``M = G_F R^{-1}``, ``r = c - G u_X - M Q^T e``.

    Returns
    -------
    u, y, exact_structure
        The sub-problem solution, its scaled primary residual and whether it came from the primal form.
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
        primal = True
    else:
        z, y = solved
        primal = False
    u_fix[idx] = np.linalg.solve(R, z + qe)
    return u_fix, y, primal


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
    # ---- checks ------------------------------------------------------------------------------------
    B = _as_matrix(B)
    k, m = B.shape
    v = _as_float("v", v, (k,))
    umin = _as_float("umin", umin, (m,))
    umax = _as_float("umax", umax, (m,))
    u_pref = _as_float("u_pref", u_pref, (m,))
    u0 = _as_float("u0", u0, (m,))
    Wv = _as_float("Wv", Wv, (k, k))
    Wu = _as_float("Wu", Wu, (m, m))
    W, W_entries = _as_working_set(W0, m)
    if isinstance(gamma, (bool, np.bool_)) or not (isinstance(gamma, (int, float, np.number)) and gamma > 0):
        raise ValueError(f"solve_wls: gamma must be a number > 0, got {gamma!r}")
    if isinstance(i_max, (bool, np.bool_)) or not isinstance(i_max, (int, np.integer)) or i_max < 0:
        raise ValueError(f"solve_wls: i_max must be an integer >= 0, got {i_max!r}")
    if not (isinstance(tol, (int, float, np.floating)) and 0.0 <= tol < math.inf):
        raise ValueError(f"solve_wls: tol must be a finite number >= 0, got {tol!r}")

    if not math.isfinite(gamma):
        raise ValueError(f"solve_wls: gamma must be finite, got {gamma!r}")
    wu = Wu.diagonal()
    diagonal = np.count_nonzero(Wu) == np.count_nonzero(wu)
    # finiteness of every float input in one product (nan/inf propagate; a huge but finite input may
    # overflow the probe, then the slow path re-checks element-wise and finds nothing)
    probe = np.concatenate((B.ravel(), v, umin, umax, u_pref, u0, Wv.ravel(), wu if diagonal else Wu.ravel()))
    if not math.isfinite(probe.dot(probe)):
        _raise_if_nonfinite(
            (("B", B), ("v", v), ("umin", umin), ("umax", umax), ("Wv", Wv), ("Wu", Wu), ("u_pref", u_pref),
             ("u0", u0)),
        )
    sqrt_gamma = math.sqrt(gamma)
    sWv = Wv * sqrt_gamma
    # rows of A for the primary objective, (k, m), formed in the same order for every column (not by
    # BLAS), so that identical columns of B give bit-identical columns of G
    wv = sWv.diagonal()
    if np.count_nonzero(Wv) == np.count_nonzero(wv):
        G = wv[:, None] * B
    else:
        G = _column_sums(sWv.T[:, :, None] * B[:, None, :])
    c = sWv @ v
    span = umax - umin
    span_min = min(span.tolist())
    if span_min < 0.0:
        raise ValueError(f"solve_wls: umin must be <= umax, violated at controls {np.flatnonzero(span < 0.0).tolist()}")

    if diagonal:
        if min(wu.tolist()) <= 0.0:
            raise ValueError("solve_wls: a diagonal Wu must have positive diagonal entries")
        inv_wu = 1.0 / wu
        S = G * inv_wu  # the sub-problem's M is S[:, free]
        wu_sq = wu * wu
    else:
        if np.linalg.cond(Wu) * np.finfo(np.float64).eps >= 1.0:
            raise ValueError("solve_wls: Wu must be nonsingular")
        WuTWu = Wu.T @ Wu

    # ---- projection of the warm start (DESIGN §4) -----------------------------------------------
    u = np.minimum(np.maximum(u0, umin), umax)
    lock_idx = None
    if span_min == 0.0:
        locked = span == 0.0
        lock_idx = locked.nonzero()[0]
        W[locked & (W == 0)] = -1  # a locked control is on a bound whatever W0 says
    if lock_idx is not None or any(W_entries):
        np.copyto(u, umin, where=W < 0)
        np.copyto(u, umax, where=W > 0)
    free = W == 0

    # ---- active-set iterations (Algorithms 2 and 4, WLS form) -------------------------------------
    converged = False
    iterations = 0
    grad = None
    freed_from = None  # int8 (m,): the bound each control was freed from during this solve (0: never)
    pinned = None  # bool (m,): controls whose negative multiplier proved to be rounding noise
    for iterations in range(1, i_max + 1):
        n_free = int(np.count_nonzero(free))
        exact_structure = True  # y @ G may be formed by BLAS only after a well-conditioned dual solve
        if n_free == 0:
            u_opt = u
            y = c - G @ u
        elif diagonal:
            w = np.where(free, u_pref, u)
            r = c - G @ w
            solved = _dual_solve(S * free, r) if n_free > k else None
            if solved is not None:
                z, y = solved
                u_opt = w + z * inv_wu
                exact_structure = False
            else:
                u_opt, y, _ = _primal_step_diag(G, S, c, r, wu, inv_wu, u_pref, w, free)
        else:
            u_opt, y, exact_structure = _free_step_general(G, c, Wu, u_pref, u, free, n_free > k)

        if True in (u_opt < umin).tolist() or True in (u_opt > umax).tolist():
            # infeasible: the largest feasible step, and the blocking bound joins W (fixed controls: p == 0)
            p = u_opt - u
            dist = np.divide(np.where(p < 0.0, umin, umax) - u, p, out=np.ones(m), where=p != 0.0)
            i_block = int(dist.argmin())
            side = -1 if p[i_block] < 0.0 else 1
            if dist[i_block] == 0.0 and freed_from is not None and freed_from[i_block] == side:
                # freed earlier, now leaving through the same bound with no progress: its multiplier
                # was rounding noise (a negative one gives an inward step); keep it on this bound
                if pinned is None:
                    pinned = np.zeros(m, dtype=bool)
                pinned[i_block] = True
            u = np.minimum(np.maximum(u + dist[i_block] * p, umin), umax)
            u[i_block] = umin[i_block] if side < 0 else umax[i_block]
            W[i_block] = side
            free[i_block] = False
            continue

        u = u_opt
        if n_free == m:  # nothing on a bound: no multipliers
            converged = True
            break
        # multipliers lambda = W .* (A^T d), d = b - A u = [y; Wu (u_pref - u)], y from the sub-problem
        Gty = _column_sums(G * y[:, None]) if exact_structure else y @ G
        grad = Gty + (wu_sq * (u_pref - u) if diagonal else WuTWu @ (u_pref - u))
        lam = W * grad
        if lock_idx is not None:
            lam[lock_idx] = 0.0  # a locked control never leaves its bound
        if pinned is not None:
            lam[pinned] = 0.0
        i_free = int(lam.argmin())
        if lam[i_free] >= 0.0:
            converged = True
            break
        if tol > 0.0:
            abs_u = np.abs(u)
            if diagonal:
                scale = np.abs(y) @ np.abs(G) + wu_sq * (np.abs(u_pref) + abs_u)
            else:
                abs_Wu = np.abs(Wu)
                scale = np.abs(y) @ np.abs(G) + (abs_Wu @ (np.abs(u_pref) + abs_u)) @ abs_Wu
            violated = lam < -tol * scale
            if True not in violated.tolist():
                converged = True
                break
            i_free = int(np.where(violated, lam, 0.0).argmin())
        if freed_from is None:
            freed_from = np.zeros(m, dtype=np.int8)
        freed_from[i_free] = W[i_free]
        W[i_free] = 0
        free[i_free] = True

    if converged and lock_idx is not None and grad is not None:
        # report a locked control on the side the cost pushes against (A^T d > 0: it wants to be larger)
        W[lock_idx] = np.where(grad[lock_idx] > 0.0, 1, -1)
    return WlsResult(u=u, working_set=W, iterations=iterations, converged=converged)
