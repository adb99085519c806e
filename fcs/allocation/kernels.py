"""The allocators' per-sample arithmetic around the solver, as scalar kernels (one source, compiled or interpreted).

Each kernel is written once in the subset of Python that numba compiles and CPython runs alike
(:mod:`fcs.compiled`); :func:`load` returns the compiled dispatcher (numba, ``cache=True``, specialised in
:func:`warm_up` and then closed to compilation) or the function itself (``VTOL_NO_NUMBA=1`` or no numba). The
kernels replace numpy expressions of the allocators and give the same bits, because they perform the same IEEE
operations in the same order (docs/decisions/allocators.md ALL-9):

- elementwise ``+ - * /``, ``sin``, ``cos``, ``hypot``: the same operations (numpy's float64 sin/cos/hypot are
  libm's here, as numba's are; tested; :func:`fcs.compiled.hypot`: CPython's ``math.hypot`` is not libm's);
- ``np.sum`` / ``ndarray.sum`` of a float64 vector: ``0.0 +`` numpy's pairwise sum (:func:`add_reduce`);
- ``x @ y`` of two float64 vectors (BLAS ddot) and the entries of ``A @ A.T``: a fused-multiply-add chain from 0.0
  (:func:`dot`, :func:`fcs.compiled.fma`), for fewer than 16 terms (up to 7 fans; beyond, BLAS blocks the sum);
- ``np.maximum(a, b)`` / ``np.minimum(a, b)``: ``b`` on ties (+0 / -0), ``np.clip``: the argument on ties;
- a product with a diagonal matrix (``np.diag(w) @ r``): ``w * r`` (the zeros add exact zeros).

- a 3 x 3 matrix times a vector (BLAS gemv): ``fma(w_2, r_2, fma(w_0, r_0, w_1 r_1))`` per row.

What stays numpy, called by the allocators between kernels: ``arctan2`` (numpy's own, not libm's; a vector call
gives the scalar calls' bits), larger matrix products, the LAPACK factorisations and solves.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from fcs import compiled
from fcs.compiled import fma, hypot, jitable, new_floats

__all__ = ["add_reduce", "dot", "load", "warm_up"]

BOUND_TOL = 1e-9
"""An actuator is "at a bound" within this distance of it; a projection "moved" the answer beyond it (exported by
:mod:`fcs.allocation.base`)."""


# ----------------------------------------------------------------------------------------------------
# helpers: numpy's operation order
# ----------------------------------------------------------------------------------------------------


@jitable
def maximum(a, b):  # type: ignore[no-untyped-def]
    """``np.maximum(a, b)`` for non-NaN floats (``b`` on ties)."""
    return a if a > b else b


@jitable
def minimum(a, b):  # type: ignore[no-untyped-def]
    """``np.minimum(a, b)`` for non-NaN floats (``b`` on ties)."""
    return a if a < b else b


@jitable
def clip(a, lo, hi):  # type: ignore[no-untyped-def]
    """``np.clip(a, lo, hi)`` for non-NaN floats, ``lo <= hi`` (``a`` on ties)."""
    if a < lo:
        return lo
    if a > hi:
        return hi
    return a


@jitable
def add_reduce(a, start, n):  # type: ignore[no-untyped-def]
    """``a[start:start + n].sum()`` as numpy sums a contiguous float64 vector: ``0.0 +`` its pairwise sum
    (sequential below 8 terms, 8 interleaved partial sums up to 128; sequential beyond, where numpy recurses)."""
    if n < 8 or n > 128:
        res = -0.0
        for i in range(n):
            res += a[start + i]
        return 0.0 + res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    end = n - n % 8
    while i < end:
        r0 += a[start + i]
        r1 += a[start + i + 1]
        r2 += a[start + i + 2]
        r3 += a[start + i + 3]
        r4 += a[start + i + 4]
        r5 += a[start + i + 5]
        r6 += a[start + i + 6]
        r7 += a[start + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return 0.0 + res


@jitable
def dot(a, a0, b, b0, n):  # type: ignore[no-untyped-def]
    """``a[a0:a0 + n] @ b[b0:b0 + n]`` as BLAS ddot forms it for n < 16: ``acc = fma(a_i, b_i, acc)`` from 0.0."""
    acc = 0.0
    for i in range(n):
        acc = fma(a[a0 + i], b[b0 + i], acc)
    return acc


@jitable
def _tau_into(u, x, n, out, work):  # type: ignore[no-untyped-def]
    """``effectors.tau``: ``[sum T cos G, -sum T sin G, x @ (T sin G)]`` into ``out`` (``work``: 2n floats)."""
    for i in range(n):
        thrust = u[i]
        tilt = u[n + i]
        work[i] = thrust * math.cos(tilt)
        work[n + i] = thrust * math.sin(tilt)
    out[0] = add_reduce(work, 0, n)
    out[1] = -add_reduce(work, n, n)
    out[2] = dot(x, 0, work, n, n)


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


def tau_kernel(u, x, out):  # type: ignore[no-untyped-def]
    """``out = g(u)`` (:func:`fcs.allocation.effectors.tau`, eqs 59-60 and 76)."""
    n = len(x)
    _tau_into(u, x, n, out, new_floats(2 * n))


def linearise_kernel(u, x, jacobian, tau_out):  # type: ignore[no-untyped-def]
    """``jacobian = G_u(u)`` (3 x 2n, :func:`fcs.allocation.effectors.tau_jacobian`, eq 67) and ``tau_out = g(u)``."""
    n = len(x)
    for i in range(n):
        thrust = u[i]
        tilt = u[n + i]
        c = math.cos(tilt)
        s = math.sin(tilt)
        jacobian[0, i] = c
        jacobian[0, n + i] = -thrust * s
        jacobian[1, i] = -s
        jacobian[1, n + i] = -thrust * c
        jacobian[2, i] = x[i] * s
        jacobian[2, n + i] = x[i] * thrust * c
    _tau_into(u, x, n, tau_out, new_floats(2 * n))


def gram_kernel(a, gram):  # type: ignore[no-untyped-def]
    """``gram = a @ a.T`` (k x k) and a pivot check: returns the largest diagonal entry (``scale``) and whether a
    plain Cholesky factorisation of ``gram`` has every squared pivot above ``1e-6 scale`` (then LAPACK's cannot
    fail, so it may run without its error guard; near the decision threshold of
    :func:`fcs.allocation.effectors.minimum_norm_solution` the caller takes numpy's checked path)."""
    k = a.shape[0]
    m = a.shape[1]
    scale = 0.0
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for p in range(m):
                acc = fma(a[i, p], a[j, p], acc)
            gram[i, j] = acc
        if gram[i, i] > scale:
            scale = gram[i, i]
    if not scale > 0.0:
        return scale, False
    factor = new_floats(k * k)
    for p in range(k):
        d = gram[p, p]
        for q in range(p):
            d -= factor[p * k + q] * factor[p * k + q]
        if not d > 1e-6 * scale:
            return scale, False
        root = math.sqrt(d)
        factor[p * k + p] = root
        for i in range(p + 1, k):
            s = gram[i, p]
            for q in range(p):
                s -= factor[i * k + q] * factor[p * k + q]
            factor[i * k + p] = s / root
    return scale, True


def sample_kernel(u_cmd, lock, u_min, u_max, step, bounds, locked):  # type: ignore[no-untyped-def]
    """One sample's model position and bounds (eqs 51-54, :class:`fcs.allocation.base.Sample`).

    Rows of ``bounds``: ``u_model`` (the previous command, a locked actuator at its lock), ``du_lower``, ``du_upper``
    (``clip(box - u_model, -step, step)`` with the box ``[lock, lock]`` for a locked actuator), ``lower``,
    ``upper`` (``u_model + du``); ``locked[j]``: lock j is set (not NaN). Returns whether any is.
    """
    any_locked = False
    for j in range(len(u_cmd)):
        if math.isnan(lock[j]):
            locked[j] = False
            u0 = u_cmd[j]
            box_min = u_min[j]
            box_max = u_max[j]
        else:
            locked[j] = True
            any_locked = True
            u0 = lock[j]
            box_min = u0
            box_max = u0
        s = step[j]
        low = -s
        d_lower = minimum(maximum(box_min - u0, low), s)
        d_upper = minimum(maximum(box_max - u0, low), s)
        bounds[0, j] = u0
        bounds[1, j] = d_lower
        bounds[2, j] = d_upper
        bounds[3, j] = u0 + d_lower
        bounds[4, j] = u0 + d_upper
    return any_locked


def project_kernel(proposed, u_model, lower, upper, locked, out):  # type: ignore[no-untyped-def]
    """The final projection (:meth:`fcs.allocation.base.Allocator.allocate` step 3) into ``out``.

    A non-finite entry and a locked actuator take ``u_model``; then ``clip`` into ``[lower, upper]``. Returns 2 when
    an entry was not finite, else 1 when the projection moved an entry by more than :data:`BOUND_TOL`, else 0.
    """
    sound = True
    for j in range(len(u_model)):
        if not math.isfinite(proposed[j]):
            sound = False
    moved = False
    for j in range(len(u_model)):
        p = proposed[j]
        if locked[j] or not math.isfinite(p):
            p = u_model[j]
        v = minimum(maximum(p, lower[j]), upper[j])
        out[j] = v
        if abs(v - p) > BOUND_TOL:
            moved = True
    if not sound:
        return 2
    return 1 if moved else 0


def finish_kernel(new_model, previous, locked, any_locked, lock_command, u_min, u_max, step, x, command,
                  position_bound, rate_bound, tau_out):  # type: ignore[no-untyped-def]
    """The command, its flags and ``tau_achieved`` (:meth:`fcs.allocation.base.Allocator.allocate` steps 4-5).

    A locked actuator's command ramps from ``previous`` towards its lock command (clipped into the position limits)
    by at most ``step``; every command is clipped into the position limits; ``position_bound`` / ``rate_bound``
    (int8) flag the limits met within :data:`BOUND_TOL` (upper wins, position wins, locked actuators 0);
    ``tau_out = g(new_model)``.
    """
    for j in range(len(new_model)):
        c = new_model[j]
        if any_locked and locked[j]:
            target = clip(lock_command[j], u_min[j], u_max[j])
            c = previous[j] + clip(target - previous[j], -step[j], step[j])
        c = minimum(maximum(c, u_min[j]), u_max[j])
        command[j] = c
        p = 0
        if abs(c - u_min[j]) <= BOUND_TOL:
            p = -1
        if abs(c - u_max[j]) <= BOUND_TOL:
            p = 1
        r = 0
        if abs(c - (previous[j] - step[j])) <= BOUND_TOL:
            r = -1
        if abs(c - (previous[j] + step[j])) <= BOUND_TOL:
            r = 1
        if p != 0:
            r = 0
        if locked[j]:
            p = 0
            r = 0
        position_bound[j] = p
        rate_bound[j] = r
    n = len(x)
    _tau_into(new_model, x, n, tau_out, new_floats(2 * n))


@jitable
def _weighted_cost(u_model, du, alpha, du_pref, tau_c, wv, wu, gamma, x, n, point, tau_point, work):  # type: ignore[no-untyped-def]
    """``gamma (Wv r) . (Wv r) + |Wu (step - du_pref)|^2``, ``r = g(u_model + step) - tau_c``, ``step = alpha du``
    (``alpha < 0``: the zero step), with diagonal ``Wv = diag(wv)`` and ``Wu = diag(wu)``."""
    m = 2 * n
    for j in range(m):
        step = 0.0 if alpha < 0.0 else alpha * du[j]
        point[j] = u_model[j] + step
        point[m + j] = wu[j] * (step - du_pref[j])
    _tau_into(point, x, n, tau_point, work)
    primary = 0.0
    for i in range(3):
        r = wv[i] * (tau_point[i] - tau_c[i])
        primary = fma(gamma * r, r, primary)
    return primary + dot(point, m, point, m, m)


def weighted_damping_kernel(u_model, du, du_pref, tau_c, wv, wu, gamma, x, halvings):  # type: ignore[no-untyped-def]
    """CA2's line search with weighted priority (:meth:`fcs.allocation.ca2.IncrementalAllocator._damping`): the
    largest ``alpha = 2**-j``, ``j <= halvings``, whose eq-70 cost through the nonlinear model is not above the cost
    of the zero step, else 0."""
    n = len(x)
    point = new_floats(4 * n)
    tau_point = new_floats(3)
    work = new_floats(2 * n)
    reference = _weighted_cost(u_model, du, -1.0, du_pref, tau_c, wv, wu, gamma, x, n, point, tau_point, work)
    alpha = 1.0
    for _ in range(halvings + 1):
        if _weighted_cost(u_model, du, alpha, du_pref, tau_c, wv, wu, gamma, x, n, point, tau_point, work) <= reference:
            return alpha
        alpha *= 0.5
    return 0.0


def cartesian_box_kernel(t0, g0, dt_lo, dt_hi, dg_lo, dg_hi, lower, upper):  # type: ignore[no-untyped-def]
    """CA1's cartesian box, the four corners (:func:`fcs.allocation.limits.cartesian_box`, eqs 35-50)."""
    n = len(t0)
    for i in range(n):
        c = math.cos(g0[i])
        s = math.sin(g0[i])
        tx0 = t0[i] * c
        tz0 = t0[i] * s
        lo_x = hi_x = lo_z = hi_z = 0.0
        first = True
        for d_t in (dt_lo[i], dt_hi[i]):
            for d_g in (dg_lo[i], dg_hi[i]):
                cx = tx0 + d_t * c - d_g * t0[i] * s  # eqs 35, 37
                cz = tz0 + d_t * s + d_g * t0[i] * c  # eqs 36, 38
                if first:
                    lo_x = hi_x = cx
                    lo_z = hi_z = cz
                    first = False
                else:
                    lo_x = minimum(lo_x, cx)
                    hi_x = maximum(hi_x, cx)
                    lo_z = minimum(lo_z, cz)
                    hi_z = maximum(hi_z, cz)
        lower[i] = lo_x
        lower[n + i] = lo_z
        upper[i] = hi_x
        upper[n + i] = hi_z


@jitable
def polar_resultant(u, x, work):  # type: ignore[no-untyped-def]
    """``(S_x, S_z, M)`` of the point ``u`` (n thrusts, then n tilts; only its first 2n entries are read), each a
    numpy sum of the products (:func:`polar_sums_kernel`); ``work`` holds 3n floats."""
    n = len(x)
    for i in range(n):
        thrust = u[i]
        tilt = u[n + i]
        work[i] = thrust * math.cos(tilt)
        tz = thrust * math.sin(tilt)
        work[n + i] = tz
        work[2 * n + i] = x[i] * tz
    return add_reduce(work, 0, n), add_reduce(work, n, n), add_reduce(work, 2 * n, n)


def polar_sums_kernel(u, x, out):  # type: ignore[no-untyped-def]
    """CA3's sums (:func:`fcs.allocation.effectors.polar_virtual_controls`): ``out = [S_x, S_z, M, hypot(S_x, S_z)]``,
    ``S_x = sum T cos G``, ``S_z = sum T sin G``, ``M = sum x T sin G`` (each a numpy sum of the products)."""
    sx, sz, moment = polar_resultant(u, x, new_floats(3 * len(x)))
    out[0] = sx
    out[1] = sz
    out[2] = moment
    out[3] = hypot(sx, sz)


def polar_rows_kernel(u, x, direction, force, defined, jacobian):  # type: ignore[no-untyped-def]
    """``dp/du`` (3 x 2n, :func:`fcs.allocation.effectors.polar_virtual_jacobian`) given the resultant's direction
    and size; the Gamma_tau row is zero unless ``defined``."""
    n = len(x)
    for i in range(n):
        thrust = u[i]
        tilt = u[n + i]
        e = tilt - direction
        ce = math.cos(e)
        se = math.sin(e)
        jacobian[0, i] = ce
        jacobian[0, n + i] = -thrust * se
        if defined:
            jacobian[1, i] = se / force
            jacobian[1, n + i] = thrust * ce / force
        else:
            jacobian[1, i] = 0.0
            jacobian[1, n + i] = 0.0
        jacobian[2, i] = x[i] * math.sin(tilt)
        jacobian[2, n + i] = x[i] * thrust * math.cos(tilt)


@jitable
def wrap_angle(a):  # type: ignore[no-untyped-def]
    """:func:`fcs.allocation.ca3.wrap_angle` (``math.remainder(a, 2 pi)`` into (-pi, pi]) for ``|a| <= 2 pi``, where
    it is exact: ``a - 2 pi`` (or ``a + 2 pi``) beyond ``pi`` is exact by Sterbenz's lemma, and ``|a| = pi`` is the
    half-way case ``remainder`` rounds to an even quotient (0); a zero result keeps the sign of ``a``. Returns NaN for ``|a| > 2 pi`` (not a difference of
    two angles in [-pi, pi]; the caller then takes the general path)."""
    full = 2.0 * math.pi
    if a > full or a < -full:
        return math.nan
    if a > math.pi:
        a = a - full
    elif a < -math.pi:
        a = a + full
        if a == 0.0:
            a = -0.0  # remainder's zero has the sign of its argument (-2 pi)
    return math.pi if a == -math.pi else a


def polar_steps_kernel(u_model, du, du_pref, wu, x, halvings, sums):  # type: ignore[no-untyped-def]
    """CA3's line-search candidates (:meth:`fcs.allocation.ca3.Ca3Allocator._weighted_damping`): column 0 the zero
    step, column ``j + 1`` the step ``2**-j du`` (``j <= halvings``); per candidate ``u = u_model + step`` the rows
    of ``sums`` (5 x (halvings + 2)): ``S_x``, ``S_z``, ``M``, ``hypot(S_x, S_z)`` (:func:`polar_sums_kernel`) and
    ``|Wu (step - du_pref)|^2`` (``Wu = diag(wu)``, numpy's dot)."""
    n = len(x)
    m = 2 * n
    point = new_floats(2 * m)
    work = new_floats(3 * n)
    alpha = 1.0
    for c in range(halvings + 2):
        for j in range(m):
            step = 0.0 if c == 0 else alpha * du[j]
            point[j] = u_model[j] + step
            point[m + j] = wu[j] * (step - du_pref[j])
        sx, sz, moment = polar_resultant(point, x, work)
        sums[0, c] = sx
        sums[1, c] = sz
        sums[2, c] = moment
        sums[3, c] = hypot(sx, sz)
        sums[4, c] = dot(point, m, point, m, m)
        if c > 0:
            alpha *= 0.5


def polar_damping_kernel(sums, directions, p_c, wv, gamma, min_force):  # type: ignore[no-untyped-def]
    """CA3's weighted line search on :func:`polar_steps_kernel`'s candidates and their directions
    ``Gamma_tau = arctan2(S_z, S_x)`` (numpy's, taken by the caller): the eq-70 cost
    ``gamma (Wv r) . (Wv r) + |Wu (step - du_pref)|^2`` with the polar residual ``r = p(u) - p_c``
    (:meth:`fcs.allocation.ca3.Ca3Allocator._residual`: Gamma_tau's entry wrapped, 0 where a force is at most
    ``min_force``) and the full 3 x 3 ``Wv`` (``Wv @ r`` as BLAS gemv forms it for 3 x 3:
    ``fma(w_2, r_2, fma(w_0, r_0, w_1 r_1))`` per row). Returns the largest ``alpha = 2**-j`` whose cost is not
    above the zero step's, 0.0 when none is, or -1.0 when an angle difference is outside [-2 pi, 2 pi]."""
    candidates = sums.shape[1]
    reference = 0.0
    alpha = 1.0
    for c in range(candidates):
        force = sums[3, c]
        r0 = force - p_c[0]
        r1 = directions[c] - p_c[1]
        r2 = sums[2, c] - p_c[2]
        if p_c[0] > min_force and force > min_force:
            r1 = wrap_angle(r1)
            if math.isnan(r1):
                return -1.0
        else:
            r1 = 0.0
        cost = 0.0
        for i in range(3):
            primary = fma(wv[i, 2], r2, fma(wv[i, 0], r0, wv[i, 1] * r1))
            cost = fma(gamma * primary, primary, cost)
        cost = cost + sums[4, c]
        if c == 0:
            reference = cost
        else:
            if cost <= reference:
                return alpha
            alpha *= 0.5
    return 0.0


# ----------------------------------------------------------------------------------------------------
# compiled or interpreted
# ----------------------------------------------------------------------------------------------------

_KERNELS: tuple[Callable[..., Any], ...] = (tau_kernel, linearise_kernel, gram_kernel, sample_kernel, project_kernel,
                                            finish_kernel, weighted_damping_kernel, cartesian_box_kernel,
                                            polar_sums_kernel, polar_rows_kernel, polar_steps_kernel,
                                            polar_damping_kernel)
_loaded: dict[str, Any] = {}


def _examples(m: int) -> dict[str, tuple[Any, ...]]:
    """One call of each kernel with the argument types the allocators pass, every input read-only (the one
    specialisation :func:`load` makes; writeable inputs convert to it)."""
    n = m // 2

    def v(size: int | tuple[int, int] = m) -> np.ndarray:
        a = np.ones(size)
        a.flags.writeable = False
        return a

    def flags() -> np.ndarray:
        a = np.zeros(m, dtype=bool)
        a.flags.writeable = False
        return a

    return {
        "tau_kernel": (v(), v(n), np.empty(3)),
        "linearise_kernel": (v(), v(n), np.empty((3, m)), np.empty(3)),
        "gram_kernel": (v((3, m)), np.empty((3, 3))),
        "sample_kernel": (v(), v(), v(), v(), v(), np.empty((5, m)), np.empty(m, dtype=bool)),
        "project_kernel": (v(), v(), v(), v(), flags(), np.empty(m)),
        "finish_kernel": (v(), v(), flags(), False, v(), v(), v(), v(), v(n), np.empty(m), np.empty(m, np.int8),
                          np.empty(m, np.int8), np.empty(3)),
        "weighted_damping_kernel": (v(), v(), v(), v(3), v(3), v(), 1e6, v(n), 8),
        "cartesian_box_kernel": (v(n), v(n), v(n), v(n), v(n), v(n), np.empty(m), np.empty(m)),
        "polar_sums_kernel": (v(), v(n), np.empty(4)),
        "polar_rows_kernel": (v(), v(n), 0.5, 2.0, True, np.empty((3, m))),
        "polar_steps_kernel": (v(), v(), v(), v(), v(n), 8, np.empty((5, 10))),
        "polar_damping_kernel": (v((5, 10)), v(10), v(3), v((3, 3)), 1e6, 1e-3),
    }


def load() -> dict[str, Any]:
    """Name -> kernel: numba dispatchers (loaded from the disk cache, or compiled, on the first call), each
    specialised once, for the allocators' argument types with read-only inputs, then closed to compilation; or
    the functions themselves when kernels are interpreted.

    One specialisation serves every mix of read-only and writeable inputs: a closed dispatcher converts a
    writeable array argument to the read-only array type (a safe conversion in numba; the same machine code
    reads it), so a second, writeable specialisation would only cost its cache load at start-up
    (docs/decisions/solver.md SOL-7). Each is also called once with writeable inputs
    here: numba looks a conversion up on its first use (docs/performance.md, "Start-up"), which would otherwise
    fall in a control step."""
    if not _loaded:
        if compiled.enabled():
            kernels = {f.__name__: compiled.compile_kernel(f) for f in _KERNELS}
            examples = _examples(4)
            for name, args in examples.items():
                kernels[name](*args)
            for kernel in kernels.values():
                kernel.disable_compile()
            for name, args in examples.items():  # numba finds and registers the writeable -> read-only conversion
                kernels[name](*(np.array(a) if isinstance(a, np.ndarray) else a for a in args))  # now, not in a step
            _loaded.update(kernels)
        else:
            _loaded.update({f.__name__: f for f in _KERNELS})
    return _loaded


def warm_up() -> str:
    """Load the kernels (see :func:`load`) so that no control step pays for it; returns ``"compiled"`` or ``"python"``."""
    load()
    return "compiled" if compiled.enabled() else "python"
