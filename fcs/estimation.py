"""The FCS's state estimator: an extended Kalman filter (filterpy) on the planar kinematics, driven by the IMU.

Filter state (8): s = [x, h, u, w, theta, b_ax, b_az, b_g] (north position, altitude, body velocities, pitch,
accelerometer biases along body x and z, gyro bias). The IMU is the input, not a measurement (the usual
strapdown arrangement); with f the measured specific force and omega the measured pitch rate (HIL_SENSOR):

    q      = omega - b_g                                        pitch rate (estimated, not a filter state)
    u'     = (f_x - b_ax) - g sin theta - q w                   eq (6) with F_X/m = f_x - b_ax
    w'     = (f_z - b_az) + g cos theta + q u                   eq (7)
    theta' = q                                                  eq (9)
    x'     = u cos theta + w sin theta                          eq (10)
    h'     = u sin theta - w cos theta                          eq (11), h = -z
    b'     = 0 (random walks)

propagated from step k-1 to step k by Heun's method (trapezoid) with the IMU samples of both steps, the
covariance by F = I + dt A + dt^2 A^2 / 2 (A = d s'/d s at step k-1, derived by hand in :func:`jacobian`) and
P <- F P F^T + Q (filterpy's ``predict``). The state and F of a propagation come from one compiled kernel
(:func:`propagate`; :mod:`plumbing.compiled`, plain Python without numba): a GPS fix replays ten of them. Updates (filterpy's ``update``):

- barometer every step: z = h - tau h' (a first-order lag of time constant tau, to first order), R = sigma_b^2;
- GPS when a fix arrives: z = [x, h, u cos theta + w sin theta, w cos theta - u sin theta] at the time the fix is
  valid for (its latency is handled by buffer and replay: the posteriors and sensor samples of the last
  ``gps_max_latency_s`` are kept; a fix is fused into the posterior of its own step, and the steps after it are
  predicted and updated again from their stored samples).

Every update is gated: its normalised innovation squared y^T S^-1 y above the sensor's chi-square gate rejects
it (counted; a rejected GPS fix raises the GPS glitch flag until a fix is accepted again). The estimate of the
pitch rate is q = omega - b_g with variance P_bg + sigma_g^2 and covariance -P_bg,s with the other states.

Until the first GPS fix the filter is not initialised (:meth:`StateEstimator.step` returns None); it starts at
the fix's own step from its position and velocity (theta 0 with ``theta_initial_sigma``, biases 0) and replays
to the present. filterpy is imported when the first estimator is built, not with this module (start-up time).
Which filter and why: docs/decisions/fcs-loop.md FCS-22.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fcs.config import EstimationSettings
from plumbing import compiled
from plumbing.compiled import new_floats
from plumbing.control_period import CONTROL_PERIOD_S
from plumbing.sensor_values import GpsFix, ImuSample

__all__ = [
    "SensorStep", "Estimate", "EstimatorCounters", "StateEstimator", "derivative",
    "jacobian", "propagate", "warm_up", "EKF_STATES", "NEES_STATES",
]

EKF_STATES = ("x", "h", "u", "w", "theta", "b_ax", "b_az", "b_g")
#: The states of :attr:`Estimate.covariance` (the NEES of the analysis is taken over them).
NEES_STATES = ("x", "h", "u", "w", "theta", "q")
_X, _H, _U, _W, _TH, _BAX, _BAZ, _BG = range(8)


@dataclass(frozen=True)
class SensorStep:
    """What the plant sent for one step: IMU and baro of the step, the GPS fixes that arrived with it."""

    time_usec: int
    imu: ImuSample
    baro_altitude_m: float
    gps: tuple[GpsFix, ...] = ()


@dataclass(frozen=True, eq=False)
class Estimate:
    """The estimate at one step.

    ``x`` is in the FCS's state order [u, w, q, theta, x, z]; ``covariance`` (6, 6) is over
    :data:`NEES_STATES` = [x, h, u, w, theta, q]; ``bias`` = [b_ax, b_az, b_g]; ``specific_force`` the bias-
    corrected [f_x, f_z] of the step.
    """

    time_usec: int
    x: np.ndarray
    covariance: np.ndarray
    bias: np.ndarray
    specific_force: np.ndarray
    gps_glitch: bool
    gps_test_ratio: float
    baro_test_ratio: float
    innovations_rejected: int


@dataclass
class EstimatorCounters:
    """Innovations accepted / rejected per sensor, fixes that came too late, replays."""

    baro_accepted: int = 0
    baro_rejected: int = 0
    gps_accepted: int = 0
    gps_rejected: int = 0
    gps_too_old: int = 0
    replayed_steps: int = 0

    @property
    def rejected(self) -> int:
        """Every rejected innovation."""
        return self.baro_rejected + self.gps_rejected


def _derivative_into(s, f_x, f_z, omega, g, out):  # type: ignore[no-untyped-def]
    """``out`` = ds/dt of the filter state ``s`` (module docstring), eqs (6), (7), (9)-(11) driven by the IMU."""
    u, w, theta, b_ax, b_az, b_g = s[_U], s[_W], s[_TH], s[_BAX], s[_BAZ], s[_BG]
    q = omega - b_g
    sin_t, cos_t = math.sin(theta), math.cos(theta)
    out[_X] = u * cos_t + w * sin_t
    out[_H] = u * sin_t - w * cos_t
    out[_U] = (f_x - b_ax) - g * sin_t - q * w
    out[_W] = (f_z - b_az) + g * cos_t + q * u
    out[_TH] = q
    out[_BAX] = out[_BAZ] = out[_BG] = 0.0


def _jacobian_into(s, omega, g, a):  # type: ignore[no-untyped-def]
    """``a`` (64, row-major 8 x 8) = d(ds/dt)/ds, derived by hand from :func:`_derivative_into`."""
    u, w, theta = s[_U], s[_W], s[_TH]
    q = omega - s[_BG]
    sin_t, cos_t = math.sin(theta), math.cos(theta)
    for i in range(64):
        a[i] = 0.0
    a[_X * 8 + _U], a[_X * 8 + _W], a[_X * 8 + _TH] = cos_t, sin_t, -u * sin_t + w * cos_t
    a[_H * 8 + _U], a[_H * 8 + _W], a[_H * 8 + _TH] = sin_t, -cos_t, u * cos_t + w * sin_t
    a[_U * 8 + _W], a[_U * 8 + _TH], a[_U * 8 + _BAX], a[_U * 8 + _BG] = -q, -g * cos_t, -1.0, w
    a[_W * 8 + _U], a[_W * 8 + _TH], a[_W * 8 + _BAZ], a[_W * 8 + _BG] = q, -g * sin_t, -1.0, -u
    a[_TH * 8 + _BG] = -1.0


def _propagation_kernel(s, f_xa, f_za, omega_a, f_xb, f_zb, omega_b, dt, g, F, s_next):  # type: ignore[no-untyped-def]
    """One propagation from ``s`` over ``dt`` (IMU ``a`` at its start, ``b`` at its end) into ``F`` (64, row-major)
    and ``s_next`` (8): Heun's ``s + dt/2 (k1 + k2)``, ``k1 = s'(s, a)``, ``k2 = s'(s + dt k1, b)``, and
    ``F = I + dt A + dt^2/2 A^2`` with ``A`` the Jacobian at ``s`` (module docstring)."""
    work = new_floats(64 + 3 * 8)
    a, k1, s1, k2 = work[:64], work[64:72], work[72:80], work[80:]
    _jacobian_into(s, omega_a, g, a)
    _derivative_into(s, f_xa, f_za, omega_a, g, k1)
    for i in range(8):
        s1[i] = s[i] + dt * k1[i]
    _derivative_into(s1, f_xb, f_zb, omega_b, g, k2)
    half_dt, half_dt2 = 0.5 * dt, 0.5 * dt * dt
    for i in range(8):
        s_next[i] = s[i] + half_dt * (k1[i] + k2[i])
        for j in range(8):
            aa = 0.0
            for m in range(8):
                aa += a[i * 8 + m] * a[m * 8 + j]
            F[i * 8 + j] = ((1.0 if i == j else 0.0) + dt * a[i * 8 + j]) + half_dt2 * aa


def _propagation():  # type: ignore[no-untyped-def]
    """The compiled :func:`_propagation_kernel` (loaded once per process), or None on the interpreted path."""
    return compiled.compiled(_propagation_kernel, _derivative_into, _jacobian_into)


def warm_up() -> str:
    """Load (or compile) the propagation and barometer kernels now, so no step pays for it; returns ``"compiled"`` or ``"python"``."""
    kernel = _propagation()
    if kernel is None:
        return "python"
    kernel(np.zeros(8), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 9.81, np.empty(64), np.empty(8))
    _baro_model(np.zeros(8), 0.1, np.eye(8), 1.0)
    return "compiled"


def propagate(s: np.ndarray, a: ImuSample, b: ImuSample, dt: float, g: float) -> tuple[np.ndarray, np.ndarray]:
    """``(F (8, 8), s_next (8, 1))`` of one propagation (:func:`_propagation_kernel`), compiled when numba is there."""
    args = (a.f_x_m_per_s2, a.f_z_m_per_s2, a.q_rad_per_s, b.f_x_m_per_s2, b.f_z_m_per_s2, b.q_rad_per_s, dt, g)
    kernel = _propagation()
    if kernel is not None:
        F, s_next = np.empty(64), np.empty(8)
        kernel(s, *args, F, s_next)
        return F.reshape(8, 8), s_next.reshape(8, 1)
    F_list, s_list = [0.0] * 64, [0.0] * 8
    _propagation_kernel(s.tolist(), *args, F_list, s_list)
    return np.array(F_list).reshape(8, 8), np.array(s_list).reshape(8, 1)


def derivative(s: np.ndarray, f_x: float, f_z: float, omega: float, g: float) -> np.ndarray:
    """ds/dt of the filter state (module docstring), eqs (6), (7), (9)-(11) driven by the IMU."""
    out = [0.0] * 8
    _derivative_into(np.asarray(s, dtype=float).tolist(), f_x, f_z, omega, g, out)
    return np.array(out)


def jacobian(s: np.ndarray, omega: float, g: float) -> np.ndarray:
    """A = d(ds/dt)/ds (8 x 8), derived by hand from :func:`derivative`."""
    a = [0.0] * 64
    _jacobian_into(np.asarray(s, dtype=float).tolist(), omega, g, a)
    return np.array(a).reshape(8, 8)


def _baro_kernel(s, lag_s, P, r, jac):  # type: ignore[no-untyped-def]
    """The barometer's ``z = h - tau h'`` at the state ``s``, its Jacobian into ``jac`` (8) and the innovation
    variance ``jac P jac^T + r`` (``P`` (64) row-major): returns ``(hx, variance)``."""
    h, u, w, theta = s[_H], s[_U], s[_W], s[_TH]
    sin_t, cos_t = math.sin(theta), math.cos(theta)
    h_dot = u * sin_t - w * cos_t
    for i in range(8):
        jac[i] = 0.0
    jac[_H] = 1.0
    jac[_U], jac[_W] = -lag_s * sin_t, lag_s * cos_t
    jac[_TH] = -lag_s * (u * cos_t + w * sin_t)
    variance = 0.0
    for j in range(8):
        column = 0.0
        for i in range(8):
            column += jac[i] * P[i * 8 + j]
        variance += column * jac[j]
    return h - lag_s * h_dot, variance + r


def _baro_model(s: np.ndarray, lag_s: float, P: np.ndarray, r: float) -> tuple[float, np.ndarray, float]:
    """:func:`_baro_kernel` (compiled when numba is there): ``(hx, jacobian (1, 8), innovation variance)``."""
    kernel = compiled.compiled(_baro_kernel)
    if kernel is not None:
        jac = np.empty(8)
        hx, variance = kernel(np.ascontiguousarray(s), lag_s, np.ascontiguousarray(P).reshape(64), r, jac)
        return hx, jac.reshape(1, 8), variance
    jac_list = [0.0] * 8
    hx, variance = _baro_kernel(s.tolist(), lag_s, P.reshape(64).tolist(), r, jac_list)
    return hx, np.array(jac_list).reshape(1, 8), variance


def _gps_model(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z = [x, h, v_north, v_down] and its Jacobian (4 x 8)."""
    x, h, u, w, theta = s[:5].tolist()
    sin_t, cos_t = math.sin(theta), math.cos(theta)
    jac = np.zeros((4, 8))
    jac[0, _X] = 1.0
    jac[1, _H] = 1.0
    jac[2, _U], jac[2, _W], jac[2, _TH] = cos_t, sin_t, -u * sin_t + w * cos_t
    jac[3, _U], jac[3, _W], jac[3, _TH] = -sin_t, cos_t, -w * sin_t - u * cos_t
    return np.array([x, h, u * cos_t + w * sin_t, w * cos_t - u * sin_t]), jac


@dataclass
class _Entry:
    """One buffered step: its samples and (once initialised) its posterior."""

    time_usec: int
    imu: ImuSample
    baro_altitude_m: float
    s: np.ndarray | None = None
    p: np.ndarray | None = None
    gps_fused: list[GpsFix] = field(default_factory=list)


def _filter_class() -> type:
    """filterpy's ExtendedKalmanFilter with the nonlinear propagation (imported here: start-up time)."""
    from filterpy.kalman import ExtendedKalmanFilter

    class PlanarEkf(ExtendedKalmanFilter):  # type: ignore[misc]
        """``predict`` propagates the covariance with ``F`` and ``Q``; the state comes from ``next_x``."""

        next_x: np.ndarray

        def predict_x(self, u: Any = 0) -> None:
            self.x = self.next_x

    return PlanarEkf


class StateEstimator:
    """The EKF of the module docstring.

    Parameters
    ----------
    settings
        The ``[estimation]`` table of configs/fcs.toml (noise model, gates, buffer length).
    gravity_m_per_s2
        g of the onboard model.
    period_s
        The control period the FCS steps by (its config's ``[timing] control_period_s``): one buffered step each,
        so the replay buffer holds ``gps_max_latency_s`` of them.
    """

    def __init__(self, settings: EstimationSettings, gravity_m_per_s2: float,
                 period_s: float = CONTROL_PERIOD_S) -> None:
        self.settings = settings
        self._g = float(gravity_m_per_s2)
        self._kf = _filter_class()(dim_x=8, dim_z=1)
        warm_up()  # the propagation kernel loaded now, not in a step
        self._noise: tuple[float, np.ndarray] | None = None  # (dt, Q) of the last propagation
        velocity_var = settings.gps_velocity_noise_m_per_s ** 2 + 0.01 ** 2 / 12.0  # cm/s on the wire
        self._r_baro = np.array([[settings.baro_noise_m ** 2]])  # measurement covariances (read-only: shared)
        self._r_baro_var = float(self._r_baro[0, 0])
        self._r_gps = np.diag([settings.gps_position_noise_horizontal_m ** 2,
                               settings.gps_position_noise_vertical_m ** 2, velocity_var, velocity_var])
        self._r_baro.setflags(write=False)
        self._r_gps.setflags(write=False)
        self._buffer: deque[_Entry] = deque(maxlen=int(math.ceil(settings.gps_max_latency_s / period_s)) + 2)
        self._initialised = False
        self.counters = EstimatorCounters()
        self._gps_glitch = False
        self._gps_ratio = 0.0
        self._baro_ratio = 0.0

    @property
    def initialised(self) -> bool:
        """Whether the filter has started (first GPS fix fused)."""
        return self._initialised

    # ------------------------------------------------------------------------------------------ steps

    def initialise(self, time_usec: int, imu: ImuSample, baro_altitude_m: float, s0: np.ndarray,
                   p0: np.ndarray) -> None:
        """Start the filter at a known state and covariance (tests; :meth:`step` starts it from GPS)."""
        self._buffer.clear()
        self._buffer.append(_Entry(int(time_usec), imu, float(baro_altitude_m), np.array(s0, dtype=float),
                                   np.array(p0, dtype=float)))
        self._initialised = True

    def step(self, sensors: SensorStep) -> Estimate | None:
        """Take one step's sensors; the estimate of that step, or None while not initialised.

        Raises
        ------
        ValueError
            A non-finite sample, or time not advancing (nothing is changed).
        """
        values = (sensors.imu.f_x_m_per_s2, sensors.imu.f_z_m_per_s2, sensors.imu.q_rad_per_s,
                  sensors.baro_altitude_m)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"non-finite sensor sample at t = {sensors.time_usec} us: {values}")
        if self._buffer and sensors.time_usec <= self._buffer[-1].time_usec:
            raise ValueError(f"sensor time {sensors.time_usec} us does not advance past "
                             f"{self._buffer[-1].time_usec} us")
        entry = _Entry(int(sensors.time_usec), sensors.imu, float(sensors.baro_altitude_m))
        previous = self._buffer[-1] if self._buffer else None
        self._buffer.append(entry)
        if self._initialised and previous is not None and previous.s is not None:
            self._advance(previous, entry)
        for fix in sensors.gps:
            self._take_gps(fix)
        if not self._initialised or entry.s is None:
            return None
        return self._estimate(entry)

    def _advance(self, previous: _Entry, entry: _Entry) -> None:
        """Predict from ``previous`` to ``entry`` and update with its baro (and any GPS fused there)."""
        assert previous.s is not None and previous.p is not None
        kf = self._kf
        dt = (entry.time_usec - previous.time_usec) * 1e-6
        s0 = previous.s
        kf.x = s0.reshape(8, 1)
        kf.P = previous.p
        kf.F, kf.next_x = propagate(s0, previous.imu, entry.imu, dt, self._g)
        kf.Q = self._process_noise(dt)
        kf.predict()
        self._update_baro(entry)
        for fix in entry.gps_fused:
            self._update_gps(fix)
        entry.s = kf.x.reshape(8).copy()
        entry.p = kf.P.copy()

    def _process_noise(self, dt: float) -> np.ndarray:
        """Q of a propagation over ``dt`` (the last one is kept: every step but a skipped one has the same dt)."""
        if self._noise is not None and self._noise[0] == dt:
            return self._noise[1]
        st = self.settings
        accel = st.accel_noise_m_per_s2 ** 2 + st.accel_model_error_m_per_s2 ** 2
        q = np.zeros(8)
        q[_U] = q[_W] = accel * dt * dt
        q[_TH] = (st.gyro_noise_rad_per_s * dt) ** 2
        q[_BAX] = q[_BAZ] = st.accel_bias_random_walk_m_per_s2_per_sqrt_s ** 2 * dt
        q[_BG] = st.gyro_bias_random_walk_rad_per_s_per_sqrt_s ** 2 * dt
        noise = np.diag(q)
        noise.flags.writeable = False
        self._noise = (dt, noise)
        return noise

    def _gated_update(self, z: np.ndarray, hx: np.ndarray, jac: np.ndarray, r: np.ndarray,
                      gate_chi2: float) -> tuple[bool, float]:
        """filterpy's update unless the normalised innovation squared exceeds the gate; (accepted, test ratio)."""
        innovation = z - hx
        s = jac @ self._kf.P @ jac.T + r
        return self._fuse_within_gate(float(innovation @ np.linalg.solve(s, innovation)) / gate_chi2, z, hx, jac, r)

    def _fuse_within_gate(self, ratio: float, z: np.ndarray, hx: np.ndarray, jac: np.ndarray,
                          r: np.ndarray) -> tuple[bool, float]:
        """filterpy's update with ``z``, ``hx`` and ``jac`` when ``ratio`` (NIS / gate) is at most 1; (accepted, ratio)."""
        if ratio > 1.0:
            return False, ratio
        kf = self._kf
        kf.dim_z = z.size
        kf.update(z.reshape(-1, 1), lambda _x: jac, lambda _x: hx.reshape(-1, 1), R=r)
        return True, ratio

    def _update_baro(self, entry: _Entry) -> None:
        """The barometer's gated update (one measurement: its NIS ``y^2 / S`` without a linear solve)."""
        st = self.settings
        hx, jac, variance = _baro_model(self._kf.x.reshape(8), st.baro_lag_s, self._kf.P, self._r_baro_var)
        y = entry.baro_altitude_m - hx
        ok, self._baro_ratio = self._fuse_within_gate(y * (y / variance) / st.baro_gate_chi2,
                                                      np.array([entry.baro_altitude_m]), np.array([hx]), jac,
                                                      self._r_baro)
        if ok:
            self.counters.baro_accepted += 1
        else:
            self.counters.baro_rejected += 1

    def _update_gps(self, fix: GpsFix) -> bool:
        st = self.settings
        hx, jac = _gps_model(self._kf.x.reshape(8))
        z = np.array([fix.north_m, fix.altitude_m, fix.v_north_m_per_s, fix.v_down_m_per_s])
        ok, self._gps_ratio = self._gated_update(z, hx, jac, self._r_gps, st.gps_gate_chi2)
        return ok

    def _take_gps(self, fix: GpsFix) -> None:
        """Fuse a fix at the step it is valid for and replay the steps after it."""
        values = (fix.north_m, fix.altitude_m, fix.v_north_m_per_s, fix.v_down_m_per_s)
        if not all(math.isfinite(v) for v in values):
            self.counters.gps_rejected += 1
            return
        index = next((i for i, e in enumerate(self._buffer) if e.time_usec == fix.time_usec), None)
        if index is None:
            self.counters.gps_too_old += 1
            return
        entry = self._buffer[index]
        if not self._initialised:
            self._start(index, fix)
            index = 0  # the steps before the fix's own were dropped
        else:
            assert entry.s is not None and entry.p is not None
            self._kf.x = entry.s.reshape(8, 1)
            self._kf.P = entry.p
            if self._update_gps(fix):
                self.counters.gps_accepted += 1
                self._gps_glitch = False
                entry.gps_fused.append(fix)
                entry.s = self._kf.x.reshape(8).copy()
                entry.p = self._kf.P.copy()
            else:
                self.counters.gps_rejected += 1
                self._gps_glitch = True
                return
        for i in range(index + 1, len(self._buffer)):
            self._advance(self._buffer[i - 1], self._buffer[i])
            self.counters.replayed_steps += 1

    def _start(self, index: int, fix: GpsFix) -> None:
        """Initialise at the fix's step from the fix (theta 0, biases 0) and the step's baro."""
        st = self.settings
        entry = self._buffer[index]
        for stale in list(self._buffer)[:index]:
            self._buffer.remove(stale)
        s0 = np.array([fix.north_m, fix.altitude_m, fix.v_north_m_per_s, fix.v_down_m_per_s, 0.0, 0.0, 0.0, 0.0])
        sigma = np.array([st.gps_position_noise_horizontal_m, st.gps_position_noise_vertical_m,
                          st.gps_velocity_noise_m_per_s, st.gps_velocity_noise_m_per_s, st.theta_initial_sigma_rad,
                          st.accel_bias_sigma_m_per_s2, st.accel_bias_sigma_m_per_s2, st.gyro_bias_sigma_rad_per_s])
        # u, w from the NED velocity at theta = 0; the pitch uncertainty maps velocity across: u ~ v_n, w ~ v_d
        p0 = np.diag(sigma ** 2)
        speed2 = fix.v_north_m_per_s ** 2 + fix.v_down_m_per_s ** 2
        p0[_U, _U] += speed2 * st.theta_initial_sigma_rad ** 2
        p0[_W, _W] += speed2 * st.theta_initial_sigma_rad ** 2
        self._kf.x = s0.reshape(8, 1)
        self._kf.P = p0
        self._update_baro(entry)
        entry.s = self._kf.x.reshape(8).copy()
        entry.p = self._kf.P.copy()
        entry.gps_fused.append(fix)
        self._initialised = True
        self.counters.gps_accepted += 1

    def _estimate(self, entry: _Entry) -> Estimate:
        assert entry.s is not None and entry.p is not None
        s, p = entry.s, entry.p
        st = self.settings
        values = s.tolist()  # the same floats as s[i], without a numpy scalar each
        q = entry.imu.q_rad_per_s - values[_BG]
        cov = np.empty((6, 6))
        cov[:5, :5] = p[:5, :5]  # x, h, u, w, theta: the filter's first five states, in this order
        cov[5, :5] = cov[:5, 5] = -p[_BG, :5]
        cov[5, 5] = p[_BG, _BG] + st.gyro_noise_rad_per_s ** 2
        x = np.array([values[_U], values[_W], q, values[_TH], values[_X], -values[_H]])
        force = np.array([entry.imu.f_x_m_per_s2 - values[_BAX], entry.imu.f_z_m_per_s2 - values[_BAZ]])
        for array in (x, cov, force):
            array.setflags(write=False)
        bias = s[_BAX:_BG + 1].copy()
        bias.setflags(write=False)
        return Estimate(entry.time_usec, x, cov, bias, force, self._gps_glitch, self._gps_ratio, self._baro_ratio,
                        self.counters.rejected)
