"""The minimum-norm solution and the polar form of cartesian thrusts, as scalar kernels (one source, compiled or
interpreted, :mod:`plumbing.compiled`), and CA2's and CA3's preferred increment built from them.

Loaded with the other allocation kernels by :func:`fcs.allocation.kernels.load` (listed there); the tests hold them to
numpy's pseudo-inverse and to the Python path the preference kernel replaces (tests/fcs/allocation/test_kernels.py,
test_preference.py; docs/decisions/solver.md SOL-16).
"""

from __future__ import annotations

import math

from plumbing.compiled import jitable, new_floats

__all__ = ["cartesian_to_polar_kernel", "minimum_norm_kernel", "preference_kernel"]


@jitable
def _minimum_norm_into(a, b, out):  # type: ignore[no-untyped-def]
    """``out = a^T (a a^T)^-1 b`` (eqs 29, 69: the minimum-norm solution of ``a x = b``, ``a`` k x m, k <= m) by a
    plain Cholesky factorisation ``a a^T = L L^T`` and two triangular solves, when every squared pivot of the
    factorisation is above ``1e-6`` times the largest diagonal entry of ``a a^T``; returns whether it was (else
    ``out`` is untouched and the caller takes the checked path of
    :func:`fcs.allocation.effectors.minimum_norm_solution`, which decides with a wider threshold)."""
    k = a.shape[0]
    m = a.shape[1]
    gram = new_floats(k * k)
    scale = 0.0
    for i in range(k):
        for j in range(k):
            acc = 0.0
            for p in range(m):
                acc += a[i, p] * a[j, p]
            gram[i * k + j] = acc
        if gram[i * k + i] > scale:
            scale = gram[i * k + i]
    if not scale > 0.0:
        return False
    factor = new_floats(k * k)
    for p in range(k):
        d = gram[p * k + p]
        for q in range(p):
            d -= factor[p * k + q] * factor[p * k + q]
        if not d > 1e-6 * scale:
            return False
        root = math.sqrt(d)
        factor[p * k + p] = root
        for i in range(p + 1, k):
            s = gram[i * k + p]
            for q in range(p):
                s -= factor[i * k + q] * factor[p * k + q]
            factor[i * k + p] = s / root
    y = new_floats(k)
    for i in range(k):  # L z = b
        s = b[i]
        for q in range(i):
            s -= factor[i * k + q] * y[q]
        y[i] = s / factor[i * k + i]
    for i in range(k - 1, -1, -1):  # L^T y = z
        s = y[i]
        for q in range(i + 1, k):
            s -= factor[q * k + i] * y[q]
        y[i] = s / factor[i * k + i]
    for p in range(m):
        acc = 0.0
        for i in range(k):
            acc += a[i, p] * y[i]
        out[p] = acc
    return True


@jitable
def _cartesian_to_polar_into(cartesian, n, tilt_if_zero, first, zero_thrust, out):  # type: ignore[no-untyped-def]
    """``[Tx, Tz] -> [T, Gamma]`` into ``out`` (eqs 30-31): ``T = hypot(Tx, Tz)``, ``Gamma = atan2(Tz, Tx)``, or
    ``tilt_if_zero[first + i]`` where ``T <= zero_thrust``."""
    for i in range(n):
        tx = cartesian[i]
        tz = cartesian[n + i]
        thrust = math.hypot(tx, tz)
        out[i] = thrust
        out[n + i] = math.atan2(tz, tx) if thrust > zero_thrust else tilt_if_zero[first + i]


def minimum_norm_kernel(a, b, out):  # type: ignore[no-untyped-def]
    """:func:`_minimum_norm_into` (:func:`fcs.allocation.effectors.minimum_norm_solution`'s clear path)."""
    return _minimum_norm_into(a, b, out)


def cartesian_to_polar_kernel(cartesian, tilt_if_zero, zero_thrust, out):  # type: ignore[no-untyped-def]
    """:func:`_cartesian_to_polar_into` (:func:`fcs.allocation.effectors.cartesian_to_polar_unchecked`)."""
    _cartesian_to_polar_into(cartesian, len(tilt_if_zero), tilt_if_zero, 0, zero_thrust, out)


def preference_kernel(b_pinv, tau_c, u0, jacobian, increment, delta, after_wls, zero_thrust, du_pref, u_abs):  # type: ignore[no-untyped-def]
    """CA2's and CA3's preferred increment without locks (:meth:`fcs.allocation.ca2.IncrementalAllocator.propose`).

    ``u_abs = polar(B^+ tau_c)`` (§4.6's absolute source, eqs 28-31, a fan with thrust at most ``zero_thrust`` keeps its tilt in ``u0``),
    ``u_inc = u0 + jacobian^+ increment`` (eqs 68-69, :func:`_minimum_norm_into`), and ``du_pref = u_inc - u0``
    (``after_wls``) or ``delta u_inc + (1 - delta) u_abs - u0`` (the complementary filter before the WLS). Returns
    False, with ``du_pref`` untouched, when ``jacobian`` is not clearly of full row rank (the caller then takes the
    checked minimum-norm path)."""
    m = len(u0)
    n = m // 2
    step = new_floats(m)
    if not _minimum_norm_into(jacobian, increment, step):
        return False
    cartesian = new_floats(m)
    for i in range(m):
        acc = 0.0
        for j in range(len(tau_c)):
            acc += b_pinv[i, j] * tau_c[j]
        cartesian[i] = acc
    _cartesian_to_polar_into(cartesian, n, u0, n, zero_thrust, u_abs)
    for j in range(m):
        u_inc = u0[j] + step[j]
        if after_wls:
            du_pref[j] = u_inc - u0[j]
        else:
            du_pref[j] = (delta * u_inc + (1.0 - delta) * u_abs[j]) - u0[j]
    return True
