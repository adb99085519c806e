"""What standard ground stations are told: SYS_STATUS sensor bits, the MAVFTP NAK, AUTOPILOT_VERSION requests."""

from __future__ import annotations

import struct

from fcs.faults import Fault, actuator_fault
from fcs.mav import mavlink2
from fcs.mav_services import CAPABILITIES, ftp_nak_payload, is_version_request, sensor_bits

AHRS = mavlink2.MAV_SYS_STATUS_AHRS
MOTORS = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
RATE = mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
GPS = mavlink2.MAV_SYS_STATUS_SENSOR_GPS
FENCE = mavlink2.MAV_SYS_STATUS_GEOFENCE


def test_sensor_bits_say_what_the_fcs_has() -> None:
    present, enabled, health = sensor_bits(has_sensors=False, armed=False, faults=0)
    assert present & AHRS and present & MOTORS and present & RATE
    assert not present & GPS and not present & FENCE
    assert enabled == AHRS  # disarmed: no loop, no motor output running
    assert health == 0xFFFFFFFF  # nothing wrong; absent bits healthy (no "fence breach")
    present, enabled, _ = sensor_bits(has_sensors=True, armed=True, faults=0)
    assert present & GPS and enabled & GPS and enabled & MOTORS and enabled & RATE


def test_faults_clear_the_health_of_what_they_concern() -> None:
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(Fault.STATE_STALE))
    assert not health & AHRS and health & MOTORS
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(actuator_fault(3)))
    assert not health & MOTORS and health & AHRS and health & RATE
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(Fault.CA_ITER_LIMIT))
    assert not health & RATE and health & MOTORS
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(Fault.CA_SATURATED))
    assert health == 0xFFFFFFFF  # saturation is the allocator doing its job, not a fault of a part


def test_ftp_request_is_answered_with_a_nak() -> None:
    request = struct.pack("<HBBBBBBI", 41, 3, 4, 12, 0, 0, 0, 0) + b"@PARAM/param.pck"  # OpenFileRO
    reply = bytes(ftp_nak_payload(request))
    assert len(reply) == 251
    seq, session, opcode, size, req_opcode, burst, _pad, offset = struct.unpack_from("<HBBBBBBI", reply)
    assert (seq, session, opcode, size, req_opcode, burst, offset) == (42, 3, 129, 1, 4, 0, 0)
    assert reply[12] == 7 and set(reply[13:]) == {0}  # UnknownCommand, then padding
    assert struct.unpack_from("<H", bytes(ftp_nak_payload(struct.pack("<H", 65535))))[0] == 0  # seq wraps


def test_version_requests_and_capabilities() -> None:
    assert is_version_request(mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0.0)
    assert is_version_request(mavlink2.MAV_CMD_REQUEST_MESSAGE, 148.0)
    assert not is_version_request(mavlink2.MAV_CMD_REQUEST_MESSAGE, 1.0)
    assert CAPABILITIES & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not CAPABILITIES & mavlink2.MAV_PROTOCOL_CAPABILITY_FTP
