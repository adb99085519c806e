"""The control step's arithmetic on flat float arrays, as one kernel (one source, compiled or interpreted).

:func:`update_kernel` is one :meth:`fcs.control.FlightController.update`: the mode's inertial velocity demand (the
position PI loops with their Table 2 clips and anti-windup, or the shaped airspeed / flight path), the pitch P loop,
the body references and their rates, the NDI law (eq. 18), then the integrators (held on request) and the ramps one
step on. The rare events (reset, a setpoint, a mode switch, the position hold, a gain change) stay in Python
(:mod:`fcs.control.controller`, :mod:`fcs.control.shaping`): they write the arrays the kernel reads.

The scalar laws below are the only implementation of what they compute: :mod:`fcs.control.outer`,
:mod:`fcs.control.shaping` and :mod:`fcs.control.ndi` call them (their module docstrings give the maths). They live
in this file because numba's disk cache notices a change only in the file of the kernel it compiled
(docs/decisions/solver.md SOL-10 for the kernels' one-source rule, SOL-15 for this kernel). Every operation is the plain scalar formula
in the order written, so the compiled and the interpreted paths compute the same IEEE operations.

Layouts (the indices below): the memory ``mem`` (:data:`MEMORY_SIZE`: time, five ramps as value / target / rate,
the two integral terms, the two transfer terms), the constants ``params`` (:data:`PARAMS_SIZE`: gains, model, the
demand's clips) and the output ``out`` (:data:`OUT_SIZE`: tau_c, y_ref, y_ref_dot, then the
:class:`~fcs.control.ControlOutput` scalars).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from plumbing import compiled
from plumbing.compiled import jitable

__all__ = [
    "MEMORY_SIZE",
    "OUT_SIZE",
    "PARAMS_SIZE",
    "body_velocity_reference",
    "body_velocity_reference_rate",
    "demand_values",
    "flight_path_velocity",
    "flight_path_velocity_rate",
    "free_dynamics_values",
    "inertial_velocity_ned",
    "kernel_path",
    "ndi_values",
    "pitch_rate_value",
    "position_loop_values",
    "ramp_advanced_value",
    "ramp_rate_now",
    "run_update",
    "update_kernel",
    "warm_up",
]

# the memory: time, then each ramp as (value, target, rate), then the integral terms I_x, I_h and the transfer terms
# T_x, T_h of a switch to position mode (velocity units; docs/decisions/guidance.md GDN-6)
TIME = 0
X_RAMP = 1
H_RAMP = 4
THETA_RAMP = 7
AIRSPEED_RAMP = 10
FLIGHT_PATH_RAMP = 13
X_INTEGRAL = 16
H_INTEGRAL = 17
X_TRANSFER = 18
H_TRANSFER = 19
MEMORY_SIZE = 20

# the constants: NDI gains, outer gains, the onboard model, the demand's Table 2 clips
K_U, K_W, K_Q, K_HP, K_HI, K_THP, K_XP, K_XI = range(8)
MASS, GRAVITY, INERTIA = 8, 9, 10
DESCENT_MAX, CLIMB_MAX, AIRSPEED_MIN, AIRSPEED_MAX = 11, 12, 13, 14
PARAMS_SIZE = 15

# the output: tau_c, y_ref, y_ref_dot (3 each), then x_ref, h_ref, vx_ref, vz_ref, theta_ref, q_ref
TAU_C, Y_REF, Y_REF_DOT = 0, 3, 6
X_REF, H_REF, VX_REF, VZ_REF, THETA_REF, Q_REF = 9, 10, 11, 12, 13, 14
OUT_SIZE = 15


# ----------------------------------------------------------------------------------------------------
# the scalar laws (fcs.control.outer, shaping, ndi call these)
# ----------------------------------------------------------------------------------------------------


@jitable
def ramp_rate_now(value, target, rate):  # type: ignore[no-untyped-def]
    """A ramp's current rate (its right derivative): ``+-rate`` while it moves, 0 on its target."""
    if target > value:
        return rate
    if target < value:
        return -rate
    return 0.0


@jitable
def ramp_advanced_value(value, target, rate, dt):  # type: ignore[no-untyped-def]
    """A ramp's value ``dt`` later: moved by at most ``rate dt`` towards ``target``, landing exactly on it."""
    max_step = rate * dt
    remaining = target - value
    if abs(remaining) <= max_step:
        return target
    return value + math.copysign(max_step, remaining)


@jitable
def inertial_velocity_ned(u_m_per_s, w_m_per_s, theta_rad):  # type: ignore[no-untyped-def]
    """Inertial NED velocity (x_dot, z_dot) from the body velocities, eqs (10)-(11)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return u_m_per_s * c + w_m_per_s * s, w_m_per_s * c - u_m_per_s * s


@jitable
def body_velocity_reference(vx_m_per_s, vz_m_per_s, theta_rad):  # type: ignore[no-untyped-def]
    """Body references (u_r, w_r) for an inertial NED velocity demand: the inverse (transpose) of eqs (10)-(11)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return vx_m_per_s * c - vz_m_per_s * s, vx_m_per_s * s + vz_m_per_s * c


@jitable
def body_velocity_reference_rate(vx_m_per_s, vz_m_per_s, vx_rate_m_per_s2, vz_rate_m_per_s2, theta_rad,
                                 q_rad_per_s):  # type: ignore[no-untyped-def]
    """Time derivative ``(u_r_dot, w_r_dot)`` (m/s^2) of :func:`body_velocity_reference` with theta_dot = q
    (eq. 9)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    u_r = vx_m_per_s * c - vz_m_per_s * s
    w_r = vx_m_per_s * s + vz_m_per_s * c
    u_r_dot = vx_rate_m_per_s2 * c - vz_rate_m_per_s2 * s - q_rad_per_s * w_r
    w_r_dot = vx_rate_m_per_s2 * s + vz_rate_m_per_s2 * c + q_rad_per_s * u_r
    return u_r_dot, w_r_dot


@jitable
def flight_path_velocity(airspeed_m_per_s, flight_path_rad):  # type: ignore[no-untyped-def]
    """Velocity-mode inertial NED demand: vx = V cos(lambda), vz = -V sin(lambda) (V signed; V < 0 backwards)."""
    return airspeed_m_per_s * math.cos(flight_path_rad), -airspeed_m_per_s * math.sin(flight_path_rad)


@jitable
def flight_path_velocity_rate(airspeed_m_per_s, flight_path_rad, airspeed_rate_m_per_s2,
                              flight_path_rate_rad_per_s):  # type: ignore[no-untyped-def]
    """Time derivative of :func:`flight_path_velocity` at the shaped rates V_dot and lambda_dot."""
    c, s = math.cos(flight_path_rad), math.sin(flight_path_rad)
    vx_dot = airspeed_rate_m_per_s2 * c - airspeed_m_per_s * s * flight_path_rate_rad_per_s
    vz_dot = -airspeed_rate_m_per_s2 * s - airspeed_m_per_s * c * flight_path_rate_rad_per_s
    return vx_dot, vz_dot


@jitable
def position_loop_values(k_x_p, k_x_i, k_h_p, k_h_i, x_ref, x_ref_rate, h_ref, h_ref_rate, x_integral, h_integral,
                         x_m, z_m):  # type: ignore[no-untyped-def]
    """Altitude PI and x PI with ramp-rate feed-forward (:func:`fcs.control.outer.position_loop`):
    ``(vx, vz, k_xi e_x, k_hi e_h)``."""
    h_m = -z_m
    e_x = x_ref - x_m
    e_h = h_ref - h_m
    vx = x_ref_rate + k_x_p * e_x + x_integral
    h_dot = h_ref_rate + k_h_p * e_h + h_integral
    return vx, -h_dot, k_x_i * e_x, k_h_i * e_h


@jitable
def pitch_rate_value(k_theta_p, theta_ref, theta_ref_rate, theta):  # type: ignore[no-untyped-def]
    """Pitch P loop with the shaped pitch-rate feed-forward: q_r = theta_dot_ff + k_thp (theta_r - theta)."""
    return theta_ref_rate + k_theta_p * (theta_ref - theta)


@jitable
def free_dynamics_values(gravity, u, w, q, theta):  # type: ignore[no-untyped-def]
    """F(x) of eq. (19), the output derivative with tau = 0 (eqs 6-8): ``(-g sin(theta) - q w, g cos(theta) + q u,
    0)``."""
    return -gravity * math.sin(theta) - q * w, gravity * math.cos(theta) + q * u, 0.0


@jitable
def ndi_values(mass, gravity, inertia, k_u, k_w, k_q, u, w, q, theta, r_u, r_w, r_q, rd_u, rd_w,
               rd_q):  # type: ignore[no-untyped-def]
    """Eq. (18), ``tau_c = G^-1 (-F(x) + r_dot + K (r - y))`` with ``F = [-g sin(theta) - q w, g cos(theta) + q u,
    0]`` (eq. 19), ``G^-1 = diag(m, m, I_yy)`` and ``K = diag(k_u, k_w, k_q)``: ``(F_X, F_Z, M)``."""
    f_u, f_w, f_q = free_dynamics_values(gravity, u, w, q, theta)
    return (
        mass * (-f_u + rd_u + k_u * (r_u - u)),
        mass * (-f_w + rd_w + k_w * (r_w - w)),
        inertia * (-f_q + rd_q + k_q * (r_q - q)),
    )


@jitable
def demand_values(position, mem, params, x_m, z_m):  # type: ignore[no-untyped-def]
    """The mode's inertial velocity demand at the position ``x_m``, ``z_m``:
    ``(vx, vz, vx_rate, vz_rate, I_x rate, I_h rate)``.

    Position mode: the PI loops plus the transfer terms of a switch (GDN-6; added only while not 0), the vertical
    speed demand clipped into ``[-descent max, climb max]`` and vx into ``[airspeed min, airspeed max]``, each
    integrator's rate 0 while its demand is clipped (anti-windup); the rates of the demand are 0 (constant ramp
    rates). Velocity mode: the shaped airspeed and flight path, no integration."""
    if position:
        vx, vz, x_i_rate, h_i_rate = position_loop_values(
            params[K_XP], params[K_XI], params[K_HP], params[K_HI],
            mem[X_RAMP], ramp_rate_now(mem[X_RAMP], mem[X_RAMP + 1], mem[X_RAMP + 2]),
            mem[H_RAMP], ramp_rate_now(mem[H_RAMP], mem[H_RAMP + 1], mem[H_RAMP + 2]),
            mem[X_INTEGRAL], mem[H_INTEGRAL], x_m, z_m)
        if mem[X_TRANSFER] != 0.0:
            vx = vx + mem[X_TRANSFER]
        h_dot = -vz
        if mem[H_TRANSFER] != 0.0:
            h_dot = h_dot + mem[H_TRANSFER]
        h_dot_clipped = min(max(h_dot, -params[DESCENT_MAX]), params[CLIMB_MAX])
        vx_clipped = min(max(vx, params[AIRSPEED_MIN]), params[AIRSPEED_MAX])
        if vx_clipped != vx:
            x_i_rate = 0.0
        if h_dot_clipped != h_dot:
            h_i_rate = 0.0
        return vx_clipped, -h_dot_clipped, 0.0, 0.0, x_i_rate, h_i_rate
    airspeed = mem[AIRSPEED_RAMP]
    flight_path = mem[FLIGHT_PATH_RAMP]
    vx, vz = flight_path_velocity(airspeed, flight_path)
    vx_dot, vz_dot = flight_path_velocity_rate(
        airspeed, flight_path,
        ramp_rate_now(airspeed, mem[AIRSPEED_RAMP + 1], mem[AIRSPEED_RAMP + 2]),
        ramp_rate_now(flight_path, mem[FLIGHT_PATH_RAMP + 1], mem[FLIGHT_PATH_RAMP + 2]))
    return vx, vz, vx_dot, vz_dot, 0.0, 0.0


@jitable
def _advance(mem, ramp, dt):  # type: ignore[no-untyped-def]
    """The ramp at ``mem[ramp:ramp + 3]`` ``dt`` on (its value only: target and rate stay)."""
    mem[ramp] = ramp_advanced_value(mem[ramp], mem[ramp + 1], mem[ramp + 2], dt)


# ----------------------------------------------------------------------------------------------------
# the kernel
# ----------------------------------------------------------------------------------------------------


def update_kernel(x, position, hold, dt, mem, params, out):  # type: ignore[no-untyped-def]
    """One control step (:meth:`fcs.control.FlightController.update`) at the state ``x = [u, w, q, theta, x, z]``.

    Returns False, changing nothing, when an entry of ``x`` is not finite. Otherwise writes ``out`` from the
    references as they are now (position mode: x_ref, h_ref are the ramps'; velocity mode: the measured x, h), then
    moves ``mem`` on by ``dt``: in position mode the integral terms by forward Euler (unless ``hold``), the transfer
    terms decayed at their loop's proportional gain (``T <- T exp(-k_p dt)``) and the x and h ramps, in velocity
    mode the airspeed and flight-path ramps; the pitch ramp and the time in both."""
    for i in range(6):
        if not math.isfinite(x[i]):
            return False
    u = x[0]
    w = x[1]
    q = x[2]
    theta = x[3]
    x_m = x[4]
    z_m = x[5]
    vx, vz, vx_rate, vz_rate, x_i_rate, h_i_rate = demand_values(position, mem, params, x_m, z_m)
    theta_ref = mem[THETA_RAMP]
    q_ref = pitch_rate_value(params[K_THP], theta_ref,
                             ramp_rate_now(theta_ref, mem[THETA_RAMP + 1], mem[THETA_RAMP + 2]), theta)
    u_ref, w_ref = body_velocity_reference(vx, vz, theta)
    u_ref_dot, w_ref_dot = body_velocity_reference_rate(vx, vz, vx_rate, vz_rate, theta, q)
    f_x, f_z, moment = ndi_values(params[MASS], params[GRAVITY], params[INERTIA], params[K_U], params[K_W],
                                  params[K_Q], u, w, q, theta, u_ref, w_ref, q_ref, u_ref_dot, w_ref_dot, 0.0)
    out[TAU_C] = f_x
    out[TAU_C + 1] = f_z
    out[TAU_C + 2] = moment
    out[Y_REF] = u_ref
    out[Y_REF + 1] = w_ref
    out[Y_REF + 2] = q_ref
    out[Y_REF_DOT] = u_ref_dot
    out[Y_REF_DOT + 1] = w_ref_dot
    out[Y_REF_DOT + 2] = 0.0
    if position:
        out[X_REF] = mem[X_RAMP]
        out[H_REF] = mem[H_RAMP]
    else:
        out[X_REF] = x_m
        out[H_REF] = -z_m
    out[VX_REF] = vx
    out[VZ_REF] = vz
    out[THETA_REF] = theta_ref
    out[Q_REF] = q_ref
    if position:
        if not hold:
            mem[X_INTEGRAL] += x_i_rate * dt
            mem[H_INTEGRAL] += h_i_rate * dt
        if mem[X_TRANSFER] != 0.0:
            mem[X_TRANSFER] *= math.exp(-params[K_XP] * dt)
        if mem[H_TRANSFER] != 0.0:
            mem[H_TRANSFER] *= math.exp(-params[K_HP] * dt)
        _advance(mem, X_RAMP, dt)
        _advance(mem, H_RAMP, dt)
    else:
        _advance(mem, AIRSPEED_RAMP, dt)
        _advance(mem, FLIGHT_PATH_RAMP, dt)
    _advance(mem, THETA_RAMP, dt)
    mem[TIME] += dt
    return True


# ----------------------------------------------------------------------------------------------------
# compiled or interpreted
# ----------------------------------------------------------------------------------------------------

_compiled_kernel: Any = None  # the numba dispatcher once loaded (the same for every controller)


def _example() -> tuple[Any, ...]:
    """One call with the argument types the controller passes (state and constants read-only)."""
    x = np.zeros(6)
    x.flags.writeable = False
    params = np.ones(PARAMS_SIZE)
    params.flags.writeable = False
    return x, True, False, 0.01, np.zeros(MEMORY_SIZE), params, np.empty(OUT_SIZE)


def load() -> Any:
    """The compiled kernel (loaded from numba's disk cache, or compiled, on the first call; specialised once for
    read-only state and constants, then closed to compilation, a writeable state converting to it), or None on the
    interpreted path (:func:`plumbing.compiled.enabled` false)."""
    global _compiled_kernel
    if _compiled_kernel is None and compiled.enabled():
        kernel = compiled.compile_kernel(update_kernel)
        example = _example()
        kernel(*example)
        kernel.disable_compile()
        kernel(np.zeros(6), *example[1:])  # numba registers the writeable -> read-only conversion now, not in a step
        _compiled_kernel = kernel
    return _compiled_kernel


def kernel_path() -> str:
    """``"compiled"`` or ``"python"``: how :func:`run_update` runs in this process now."""
    return "compiled" if compiled.enabled() else "python"


def run_update(x: np.ndarray, position: bool, hold: bool, dt: float, mem: np.ndarray, params: np.ndarray,
               out: np.ndarray) -> bool:
    """:func:`update_kernel` on float64 arrays (``x`` (6,), ``mem``, ``params``, ``out``): compiled, or the function
    itself on lists of Python floats (what ``VTOL_NO_NUMBA=1`` runs), ``mem`` and ``out`` written back."""
    kernel = load()
    if kernel is not None:
        return bool(kernel(x, position, hold, dt, mem, params, out))
    memory = mem.tolist()
    values = out.tolist()
    if not update_kernel(x.tolist(), position, hold, dt, memory, params.tolist(), values):
        return False
    mem[:] = memory
    out[:] = values
    return True


def warm_up() -> str:
    """Load the kernel (see :func:`load`) so that no control step pays for it; returns ``"compiled"`` or
    ``"python"``."""
    load()
    return kernel_path()
