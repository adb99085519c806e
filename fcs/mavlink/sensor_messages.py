"""Decoding of the plant's sensor messages (HIL_SENSOR, HIL_GPS; docs/architecture.md §5) for the estimator.

Pure functions: the link hands each message here and gets the estimator's types back. HIL_GPS positions are
latitude/longitude/altitude about the fixed origin of the wire protocol (:mod:`plumbing.sensor_values`, flat
earth, altitude 0 m at h = 0); velocities are cm/s.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fcs.estimation import SensorStep
from plumbing.dialect import mavlink2
from plumbing.sensor_values import GpsFix, ImuSample, north_m_of_latitude
from fcs.step.state_source import SensorState

__all__ = ["carry_over", "decode_hil_sensor", "decode_hil_gps", "REQUIRED_FIELDS"]

REQUIRED_FIELDS = (mavlink2.HIL_SENSOR_UPDATED_XACC | mavlink2.HIL_SENSOR_UPDATED_ZACC
                   | mavlink2.HIL_SENSOR_UPDATED_YGYRO | mavlink2.HIL_SENSOR_UPDATED_PRESSURE_ALT)


def decode_hil_gps(msg: Any) -> GpsFix:
    """HIL_GPS -> :class:`GpsFix` (north from the latitude about the origin, altitude mm -> m, cm/s -> m/s).

    Raises
    ------
    ValueError
        No 3D fix (fix_type < 3).
    """
    if int(msg.fix_type) < 3:
        raise ValueError(f"HIL_GPS without a 3D fix (fix_type {msg.fix_type})")
    return GpsFix(int(msg.time_usec), north_m_of_latitude(msg.lat * 1e-7), msg.alt * 1e-3, msg.vn * 0.01, msg.vd * 0.01)


def decode_hil_sensor(msg: Any, fixes: tuple[GpsFix, ...], actuator: tuple[int, np.ndarray] | None) -> SensorState:
    """HIL_SENSOR (+ the fixes and the ACTUATOR_OUTPUT_STATUS that came with it) -> :class:`SensorState`.

    Raises
    ------
    ValueError
        A field the estimator needs is not marked updated (fields_updated).
    """
    missing = REQUIRED_FIELDS & ~int(msg.fields_updated)
    if missing:
        raise ValueError(f"HIL_SENSOR without the fields the estimator needs (fields_updated lacks {missing:#x})")
    readings = actuator[1] if actuator is not None and actuator[0] == msg.time_usec else None
    imu = ImuSample(float(msg.xacc), float(msg.zacc), float(msg.ygyro))
    return SensorState(int(msg.time_usec), SensorStep(int(msg.time_usec), imu, float(msg.pressure_alt), fixes),
                       readings)


def carry_over(skipped: object, state: object) -> object:
    """Real time: ``state`` replaces a newer-than-used ``skipped`` one; the GPS fixes that came with the skipped
    sensor step go on with ``state`` (the IMU sample is lost, the estimator integrates over the longer step)."""
    if not (isinstance(skipped, SensorState) and isinstance(state, SensorState) and skipped.sensors.gps):
        return state
    sensors = SensorStep(state.sensors.time_usec, state.sensors.imu, state.sensors.baro_altitude_m,
                         skipped.sensors.gps + state.sensors.gps)
    return SensorState(state.time_usec, sensors, state.actuator_position)
