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

One algorithm, compiled or interpreted
--------------------------------------
The whole solve (checks, set-up, projection, iterations) is one kernel, :func:`_wls_kernel` with the
active-set core :func:`_active_set`, written in scalar loops over flat sequences (:mod:`fcs.compiled`):
numba compiles it (``cache=True``, one explicit signature; :func:`warm_up` loads it before a flight) and
without numba (or with ``VTOL_NO_NUMBA=1``) the same functions run as plain Python on lists. Every size
(k, m) and both weightings take the same code: a diagonal Wu scales the columns, a full one goes through
a Householder QR of ``Wu[:, F]`` into the same reduced sub-problem. Both paths are held to the same oracle
tests (``tests/fcs/allocation/test_wls.py``: agreement with ``scipy.optimize.lsq_linear(method="bvls")`` to
1e-8 for gamma from 1e2 to 1e10) and to each other.

The core, :func:`solve_stacked`, takes the primary rows already weighted (``G = sqrt(gamma) Wv B``,
``c = sqrt(gamma) Wv v``): a formulation that stacks its own rows (per-priority weights, a lexicographic
sequence of solves) reuses the same active-set machinery through it.
"""

from __future__ import annotations

import math
from dataclasses import FrozenInstanceError
from typing import NamedTuple

import numpy as np

from fcs import compiled
from fcs.compiled import jitable, new_floats, new_indices

__all__ = ["DEFAULT_TOL", "WlsResult", "kernel_path", "solve_stacked", "solve_wls", "warm_up"]

DEFAULT_TOL: float = 0.0
"""Default relative multiplier tolerance of :func:`solve_wls` (see the module docstring)."""

_COND_REFINE: float = 1e5
"""Pivot-ratio estimate of the sub-problem matrix's condition number above which it is treated as nearly
rank deficient: its solution is then refined with exact-structure gradients."""

_MAX_REFINE_STEPS: int = 4

_F64 = np.dtype(np.float64)
_I8 = np.dtype(np.int8)

# kernel status codes (0: solved); the wrapper turns the others into the ValueError that names the input
_NONFINITE, _UMIN_ABOVE_UMAX, _WU_NOT_POSITIVE, _W0_RANGE, _WU_FULL, _RECHECK = 1, 2, 3, 4, 5, 6


class _WlsFields(NamedTuple):
    u: np.ndarray
    working_set: np.ndarray
    iterations: int
    converged: bool


class WlsResult(_WlsFields):
    """Result of :func:`solve_wls` (immutable: assigning a field raises ``dataclasses.FrozenInstanceError``).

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

    __slots__ = ()

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"cannot assign to field {name!r}")


_new_result = tuple.__new__


# ----------------------------------------------------------------------------------------------------
# the kernel: scalar loops over flat sequences (row-major k x m matrices), compiled or interpreted
# ----------------------------------------------------------------------------------------------------


@jitable
def _cholesky_identity_plus(A, n):  # type: ignore[no-untyped-def]
    """Factor ``A = I + K`` (n x n, K PSD, lower triangle read) in place into L; return a condition estimate.

    Every pivot of ``I + K`` is >= 1 in exact arithmetic (a Schur complement of I + PSD is itself I + PSD),
    so computed pivots below 1 are rounding and are lifted to 1: the factorisation cannot break down. The
    estimate is the largest diagonal entry of ``I + K`` over the smallest squared pivot.
    """
    diag_max = 0.0
    pivot_min = math.inf
    for p in range(n):
        app = A[p * n + p]
        if app > diag_max:
            diag_max = app
        d = app
        for q in range(p):
            d -= A[p * n + q] * A[p * n + q]
        if d < 1.0:
            d = 1.0
        if d < pivot_min:
            pivot_min = d
        lpp = math.sqrt(d)
        A[p * n + p] = lpp
        for i in range(p + 1, n):
            s = A[i * n + p]
            for q in range(p):
                s -= A[i * n + q] * A[p * n + q]
            A[i * n + p] = s / lpp
    return diag_max / pivot_min


@jitable
def _cholesky_solve(L, n, x):  # type: ignore[no-untyped-def]
    """Solve ``L L^T x = rhs`` in place (``x`` holds rhs on entry)."""
    for i in range(n):
        s = x[i]
        for q in range(i):
            s -= L[i * n + q] * x[q]
        x[i] = s / L[i * n + i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for q in range(i + 1, n):
            s -= L[q * n + i] * x[q]
        x[i] = s / L[i * n + i]


@jitable
def _residual(k, m, G, c, u, out):  # type: ignore[no-untyped-def]
    """``out = c - G u``, each row summed over the controls in order."""
    for a in range(k):
        s = c[a]
        for j in range(m):
            s -= G[a * m + j] * u[j]
        out[a] = s


@jitable
def _diagonal_step(k, m, G, S, c, pref, wu_sq, inv_wu, u, W, F, n, u_opt, y, A, x, e, g):  # type: ignore[no-untyped-def]
    """Free sub-problem for a diagonal Wu: ``u_opt`` (fixed controls as in ``u``) and ``y = c - G u_opt``.

    With ``M = S[:, F]`` (``S = G Wu^{-1}``) and ``r = c - G w`` (w: the fixed controls on their bounds and the
    free ones at ``u_pref``) it solves ``min ||z||^2 + ||M z - r||^2``, ``z = Wu_F (u_F - u_pref_F)``:

    * dual (n > k): ``(I + M M^T) y = r``, ``z = M^T y``: ``y`` is the scaled residual, computed directly;
    * primal (n <= k): ``(I + M^T M) z = M^T r``.

    When the pivots show near rank deficiency (zero or duplicate columns of B, the six-fan thrust columns
    spanning only F_Z-M, gamma large) the answer is refined in u-space with the exact-structure gradient
    ``G_F^T (c - G u) + Wu_F^2 (u_pref_F - u_F)`` (identical columns of B give bit-identical entries),
    each correction applied through the same factor (the dual one by the Woodbury identity
    ``(I + M^T M)^{-1} h = h - M^T (I + M M^T)^{-1} M h``).
    """
    for j in range(m):
        u_opt[j] = u[j]
    for a in range(k):
        s = c[a]
        for j in range(m):
            s -= G[a * m + j] * (pref[j] if W[j] == 0 else u[j])
        y[a] = s  # r, overwritten by the residual below
    if n > k:  # dual form
        for a in range(k):
            for b in range(a + 1):
                s = 0.0
                for p in range(n):
                    j = F[p]
                    s += S[a * m + j] * S[b * m + j]
                A[a * k + b] = s + 1.0 if a == b else s
        cond = _cholesky_identity_plus(A, k)
        _cholesky_solve(A, k, y)
        for p in range(n):
            j = F[p]
            s = 0.0
            for a in range(k):
                s += S[a * m + j] * y[a]
            u_opt[j] = pref[j] + s * inv_wu[j]
        if cond <= _COND_REFINE:
            return
        for _ in range(_MAX_REFINE_STEPS):
            _residual(k, m, G, c, u_opt, e)
            for p in range(n):
                j = F[p]
                s = wu_sq[j] * (pref[j] - u_opt[j])
                t = 0.0
                for a in range(k):
                    t += G[a * m + j] * e[a]
                g[p] = (t + s) * inv_wu[j]
            for a in range(k):
                s = 0.0
                for p in range(n):
                    s += S[a * m + F[p]] * g[p]
                x[a] = s
            _cholesky_solve(A, k, x)
            moved = False
            for p in range(n):
                j = F[p]
                s = 0.0
                for a in range(k):
                    s += S[a * m + j] * x[a]
                du = (g[p] - s) * inv_wu[j]
                u_opt[j] += du
                if abs(du) > 1e-15 * abs(u_opt[j]):
                    moved = True
            if not moved:
                break
        _residual(k, m, G, c, u_opt, y)
        return
    # primal form
    for p in range(n):
        jp = F[p]
        for q in range(p + 1):
            jq = F[q]
            s = 0.0
            for a in range(k):
                s += S[a * m + jp] * S[a * m + jq]
            A[p * n + q] = s + 1.0 if p == q else s
        s = 0.0
        for a in range(k):
            s += S[a * m + jp] * y[a]
        x[p] = s
    cond = _cholesky_identity_plus(A, n)
    _cholesky_solve(A, n, x)
    for p in range(n):
        j = F[p]
        u_opt[j] = pref[j] + x[p] * inv_wu[j]
    if cond <= _COND_REFINE:
        for a in range(k):
            s = y[a]
            for p in range(n):
                s -= S[a * m + F[p]] * x[p]
            y[a] = s
        return
    for _ in range(_MAX_REFINE_STEPS):
        _residual(k, m, G, c, u_opt, e)
        for p in range(n):
            j = F[p]
            t = 0.0
            for a in range(k):
                t += G[a * m + j] * e[a]
            x[p] = (t + wu_sq[j] * (pref[j] - u_opt[j])) * inv_wu[j]
        _cholesky_solve(A, n, x)
        moved = False
        for p in range(n):
            j = F[p]
            du = x[p] * inv_wu[j]
            u_opt[j] += du
            if abs(du) > 1e-15 * abs(u_opt[j]):
                moved = True
        if not moved:
            break
    _residual(k, m, G, c, u_opt, y)


@jitable
def _general_step(k, m, G, c, Wu, pref, u, W, F, n, u_opt, y, A, x, X, qe, M, r, z):  # type: ignore[no-untyped-def]
    """Free sub-problem for a full (nonsingular) Wu, the fixed controls held at ``u``.

    With the thin QR ``Wu[:, F] = Q R`` (Householder) and ``e = Wu (u_pref - u_X)`` (u_X: u with the free
    entries zeroed), ``||Wu (u - u_pref)||^2 = ||R u_F - Q^T e||^2 + const``; substituting
    ``z = R u_F - Q^T e`` gives the reduced problem ``min ||z||^2 + ||M z - r||^2`` of the diagonal case
    with ``M = G_F R^{-1}``, ``r = c - G u_X - M Q^T e``: dual when n > k and well conditioned, else primal
    with refinement in z. Returns the answer in ``u_opt`` and the scaled residual in ``y``.
    """
    # X = Wu[:, F] (m x n), e = Wu (u_pref - u_X) in qe (length m)
    for i in range(m):
        s = 0.0
        for l in range(m):
            s += Wu[i * m + l] * (pref[l] - (0.0 if W[l] == 0 else u[l]))
        qe[i] = s
        for p in range(n):
            X[i * n + p] = Wu[i * m + F[p]]
    for p in range(n):  # Householder QR; R overwrites the upper triangle of X, Q^T e overwrites qe
        norm2 = 0.0
        for i in range(p, m):
            norm2 += X[i * n + p] * X[i * n + p]
        x0 = X[p * n + p]
        alpha = -math.sqrt(norm2) if x0 >= 0.0 else math.sqrt(norm2)
        v0 = x0 - alpha
        vn2 = norm2 - x0 * x0 + v0 * v0
        if vn2 > 0.0:
            for q in range(p + 1, n):
                s = v0 * X[p * n + q]
                for i in range(p + 1, m):
                    s += X[i * n + p] * X[i * n + q]
                f = 2.0 * s / vn2
                X[p * n + q] -= f * v0
                for i in range(p + 1, m):
                    X[i * n + q] -= f * X[i * n + p]
            s = v0 * qe[p]
            for i in range(p + 1, m):
                s += X[i * n + p] * qe[i]
            f = 2.0 * s / vn2
            qe[p] -= f * v0
            for i in range(p + 1, m):
                qe[i] -= f * X[i * n + p]
        X[p * n + p] = alpha
    # M = G_F R^{-1} (k x n, from M R = G_F) and r = c - G u_X - M qe
    for a in range(k):
        for q in range(n):
            s = G[a * m + F[q]]
            for p in range(q):
                s -= M[a * n + p] * X[p * n + q]
            M[a * n + q] = s / X[q * n + q]
        s = c[a]
        for j in range(m):
            if W[j] != 0:
                s -= G[a * m + j] * u[j]
        for p in range(n):
            s -= M[a * n + p] * qe[p]
        r[a] = s
    solved = False
    if n > k:  # dual form, unless nearly row-rank deficient
        for a in range(k):
            for b in range(a + 1):
                s = 0.0
                for p in range(n):
                    s += M[a * n + p] * M[b * n + p]
                A[a * k + b] = s + 1.0 if a == b else s
        if _cholesky_identity_plus(A, k) <= _COND_REFINE:
            for a in range(k):
                y[a] = r[a]
            _cholesky_solve(A, k, y)
            for p in range(n):
                s = 0.0
                for a in range(k):
                    s += M[a * n + p] * y[a]
                z[p] = s
            solved = True
    if not solved:  # primal form (I + M^T M) z = M^T r
        for p in range(n):
            for q in range(p + 1):
                s = 0.0
                for a in range(k):
                    s += M[a * n + p] * M[a * n + q]
                A[p * n + q] = s + 1.0 if p == q else s
            s = 0.0
            for a in range(k):
                s += M[a * n + p] * r[a]
            z[p] = s
        cond = _cholesky_identity_plus(A, n)
        _cholesky_solve(A, n, z)
        if cond > _COND_REFINE:
            for _ in range(_MAX_REFINE_STEPS):
                for a in range(k):
                    s = r[a]
                    for p in range(n):
                        s -= M[a * n + p] * z[p]
                    y[a] = s
                for p in range(n):
                    s = 0.0
                    for a in range(k):
                        s += M[a * n + p] * y[a]
                    x[p] = s - z[p]
                _cholesky_solve(A, n, x)
                moved = False
                for p in range(n):
                    z[p] += x[p]
                    if abs(x[p]) > 1e-15 * abs(z[p]):
                        moved = True
                if not moved:
                    break
        for a in range(k):
            s = r[a]
            for p in range(n):
                s -= M[a * n + p] * z[p]
            y[a] = s
    # u_F = R^{-1} (z + Q^T e)
    for j in range(m):
        u_opt[j] = u[j]
    for p in range(n - 1, -1, -1):
        s = z[p] + qe[p]
        for q in range(p + 1, n):
            s -= X[p * n + q] * x[q]
        x[p] = s / X[p * n + p]
        u_opt[F[p]] = x[p]


@jitable
def _active_set(k, m, G, S, c, pref, lo, hi, wu_sq, inv_wu, Wu, WtW, diagonal, u, W, locked, i_max, tol):  # type: ignore[no-untyped-def]
    """The active-set loop (Algorithms 2 and 4 in WLS form) from the projected warm start ``(u, W)``.

    ``G`` (k x m, row-major) holds the weighted primary rows and ``c`` their target; ``S = G Wu^{-1}`` for a
    diagonal Wu (``wu_sq``, ``inv_wu`` its squares and inverses), otherwise ``Wu`` and ``WtW = Wu^T Wu``
    are used. ``u`` and ``W`` are updated in place; ``locked`` flags ``umin == umax``. Returns
    ``(iterations, converged)``.
    """
    size = k if k > m else m
    full = 0 if diagonal else 1
    ints = new_indices(5 * m)  # one allocation each for the integer and the float work arrays
    F = ints[0:m]
    freed = ints[m : 2 * m]
    pinned = ints[2 * m : 3 * m]
    blockers = ints[3 * m : 4 * m]
    sides = ints[4 * m : 5 * m]
    floats = new_floats(4 * m + 3 * k + size * size + 3 * size + full * (m * m + k * m))
    u_opt = floats[0:m]
    grad = floats[m : 2 * m]
    lam = floats[2 * m : 3 * m]
    qe = floats[3 * m : 4 * m]
    o = 4 * m
    y = floats[o : o + k]
    e = floats[o + k : o + 2 * k]
    r = floats[o + 2 * k : o + 3 * k]
    o += 3 * k
    A = floats[o : o + size * size]
    o += size * size
    x = floats[o : o + size]
    g = floats[o + size : o + 2 * size]
    z = floats[o + 2 * size : o + 3 * size]
    o += 3 * size
    X = floats[o : o + full * m * m]
    M = floats[o + full * m * m : o + full * (m * m + k * m)]
    any_locked = False
    for j in range(m):
        if locked[j]:
            any_locked = True
    converged = False
    have_grad = False
    iterations = 0
    for it in range(1, i_max + 1):
        iterations = it
        n = 0
        for j in range(m):
            if W[j] == 0:
                F[n] = j
                n += 1
        if n == 0:
            for j in range(m):
                u_opt[j] = u[j]
            _residual(k, m, G, c, u, y)
        elif diagonal:
            _diagonal_step(k, m, G, S, c, pref, wu_sq, inv_wu, u, W, F, n, u_opt, y, A, x, e, g)
        else:
            _general_step(k, m, G, c, Wu, pref, u, W, F, n, u_opt, y, A, x, X, qe, M, r, z)

        feasible = True
        for j in range(m):
            if u_opt[j] < lo[j] or u_opt[j] > hi[j]:
                feasible = False
                break
        if not feasible:
            # the largest feasible step (alpha < 1) towards u_opt; every bound reached at it joins W together
            # (identical actuators saturate together; QCAT adds the first one only)
            alpha = 1.0
            n_block = 0
            for j in range(m):
                step = u_opt[j] - u[j]
                if step < 0.0:
                    d = (lo[j] - u[j]) / step
                    side = -1
                elif step > 0.0:
                    d = (hi[j] - u[j]) / step
                    side = 1
                else:
                    continue
                if d < alpha:
                    alpha = d
                    blockers[0] = j
                    sides[0] = side
                    n_block = 1
                elif d == alpha and n_block > 0:
                    blockers[n_block] = j
                    sides[n_block] = side
                    n_block += 1
            for j in range(m):
                xj = u[j] + alpha * (u_opt[j] - u[j])
                u[j] = lo[j] if xj < lo[j] else (hi[j] if xj > hi[j] else xj)
            for b in range(n_block):
                j = blockers[b]
                side = sides[b]
                if alpha == 0.0 and freed[j] == side:
                    # freed earlier, now leaving through the same bound with no progress: its multiplier was
                    # rounding noise (a negative one gives an inward step); keep it on this bound
                    pinned[j] = 1
                u[j] = lo[j] if side < 0 else hi[j]
                W[j] = side
            continue

        for j in range(m):
            u[j] = u_opt[j]
        if n == m:  # nothing on a bound: no multipliers
            converged = True
            break
        # multipliers lambda = W .* (A^T d), d = b - A u = [y; Wu (u_pref - u)], y from the sub-problem
        have_grad = True
        i_free = 0
        for j in range(m):
            s = 0.0
            for a in range(k):
                s += G[a * m + j] * y[a]
            if diagonal:
                s += wu_sq[j] * (pref[j] - u[j])
            else:
                t = 0.0
                for l in range(m):
                    t += WtW[j * m + l] * (pref[l] - u[l])
                s += t
            grad[j] = s
            lam[j] = 0.0 if (locked[j] or pinned[j] or W[j] == 0) else (s if W[j] > 0 else -s)
            if lam[j] < lam[i_free]:
                i_free = j
        if lam[i_free] >= 0.0:
            converged = True
            break
        if tol > 0.0:
            # ignore multipliers that are small against the terms that form them (module docstring)
            i_free = -1
            for j in range(m):
                s = 0.0
                for a in range(k):
                    s += abs(G[a * m + j]) * abs(y[a])
                if diagonal:
                    s += wu_sq[j] * (abs(pref[j]) + abs(u[j]))
                else:
                    for i in range(m):
                        t = 0.0
                        for l in range(m):
                            t += abs(Wu[i * m + l]) * (abs(pref[l]) + abs(u[l]))
                        s += t * abs(Wu[i * m + j])
                if lam[j] < -tol * s and (i_free < 0 or lam[j] < lam[i_free]):
                    i_free = j
            if i_free < 0:
                converged = True
                break
        # the most negative multiplier leaves W, with its exact ties (identical actuators leave together)
        leaving = lam[i_free]
        for j in range(m):
            if lam[j] == leaving:
                freed[j] = W[j]
                W[j] = 0
    if converged and any_locked and have_grad:
        for j in range(m):
            if locked[j]:  # reported on the side the cost pushes against (A^T d > 0: it wants to be larger)
                W[j] = 1 if grad[j] > 0.0 else -1
    return iterations, converged


def _wls_kernel(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, tol, full_wu_checked, u, W):  # type: ignore[no-untyped-def]
    """Checks, set-up, projection and the active-set loop of :func:`solve_wls`.

    Matrices come as rows (``B[i][j]``), vectors as sequences; the answer is written into ``u`` and ``W``
    (length m). Returns ``(iterations, converged, status)``; a non-zero status names a problem with the
    input (the module's status codes) and nothing else is meaningful then. A full Wu returns
    :data:`_WU_FULL` unless ``full_wu_checked`` says the caller has checked it to be nonsingular.
    """
    k = len(v)
    m = len(umin)
    # ---- shapes and scalars: anything unusual goes back to the wrapper, whose checks name it -----------
    if len(B) != k or len(Wv) != k or len(Wu) != m or len(umax) != m or len(u_pref) != m or len(u0) != m:
        return 0, False, _RECHECK
    if len(W0) != m or len(u) != m or len(W) != m or k < 1 or m < 1:
        return 0, False, _RECHECK
    for i in range(k):
        if len(B[i]) != m or len(Wv[i]) != k:
            return 0, False, _RECHECK
    for j in range(m):
        if len(Wu[j]) != m:
            return 0, False, _RECHECK
    if not (gamma > 0.0 and gamma < math.inf and i_max >= 0 and tol >= 0.0 and tol < math.inf):
        return 0, False, _RECHECK
    locked = new_indices(m)
    # ---- checks --------------------------------------------------------------------------------------
    for j in range(m):
        if W0[j] < -1 or W0[j] > 1:
            return 0, False, _W0_RANGE
    finite = True
    for i in range(k):
        if not math.isfinite(v[i]):
            finite = False
        for j in range(m):
            if not math.isfinite(B[i][j]):
                finite = False
        for l in range(k):
            if not math.isfinite(Wv[i][l]):
                finite = False
    diagonal = True
    for j in range(m):
        if not (math.isfinite(umin[j]) and math.isfinite(umax[j]) and math.isfinite(u_pref[j])
                and math.isfinite(u0[j])):
            finite = False
        for l in range(m):
            if not math.isfinite(Wu[j][l]):
                finite = False
            elif l != j and Wu[j][l] != 0.0:
                diagonal = False
    if not finite:
        return 0, False, _NONFINITE
    for j in range(m):
        if umin[j] > umax[j]:
            return 0, False, _UMIN_ABOVE_UMAX
    if diagonal:
        for j in range(m):
            if Wu[j][j] <= 0.0:
                return 0, False, _WU_NOT_POSITIVE
    elif not full_wu_checked:
        return 0, False, _WU_FULL
    # ---- the stacked problem: G = sqrt(gamma) Wv B (rows summed in order: identical columns of B give
    # bit-identical columns of G), c = sqrt(gamma) Wv v ---------------------------------------------------
    sqrt_gamma = math.sqrt(gamma)
    n_wu = 1 if diagonal else m * m  # Wu and Wu^T Wu are kept only when Wu is full
    floats = new_floats(2 * k * m + k + 2 * m + 2 * n_wu)
    G = floats[0 : k * m]
    S = floats[k * m : 2 * k * m]
    c = floats[2 * k * m : 2 * k * m + k]
    o = 2 * k * m + k
    wu_sq = floats[o : o + m]
    inv_wu = floats[o + m : o + 2 * m]
    o += 2 * m
    Wu_flat = floats[o : o + n_wu]
    WtW = floats[o + n_wu : o + 2 * n_wu]
    diagonal_v = True
    for i in range(k):
        for l in range(k):
            if l != i and Wv[i][l] != 0.0:
                diagonal_v = False
    for i in range(k):
        if diagonal_v:
            w = Wv[i][i] * sqrt_gamma
            c[i] = w * v[i]
            for j in range(m):
                G[i * m + j] = B[i][j] * w
        else:
            s = 0.0
            for l in range(k):
                s += Wv[i][l] * sqrt_gamma * v[l]
            c[i] = s
            for j in range(m):
                s = 0.0
                for l in range(k):
                    s += Wv[i][l] * sqrt_gamma * B[l][j]
                G[i * m + j] = s
    if diagonal:
        for j in range(m):
            w = Wu[j][j]
            wu_sq[j] = w * w
            inv_wu[j] = 1.0 / w
        for i in range(k):
            for j in range(m):
                S[i * m + j] = G[i * m + j] * inv_wu[j]
    else:
        for i in range(m):
            for j in range(m):
                Wu_flat[i * m + j] = Wu[i][j]
                s = 0.0
                for l in range(m):
                    s += Wu[l][i] * Wu[l][j]
                WtW[i * m + j] = s
    # ---- projection of the warm start (DESIGN §4) -----------------------------------------------------
    for j in range(m):
        lo = umin[j]
        hi = umax[j]
        x = u0[j]
        u[j] = lo if x < lo else (hi if x > hi else x)
        side = W0[j]
        if lo == hi:
            locked[j] = 1
            if side == 0:
                side = -1  # a locked control is on a bound whatever W0 says
        if side != 0:
            u[j] = lo if side < 0 else hi
        W[j] = side
    iterations, converged = _active_set(
        k, m, G, S, c, u_pref, umin, umax, wu_sq, inv_wu, Wu_flat, WtW, diagonal, u, W, locked, i_max, tol
    )
    return iterations, converged, 0


# ----------------------------------------------------------------------------------------------------
# compiled or interpreted
# ----------------------------------------------------------------------------------------------------

_compiled_kernel = None  # the numba dispatcher, once loaded


def _kernel():  # type: ignore[no-untyped-def]
    """The compiled kernel (compiled or loaded from the disk cache on first use), or None for pure Python.

    It is specialised once, for the argument types :func:`solve_wls` passes (C-contiguous float64 arrays,
    int8 working sets, Python scalars) with read-only inputs (numba converts a writeable array, or any mix of the
    two, to the read-only type; docs/decisions/solver.md SOL-7), and then closed to
    further compilation: an argument of another layout raises TypeError and is copied into the right one
    (:func:`_run_kernel`), so no flight step can trigger a compilation.
    """
    global _compiled_kernel
    if _compiled_kernel is None and compiled.enabled():
        kernel = compiled.compile_kernel(_wls_kernel)
        m = 4
        inputs = [np.ones((3, m)), np.zeros(3), -np.ones(m), np.ones(m), np.eye(3), np.eye(m), np.zeros(m),
                  np.zeros(m), np.zeros(m, np.int8)]
        for a in inputs:
            a.flags.writeable = False
        kernel(*inputs, 1e6, 10, 0.0, False, np.empty(m), np.empty(m, np.int8))
        kernel.disable_compile()
        # Writeable inputs once, now: numba registers their conversion on first use (tens of us), not in a step.
        kernel(*(np.array(a) for a in inputs), 1e6, 10, 0.0, False, np.empty(m), np.empty(m, np.int8))
        _compiled_kernel = kernel
    return _compiled_kernel


def kernel_path() -> str:
    """``"compiled"`` or ``"python"``: which path :func:`solve_wls` runs in this process."""
    return "compiled" if compiled.enabled() else "python"


def warm_up() -> str:
    """Load (or compile) the kernel and run it once, so that no control step pays for it; returns the path."""
    m = 4
    solve_wls(
        np.ones((3, m)), np.zeros(3), -np.ones(m), np.ones(m), Wv=np.eye(3), Wu=np.eye(m), u_pref=np.zeros(m),
        gamma=1e6, u0=np.zeros(m), W0=np.zeros(m, dtype=np.int8), i_max=10,
    )
    return kernel_path()


def _run_kernel(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, tol, full_wu_checked):  # type: ignore[no-untyped-def]
    """Run the kernel on its path; returns ``(u, W, iterations, converged, status)``."""
    kernel = _compiled_kernel if _compiled_kernel is not None else _kernel()
    if kernel is None:
        u_list, W_list = [0.0] * len(umin), [0] * len(umin)
        iterations, converged, status = _wls_kernel(
            B.tolist(), v.tolist(), umin.tolist(), umax.tolist(), Wv.tolist(), Wu.tolist(), u_pref.tolist(),
            u0.tolist(), W0.tolist(), gamma, i_max, tol, full_wu_checked, u_list, W_list,
        )
        return np.array(u_list), np.array(W_list, dtype=np.int8), iterations, converged, status
    m = umin.shape[0]
    u = np.empty(m)
    W = np.empty(m, dtype=np.int8)
    try:
        iterations, converged, status = kernel(
            B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, tol, full_wu_checked, u, W
        )
    except TypeError:  # a non-contiguous or read-only array: copy into the layout the kernel was built for
        def fix(a: np.ndarray) -> np.ndarray:
            return np.require(a, requirements=("C", "W"))

        iterations, converged, status = kernel(
            fix(B), fix(v), fix(umin), fix(umax), fix(Wv), fix(Wu), fix(u_pref), fix(u0), fix(W0), float(gamma),
            int(i_max), float(tol), bool(full_wu_checked), u, W,
        )
    return u, W, iterations, converged, status


# ----------------------------------------------------------------------------------------------------
# input checks (cheap: shapes are attribute checks; values are checked in the kernel)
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


def _working_set(x: object, m: int) -> np.ndarray:
    """The warm-start working set as an int8 array, checked to hold only -1, 0, +1."""
    a = np.asarray(x)
    if a.shape != (m,):
        raise ValueError(f"solve_wls: W0 must have shape ({m},), got {a.shape}")
    if a.dtype.kind not in "iu":
        if a.dtype.kind != "f" or not np.array_equal(a, np.round(a)):
            raise ValueError(f"solve_wls: W0 must hold the integers -1, 0, +1, got dtype {a.dtype}")
    entries = a.astype(np.int64).tolist()
    if min(entries) < -1 or max(entries) > 1:
        raise ValueError(f"solve_wls: W0 entries must be -1, 0 or +1, got {entries}")
    return np.array(entries, dtype=np.int8)


def _raise_for_status(
    status: int, B: np.ndarray, v: np.ndarray, umin: np.ndarray, umax: np.ndarray, Wv: np.ndarray, Wu: np.ndarray,
    u_pref: np.ndarray, u0: np.ndarray, W0: np.ndarray,
) -> None:
    """Raise the ValueError that names the input the kernel refused (``status`` > 0)."""
    if status == _W0_RANGE:
        raise ValueError(f"solve_wls: W0 entries must be -1, 0 or +1, got {W0.tolist()}")
    if status == _NONFINITE:
        for name, arr in (("B", B), ("v", v), ("umin", umin), ("umax", umax), ("Wv", Wv), ("Wu", Wu),
                          ("u_pref", u_pref), ("u0", u0)):
            finite = np.isfinite(arr)
            if not finite.all():
                raise ValueError(f"solve_wls: {name} must be finite, non-finite at {np.argwhere(~finite).tolist()}")
    if status == _UMIN_ABOVE_UMAX:
        raise ValueError(f"solve_wls: umin must be <= umax, violated at controls {np.flatnonzero(umin > umax).tolist()}")
    if status == _WU_NOT_POSITIVE:
        raise ValueError("solve_wls: a diagonal Wu must have positive diagonal entries")
    raise AssertionError(f"solve_wls: unexpected kernel status {status}")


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
    kernel = _compiled_kernel
    # fast path: the compiled kernel checks the shapes and values of the arrays it was specialised for
    # (numba would convert other scalar types silently, so those are told apart here)
    if kernel is not None and type(gamma) is float and type(i_max) is int and type(tol) is float:
        try:
            m = len(umin)
            u = np.empty(m)
            W = np.empty(m, dtype=np.int8)
            iterations, converged, status = kernel(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, tol,
                                                   False, u, W)
        except TypeError:  # another type or layout (lists, int8 vs int64 W0, a read-only array): checked below
            status = _RECHECK
        if status == 0:
            return _new_result(WlsResult, (u, W, iterations, converged))
    return _solve_checked(B, v, umin, umax, Wv, Wu, u_pref, gamma, u0, W0, i_max, tol)


def _solve_checked(B, v, umin, umax, Wv, Wu, u_pref, gamma, u0, W0, i_max, tol):  # type: ignore[no-untyped-def]
    """:func:`solve_wls` with every input converted and checked first (lists, other dtypes, errors)."""
    # ---- shapes and scalars (float64 arrays of the right shape pass by attribute checks alone) ---------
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
    if not (type(W0) is ndarray and W0.dtype is _I8 and W0.shape == vec):  # else: not the previous result's W
        W0 = _working_set(W0, m)
    if not (type(gamma) is float and 0.0 < gamma < math.inf):
        if isinstance(gamma, (bool, np.bool_)) or not (isinstance(gamma, (int, float, np.number)) and gamma > 0):
            raise ValueError(f"solve_wls: gamma must be a number > 0, got {gamma!r}")
        if not math.isfinite(gamma):
            raise ValueError(f"solve_wls: gamma must be finite, got {gamma!r}")
        gamma = float(gamma)
    if not (type(i_max) is int and i_max >= 0):
        if isinstance(i_max, (bool, np.bool_)) or not isinstance(i_max, (int, np.integer)) or i_max < 0:
            raise ValueError(f"solve_wls: i_max must be an integer >= 0, got {i_max!r}")
        i_max = int(i_max)
    if not (type(tol) is float and tol == 0.0):
        if not (isinstance(tol, (int, float, np.floating)) and 0.0 <= tol < math.inf):
            raise ValueError(f"solve_wls: tol must be a finite number >= 0, got {tol!r}")
        tol = float(tol)
    u, W, iterations, converged, status = _run_kernel(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max, tol,
                                                      False)
    if status == _WU_FULL:  # a full Wu (rare): check it once here, then solve
        if np.linalg.cond(Wu) * np.finfo(np.float64).eps >= 1.0:
            raise ValueError("solve_wls: Wu must be nonsingular")
        u, W, iterations, converged, status = _run_kernel(B, v, umin, umax, Wv, Wu, u_pref, u0, W0, gamma, i_max,
                                                          tol, True)
    if status:
        _raise_for_status(status, B, v, umin, umax, Wv, Wu, u_pref, u0, W0)
    return _new_result(WlsResult, (u, W, iterations, converged))


def solve_stacked(
    G: np.ndarray,
    c: np.ndarray,
    umin: np.ndarray,
    umax: np.ndarray,
    *,
    Wu: np.ndarray,
    u_pref: np.ndarray,
    u0: np.ndarray,
    W0: np.ndarray,
    i_max: int,
    tol: float = DEFAULT_TOL,
) -> WlsResult:
    """The active-set core on rows the caller has weighted: ``min ||Wu (u - u_pref)||^2 + ||G u - c||^2``.

    The same solve as :func:`solve_wls` with ``B = G``, ``v = c``, ``Wv = I`` and ``gamma = 1`` (exactly: no
    rounding is added), for formulations that build their own primary rows, e.g. several priority levels
    each scaled by its own weight, or a sequence of solves that fixes one level before the next. Arguments
    and errors as :func:`solve_wls`.
    """
    G = _as_matrix(G)
    return solve_wls(G, c, umin, umax, Wv=np.eye(G.shape[0]), Wu=Wu, u_pref=u_pref, gamma=1.0, u0=u0, W0=W0,
                     i_max=i_max, tol=tol)
