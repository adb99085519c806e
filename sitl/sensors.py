"""The plant's sensor models: accelerometer and gyro every step, barometer, GPS with latency (docs/architecture.md §5).

Configured by a plant-only file (``configs/plant/sensors_default.toml``; the FCS never reads it), read by
:mod:`plumbing.plant_files`, which also gives its format. The IMU sits at the centre of gravity.

Specific force (what an accelerometer measures), body FRD, from the rigid body's own accelerations:

    a_body = (u' + q w, w' - q u)          inertial acceleration of the CG resolved in body axes, eqs (6)-(7)
    g_body = (-g sin theta, g cos theta)   gravity resolved in body axes
    f      = a_body - g_body               (= (F_X, F_Z) / m; at hover f_z = -g)

Barometer: the true altitude through a first-order lag (time constant ``lag_s``, discretised exactly for an
altitude linear in time between samples, so a steady climb lags by exactly ``lag_s``), plus
white noise: ``pressure_alt``; ``abs_pressure`` is the ISA pressure at that altitude (hPa), eq. in :func:`isa_pressure_pa`.

GPS: a fix is measured at every step k with k a multiple of 100 Hz / rate_hz (true position and NED velocity plus
white noise) and sent ``latency_steps`` steps later with the time it is valid for. Positions are sent as
latitude/longitude/altitude about the fixed origin of :mod:`plumbing.sensor_values`,
altitude 0 m, flat-earth (x north, the origin the FCS uses too: docs/architecture.md §5).
A GPS failure (MAV_CMD_INJECT_FAILURE, FAILURE_UNIT_SENSOR_GPS): WRONG adds ``offset_m`` north to every fix sent
from then on, OFF stops the fixes, OK clears.

The noise comes from one ``numpy.random.Generator`` seeded from the file (or ``--seed``), drawn in a fixed order
each step, so a run is reproducible.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from plumbing.control_period import CONTROL_PERIOD_S, CONTROL_PERIOD_US
from plumbing.plant_files import SensorConfig
from plumbing.sensor_values import GpsFix, ImuSample

__all__ = ["BaroSample", "SensorFrame", "SensorSuite", "specific_force", "isa_pressure_pa", "STEP_S"]

STEP_S = CONTROL_PERIOD_S  # a sensor sample every control period
#: ISA sea-level pressure, temperature, lapse rate and the barometric exponent g M / (R L).
ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.25588


def isa_pressure_pa(altitude_m: float) -> float:
    """ISA troposphere pressure, p = p0 (1 - L h / T0)^(g M / (R L))."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_PER_M * altitude_m / ISA_T0_K) ** ISA_EXPONENT


def specific_force(state: np.ndarray, derivative: np.ndarray, gravity_m_per_s2: float) -> tuple[float, float]:
    """Specific force along body x and z from the rigid body's state and its derivative (module docstring).

    Parameters
    ----------
    state
        (6,) [u, w, q, theta, x, z].
    derivative
        (6,) eqs (6)-(11) at that state.
    gravity_m_per_s2
        g.

    Returns
    -------
    (f_x, f_z)
        m/s^2, body FRD, gravity removed.
    """
    u, w, q, theta = (float(v) for v in state[:4])
    a_x = float(derivative[0]) + q * w
    a_z = float(derivative[1]) - q * u
    return a_x + gravity_m_per_s2 * math.sin(theta), a_z - gravity_m_per_s2 * math.cos(theta)


# ------------------------------------------------------------------------------------------------ samples


@dataclass(frozen=True)
class BaroSample:
    """Barometric altitude (m, lagged and noisy) and the ISA pressure at it (Pa)."""

    altitude_m: float
    pressure_pa: float


@dataclass(frozen=True)
class SensorFrame:
    """What the plant sends for one step: the IMU and baro of this step, a GPS fix when one is due."""

    time_usec: int
    imu: ImuSample
    baro: BaroSample
    gps: GpsFix | None


class SensorSuite:
    """The sensors of one run (state: the biases, the baro lag, the GPS latency buffer, the GPS fault).

    Parameters
    ----------
    config
        The sensor file, parsed.
    gravity_m_per_s2
        The plant's g (for the specific force).
    """

    def __init__(self, config: SensorConfig, gravity_m_per_s2: float) -> None:
        self.config = config
        self._g = float(gravity_m_per_s2)
        self._rng = np.random.default_rng(config.seed)
        a, gy = config.accelerometer, config.gyro
        self.accel_bias_m_per_s2 = self._rng.uniform(-1.0, 1.0, 2) * a.initial_bias_max_m_per_s2
        self.gyro_bias_rad_per_s = float(self._rng.uniform(-1.0, 1.0)) * gy.initial_bias_max_rad_per_s
        self._baro_lag_m: float | None = None
        self._baro_input_m = 0.0
        self._gps_buffer: deque[GpsFix] = deque()
        self.gps_offset_north_m = 0.0
        self.gps_off = False

    def inject_gps(self, kind: int, offset_m: float) -> None:
        """GPS failure: 0 OK clears, 1 OFF stops the fixes, 4 WRONG adds ``offset_m`` north to every fix sent."""
        if kind == 0:
            self.gps_offset_north_m, self.gps_off = 0.0, False
        elif kind == 1:
            self.gps_off = True
        elif kind == 4:
            self.gps_offset_north_m = float(offset_m)
        else:
            raise ValueError(f"unsupported GPS failure type {kind}")

    def sample(self, step: int, state: np.ndarray, derivative: np.ndarray) -> SensorFrame:
        """The sensor frame of step ``step`` (time step * 10 ms), from the true state and its derivative.

        Call once per step, in order: the biases walk, the baro lag and the GPS buffer advance.
        """
        cfg, rng = self.config, self._rng
        time_usec = step * CONTROL_PERIOD_US
        # draws in a fixed order every step: accel (2), accel walk (2), gyro, gyro walk, baro: one call of 7 (the
        # generator gives the same numbers as five calls of 2, 2, 1, 1, 1), then on Python floats
        accel, gyro = cfg.accelerometer, cfg.gyro
        a_x, a_z, walk_x, walk_z, gyro_draw, gyro_walk_draw, baro_draw = rng.standard_normal(7).tolist()
        gyro_noise = gyro_draw * gyro.noise_rad_per_s
        gyro_walk = gyro_walk_draw * gyro.bias_random_walk_rad_per_s_per_sqrt_s
        baro_noise = baro_draw * cfg.barometer.noise_m

        f_x, f_z = specific_force(state, derivative, self._g)
        bias_x, bias_z = self.accel_bias_m_per_s2.tolist()
        imu = ImuSample(f_x + (bias_x + a_x * accel.noise_m_per_s2), f_z + (bias_z + a_z * accel.noise_m_per_s2),
                        float(state[2]) + self.gyro_bias_rad_per_s + gyro_noise)
        sqrt_dt = math.sqrt(STEP_S)
        walk = accel.bias_random_walk_m_per_s2_per_sqrt_s
        self.accel_bias_m_per_s2 = np.array([bias_x + (walk_x * walk) * sqrt_dt, bias_z + (walk_z * walk) * sqrt_dt])
        self.gyro_bias_rad_per_s += gyro_walk * sqrt_dt

        altitude = -float(state[5])
        if self._baro_lag_m is None or cfg.barometer.lag_s == 0.0:
            self._baro_lag_m = altitude
        else:
            # y' = (h - y) / tau, exact for h linear in time between samples (a climb at constant rate lags by tau)
            tau = cfg.barometer.lag_s
            decay = math.exp(-STEP_S / tau)
            previous = self._baro_input_m
            self._baro_lag_m = (decay * self._baro_lag_m + (1.0 - decay) * previous
                                + (altitude - previous) * (1.0 - tau * (1.0 - decay) / STEP_S))
        self._baro_input_m = altitude
        baro_alt = self._baro_lag_m + baro_noise
        baro = BaroSample(baro_alt, isa_pressure_pa(baro_alt))

        gps = cfg.gps
        if step % gps.period_steps == 0:
            u, w, _, theta, x, z = (float(v) for v in state)
            noise = rng.standard_normal(4) * np.array([gps.position_noise_horizontal_m, gps.position_noise_vertical_m,
                                                       gps.velocity_noise_m_per_s, gps.velocity_noise_m_per_s])
            v_n = u * math.cos(theta) + w * math.sin(theta)  # eq (10)
            v_d = w * math.cos(theta) - u * math.sin(theta)  # eq (11)
            self._gps_buffer.append(GpsFix(time_usec, x + float(noise[0]), -z + float(noise[1]),
                                           v_n + float(noise[2]), v_d + float(noise[3])))
        fix = None
        if self._gps_buffer and self._gps_buffer[0].time_usec <= time_usec - gps.latency_steps * CONTROL_PERIOD_US:
            fix = self._gps_buffer.popleft()
            if self.gps_off:
                fix = None
            elif self.gps_offset_north_m:
                fix = GpsFix(fix.time_usec, fix.north_m + self.gps_offset_north_m, fix.altitude_m,
                             fix.v_north_m_per_s, fix.v_down_m_per_s)
        return SensorFrame(time_usec, imu, baro, fix)
