"""What the FCS tells standard ground stations (MAVProxy, QGroundControl) about itself, beyond its own streams.

- SYS_STATUS sensor bits (:func:`sensor_bits`): *present* = what this FCS has (its control loops and motor
  outputs, an AHRS = its state source, and with ``estimator = "ekf"`` the IMU, barometer and GPS it reads);
  *enabled* = the sensors and the AHRS always, the control loops and motor outputs while armed; *health* = every
  bit healthy unless a fault says otherwise (a bit the FCS does not have is reported healthy, as ArduPilot and PX4
  do, so a ground station does not read "fence breach" into a fence this vehicle has not got): the AHRS unhealthy
  on STATE_STALE / NONFINITE_GUARDED / ESTIMATE_REJECTED, the motor outputs on any ACTUATOR_i_FAILED and while no
  plant has been heard on the simulation link (the outputs reach nothing yet, and a failure to forward to the plant
  is refused TEMPORARILY_REJECTED: what ``vtol-sim`` waits for before it uploads such failures), the control loops on
  CA_ITER_LIMIT.
- One-shot requests (:func:`requested_message`): AUTOPILOT_VERSION (:data:`CAPABILITIES`), answered to
  MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and to MAV_CMD_REQUEST_MESSAGE(148): MAVLINK2, PARAM_FLOAT,
  SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET; not FTP. SYS_STATUS, answered to MAV_CMD_REQUEST_MESSAGE(1) at
  any time (in lockstep before the first arm the only way to get one: the streams run on FCS time, which starts at
  arm). Each is sent before its COMMAND_ACK, in the same datagram.
- MAVFTP (FILE_TRANSFER_PROTOCOL): every request is answered with a NAK, error UnknownCommand
  (:func:`ftp_nak_payload`), so MAVProxy and QGroundControl fall back to the parameter protocol at once instead of
  waiting for their FTP time-outs.

docs/decisions/wire.md WIR-17.
"""

from __future__ import annotations

import struct

from fcs.faults import Fault
from plumbing.dialect import mavlink2

__all__ = ["CAPABILITIES", "FLIGHT_SW_VERSION", "ftp_nak_payload", "requested_message", "sensor_bits"]

CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
"""AUTOPILOT_VERSION.capabilities (no MAV_PROTOCOL_CAPABILITY_FTP: the FCS only NAKs MAVFTP)."""

FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0, release type 255 = official (pyproject's)

_SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mavlink2.MAV_SYS_STATUS_SENSOR_GPS)
_CONTROL = (mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
_MOTORS = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
_AHRS = mavlink2.MAV_SYS_STATUS_AHRS
_ALL = 0xFFFFFFFF
_ESTIMATE_FAULTS = int(Fault.STATE_STALE | Fault.NONFINITE_GUARDED | Fault.ESTIMATE_REJECTED)
_ACTUATOR_FAULTS = 0xFFFF0000  # ACTUATOR_0_FAILED .. ACTUATOR_15_FAILED

_FTP_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, padding, offset
FTP_OP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7


def sensor_bits(*, has_sensors: bool, armed: bool, faults: int, plant_reachable: bool) -> tuple[int, int, int]:
    """SYS_STATUS ``onboard_control_sensors_present``, ``_enabled`` and ``_health`` (module docstring);
    ``plant_reachable``: a plant has been heard on the simulation link."""
    present = _CONTROL | _MOTORS | _AHRS | (_SENSORS if has_sensors else 0)
    enabled = _AHRS | (_SENSORS if has_sensors else 0) | ((_CONTROL | _MOTORS) if armed else 0)
    health = _ALL
    if faults & _ESTIMATE_FAULTS:
        health &= ~_AHRS
    if faults & _ACTUATOR_FAULTS or not plant_reachable:
        health &= ~_MOTORS
    if faults & int(Fault.CA_ITER_LIMIT):
        health &= ~_CONTROL
    return present, enabled, health & _ALL


def ftp_nak_payload(request: bytes | bytearray | list[int]) -> list[int]:
    """The 251-byte FILE_TRANSFER_PROTOCOL payload that NAKs ``request``'s payload (error UnknownCommand).

    The reply carries the request's sequence number + 1, its session and its opcode as ``req_opcode``.
    """
    data = bytes(bytearray(request))[: _FTP_HEADER.size].ljust(_FTP_HEADER.size, b"\x00")
    seq, session, opcode, _size, _req, _burst, _pad, _offset = _FTP_HEADER.unpack(data)
    header = _FTP_HEADER.pack((seq + 1) % 65536, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
    return list((header + bytes([FTP_ERR_UNKNOWN_COMMAND])).ljust(251, b"\x00"))


_REQUESTABLE = (mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink2.MAVLINK_MSG_ID_SYS_STATUS)


def requested_message(command: int, param1: float) -> int | None:
    """The id of the message a COMMAND_LONG asks for, when it is one the FCS answers at once (module docstring):
    AUTOPILOT_VERSION (REQUEST_AUTOPILOT_CAPABILITIES, or REQUEST_MESSAGE(148)) or SYS_STATUS (REQUEST_MESSAGE(1));
    None otherwise (the commander answers any other REQUEST_MESSAGE UNSUPPORTED)."""
    if command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
    if command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
        for msg_id in _REQUESTABLE:
            if param1 == float(msg_id):
                return msg_id
    return None
