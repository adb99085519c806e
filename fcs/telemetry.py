"""What the FCS sends, as typed records, and their MAVLink encoding (DESIGN §5, docs/architecture.md §5).

The app (:mod:`fcs.app`) produces records (:class:`StepRecord`, :class:`StatusText`, :class:`CommandAck`,
:class:`PlantCommand`, :class:`fcs.params.ParamValue`) without any I/O; :class:`TelemetryEncoder` turns them
into pymavlink messages; :class:`TelemetryRates` decides, in FCS time, which streams are due (100 Hz by
default, HEARTBEAT 1 Hz, each changeable by MAV_CMD_SET_MESSAGE_INTERVAL).

Every time field is FCS time (lockstep: the simulation time of the state answered); ACTUATOR_OUTPUT_STATUS and
DEBUG_VECT carry the ``time_usec`` of the state they answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from fcs.faults import to_int32
from fcs.mav import mavlink2
from fcs.mav_services import CAPABILITIES, FLIGHT_SW_VERSION, ftp_nak_payload, sensor_bits
from fcs.params import ParamValue

if TYPE_CHECKING:
    from fcs.allocation import AllocationResult
    from fcs.control import ControlOutput
    from fcs.estimation import Estimate

__all__ = [
    "StatusText",
    "CommandAck",
    "PlantCommand",
    "StepRecord",
    "GroundMessage",
    "TelemetryRates",
    "TelemetryEncoder",
    "STREAM_IDS",
    "pack_working_set",
    "normalise_controls",
    "STATUSTEXT_CHUNK",
]

STATUSTEXT_CHUNK = 50  # characters per STATUSTEXT (longer texts are chunked with id / chunk_seq)

MSG_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
MSG_SYS_STATUS = mavlink2.MAVLINK_MSG_ID_SYS_STATUS
MSG_ATTITUDE = mavlink2.MAVLINK_MSG_ID_ATTITUDE
MSG_LOCAL_POSITION_NED = mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_POSITION_TARGET_LOCAL_NED = mavlink2.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
MSG_ATTITUDE_TARGET = mavlink2.MAVLINK_MSG_ID_ATTITUDE_TARGET
MSG_ACTUATOR_OUTPUT_STATUS = mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS
MSG_DEBUG_VECT = mavlink2.MAVLINK_MSG_ID_DEBUG_VECT
MSG_NAMED_VALUE_INT = mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT
MSG_ODOMETRY = mavlink2.MAVLINK_MSG_ID_ODOMETRY
MSG_ESTIMATOR_STATUS = mavlink2.MAVLINK_MSG_ID_ESTIMATOR_STATUS
ESTIMATOR_FLAGS = (mavlink2.ESTIMATOR_ATTITUDE | mavlink2.ESTIMATOR_VELOCITY_HORIZ | mavlink2.ESTIMATOR_VELOCITY_VERT
                   | mavlink2.ESTIMATOR_POS_HORIZ_REL | mavlink2.ESTIMATOR_POS_HORIZ_ABS
                   | mavlink2.ESTIMATOR_POS_VERT_ABS)

STREAM_IDS: tuple[int, ...] = (
    MSG_HEARTBEAT,
    MSG_SYS_STATUS,
    MSG_ATTITUDE,
    MSG_LOCAL_POSITION_NED,
    MSG_POSITION_TARGET_LOCAL_NED,
    MSG_ATTITUDE_TARGET,
    MSG_ACTUATOR_OUTPUT_STATUS,
    MSG_DEBUG_VECT,
    MSG_NAMED_VALUE_INT,
    MSG_ODOMETRY,
    MSG_ESTIMATOR_STATUS,
)
"""Streams whose rate MAV_CMD_SET_MESSAGE_INTERVAL can change (DEBUG_VECT: TAU_C and TAU_A together;
NAMED_VALUE_INT: CA_ITER, CA_WSET, CA_WRATE, CA_WSETC (CA1), CA_CONV, FAULTS (and EKF_REJ) together; ODOMETRY with
its DEBUG_FLOAT_ARRAY EKF_COV). ODOMETRY and ESTIMATOR_STATUS are sent only when the FCS flies on its estimator."""


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT (MAV_SEVERITY, text of any length: chunked on the wire)."""

    severity: int
    text: str


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK to the ground station that sent the command."""

    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True)
class PlantCommand:
    """A COMMAND_LONG forwarded to the plant unchanged (MAV_CMD_INJECT_FAILURE)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]


GroundMessage = Union[StatusText, CommandAck, ParamValue]


@dataclass(frozen=True, eq=False)
class StepRecord:
    """Everything telemetry needs about one control step (arrays read-only or copies).

    ``control`` and ``allocation`` are None when the step held the previous command (guards, disarmed).
    """

    t_s: float
    state_time_usec: int
    state: np.ndarray | None  # (6,) [u, w, q, theta, x, z], None if no valid state yet
    control: ControlOutput | None
    allocation: AllocationResult | None
    command_u: np.ndarray  # (2n,) SI command sent
    armed: bool
    mode: int
    faults: int
    estimate: Estimate | None = None  # the EKF's estimate behind ``state`` (None: the plant's truth)


def _upper_triangle(matrix: np.ndarray) -> list[float]:
    """The 21 upper-triangular entries of a 6 x 6 matrix, row-major (MAVLink covariance layout)."""
    rows, cols = np.triu_indices(6)
    return [float(v) for v in matrix[rows, cols]]


def odometry_covariances(covariance: np.ndarray) -> tuple[list[float], list[float]]:
    """ODOMETRY pose [x, y, z, roll, pitch, yaw] and velocity [vx, vy, vz, p, q, r] covariances (21 each) from
    the estimate's covariance over [x, h, u, w, theta, q] (z = -h; the out-of-plane axes are 0 by construction)."""
    pose = np.zeros((6, 6))
    sign = np.array([1.0, -1.0, 1.0])   # x, z = -h, pitch
    index = [0, 1, 4]                   # x, h, theta in the estimate's order
    for a, (ia, sa) in enumerate(zip(index, sign)):
        for b, (ib, sb) in enumerate(zip(index, sign)):
            pose[(0, 2, 4)[a], (0, 2, 4)[b]] = sa * sb * covariance[ia, ib]
    velocity = np.zeros((6, 6))
    vindex = [2, 3, 5]                  # u, w, q
    for a, ia in enumerate(vindex):
        for b, ib in enumerate(vindex):
            velocity[(0, 2, 4)[a], (0, 2, 4)[b]] = covariance[ia, ib]
    return _upper_triangle(pose), _upper_triangle(velocity)


def pack_working_set(position_bound: np.ndarray, rate_bound: np.ndarray) -> tuple[int, int]:
    """CA_WSET and CA_WRATE (architecture §5): 2 bits per actuator i (01 upper, 10 lower), rate bit i."""
    wset = 0
    wrate = 0
    for i, (p, r) in enumerate(zip(np.asarray(position_bound), np.asarray(rate_bound))):
        bound = int(p) if p != 0 else int(r)
        if bound > 0:
            wset |= 1 << (2 * i)
        elif bound < 0:
            wset |= 2 << (2 * i)
        if p == 0 and r != 0:
            wrate |= 1 << i
    return wset, wrate


def pack_level_iterations(level_iterations: tuple[int, ...]) -> int:
    """CA_ITERL (architecture §5): strict priority's iterations per level, 8 bits each, the first level in bits 0-7
    (each clipped to 255; i_max <= 100)."""
    word = 0
    for level, count in enumerate(level_iterations[:3]):
        word |= min(int(count), 255) << (8 * level)
    return word


def normalise_controls(u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """HIL_ACTUATOR_CONTROLS controls: ``2 (u - umin) / (umax - umin) - 1`` (architecture §5)."""
    return 2.0 * (np.asarray(u, dtype=float) - u_min) / (u_max - u_min) - 1.0


class TelemetryRates:
    """Per-stream send intervals in FCS time, and which streams are due.

    Parameters
    ----------
    default_interval_s
        Analysis streams (everything but HEARTBEAT): 0.01 s = 100 Hz.
    heartbeat_interval_s
        HEARTBEAT: 1 s.
    """

    def __init__(self, default_interval_s: float = 0.01, heartbeat_interval_s: float = 1.0) -> None:
        self._defaults = {i: (heartbeat_interval_s if i == MSG_HEARTBEAT else default_interval_s) for i in STREAM_IDS}
        self._interval_s: dict[int, float | None] = dict(self._defaults)
        self._last_s: dict[int, float] = {}

    def interval_s(self, msg_id: int) -> float | None:
        """Current interval of ``msg_id`` (None = disabled)."""
        return self._interval_s[msg_id]

    def set_interval_us(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default, > 0 sets (µs).

        Raises
        ------
        KeyError
            ``msg_id`` is not a stream of this FCS.
        ValueError
            Non-finite interval or below -1 (nothing changed).
        """
        if msg_id not in self._defaults:
            raise KeyError(f"message {msg_id} is not streamed by the FCS")
        if not math.isfinite(interval_us) or interval_us < -1:
            raise ValueError(f"interval must be -1, 0 or > 0 us (got {interval_us})")
        if interval_us == -1:
            self._interval_s[msg_id] = None
        elif interval_us == 0:
            self._interval_s[msg_id] = self._defaults[msg_id]
        elif interval_us < 0:
            raise ValueError(f"interval must be -1, 0 or > 0 us (got {interval_us})")
        else:
            self._interval_s[msg_id] = interval_us * 1e-6
        self._last_s.pop(msg_id, None)

    def due(self, msg_id: int, t_s: float) -> bool:
        """Whether ``msg_id`` is due at FCS time ``t_s``; marks it sent when it is."""
        interval = self._interval_s[msg_id]
        if interval is None:
            return False
        if msg_id in self._last_s:
            last = self._last_s[msg_id]
            if last <= t_s < last + interval - 1e-6:
                return False
        self._last_s[msg_id] = t_s
        return True


def _time_boot_ms(t_s: float) -> int:
    return max(0, min(int(round(t_s * 1000.0)), 0xFFFFFFFF))


def _name16(text: str) -> bytes:
    return text.encode("ascii")[:16]


def _name10(text: str) -> bytes:
    return text.encode("ascii")[:10]


class TelemetryEncoder:
    """Build the FCS's MAVLink messages (pymavlink MAVLink 2, common dialect).

    Parameters
    ----------
    mav
        A pymavlink ``MAVLink`` instance (only its ``*_encode`` methods are used).
    u_min, u_max
        (2n,) actuator position limits (for HIL_ACTUATOR_CONTROLS normalisation).
    has_sensors
        The FCS reads the plant's sensors (``estimator = "ekf"``): SYS_STATUS reports IMU, baro and GPS present.
    """

    def __init__(self, mav: mavlink2.MAVLink, u_min: np.ndarray, u_max: np.ndarray, *,
                 has_sensors: bool = False) -> None:
        self._mav = mav
        self.has_sensors = has_sensors
        self._u_min = np.asarray(u_min, dtype=float)
        self._u_max = np.asarray(u_max, dtype=float)
        self._m = self._u_min.size
        self._text_id = 0

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION: the capabilities this FCS has (:data:`fcs.mav_services.CAPABILITIES`)."""
        return self._mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                  0, 0, 0)

    def ftp_nak(self, request_payload: Any, target_system: int, target_component: int) -> Any:
        """FILE_TRANSFER_PROTOCOL NAK answering a MAVFTP request (the FCS has no file server)."""
        return self._mav.file_transfer_protocol_encode(0, target_system, target_component,
                                                       ftp_nak_payload(request_payload))

    # ------------------------------------------------------------------ simulation link

    def actuator_controls(self, time_usec: int, command_u: np.ndarray, armed: bool) -> Any:
        """HIL_ACTUATOR_CONTROLS answering the state ``time_usec`` (mode 128 when armed, flags 1 = lockstep)."""
        controls = np.zeros(16)
        controls[: self._m] = np.clip(normalise_controls(command_u, self._u_min, self._u_max), -1.0, 1.0)
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        return self._mav.hil_actuator_controls_encode(int(time_usec), [float(c) for c in controls], mode, 1)

    def plant_command(self, command: PlantCommand, target_system: int, target_component: int) -> Any:
        """COMMAND_LONG forwarded to the plant."""
        return self._mav.command_long_encode(target_system, target_component, command.command, 0, *command.params)

    # ------------------------------------------------------------------ ground link

    def heartbeat(self, mode: int, armed: bool) -> Any:
        """HEARTBEAT: VTOL tiltrotor, generic autopilot, custom_mode = FCS mode."""
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        status = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(
            mavlink2.MAV_TYPE_VTOL_TILTROTOR, mavlink2.MAV_AUTOPILOT_GENERIC, base, int(mode), status
        )

    def status_text(self, status: StatusText) -> list[Any]:
        """STATUSTEXT, chunked by 50 characters (MAVLink 2 id / chunk_seq) when longer."""
        raw = status.text.encode("ascii", errors="replace")
        if len(raw) <= STATUSTEXT_CHUNK:
            return [self._mav.statustext_encode(int(status.severity), raw, 0, 0)]
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [raw[i : i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")  # a final short chunk ends the text
        return [self._mav.statustext_encode(int(status.severity), c, self._text_id, k) for k, c in enumerate(chunks)]

    def command_ack(self, ack: CommandAck) -> Any:
        """COMMAND_ACK."""
        return self._mav.command_ack_encode(ack.command, ack.result, 0, 0, ack.target_system, ack.target_component)

    def param_value(self, value: ParamValue) -> Any:
        """PARAM_VALUE (REAL32)."""
        return self._mav.param_value_encode(
            _name16(value.name), float(value.value), mavlink2.MAV_PARAM_TYPE_REAL32, value.count, value.index
        )

    def ground_message(self, message: GroundMessage) -> list[Any]:
        """Encode any :data:`GroundMessage`."""
        if isinstance(message, StatusText):
            return self.status_text(message)
        if isinstance(message, CommandAck):
            return [self.command_ack(message)]
        if isinstance(message, ParamValue):
            return [self.param_value(message)]
        raise TypeError(f"not a ground message: {message!r}")

    def step(self, record: StepRecord, rates: TelemetryRates, load_permille: int, errors_comm: int,
             drop_rate_comm: int = 0) -> list[Any]:
        """The streams due at ``record.t_s`` for one control step (HEARTBEAT first when due).

        SYS_STATUS carries ``errors_comm`` (malformed datagrams) and ``drop_rate_comm`` (simulation-link frames
        lost, per 10 000).
        """
        t = record.t_s
        ms = _time_boot_ms(t)
        out: list[Any] = []
        mav = self._mav
        if rates.due(MSG_HEARTBEAT, t):
            out.append(self.heartbeat(record.mode, record.armed))
        if rates.due(MSG_SYS_STATUS, t):
            present, enabled, health = sensor_bits(has_sensors=self.has_sensors, armed=record.armed,
                                                   faults=int(record.faults))
            out.append(mav.sys_status_encode(present, enabled, health, max(0, min(int(load_permille), 1000)), 0xFFFF,
                                             -1, -1, max(0, min(int(drop_rate_comm), 10000)),
                                             max(0, min(int(errors_comm), 0xFFFF)), 0, 0, 0, 0))
        x = record.state
        if x is not None:
            u, w, q, theta, xn, zn = (float(v) for v in x)
            if rates.due(MSG_ATTITUDE, t):
                out.append(mav.attitude_encode(ms, 0.0, theta, 0.0, 0.0, q, 0.0))
            if rates.due(MSG_LOCAL_POSITION_NED, t):
                c, s = math.cos(theta), math.sin(theta)
                out.append(mav.local_position_ned_encode(ms, xn, 0.0, zn, c * u + s * w, 0.0, -s * u + c * w))
        ctl = record.control
        if ctl is not None:
            if rates.due(MSG_POSITION_TARGET_LOCAL_NED, t):
                # position and velocity given; acceleration, force, yaw and yaw rate ignored
                mask = 0b110111000000
                out.append(mav.position_target_local_ned_encode(
                    ms, mavlink2.MAV_FRAME_LOCAL_NED, mask, float(ctl.x_ref_m), 0.0, -float(ctl.h_ref_m),
                    float(ctl.vx_ref_m_per_s), 0.0, float(ctl.vz_ref_m_per_s), 0.0, 0.0, 0.0, 0.0, 0.0))
            if rates.due(MSG_ATTITUDE_TARGET, t):
                half = 0.5 * float(ctl.theta_ref_rad)
                mask = (mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                        | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                        | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
                out.append(mav.attitude_target_encode(
                    ms, mask, [math.cos(half), 0.0, math.sin(half), 0.0], 0.0, float(ctl.q_ref_rad_per_s), 0.0, 0.0))
        if rates.due(MSG_ACTUATOR_OUTPUT_STATUS, t):
            values = np.zeros(32)
            values[: self._m] = record.command_u
            out.append(mav.actuator_output_status_encode(int(record.state_time_usec), self._m,
                                                         [float(v) for v in values]))
        alloc = record.allocation
        if alloc is not None and rates.due(MSG_DEBUG_VECT, t):
            tc, ta = alloc.tau_c, alloc.tau_achieved
            out.append(mav.debug_vect_encode(_name10("TAU_C"), int(record.state_time_usec),
                                             float(tc[0]), float(tc[1]), float(tc[2])))
            out.append(mav.debug_vect_encode(_name10("TAU_A"), int(record.state_time_usec),
                                             float(ta[0]), float(ta[1]), float(ta[2])))
        if rates.due(MSG_NAMED_VALUE_INT, t):
            if alloc is not None:
                wset, wrate = pack_working_set(alloc.position_bound, alloc.rate_bound)
                out.append(mav.named_value_int_encode(ms, _name10("CA_ITER"), int(alloc.iterations)))
                out.append(mav.named_value_int_encode(ms, _name10("CA_WSET"), wset))
                out.append(mav.named_value_int_encode(ms, _name10("CA_WRATE"), wrate))
                if alloc.level_iterations:  # strict priority: 8 bits per level, first level lowest
                    out.append(mav.named_value_int_encode(ms, _name10("CA_ITERL"), pack_level_iterations(
                        alloc.level_iterations)))
                if alloc.solver_space == "cartesian":  # CA1's own W over [Tx_1..Tx_n, Tz_1..Tz_n], CA_WSET's layout
                    wsetc, _ = pack_working_set(alloc.solver_working_set, np.zeros_like(alloc.solver_working_set))
                    out.append(mav.named_value_int_encode(ms, _name10("CA_WSETC"), wsetc))
                out.append(mav.named_value_int_encode(ms, _name10("CA_CONV"), 1 if alloc.converged else 0))
            out.append(mav.named_value_int_encode(ms, _name10("FAULTS"), to_int32(record.faults)))
            if record.estimate is not None:
                rejected = min(int(record.estimate.innovations_rejected), 0x7FFFFFFF)
                out.append(mav.named_value_int_encode(ms, _name10("EKF_REJ"), rejected))
        if record.estimate is not None and x is not None:
            out.extend(self._estimate(record, rates, x))
        return out

    def _estimate(self, record: StepRecord, rates: TelemetryRates, x: np.ndarray) -> list[Any]:
        """ODOMETRY (estimate + covariances), DEBUG_FLOAT_ARRAY EKF_COV (the full 6 x 6 over [x, h, u, w, theta,
        q], 21 upper-triangular values, for the NEES), ESTIMATOR_STATUS (flags, test ratios, accuracies)."""
        estimate = record.estimate
        assert estimate is not None
        t, mav, out = record.t_s, self._mav, []
        time_usec = int(record.state_time_usec)
        cov = np.asarray(estimate.covariance, dtype=float)
        if rates.due(MSG_ODOMETRY, t):
            u, w, q, theta, xn, zn = (float(v) for v in x)
            pose, velocity = odometry_covariances(cov)
            out.append(mav.odometry_encode(
                time_usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, xn, 0.0, zn,
                [math.cos(0.5 * theta), 0.0, math.sin(0.5 * theta), 0.0], u, 0.0, w, 0.0, q, 0.0, pose, velocity, 0,
                mavlink2.MAV_ESTIMATOR_TYPE_GPS_INS))
            data = _upper_triangle(cov) + [0.0] * (58 - 21)
            out.append(mav.debug_float_array_encode(time_usec, b"EKF_COV", 0, data))
        if rates.due(MSG_ESTIMATOR_STATUS, t):
            flags = ESTIMATOR_FLAGS | (mavlink2.ESTIMATOR_GPS_GLITCH if estimate.gps_glitch else 0)
            ratio = float(min(estimate.gps_test_ratio, 1e6))
            out.append(mav.estimator_status_encode(
                time_usec, flags, ratio, ratio, float(min(estimate.baro_test_ratio, 1e6)), 0.0, 0.0, 0.0,
                math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0))))
        return out
