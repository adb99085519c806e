"""NDI inner loop on the body velocities and pitch rate y = [u, w, q] (paper §2.2.2, eqs 14-19).

The onboard model is the planar rigid body of eqs (6)-(8)::

    u_dot = F_X / m - g sin(theta) - q w          (6)
    w_dot = F_Z / m + g cos(theta) + q u          (7)
    q_dot = M / I_yy                              (8)

Written as eq. (14), x_dot = f(x) + g(x) tau_c, with the output y = h(x) = [u, w, q] (eq. 15), so
dh/dx = [I_3 0]. Eq. (19) then gives::

    F(x) = dh/dx f(x) = [-g sin(theta) - q w,  g cos(theta) + q u,  0]
    G(x) = dh/dx g(x) = diag(1/m, 1/m, 1/I_yy)

and the control law of eqs (16)-(18) with e = r - y and v = K e, K = diag(k_u, k_w, k_q)::

    tau_c = G^-1 (-F(x) + r_dot + K (r - y))      (18)

Substituting into y_dot = F + G tau_c gives y_dot = r_dot + K (r - y), i.e. e_dot = -K e: each channel
is a first-order loop of bandwidth k (1/s) from r to y. No allocation happens here: tau_c is the
virtual-control demand [F_X, F_Z, M] (N, N, N m) handed to the allocator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fcs.config import NdiGains
from fcs.control.kernels import free_dynamics_values, ndi_values

__all__ = [
    "STATE_SIZE",
    "I_U",
    "I_W",
    "I_Q",
    "I_THETA",
    "I_X",
    "I_Z",
    "NdiInnerLoop",
    "check_state",
    "check_gains_positive",
    "state_values",
]

STATE_SIZE = 6
"""Length of the state vector x = [u, w, q, theta, x, z] (eq. 12)."""
I_U, I_W, I_Q, I_THETA, I_X, I_Z = range(STATE_SIZE)


def check_state(state: np.ndarray) -> np.ndarray:
    """Return ``state`` as a float array of shape (6,), or raise for a wrong shape or a non-finite entry.

    Parameters
    ----------
    state
        ``[u, w, q, theta, x, z]`` (m/s, m/s, rad/s, rad, m, m), eq. (12).

    Raises
    ------
    ValueError
        If the shape is not (6,) or an entry is NaN or infinite.
    """
    array = np.asarray(state, dtype=float)
    state_values(array)
    return array


def state_values(array: np.ndarray) -> list[float]:
    """The entries of a float array ``state`` as floats, checked as :func:`check_state` checks them.

    Raises
    ------
    ValueError
        If the shape is not (6,) or an entry is NaN or infinite.
    """
    if array.shape != (STATE_SIZE,):
        raise ValueError(f"state must have shape ({STATE_SIZE},) [u, w, q, theta, x, z] (got {array.shape})")
    values = array.tolist()
    if not all(map(math.isfinite, values)):
        raise ValueError(f"state must be finite (got {values})")
    return values


def _check_vector3(name: str, value: np.ndarray) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,):
        raise ValueError(f"{name} must have shape (3,) [u, w, q] (got {array.shape})")
    if not all(map(math.isfinite, array.tolist())):
        raise ValueError(f"{name} must be finite (got {array.tolist()})")
    return array


def check_gains_positive(gains: NdiGains) -> None:
    """Raise ValueError unless every NDI gain is a finite number > 0 (a gain <= 0 is not a stable loop)."""
    for name in ("k_u_per_s", "k_w_per_s", "k_q_per_s"):
        value = getattr(gains, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"NDI gain {name} must be finite and > 0 (got {value!r})")


@dataclass(frozen=True)
class NdiInnerLoop:
    """The NDI inner loop: onboard model of eqs (6)-(8) and the control law of eqs (16)-(19).

    Immutable; a gain change makes a new instance (``dataclasses.replace``).

    Parameters
    ----------
    mass_kg, gravity_m_per_s2, inertia_yy_kg_m2
        Onboard model constants m, g, I_yy (all > 0).
    gains
        K = diag(k_u, k_w, k_q) in 1/s (all > 0).
    """

    mass_kg: float
    gravity_m_per_s2: float
    inertia_yy_kg_m2: float
    gains: NdiGains

    def __post_init__(self) -> None:
        for name in ("mass_kg", "gravity_m_per_s2", "inertia_yy_kg_m2"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be finite and > 0 (got {value!r})")
        check_gains_positive(self.gains)

    @property
    def gain_vector_per_s(self) -> np.ndarray:
        """The diagonal of K, [k_u, k_w, k_q] (1/s)."""
        return np.array([self.gains.k_u_per_s, self.gains.k_w_per_s, self.gains.k_q_per_s])

    def free_dynamics(self, state: np.ndarray) -> np.ndarray:
        """F(x) of eq. (19): the output derivative with tau = 0, from eqs (6)-(8).

        Parameters
        ----------
        state
            ``[u, w, q, theta, x, z]``.

        Returns
        -------
        numpy.ndarray
            ``[-g sin(theta) - q w, g cos(theta) + q u, 0]`` (m/s^2, m/s^2, rad/s^2).
        """
        u, w, q, theta = check_state(state).tolist()[:4]
        return np.array(free_dynamics_values(self.gravity_m_per_s2, u, w, q, theta))

    def input_gain_diagonal(self) -> np.ndarray:
        """The diagonal of G(x) of eq. (19): [1/m, 1/m, 1/I_yy] (constant for this model)."""
        return np.array([1.0 / self.mass_kg, 1.0 / self.mass_kg, 1.0 / self.inertia_yy_kg_m2])

    def virtual_control(self, state: np.ndarray, y_ref: np.ndarray, y_ref_dot: np.ndarray) -> np.ndarray:
        """The virtual-control demand tau_c of eq. (18).

        ``tau_c = G^-1 (-F(x) + r_dot + K (r - y))`` with y = [u, w, q] taken from ``state``.

        Parameters
        ----------
        state
            ``[u, w, q, theta, x, z]``.
        y_ref
            r = [u_r, w_r, q_r] (m/s, m/s, rad/s).
        y_ref_dot
            r_dot (m/s^2, m/s^2, rad/s^2), the feed-forward of eq. (18).

        Returns
        -------
        numpy.ndarray
            ``[F_X, F_Z, M]`` (N, N, N m), body axes (docs/architecture.md §0).

        Raises
        ------
        ValueError
            For a wrong shape or a non-finite entry in any argument.
        """
        u, w, q, theta = check_state(state).tolist()[:4]
        r_u, r_w, r_q = _check_vector3("y_ref", y_ref).tolist()
        rd_u, rd_w, rd_q = _check_vector3("y_ref_dot", y_ref_dot).tolist()
        return np.array(self.virtual_control_values(u, w, q, theta, r_u, r_w, r_q, rd_u, rd_w, rd_q))

    def virtual_control_values(self, u: float, w: float, q: float, theta: float, r_u: float, r_w: float,
                               r_q: float, rd_u: float, rd_w: float, rd_q: float) -> tuple[float, float, float]:
        """:meth:`virtual_control` on checked floats (y = [u, w, q], theta, r, r_dot): ``(F_X, F_Z, M)``, eq. (18)
        (:func:`fcs.control.kernels.ndi_values`)."""
        gains = self.gains
        return ndi_values(self.mass_kg, self.gravity_m_per_s2, self.inertia_yy_kg_m2, gains.k_u_per_s,
                          gains.k_w_per_s, gains.k_q_per_s, u, w, q, theta, r_u, r_w, r_q, rd_u, rd_w, rd_q)
