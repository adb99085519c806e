"""The messages of one plant step: ACTUATOR_OUTPUT_STATUS, then ODOMETRY, or with sensors HIL_GPS when a fix is
due and HIL_SENSOR last (:func:`step_values` as field values, encoded straight into frames; :func:`step_messages`
as pymavlink objects)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from plumbing.dialect import mavlink2
from plumbing.sensor_values import GPS_ORIGIN_LON_DEG
from sitl.sensors import SensorFrame

# The contract names MAV_ESTIMATOR_TYPE_SIM, which the common dialect does not define (docs/decisions/wire.md WIR-2).
ODOMETRY_ESTIMATOR_TYPE = mavlink2.MAV_ESTIMATOR_TYPE_UNKNOWN
HIL_SENSOR_FIELDS = (mavlink2.HIL_SENSOR_UPDATED_XACC | mavlink2.HIL_SENSOR_UPDATED_ZACC
                     | mavlink2.HIL_SENSOR_UPDATED_YGYRO | mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE
                     | mavlink2.HIL_SENSOR_UPDATED_PRESSURE_ALT)


def step_values(n_thrusters: int, time_usec: int, state: np.ndarray, actuator_position: np.ndarray,
                frame: SensorFrame | None) -> list[tuple[type, tuple[Any, ...]]]:
    """The messages of one step, in sending order, as (pymavlink message class, field values in its constructor
    order, extension fields included: what :meth:`plumbing.wire.Codec.encode_all` takes).

    Without sensors: ACTUATOR_OUTPUT_STATUS, ODOMETRY (architecture §5). With a sensor frame:
    ACTUATOR_OUTPUT_STATUS, HIL_GPS (when a fix is due; time_usec = the time the fix is valid for), HIL_SENSOR
    last (time_usec = the step's; it completes the step).
    """
    positions = np.asarray(actuator_position, dtype=float).tolist() + [0.0] * (32 - 2 * n_thrusters)
    messages: list[tuple[type, tuple[Any, ...]]] = [
        (mavlink2.MAVLink_actuator_output_status_message, (time_usec, 2 * n_thrusters, positions))]
    if frame is not None:
        if frame.gps is not None:
            messages.append((mavlink2.MAVLink_hil_gps_message, _hil_gps(frame)))
        imu, baro = frame.imu, frame.baro
        messages.append((mavlink2.MAVLink_hil_sensor_message, (
            time_usec, imu.f_x_m_per_s2, 0.0, imu.f_z_m_per_s2, 0.0, imu.q_rad_per_s, 0.0, 0.0, 0.0, 0.0,
            baro.pressure_pa * 0.01, 0.0, baro.altitude_m, 15.0, HIL_SENSOR_FIELDS, 0)))
        return messages
    u, w, q, theta, x, z = np.asarray(state, dtype=float).tolist()
    messages.append((mavlink2.MAVLink_odometry_message, (
        time_usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, x, 0.0, z,
        [math.cos(0.5 * theta), 0.0, math.sin(0.5 * theta), 0.0], u, 0.0, w, 0.0, q, 0.0, _NAN21, _NAN21, 0,
        ODOMETRY_ESTIMATOR_TYPE, 0)))
    return messages


_NAN21 = (math.nan,) * 21  # ODOMETRY's unknown covariances


def step_messages(mav: Any, n_thrusters: int, time_usec: int, state: np.ndarray, actuator_position: np.ndarray,
                  frame: SensorFrame | None) -> list[Any]:
    """The messages of :func:`step_values` as pymavlink objects; ``mav`` is anything with pymavlink's ``*_encode``."""
    return [getattr(mav, f"{cls.msgname.lower()}_encode")(*values)
            for cls, values in step_values(n_thrusters, time_usec, state, actuator_position, frame)]


def _hil_gps(frame: SensorFrame) -> tuple[Any, ...]:
    """HIL_GPS field values of a frame's fix: lat/lon about the fixed origin (degE7), alt mm, velocities cm/s."""
    fix = frame.gps
    assert fix is not None
    v_n_cm = round(fix.v_north_m_per_s * 100.0)
    v_d_cm = round(fix.v_down_m_per_s * 100.0)
    cog_cdeg = 0 if v_n_cm >= 0 else 18000
    return (fix.time_usec, 3, round(fix.latitude_deg() * 1e7), round(GPS_ORIGIN_LON_DEG * 1e7),
            round(fix.altitude_m * 1000.0), 100, 100, min(abs(v_n_cm), 65534), v_n_cm, 0, v_d_cm, cog_cdeg, 12, 0, 0)
