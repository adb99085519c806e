"""Onboard effector model of n vectored thrusters on the body x axis (docs/architecture.md §0).

Actuator vector ``u = [T_1..T_n, Gamma_1..Gamma_n]`` (N, rad); thruster i sits at signed ``x_i``
(``position_x_m``), its tilt Gamma_i measured from body +x towards body -z. Virtual controls
``tau = [F_X, F_Z, M]``:

    F_X = sum T_i cos Gamma_i,   F_Z = -sum T_i sin Gamma_i,   M = sum x_i T_i sin Gamma_i

(eqs 59-60 and the moment sign of eq 76; eq 61's sign is the paper's erratum). CA1's cartesian controls are
``[Tx_1..Tx_n, Tz_1..Tz_n]`` with ``Tx = T cos Gamma``, ``Tz = T sin Gamma`` (eqs 32-33, Tz upward).
CA3's polar virtual controls are ``p = [F_tau, Gamma_tau, M]`` (eqs 74-76 generalised to n).

All functions are pure; they take the thruster positions explicitly and never modify their inputs.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fcs.allocation import kernels

__all__ = [
    "cartesian_demand_to_polar",
    "cartesian_to_polar",
    "cartesian_to_polar_unchecked",
    "central_difference_jacobian",
    "extended_thrust_matrix",
    "minimum_norm_solution",
    "polar_to_cartesian",
    "polar_virtual_controls",
    "polar_virtual_jacobian",
    "polar_virtual_point_and_jacobian",
    "tau",
    "tau_jacobian",
]


def _split(u: np.ndarray, position_x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(position_x_m, dtype=float)
    u = np.asarray(u, dtype=float)
    n = x.shape[0]
    if u.shape != (2 * n,):
        raise ValueError(f"u must have shape ({2 * n},) for {n} thrusters (got {u.shape})")
    return u[:n], u[n:], x


def tau(u: np.ndarray, position_x_m: np.ndarray) -> np.ndarray:
    """Virtual controls produced by the actuators, ``tau = g(u)`` (eqs 59-60, moment as eq 76).

    Parameters
    ----------
    u
        ``(2n,)`` actuator vector ``[T_1..T_n, Gamma_1..Gamma_n]`` (N, rad).
    position_x_m
        ``(n,)`` signed thruster positions on the body x axis (m).

    Returns
    -------
    numpy.ndarray
        ``(3,)`` ``[F_X, F_Z, M]`` (N, N, N m).
    """
    thrust, tilt, x = _split(u, position_x_m)
    out = np.empty(3)
    kernels.load()["tau_kernel"](np.ascontiguousarray(u, dtype=float), np.ascontiguousarray(x), out)
    return out


def tau_jacobian(u: np.ndarray, position_x_m: np.ndarray) -> np.ndarray:
    """Jacobian ``G_u = d g / d u`` (eq 67 generalised to n thrusters, the moment sign of docs/architecture.md §0).

    Columns ``T_i``: ``[cos G_i, -sin G_i, x_i sin G_i]``; columns ``Gamma_i``:
    ``[-T_i sin G_i, -T_i cos G_i, x_i T_i cos G_i]``.

    Returns
    -------
    numpy.ndarray
        ``(3, 2n)``.
    """
    jacobian, _ = tau_and_jacobian(u, position_x_m)
    return jacobian


def tau_and_jacobian(u: np.ndarray, position_x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(tau_jacobian(u, x), tau(u, x))`` in one pass (the linearisation of CA2 and pinv, eqs 59-60 and 67)."""
    thrust, tilt, x = _split(u, position_x_m)
    jacobian = np.empty((3, 2 * x.shape[0]))
    out = np.empty(3)
    kernels.load()["linearise_kernel"](np.ascontiguousarray(u, dtype=float), np.ascontiguousarray(x), jacobian, out)
    return jacobian, out


def extended_thrust_matrix(position_x_m: np.ndarray) -> np.ndarray:
    """CA1's constant effectiveness matrix B (eqs 25/27 generalised): tau = B [Tx_1..Tx_n, Tz_1..Tz_n].

    Rows: ``F_X = sum Tx_i``, ``F_Z = -sum Tz_i``, ``M = sum x_i Tz_i``.

    Returns
    -------
    numpy.ndarray
        ``(3, 2n)``.
    """
    x = np.asarray(position_x_m, dtype=float)
    n = x.shape[0]
    b = np.zeros((3, 2 * n))
    b[0, :n] = 1.0
    b[1, n:] = -1.0
    b[2, n:] = x
    return b


def polar_to_cartesian(u: np.ndarray) -> np.ndarray:
    """``[T, Gamma] -> [Tx, Tz]`` per thruster, ``Tx = T cos Gamma``, ``Tz = T sin Gamma`` (eqs 32-33).

    Parameters
    ----------
    u
        ``(2n,)`` ``[T_1..T_n, Gamma_1..Gamma_n]``.

    Returns
    -------
    numpy.ndarray
        ``(2n,)`` ``[Tx_1..Tx_n, Tz_1..Tz_n]``.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or u.shape[0] % 2:
        raise ValueError(f"u must be a vector of even length (got shape {u.shape})")
    n = u.shape[0] // 2
    thrust, tilt = u[:n], u[n:]
    return np.concatenate([thrust * np.cos(tilt), thrust * np.sin(tilt)])


def cartesian_to_polar(
    u_cartesian: np.ndarray,
    tilt_if_zero_rad: np.ndarray,
    *,
    zero_thrust_n: float = 1e-9,
) -> np.ndarray:
    """``[Tx, Tz] -> [T, Gamma]``: ``T = hypot(Tx, Tz)``, ``Gamma = atan2(Tz, Tx)`` (eqs 30-31).

    The tilt of a thruster whose thrust is (numerically) zero is undefined; it keeps ``tilt_if_zero_rad``.

    Parameters
    ----------
    u_cartesian
        ``(2n,)`` ``[Tx_1..Tx_n, Tz_1..Tz_n]``.
    tilt_if_zero_rad
        ``(n,)`` tilt to report where ``T <= zero_thrust_n`` (typically the previous tilt).
    zero_thrust_n
        Threshold below which the thrust counts as zero.

    Returns
    -------
    numpy.ndarray
        ``(2n,)`` ``[T_1..T_n, Gamma_1..Gamma_n]``, Gamma in (-pi, pi].
    """
    v = np.asarray(u_cartesian, dtype=float)
    if v.ndim != 1 or v.shape[0] % 2:
        raise ValueError(f"u_cartesian must be a vector of even length (got shape {v.shape})")
    n = v.shape[0] // 2
    fallback = np.asarray(tilt_if_zero_rad, dtype=float)
    if fallback.shape != (n,):
        raise ValueError(f"tilt_if_zero_rad must have shape ({n},) (got {fallback.shape})")
    return cartesian_to_polar_unchecked(v, n, fallback, zero_thrust_n)


def cartesian_to_polar_unchecked(
    u_cartesian: np.ndarray, n: int, tilt_if_zero_rad: np.ndarray, zero_thrust_n: float
) -> np.ndarray:
    """:func:`cartesian_to_polar` without input checks, for float arrays of the right shapes (``n`` thrusters)."""
    out = np.empty(2 * n)
    kernels.load()["cartesian_to_polar_kernel"](np.ascontiguousarray(u_cartesian), np.ascontiguousarray(tilt_if_zero_rad),
                                                float(zero_thrust_n), out)
    return out


def polar_virtual_controls(u: np.ndarray, position_x_m: np.ndarray) -> np.ndarray:
    """CA3's polar virtual controls ``p(u) = [F_tau, Gamma_tau, M]`` (eqs 72-76 generalised to n).

    With ``S_x = sum T_i cos G_i`` and ``S_z = sum T_i sin G_i`` (= -F_Z):
    ``F_tau = hypot(S_x, S_z)``, ``Gamma_tau = atan2(S_z, S_x)``, ``M = sum x_i T_i sin G_i``.

    Returns
    -------
    numpy.ndarray
        ``(3,)`` (N, rad, N m); Gamma_tau in (-pi, pi] (0 when the force is exactly zero).
    """
    _, _, x = _split(u, position_x_m)
    return _polar_point(np.ascontiguousarray(u, dtype=float), np.ascontiguousarray(x))[0]


def _polar_point(u: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, float]:
    """``(p(u), F_tau)`` for float64 arrays (:func:`fcs.allocation.kernels.polar_sums_kernel`)."""
    point = np.empty(3)
    kernels.load()["polar_sums_kernel"](u, x, point)
    return point, float(point[0])


def polar_virtual_jacobian(
    u: np.ndarray,
    position_x_m: np.ndarray,
    *,
    min_force_n: float = 1e-9,
    direction_if_zero_rad: float = 0.0,
) -> np.ndarray:
    """Jacobian ``d p / d u`` of the polar virtual controls, derived here (eq 81 has typos).

    With ``F = F_tau``, ``Gt = Gamma_tau`` and ``e_i = G_i - Gt``:

    - ``dF/dT_i = cos e_i``,          ``dF/dG_i = -T_i sin e_i``
    - ``dGt/dT_i = sin e_i / F``,     ``dGt/dG_i = T_i cos e_i / F``
    - ``dM/dT_i = x_i sin G_i``,      ``dM/dG_i = x_i T_i cos G_i``

    (for n = 2 the first two rows are eq 77's with ``d = 1/F``, ``Gamma_tau2 = G_a - G_f``, correctly signed).

    Where ``F <= min_force_n`` the resultant direction is undefined: the F row is evaluated with
    ``Gt = direction_if_zero_rad`` and the Gamma_tau row is returned as zeros.

    Returns
    -------
    numpy.ndarray
        ``(3, 2n)``.
    """
    return polar_virtual_point_and_jacobian(u, position_x_m, min_force_n=min_force_n,
                                            direction_if_zero_rad=direction_if_zero_rad)[1]


def polar_virtual_point_and_jacobian(
    u: np.ndarray,
    position_x_m: np.ndarray,
    *,
    min_force_n: float = 1e-9,
    direction_if_zero_rad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(polar_virtual_controls(u, x), polar_virtual_jacobian(u, x, ...))`` from one evaluation of the sums."""
    _, _, x = _split(u, position_x_m)
    u = np.ascontiguousarray(u, dtype=float)
    x = np.ascontiguousarray(x)
    point, force = _polar_point(u, x)
    defined = force > min_force_n
    direction = float(point[1]) if defined else float(direction_if_zero_rad)
    jacobian = np.empty((3, 2 * x.shape[0]))
    kernels.load()["polar_rows_kernel"](u, x, direction, force, defined, jacobian)
    return point, jacobian


def cartesian_demand_to_polar(tau_c: np.ndarray) -> np.ndarray:
    """Cartesian demand ``[F_X, F_Z, M]`` to polar form ``[F_tau, Gamma_tau, M]`` (section 5.4).

    ``F_tau = hypot(F_X, -F_Z)``, ``Gamma_tau = atan2(-F_Z, F_X)`` (Gamma_tau = 90 deg is straight up).
    """
    t = np.asarray(tau_c, dtype=float)
    if t.shape != (3,):
        raise ValueError(f"tau_c must have shape (3,) (got {t.shape})")
    out = np.empty(3)
    kernels.load()["demand_polar_kernel"](np.ascontiguousarray(t), out)
    return out


def minimum_norm_solution(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``A^+ b``: ``A^T (A A^T)^{-1} b`` when ``A`` (k x m, k <= m) has well-conditioned full row rank (eqs 29, 69),
    the SVD pseudo-inverse otherwise (rank-deficient rows, e.g. all thrusts zero)."""
    a = np.asarray(matrix, dtype=float)
    b = np.asarray(rhs, dtype=float)
    if a.ndim == 2 and 0 < a.shape[0] <= a.shape[1] and b.shape == (a.shape[0],):
        out = np.empty(a.shape[1])
        if kernels.load()["minimum_norm_kernel"](np.ascontiguousarray(a), np.ascontiguousarray(b), out):
            return out  # full row rank by a wide margin (the Cholesky test below would pass)
    gram = a @ a.T
    diagonal = np.diagonal(gram)
    scale = float(diagonal.max()) if diagonal.size else 0.0
    if scale > 0.0:
        try:
            factor = np.linalg.cholesky(gram)
        except np.linalg.LinAlgError:
            factor = None
        if factor is not None and float(np.min(np.diagonal(factor))) ** 2 > 1e-10 * scale:
            return a.T @ np.linalg.solve(gram, rhs)
    return np.linalg.pinv(a) @ rhs


def central_difference_jacobian(
    function: Callable[[np.ndarray], np.ndarray],
    u: np.ndarray,
    step: np.ndarray | float = 1e-6,
) -> np.ndarray:
    """Central finite-difference Jacobian of ``function`` at ``u`` (CA2's "numerical" linearisation).

    Parameters
    ----------
    function
        Map from ``(m,)`` to ``(k,)``.
    u
        ``(m,)`` point.
    step
        Scalar or ``(m,)`` perturbation per coordinate.

    Returns
    -------
    numpy.ndarray
        ``(k, m)``, column j = ``(f(u + h_j e_j) - f(u - h_j e_j)) / (2 h_j)``.
    """
    u = np.asarray(u, dtype=float)
    steps = np.broadcast_to(np.asarray(step, dtype=float), u.shape)
    columns = []
    for j in range(u.shape[0]):
        delta = np.zeros_like(u)
        delta[j] = steps[j]
        columns.append((np.asarray(function(u + delta)) - np.asarray(function(u - delta))) / (2.0 * steps[j]))
    return np.column_stack(columns)
