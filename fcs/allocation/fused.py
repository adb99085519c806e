"""One compiled call per allocation for pinv and CA1-CA3 (docs/decisions/solver.md SOL-19).

:meth:`fcs.allocation.base.Allocator.allocate` runs an allocation as a sequence of kernels (:mod:`.kernels`: prepare,
then the transformation's own, the solver, the projection, settle) with Python between them; after the real-time
loop's 10 ms sleep that Python costs more than the kernels (docs/decisions/timing.md TIM-8). The three kernels here
run the same kernels in the same order, for the cases where the Python between them only passes arrays on:

- :func:`incremental_allocate_kernel`: CA2 (``polar`` false) and CA3 (true) with weighted priority, the analytic
  Jacobian and no actuator locked: prepare, CA3's linearisation, the preferred increment, the WLS on the increment,
  the optional line search, ``u = u0 + du`` (the complementary filter after the WLS when ``after_wls``), the
  projection, settle;
- :func:`ca1_allocate_kernel`: CA1 with weighted priority and no actuator locked: prepare, the cartesian box, the
  WLS, the answer in polar form, the return to the polar box when it left it, the projection, settle;
- :func:`pinv_allocate_kernel`: prepare, the minimum-norm step, the projection, settle.

Each returns 0 when it allocated, or 1 when the case needs the Python path (an actuator locked, a Jacobian not
clearly of full row rank, a solve refused, a proposal not finite): it has then changed nothing the allocator keeps,
and the allocator runs the whole Python path instead. The numbers are those of the Python path bit for bit
(tests/fcs/allocation/test_fused.py): the same kernels on the same inputs, the glue's arithmetic (``u0 + du``,
the filter) written as the Python path's numpy does it, element by element; what the steps compute in numpy
beyond that (CA1's ``B^+ tau_c`` and its first warm start after a reset) the caller computes the same way and
passes in. Compiled only: on the interpreted path (``VTOL_NO_NUMBA``) the allocators take the Python path, whose
kernels are these kernels.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from plumbing import compiled
from plumbing.compiled import jitable, new_floats
from fcs.allocation.kernels import (ca3_linearise_kernel, cartesian_box_kernel, linearise_kernel, polar_damping_kernel,
                                    prepare_kernel, project_kernel, settle_kernel, weighted_damping_kernel)
from fcs.allocation.solution_kernels import cartesian_to_polar_kernel, minimum_norm_kernel, preference_kernel
from fcs.allocation.wls import _wls_kernel

__all__ = ["ALLOCATED", "PYTHON_PATH", "ca1_allocate_kernel", "incremental_allocate_kernel", "pinv_allocate_kernel",
           "load"]

ALLOCATED = 0
PYTHON_PATH = 1

for _helper in (prepare_kernel, project_kernel, settle_kernel, weighted_damping_kernel, polar_damping_kernel,
                ca3_linearise_kernel, minimum_norm_kernel, preference_kernel, _wls_kernel, cartesian_box_kernel,
                cartesian_to_polar_kernel):
    jitable(_helper)  # the kernels below call them: compiled into them


def incremental_allocate_kernel(u_cmd, lock, lock_command, u_min, u_max, step, x, demand, b_pinv, delta, after_wls,
                                zero_thrust, polar, ca3_cartesian, min_force, wv, wv_diagonal, wu, wu_diagonal, gamma,
                                i_max, line_search, halvings, warm_du, warm_w, bounds, locked, effectiveness, taus,
                                jacobian, increment, p_c, weights, du, working_set, floats, flags):  # type: ignore[no-untyped-def]
    """CA2 / CA3 (:meth:`fcs.allocation.ca2.IncrementalAllocator.propose` and the base class's steps around it) in one
    call: ``du`` and ``working_set`` the solve's (``du`` damped), ``floats`` and ``flags`` as :func:`settle_kernel`
    writes them. Returns ``(status, iterations, converged, attainable scaling, projection code)``."""
    m = len(u_cmd)
    any_locked, scaling = prepare_kernel(u_cmd, lock, u_min, u_max, step, x, demand, bounds, locked, effectiveness,
                                         taus)
    if any_locked:
        return PYTHON_PATH, 0, False, scaling, 0
    u0 = bounds[0]
    if polar:  # CA3: dp/du, the polar increment and the polar rows' weights
        ca3_linearise_kernel(u0, x, demand, wv, ca3_cartesian, min_force, p_c, jacobian, increment, weights)
    else:  # CA2: the sample's own G_u and d_tau, weighted by diag(wv)
        for r in range(3):
            increment[r] = taus[1, r]
            for c in range(3):
                weights[r, c] = wv[r, c]
            for j in range(m):
                jacobian[r, j] = effectiveness[r, j]
    du_pref = new_floats(m)
    u_abs = new_floats(m)
    if not preference_kernel(b_pinv, demand, u0, jacobian, increment, delta, after_wls, zero_thrust, du_pref, u_abs):
        return PYTHON_PATH, 0, False, scaling, 0
    iterations, converged, valid = _wls_kernel(jacobian, increment, bounds[1], bounds[2], weights, wu, du_pref,
                                               warm_du, warm_w, gamma, i_max, du, working_set)
    if not valid:
        return PYTHON_PATH, 0, False, scaling, 0
    if line_search:
        if polar:
            alpha = polar_damping_kernel(u0, du, du_pref, wu_diagonal, x, p_c, weights, gamma, min_force, halvings)
        else:
            alpha = weighted_damping_kernel(u0, du, du_pref, demand, wv_diagonal, wu_diagonal, gamma, x, halvings)
        for j in range(m):
            du[j] = alpha * du[j]
    proposed = new_floats(m)
    for j in range(m):
        u = u0[j] + du[j]
        if after_wls:
            u = delta * u + (1.0 - delta) * u_abs[j]
        proposed[j] = u
    return _finish(proposed, u_cmd, lock_command, u_min, u_max, step, x, bounds, locked, effectiveness, taus, floats,
                   flags, iterations, converged, scaling)


def pinv_allocate_kernel(u_cmd, lock, lock_command, u_min, u_max, step, x, demand, bounds, locked, effectiveness,
                         taus, floats, flags):  # type: ignore[no-untyped-def]
    """pinv (:meth:`fcs.allocation.pinv.PinvAllocator.propose` and the base class's steps around it) in one call.
    Returns ``(status, iterations, converged, attainable scaling, projection code)``."""
    m = len(u_cmd)
    any_locked, scaling = prepare_kernel(u_cmd, lock, u_min, u_max, step, x, demand, bounds, locked, effectiveness,
                                         taus)
    if any_locked:
        return PYTHON_PATH, 0, True, scaling, 0
    du = new_floats(m)
    if not minimum_norm_kernel(effectiveness, taus[1], du):
        return PYTHON_PATH, 0, True, scaling, 0
    proposed = new_floats(m)
    for j in range(m):
        proposed[j] = bounds[0, j] + du[j]
    return _finish(proposed, u_cmd, lock_command, u_min, u_max, step, x, bounds, locked, effectiveness, taus, floats,
                   flags, 0, True, scaling)


def ca1_allocate_kernel(u_cmd, lock, lock_command, u_min, u_max, step, x, demand, u_pref, warm, warm_w, b, wv,
                        wu_cartesian, wu, gamma, i_max, zero_thrust, bound_tol, bounds, locked, effectiveness, taus,
                        u_cartesian, working_set, floats, flags):  # type: ignore[no-untyped-def]
    """CA1 (:meth:`fcs.allocation.ca1.Ca1Allocator.propose`, steps 3-6, and the base class's steps around it) in one
    call, with weighted priority: the cartesian box, the WLS on it from ``warm`` (``u_pref = B^+ tau_c`` and, after a
    reset, ``warm`` computed by the caller as the steps compute them), the answer in polar form, and the return to
    the polar box when it left it (a second WLS on the polar increment with what the first left of ``i_max``).
    ``u_cartesian`` and ``working_set`` are the first solve's. Returns ``(status, iterations, converged, attainable
    scaling, projection code, whether the polar box was left)``."""
    m = len(u_cmd)
    n = m // 2
    any_locked, scaling = prepare_kernel(u_cmd, lock, u_min, u_max, step, x, demand, bounds, locked, effectiveness,
                                         taus)
    if any_locked:
        return PYTHON_PATH, 0, False, scaling, 0, False
    u0 = bounds[0]
    cartesian_lower = new_floats(m)
    cartesian_upper = new_floats(m)
    cartesian_box_kernel(u0[:n], u0[n:], bounds[1][:n], bounds[2][:n], bounds[1][n:], bounds[2][n:], cartesian_lower,
                         cartesian_upper)
    iterations, converged, valid = _wls_kernel(b, demand, cartesian_lower, cartesian_upper, wv, wu_cartesian, u_pref,
                                               warm, warm_w, gamma, i_max, u_cartesian, working_set)
    if not valid:
        return PYTHON_PATH, 0, False, scaling, 0, False
    polar = new_floats(m)
    cartesian_to_polar_kernel(u_cartesian, u0[n:], zero_thrust, polar)
    clipped = new_floats(m)
    left = 0.0
    for j in range(m):  # np.minimum(np.maximum(polar, lower), upper) and np.max(np.abs(clipped - polar)) as numpy
        p = polar[j]    # does them: a NaN propagates, and of two equal values the bound is taken (a signed zero)
        c = p if p != p else min(bounds[4, j], max(bounds[3, j], p))
        clipped[j] = c
        d = abs(c - p)
        if d > left or d != d:
            left = d
    corrected = left > bound_tol
    proposed = polar
    if corrected:
        budget = i_max - iterations
        proposed = clipped
        if budget <= 0:
            converged = False
        else:
            jacobian = np.empty((3, m))
            tau_clipped = new_floats(3)
            linearise_kernel(clipped, x, jacobian, tau_clipped)
            target = new_floats(3)
            for r in range(3):
                target[r] = demand[r] - tau_clipped[r]
            du_lower = new_floats(m)
            du_upper = new_floats(m)
            preference = new_floats(m)
            start = new_floats(m)
            start_w = np.zeros(m, np.int8)
            for j in range(m):
                du_lower[j] = bounds[3, j] - clipped[j]
                du_upper[j] = bounds[4, j] - clipped[j]
                preference[j] = polar[j] - clipped[j]
                if clipped[j] > polar[j]:
                    start_w[j] = -1  # clipped up onto its lower bound
                elif clipped[j] < polar[j]:
                    start_w[j] = 1
            du = new_floats(m)
            du_w = np.zeros(m, np.int8)
            more, met, valid = _wls_kernel(jacobian, target, du_lower, du_upper, wv, wu, preference, start, start_w,
                                           gamma, budget, du, du_w)
            if not valid:
                return PYTHON_PATH, 0, False, scaling, 0, False
            proposed = new_floats(m)
            for j in range(m):
                proposed[j] = clipped[j] + du[j]
            iterations += more
            converged = converged and met
    status, iterations, converged, scaling, code = _finish(proposed, u_cmd, lock_command, u_min, u_max, step, x,
                                                           bounds, locked, effectiveness, taus, floats, flags,
                                                           iterations, converged, scaling)
    return status, iterations, converged, scaling, code, corrected


@jitable
def _finish(proposed, u_cmd, lock_command, u_min, u_max, step, x, bounds, locked, effectiveness, taus, floats, flags,
            iterations, converged, scaling):  # type: ignore[no-untyped-def]
    """The projection and settle (the base class's steps 3-5); a proposal that is not finite goes to the Python
    path, which holds the model position and says so."""
    new_model = new_floats(len(u_cmd))
    code = project_kernel(proposed, bounds[0], bounds[3], bounds[4], locked, new_model)
    if code == 2:
        return PYTHON_PATH, iterations, converged, scaling, code
    settle_kernel(new_model, u_cmd, locked, False, lock_command, u_min, u_max, step, x, bounds[0], effectiveness,
                  taus[0], floats, flags)
    return ALLOCATED, iterations, converged, scaling, code


_KERNELS = (incremental_allocate_kernel, pinv_allocate_kernel, ca1_allocate_kernel)
_loaded: dict[str, Any] = {}


def _examples(m: int) -> dict[str, tuple[Any, ...]]:
    """One call of each kernel with the argument types the allocators pass, inputs read-only (the one
    specialisation; writeable inputs convert to it, as in :func:`fcs.allocation.kernels.load`)."""
    n = m // 2

    def v(size: int | tuple[int, int] = m) -> np.ndarray:
        a = np.ones(size)
        a.flags.writeable = False
        return a

    lock = np.full(m, np.nan)
    lock.flags.writeable = False
    u_min, u_max = np.zeros(m), np.full(m, 2.0)
    for a in (u_min, u_max):
        a.flags.writeable = False
    base = (v(), lock, lock, u_min, u_max, v(), v(n), v(3))
    scratch = (np.empty((5, m)), np.empty(m, dtype=bool), np.empty((3, m)), np.empty((2, 3)))
    settled = (np.empty(m + 6), np.empty((2, m), np.int8))
    warm_w = np.zeros(m, np.int8)
    warm_w.flags.writeable = False
    incremental = (*base, v((m, 3)), 0.95, False, 1e-9, True, True, 1e-3, v((3, 3)), v(3), v((m, m)), v(), 1e6, 10,
                   True, 8, v(), warm_w, *scratch, np.empty((3, m)), np.empty(3), np.empty(3), np.empty((3, 3)),
                   np.empty(m), np.empty(m, np.int8), *settled)
    ca1 = (*base, v(), v(), warm_w, v((3, m)), v((3, 3)), v((m, m)), v((m, m)), 1e6, 10, 1e-6, 1e-9, *scratch,
           np.empty(m), np.empty(m, np.int8), *settled)
    return {"incremental_allocate_kernel": incremental, "pinv_allocate_kernel": (*base, *scratch, *settled),
            "ca1_allocate_kernel": ca1}


def load(name: str) -> Any:
    """The compiled kernel ``name`` (loaded from numba's disk cache or compiled, specialised once, closed), or None
    when kernels are interpreted (the allocators then take the Python path). Each loads on its first request only:
    a cold FCS loads the one its allocator runs (each is tens of milliseconds from the cache)."""
    if not compiled.enabled():
        return None
    if name not in _loaded:
        kernel = compiled.compile_kernel(next(f for f in _KERNELS if f.__name__ == name))
        example = _examples(4)[name]
        kernel(*example)
        kernel.disable_compile()
        kernel(*(np.array(a) if isinstance(a, np.ndarray) else a for a in example))  # the writeable -> read-only
        _loaded[name] = kernel  # conversions registered now, not in a step
    return _loaded[name]


def warm_up() -> str:
    """Load every kernel (see :func:`load`: a warm start server's children then load none); ``"compiled"`` or
    ``"python"``."""
    loaded = [load(f.__name__) for f in _KERNELS]
    return "python" if loaded[0] is None else "compiled"
