"""What standard ground stations are told: SYS_STATUS sensor bits, the MAVFTP NAK, one-shot message requests."""

from __future__ import annotations

import struct

import pytest

from fcs.faults import Fault, actuator_fault
from plumbing.dialect import mavlink2
from fcs.mavlink.services import CAPABILITIES, ftp_nak_payload, requested_message, sensor_bits

AHRS = mavlink2.MAV_SYS_STATUS_AHRS
MOTORS = mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
RATE = mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
GPS = mavlink2.MAV_SYS_STATUS_SENSOR_GPS
FENCE = mavlink2.MAV_SYS_STATUS_GEOFENCE


def test_sensor_bits_say_what_the_fcs_has() -> None:
    present, enabled, health = sensor_bits(has_sensors=False, armed=False, faults=0, plant_reachable=True)
    assert present & AHRS and present & MOTORS and present & RATE
    assert not present & GPS and not present & FENCE
    assert enabled == AHRS  # disarmed: no loop, no motor output running
    assert health == 0xFFFFFFFF  # nothing wrong; absent bits healthy (no "fence breach")
    present, enabled, _ = sensor_bits(has_sensors=True, armed=True, faults=0, plant_reachable=True)
    assert present & GPS and enabled & GPS and enabled & MOTORS and enabled & RATE


def test_faults_clear_the_health_of_what_they_concern() -> None:
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(Fault.STATE_STALE),
                               plant_reachable=True)
    assert not health & AHRS and health & MOTORS
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(actuator_fault(3)),
                               plant_reachable=True)
    assert not health & MOTORS and health & AHRS and health & RATE
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(Fault.CA_ITER_LIMIT),
                               plant_reachable=True)
    assert not health & RATE and health & MOTORS
    _, _, health = sensor_bits(has_sensors=False, armed=True, faults=int(Fault.CA_SATURATED),
                               plant_reachable=True)
    assert health == 0xFFFFFFFF  # saturation is the allocator doing its job, not a fault of a part


@pytest.mark.parametrize("armed", [False, True])
def test_motor_outputs_are_unhealthy_until_a_plant_is_heard(armed: bool) -> None:
    present, enabled, health = sensor_bits(has_sensors=False, armed=armed, faults=0, plant_reachable=False)
    assert present & MOTORS and bool(enabled & MOTORS) == armed
    assert health == 0xFFFFFFFF & ~MOTORS  # nothing else is concerned
    assert sensor_bits(has_sensors=False, armed=armed, faults=0, plant_reachable=True)[2] == 0xFFFFFFFF


def test_ftp_request_is_answered_with_a_nak() -> None:
    request = struct.pack("<HBBBBBBI", 41, 3, 4, 12, 0, 0, 0, 0) + b"@PARAM/param.pck"  # OpenFileRO
    reply = bytes(ftp_nak_payload(request))
    assert len(reply) == 251
    seq, session, opcode, size, req_opcode, burst, _pad, offset = struct.unpack_from("<HBBBBBBI", reply)
    assert (seq, session, opcode, size, req_opcode, burst, offset) == (42, 3, 129, 1, 4, 0, 0)
    assert reply[12] == 7 and set(reply[13:]) == {0}  # UnknownCommand, then padding
    assert struct.unpack_from("<H", bytes(ftp_nak_payload(struct.pack("<H", 65535))))[0] == 0  # seq wraps


def test_message_requests_and_capabilities() -> None:
    version, status = mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mavlink2.MAVLINK_MSG_ID_SYS_STATUS
    assert requested_message(mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0.0) == version
    assert requested_message(mavlink2.MAV_CMD_REQUEST_MESSAGE, 148.0) == version
    assert requested_message(mavlink2.MAV_CMD_REQUEST_MESSAGE, 1.0) == status
    assert requested_message(mavlink2.MAV_CMD_REQUEST_MESSAGE, 30.0) is None  # ATTITUDE: a stream, not answered
    assert requested_message(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) is None
    assert CAPABILITIES & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not CAPABILITIES & mavlink2.MAV_PROTOCOL_CAPABILITY_FTP
