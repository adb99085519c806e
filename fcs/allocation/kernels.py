"""The allocators' per-sample arithmetic around the solver, as scalar kernels (one source, compiled or interpreted).

Each kernel is written once in the subset of Python that numba compiles and CPython runs alike
(:mod:`plumbing.compiled`); :func:`load` returns the compiled dispatcher (numba, ``cache=True``, specialised in
:func:`warm_up` and then closed to compilation) or the function itself (``VTOL_NO_NUMBA=1`` or no numba). Each is
the only implementation of what it computes: the allocators call it, and nothing beside it computes the same thing
in numpy. Sums and dot products are plain sequential loops; the two paths agree with each other to rounding (their
libm calls may differ in the last bit), and each path gives the same bits for the same inputs, run after run.
The tests hold every kernel to independent oracles (the closed forms, finite differences, hand-worked cases) with
tolerances. Any number of thrusters works alike (the wire carries up to 8 fans, 16 actuators).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from plumbing import compiled
from plumbing.compiled import jitable, new_floats
from fcs.allocation.solution_kernels import cartesian_to_polar_kernel, minimum_norm_kernel, preference_kernel
from fcs.allocation.zonotope_kernels import direct_kernel, scaling_kernel

jitable(scaling_kernel)  # prepare_kernel calls it

__all__ = ["BOUND_TOL", "load", "warm_up", "wrap_angle"]

BOUND_TOL = 1e-9
"""An actuator is "at a bound" within this distance of it; a projection "moved" the answer beyond it (exported by
:mod:`fcs.allocation.base`)."""


# ----------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------


@jitable
def _tau_into(u, x, n, out):  # type: ignore[no-untyped-def]
    """``g(u) = [sum T cos G, -sum T sin G, sum x T sin G]`` (eqs 59-60 and 76) into ``out[0:3]``."""
    f_x = 0.0
    lift = 0.0
    moment = 0.0
    for i in range(n):
        thrust = u[i]
        tilt = u[n + i]
        f_x += thrust * math.cos(tilt)
        t_z = thrust * math.sin(tilt)
        lift += t_z
        moment += x[i] * t_z
    out[0] = f_x
    out[1] = -lift
    out[2] = moment


@jitable
def wrap_angle(a):  # type: ignore[no-untyped-def]
    """An angle wrapped to (-pi, pi] by whole turns (for a difference of two angles in [-pi, pi], one turn at most,
    and that subtraction is exact)."""
    full = 2.0 * math.pi
    while a > math.pi:
        a -= full
    while a <= -math.pi:
        a += full
    return a


# ----------------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------------


def tau_kernel(u, x, out):  # type: ignore[no-untyped-def]
    """``out = g(u)`` (:func:`fcs.allocation.effectors.tau`, eqs 59-60 and 76)."""
    _tau_into(u, x, len(x), out)


@jitable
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
    _tau_into(u, x, n, tau_out)


@jitable
def sample_kernel(u_cmd, lock, u_min, u_max, step, bounds, locked):  # type: ignore[no-untyped-def]
    """One sample's model position and bounds (eqs 51-54, :class:`fcs.allocation.base.Sample`).

    Rows of ``bounds``: ``u_model`` (the previous command, a locked actuator at its lock), ``du_lower``, ``du_upper``
    (``box - u_model`` limited to ``[-step, step]``, with the box ``[lock, lock]`` for a locked actuator),
    ``lower``, ``upper`` (``u_model + du``); ``locked[j]``: lock j is set (not NaN). Returns whether any is.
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
        d_lower = min(max(box_min - u0, -s), s)
        d_upper = min(max(box_max - u0, -s), s)
        bounds[0, j] = u0
        bounds[1, j] = d_lower
        bounds[2, j] = d_upper
        bounds[3, j] = u0 + d_lower
        bounds[4, j] = u0 + d_upper
    return any_locked


def project_kernel(proposed, u_model, lower, upper, locked, out):  # type: ignore[no-untyped-def]
    """The final projection (:meth:`fcs.allocation.base.Allocator.allocate` step 3) into ``out``.

    A non-finite entry and a locked actuator take ``u_model``; then each is limited to ``[lower, upper]``. Returns 2
    when an entry was not finite, else 1 when the projection moved an entry by more than :data:`BOUND_TOL`, else 0.
    """
    sound = True
    moved = False
    for j in range(len(u_model)):
        p = proposed[j]
        if not math.isfinite(p):
            sound = False
        if locked[j] or not math.isfinite(p):
            p = u_model[j]
        v = min(max(p, lower[j]), upper[j])
        out[j] = v
        if abs(v - p) > BOUND_TOL:
            moved = True
    if not sound:
        return 2
    return 1 if moved else 0


@jitable
def finish_kernel(new_model, previous, locked, any_locked, lock_command, u_min, u_max, step, x, command,
                  position_bound, rate_bound, tau_out):  # type: ignore[no-untyped-def]
    """The command, its flags and ``tau_achieved`` (:meth:`fcs.allocation.base.Allocator.allocate` steps 4-5).

    A locked actuator's command ramps from ``previous`` towards its lock command (limited to the position limits)
    by at most ``step``; every command is limited to the position limits; ``position_bound`` / ``rate_bound``
    (int8) flag the limits met within :data:`BOUND_TOL` (upper wins, position wins, locked actuators 0);
    ``tau_out = g(new_model)``.
    """
    for j in range(len(new_model)):
        c = new_model[j]
        if any_locked and locked[j]:
            target = min(max(lock_command[j], u_min[j]), u_max[j])
            c = previous[j] + min(max(target - previous[j], -step[j]), step[j])
        c = min(max(c, u_min[j]), u_max[j])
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
    _tau_into(new_model, x, len(x), tau_out)


def prepare_kernel(u_cmd, lock, u_min, u_max, step, x, demand, bounds, locked, effectiveness, taus):  # type: ignore[no-untyped-def]
    """One sample in one call (:meth:`fcs.allocation.base.Allocator.allocate` steps 1-2 and 6): ``bounds`` and
    ``locked`` as :func:`sample_kernel` makes them, ``effectiveness = G_u(u_model)`` with locked columns zero and
    ``taus[0] = g(u_model)`` (:func:`linearise_kernel`), ``taus[1] = d_tau = demand - g(u_model)``. Returns whether any
    actuator is locked and the attainable scaling of ``d_tau`` (:func:`fcs.allocation.zonotope_kernels.scaling_kernel`
    over the box ``[du_lower, du_upper]``)."""
    any_locked = sample_kernel(u_cmd, lock, u_min, u_max, step, bounds, locked)
    linearise_kernel(bounds[0], x, effectiveness, taus[0])
    if any_locked:
        for j in range(len(u_cmd)):
            if locked[j]:
                for r in range(3):
                    effectiveness[r, j] = 0.0
    for r in range(3):
        taus[1, r] = demand[r] - taus[0, r]
    return any_locked, scaling_kernel(effectiveness, bounds[1], bounds[2], taus[1])


def settle_kernel(new_model, previous, locked, any_locked, lock_command, u_min, u_max, step, x, u_model,
                  effectiveness, tau_model, floats, flags):  # type: ignore[no-untyped-def]
    """The command, its flags and the wrenches in one call (:meth:`fcs.allocation.base.Allocator.allocate` steps 4-5):
    :func:`finish_kernel` into ``floats[:m]`` (the command), ``flags[0]`` / ``flags[1]`` (position / rate bounds) and
    ``floats[m:m+3]`` (``tau_achieved``), and ``floats[m+3:m+6] = tau_model + effectiveness (new_model - u_model)``
    (``tau_linearised``)."""
    m = len(new_model)
    finish_kernel(new_model, previous, locked, any_locked, lock_command, u_min, u_max, step, x, floats[:m], flags[0],
                  flags[1], floats[m:m + 3])
    for r in range(3):
        acc = 0.0
        for j in range(m):
            acc += effectiveness[r, j] * (new_model[j] - u_model[j])
        floats[m + 3 + r] = tau_model[r] + acc


@jitable
def _trial_point(u_model, du, alpha, du_pref, wu, point):  # type: ignore[no-untyped-def]
    """``point = u_model + alpha du`` and the line search's secondary cost ``|Wu (alpha du - du_pref)|^2``,
    ``Wu = diag(wu)`` (the eq-70 term both damping kernels share)."""
    secondary = 0.0
    for j in range(len(u_model)):
        step = alpha * du[j]
        point[j] = u_model[j] + step
        e = wu[j] * (step - du_pref[j])
        secondary += e * e
    return secondary


@jitable
def _weighted_cost(u_model, du, alpha, du_pref, tau_c, wv, wu, gamma, x, point, tau_point):  # type: ignore[no-untyped-def]
    """The eq-70 cost of the step ``alpha du`` through the nonlinear model,
    ``gamma |Wv r|^2 + |Wu (step - du_pref)|^2`` with ``r = g(u_model + step) - tau_c``, ``Wv = diag(wv)``,
    ``Wu = diag(wu)``."""
    secondary = _trial_point(u_model, du, alpha, du_pref, wu, point)
    _tau_into(point, x, len(x), tau_point)
    primary = 0.0
    for i in range(3):
        r = wv[i] * (tau_point[i] - tau_c[i])
        primary += r * r
    return gamma * primary + secondary


def weighted_damping_kernel(u_model, du, du_pref, tau_c, wv, wu, gamma, x, halvings):  # type: ignore[no-untyped-def]
    """CA2's line search with weighted priority (:meth:`fcs.allocation.ca2.IncrementalAllocator._damping`): the
    largest ``alpha = 2**-j``, ``j <= halvings``, whose eq-70 cost through the nonlinear model is not above the cost
    of the zero step, else 0."""
    point = new_floats(len(u_model))
    tau_point = new_floats(3)
    reference = _weighted_cost(u_model, du, 0.0, du_pref, tau_c, wv, wu, gamma, x, point, tau_point)
    alpha = 1.0
    for _ in range(halvings + 1):
        if _weighted_cost(u_model, du, alpha, du_pref, tau_c, wv, wu, gamma, x, point, tau_point) <= reference:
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
                    lo_x = min(lo_x, cx)
                    hi_x = max(hi_x, cx)
                    lo_z = min(lo_z, cz)
                    hi_z = max(hi_z, cz)
        lower[i] = lo_x
        lower[n + i] = lo_z
        upper[i] = hi_x
        upper[n + i] = hi_z


@jitable
def _polar_into(u, x, out):  # type: ignore[no-untyped-def]
    """``out = p(u) = [hypot(S_x, S_z), atan2(S_z, S_x), M]`` (eqs 72-76) with ``S_x = sum T cos G``,
    ``S_z = sum T sin G``, ``M = sum x T sin G``."""
    _tau_into(u, x, len(x), out)
    s_x = out[0]
    s_z = -out[1]
    out[0] = math.hypot(s_x, s_z)
    out[1] = math.atan2(s_z, s_x)


def polar_sums_kernel(u, x, out):  # type: ignore[no-untyped-def]
    """CA3's polar virtual controls ``out = p(u) = [F_tau, Gamma_tau, M]``
    (:func:`fcs.allocation.effectors.polar_virtual_controls`, :func:`_polar_into`)."""
    _polar_into(u, x, out)


@jitable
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
def _demand_polar_into(tau_c, out):  # type: ignore[no-untyped-def]
    """``out = [hypot(F_X, -F_Z), atan2(-F_Z, F_X), M]``: a demand in polar form (section 5.4)."""
    up = -tau_c[1]
    out[0] = math.hypot(tau_c[0], up)
    out[1] = math.atan2(up, tau_c[0])
    out[2] = tau_c[2]


@jitable
def _polar_weights_into(wv, point, cartesian, out):  # type: ignore[no-untyped-def]
    """``out = wv J_h(point)`` (``cartesian``) or ``wv``, with ``J_h = d tau / d p`` at ``p = [F, G, M]``:
    ``[[cos G, -F sin G, 0], [-sin G, -F cos G, 0], [0, 0, 1]]``, the polar rows' first-order effect on tau."""
    c = math.cos(point[1])
    s = math.sin(point[1])
    force = point[0]
    jh = new_floats(9)
    jh[0] = c
    jh[1] = -force * s
    jh[3] = -s
    jh[4] = -force * c
    jh[8] = 1.0
    for i in range(3):
        for j in range(3):
            if cartesian:
                out[i, j] = wv[i, 0] * jh[j] + wv[i, 1] * jh[3 + j] + wv[i, 2] * jh[6 + j]
            else:
                out[i, j] = wv[i, j]


def demand_polar_kernel(tau_c, out):  # type: ignore[no-untyped-def]
    """:func:`_demand_polar_into` (:func:`fcs.allocation.effectors.cartesian_demand_to_polar`)."""
    _demand_polar_into(tau_c, out)


def polar_weights_kernel(wv, point, cartesian, out):  # type: ignore[no-untyped-def]
    """:func:`_polar_weights_into` (CA3's ``Wv`` and, with ``wv = I``, ``J_h``: :mod:`fcs.allocation.ca3`)."""
    _polar_weights_into(wv, point, cartesian, out)


def ca3_linearise_kernel(u, x, tau_c, wv, cartesian, min_force, p_c, jacobian, increment, weights):  # type: ignore[no-untyped-def]
    """CA3's linearisation in one call (:meth:`fcs.allocation.ca3.Ca3Allocator._linearise` and ``_weights``):
    ``p_c`` the demand in polar form, ``jacobian = dp/du`` at ``u`` (:func:`polar_rows_kernel`, the resultant's
    direction that of ``p(u)``, or of ``p_c`` where ``|F| <= min_force``), ``increment = p_c - p(u)`` with the
    direction's entry wrapped, or that entry and the jacobian's direction row zero when either force is at most
    ``min_force``; ``weights`` by :func:`_polar_weights_into` at ``p_c``."""
    _demand_polar_into(tau_c, p_c)
    point = new_floats(3)
    _polar_into(u, x, point)
    force = point[0]
    defined = force > min_force
    direction = point[1] if defined else p_c[1]
    polar_rows_kernel(u, x, direction, force, defined, jacobian)
    for r in range(3):
        increment[r] = p_c[r] - point[r]
    if p_c[0] > min_force and point[0] > min_force:
        increment[1] = wrap_angle(increment[1])
    else:
        increment[1] = 0.0
        for j in range(len(u)):
            jacobian[1, j] = 0.0
    _polar_weights_into(wv, p_c, cartesian, weights)


@jitable
def _polar_cost(u_model, du, alpha, du_pref, wu, x, p_c, wv, gamma, min_force, point, p):  # type: ignore[no-untyped-def]
    """The eq-70 cost of the step ``alpha du`` on CA3's polar residual ``r = p(u_model + step) - p_c``
    (:meth:`fcs.allocation.ca3.Ca3Allocator._residual`: Gamma_tau's entry wrapped, 0 where a force is at most
    ``min_force``): ``gamma |Wv r|^2 + |Wu (step - du_pref)|^2``, ``Wv`` a full 3 x 3 matrix, ``Wu = diag(wu)``."""
    secondary = _trial_point(u_model, du, alpha, du_pref, wu, point)
    _polar_into(point, x, p)
    r0 = p[0] - p_c[0]
    r1 = 0.0
    if p_c[0] > min_force and p[0] > min_force:
        r1 = wrap_angle(p[1] - p_c[1])
    r2 = p[2] - p_c[2]
    primary = 0.0
    for i in range(3):
        row = wv[i, 0] * r0 + wv[i, 1] * r1 + wv[i, 2] * r2
        primary += row * row
    return gamma * primary + secondary


def polar_damping_kernel(u_model, du, du_pref, wu, x, p_c, wv, gamma, min_force, halvings):  # type: ignore[no-untyped-def]
    """CA3's weighted line search (:meth:`fcs.allocation.ca3.Ca3Allocator._weighted_damping`): the largest
    ``alpha = 2**-j``, ``j <= halvings``, whose cost (:func:`_polar_cost`) is not above the zero step's, else 0."""
    point = new_floats(len(u_model))
    p = new_floats(3)
    reference = _polar_cost(u_model, du, 0.0, du_pref, wu, x, p_c, wv, gamma, min_force, point, p)
    alpha = 1.0
    for _ in range(halvings + 1):
        if _polar_cost(u_model, du, alpha, du_pref, wu, x, p_c, wv, gamma, min_force, point, p) <= reference:
            return alpha
        alpha *= 0.5
    return 0.0


# ----------------------------------------------------------------------------------------------------
# compiled or interpreted
# ----------------------------------------------------------------------------------------------------

_KERNELS: tuple[Callable[..., Any], ...] = (tau_kernel, linearise_kernel, minimum_norm_kernel,
                                            cartesian_to_polar_kernel, preference_kernel, sample_kernel, project_kernel,
                                            finish_kernel, prepare_kernel, settle_kernel, weighted_damping_kernel, cartesian_box_kernel,
                                            polar_sums_kernel, polar_rows_kernel, polar_damping_kernel,
                                            demand_polar_kernel, polar_weights_kernel, ca3_linearise_kernel,
                                            scaling_kernel, direct_kernel)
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
        "minimum_norm_kernel": (v((3, m)), v(3), np.empty(m)),
        "cartesian_to_polar_kernel": (v(), v(n), 1e-9, np.empty(m)),
        "preference_kernel": (v((m, 3)), v(3), v(), v((3, m)), v(3), 0.95, False, 1e-9,
                              np.empty(m), np.empty(m)),
        "sample_kernel": (v(), v(), v(), v(), v(), np.empty((5, m)), np.empty(m, dtype=bool)),
        "project_kernel": (v(), v(), v(), v(), flags(), np.empty(m)),
        "finish_kernel": (v(), v(), flags(), False, v(), v(), v(), v(), v(n), np.empty(m), np.empty(m, np.int8),
                          np.empty(m, np.int8), np.empty(3)),
        "prepare_kernel": (v(), v(), v(), v(), v(), v(n), v(3), np.empty((5, m)), np.empty(m, dtype=bool),
                           np.empty((3, m)), np.empty((2, 3))),
        "settle_kernel": (v(), v(), flags(), False, v(), v(), v(), v(), v(n), v(), v((3, m)), v(3), np.empty(m + 6),
                          np.empty((2, m), np.int8)),
        "weighted_damping_kernel": (v(), v(), v(), v(3), v(3), v(), 1e6, v(n), 8),
        "cartesian_box_kernel": (v(n), v(n), v(n), v(n), v(n), v(n), np.empty(m), np.empty(m)),
        "polar_sums_kernel": (v(), v(n), np.empty(4)),
        "polar_rows_kernel": (v(), v(n), 0.5, 2.0, True, np.empty((3, m))),
        "demand_polar_kernel": (v(3), np.empty(3)),
        "polar_weights_kernel": (v((3, 3)), v(3), True, np.empty((3, 3))),
        "ca3_linearise_kernel": (v(), v(n), v(3), v((3, 3)), True, 1e-3, np.empty(3), np.empty((3, m)), np.empty(3),
                                 np.empty((3, 3))),
        "polar_damping_kernel": (v(), v(), v(), v(), v(n), v(3), v((3, 3)), 1e6, 1e-3, 8),
        "scaling_kernel": (v((3, m)), v(), v(), v(3)),
        "direct_kernel": (v((3, m)), v(), v(), v(3), np.empty(m)),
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
