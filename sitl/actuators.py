"""Second-order actuators with position and rate saturation, discretised exactly at the physics step.

Each actuator j (ordered as u = [T_1..T_n, Gamma_1..Gamma_n]) is

    x'' = omega_j^2 (u_cmd - x) - 2 zeta_j omega_j x'                     (Table 3 dynamics)

with state [x, x'] and input u_cmd. The continuous model is discretised once per actuator with a zero-order
hold at the physics step: the matrix exponential of the augmented matrix ``[[A, B], [0, 0]] dt``, exactly as
``scipy.signal.cont2discrete(..., method="zoh")`` (and through it python-control's ``c2d``) computes it
(tests/sitl/test_actuators.py holds the two to 1e-12; importing python-control cost the plant 1.3-2 s). A
closed form of the 2x2 exponential agrees to 1e-16 but not bit for bit, and that is enough to change the
printed digits of pinv's Table 5 row on ACM 1: the plant keeps the exact same matrices.
The hold is exact for the commands the plant receives: the FCS sends one every 10 ms and the plant holds it
(ZOH) over each control period, which is an integer number of physics steps.

After each physics step, in this order:

1. rate saturation: |x'| <= r (r the rate limit, times the SLOW factor of a failed actuator);
2. the position change of the step is limited to r dt, so the position itself never moves faster than the
   rate limit (without this the linear step can move the position by more than r dt while the velocity is
   clipped only at the end of the step);
3. position saturation: x in [x_min, x_max]; where the clamp acts, x' is zeroed;
4. held actuators (STUCK, or OFF: see ``sitl.failures``) keep their position with x' = 0.

While no limit acts (1-3 change nothing) the step is the exact ZOH discretisation.

:meth:`ActuatorBank.advance` runs K physics steps with the command held (K = 1: one step). It computes the
closed form x_k = A_d^k x_0 + (sum_{j<k} A_d^j) B_d u for all k and all actuators (powers precomputed per K); for an
actuator on which no limit acts during the K steps this is its trajectory (the same as K single steps, to
rounding); the actuators a limit acts on are redone step by step with the saturation logic above. That is
:func:`sitl.step_kernel.advance_actuators`, the one implementation of the model's steps (scalar code compiled by
numba, interpreted without it), which the plant's whole-period kernel runs too.
"""

from __future__ import annotations

from operator import attrgetter

import numpy as np
from scipy.linalg import expm

from sitl import step_kernel

__all__ = ["ActuatorBank", "discretise_second_order"]


def discretise_second_order(omega_n_rad_per_s: float, zeta: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of x'' = omega^2 (u - x) - 2 zeta omega x'.

    Parameters
    ----------
    omega_n_rad_per_s
        Natural frequency, > 0.
    zeta
        Damping ratio, > 0.
    dt_s
        Sample time, > 0.

    Returns
    -------
    (A_d, B_d)
        (2, 2) and (2,) arrays with [x, x']_{k+1} = A_d [x, x']_k + B_d u_k.
    """
    if not (omega_n_rad_per_s > 0.0 and zeta > 0.0 and dt_s > 0.0):
        raise ValueError(f"omega_n, zeta and dt must be > 0 (got {omega_n_rad_per_s}, {zeta}, {dt_s})")
    w = float(omega_n_rad_per_s)
    augmented = np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * zeta * w, w * w], [0.0, 0.0, 0.0]])
    hold = expm(dt_s * augmented)
    return np.array(hold[:2, :2]), np.array(hold[:2, 2])


def _vector(name: str, value: np.ndarray | list[float], size: int) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},) (got {array.shape})")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite (got {array})")
    return array


class ActuatorBank:
    """All 2n actuators of the plant, stepped together at the physics step.

    Parameters
    ----------
    omega_n_rad_per_s, zeta
        (m,) second-order dynamics per actuator.
    u_min, u_max
        (m,) position limits.
    rate_limit
        (m,) symmetric rate limits (> 0).
    dt_s
        Physics step.
    position, velocity
        (m,) initial state; default: position clipped 0 into the limits, velocity 0.
    """

    def __init__(
        self,
        omega_n_rad_per_s: np.ndarray,
        zeta: np.ndarray,
        u_min: np.ndarray,
        u_max: np.ndarray,
        rate_limit: np.ndarray,
        dt_s: float,
        position: np.ndarray | None = None,
        velocity: np.ndarray | None = None,
    ) -> None:
        omega = np.asarray(omega_n_rad_per_s, dtype=float)
        if omega.ndim != 1 or omega.size == 0:
            raise ValueError(f"omega_n_rad_per_s must be a non-empty vector (got shape {omega.shape})")
        m = omega.size
        self._zeta = _vector("zeta", zeta, m)
        self._u_min = _vector("u_min", u_min, m)
        self._u_max = _vector("u_max", u_max, m)
        self._rate_limit = _vector("rate_limit", rate_limit, m)
        if np.any(self._u_min >= self._u_max):
            raise ValueError("u_min must be < u_max for every actuator")
        if np.any(self._rate_limit <= 0.0):
            raise ValueError("rate_limit must be > 0 for every actuator")
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0 (got {dt_s})")
        self._dt_s = float(dt_s)
        a_d = np.empty((m, 2, 2))
        b_d = np.empty((m, 2))
        for j in range(m):
            a_d[j], b_d[j] = discretise_second_order(float(omega[j]), float(self._zeta[j]), self._dt_s)
        # One step's coefficients: x+ = a11 x + a12 v + b1 u, v+ = a21 x + a22 v + b2 u.
        self._coeffs = np.ascontiguousarray(np.stack([a_d[:, 0, 0], a_d[:, 0, 1], b_d[:, 0], a_d[:, 1, 0],
                                                      a_d[:, 1, 1], b_d[:, 1]]))
        self._a_d = a_d
        self._b_d = b_d
        self._a_d.flags.writeable = False
        self._b_d.flags.writeable = False
        self._size = m
        self._power_cache: dict[int, np.ndarray] = {}
        self._bounds = np.ascontiguousarray(np.stack([self._u_min, self._u_max, self._rate_limit]))
        if position is None:
            position = np.clip(np.zeros(m), self._u_min, self._u_max)
        self._position = _vector("position", position, m)
        self._velocity = np.zeros(m) if velocity is None else _vector("velocity", velocity, m)

    # ------------------------------------------------------------------------------------- read access

    size = property(attrgetter("_size"), doc="Number of actuators m.")
    dt_s = property(attrgetter("_dt_s"), doc="Physics step the matrices were discretised at.")
    position = property(lambda bank: bank._position.copy(), doc="(m,) actuator positions (a copy).")
    velocity = property(lambda bank: bank._velocity.copy(), doc="(m,) actuator rates (a copy).")
    discrete_a = property(attrgetter("_a_d"), doc="(m, 2, 2) discrete state matrices (read-only).")
    discrete_b = property(attrgetter("_b_d"), doc="(m, 2) discrete input matrices (read-only).")

    # ------------------------------------------------------------------------------------------ update

    def set_state(self, index: int, position: float, velocity: float) -> None:
        """Overwrite one actuator's state (failure transitions); no limits applied."""
        if not 0 <= index < self._size:
            raise ValueError(f"actuator index must be in 0..{self._size - 1} (got {index})")
        if not (np.isfinite(position) and np.isfinite(velocity)):
            raise ValueError(f"state must be finite (got {position}, {velocity})")
        self._position[index] = position
        self._velocity[index] = velocity

    def _powers(self, count: int) -> np.ndarray:
        """(6, count + 1, m) coefficients of x_k, v_k (k = 0..count) in x_0, v_0 and u, cached per count.

        x_k = A_d^k [x_0, v_0] + (sum_{j<k} A_d^j) B_d u: row 0 is the identity, so x_0 comes back exactly. The six
        rows are those of :attr:`_coeffs` (a11, a12, b1, a21, a22, b2) raised to step k.
        """
        if count not in self._power_cache:
            m = self._size
            phi = np.empty((count + 1, m, 2, 2))
            gamma = np.empty((count + 1, m, 2))
            phi[0] = np.eye(2)
            gamma[0] = 0.0
            for k in range(count):
                gamma[k + 1] = np.einsum("mij,mj->mi", self._a_d, gamma[k]) + self._b_d
                phi[k + 1] = np.einsum("mij,mjk->mik", self._a_d, phi[k])
            self._power_cache[count] = np.ascontiguousarray(np.stack(
                [phi[:, :, 0, 0], phi[:, :, 0, 1], gamma[:, :, 0], phi[:, :, 1, 0], phi[:, :, 1, 1], gamma[:, :, 1]]))
        return self._power_cache[count]

    def period_arrays(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What :func:`sitl.step_kernel.period_kernel` reads for ``count`` steps: bounds (3, m), one-step
        coefficients (6, m), their powers (6, count + 1, m), and the bank's own position and velocity (m,), which
        the kernel overwrites with the state after the period."""
        return self._bounds, self._coeffs, self._powers(count), self._position, self._velocity

    def advance(self, u_cmd: np.ndarray, count: int, rate_scale: np.ndarray | None = None,
                hold: np.ndarray | None = None) -> np.ndarray:
        """Advance ``count`` physics steps with ``u_cmd`` held (module docstring: ZOH, then the limits, per step).

        All actuators are first advanced in closed form; the few on which a limit would act on any of the steps
        are then redone step by step with the limits (:func:`sitl.step_kernel.advance_actuators`, compiled when
        numba is there).

        Parameters
        ----------
        u_cmd
            (m,) command, assumed finite (the plant validates it).
        rate_scale
            (m,) factor on the rate limit (SLOW failure), default 1.
        hold
            (m,) bool, actuators that keep their position with zero rate (STUCK / OFF), default none.
        count
            Number of physics steps, >= 1.

        Returns
        -------
        numpy.ndarray
            (count + 1, m) positions at the step boundaries, row 0 the position before the first step.
        """
        if count < 1:
            raise ValueError(f"count must be >= 1 (got {count})")
        m = self._size
        xs, vs = np.empty((count + 1, m)), np.empty((count + 1, m))
        scale = np.ones(m) if rate_scale is None else np.ascontiguousarray(rate_scale, dtype=float)
        held = np.zeros(m) if hold is None else np.ascontiguousarray(hold, dtype=float)
        step_kernel.actuators()(np.ascontiguousarray(u_cmd, dtype=float), int(count), self._dt_s, self._bounds,
                                self._coeffs, self._powers(count), scale, held, self._position, self._velocity,
                                xs, vs)
        return xs
