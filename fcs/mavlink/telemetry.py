"""What the FCS sends, as typed records, and their MAVLink encoding (docs/architecture.md §5, docs/architecture.md §5).

The app (:mod:`fcs.app`) produces records (:class:`StepRecord`, :class:`StatusText`, :class:`CommandAck`,
:class:`PlantCommand`, :class:`plumbing.dialect.ParamValue`) without any I/O; :class:`TelemetryEncoder` turns them
into ``(cls, values)`` messages (:data:`Outgoing`) that the link's codec frames without building pymavlink message
objects; :class:`TelemetryRates` decides, in FCS time, which streams are due (100 Hz by default, HEARTBEAT 1 Hz,
each changeable by MAV_CMD_SET_MESSAGE_INTERVAL).

Every time field is FCS time (lockstep: the simulation time of the state answered); ACTUATOR_OUTPUT_STATUS and
DEBUG_VECT carry the ``time_usec`` of the state they answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Union

import numpy as np

from fcs.faults import to_int32
from fcs.mavlink.heartbeat import heartbeat_values
from plumbing.control_period import CONTROL_PERIOD_S
from plumbing.dialect import ParamValue, mavlink2
from fcs.mavlink.services import CAPABILITIES, FLIGHT_SW_VERSION, ftp_nak_payload, sensor_bits
from fcs.records import record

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
    "Outgoing",
    "STREAM_IDS",
    "pack_working_set",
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
"""Streams whose rate MAV_CMD_SET_MESSAGE_INTERVAL can change (DEBUG_VECT: TAU_C, TAU_A, TAU_U (unallocated,
tau_c - tau_achieved), TAU_L (achieved through the linearisation) and the NAMED_VALUE_FLOAT CA_SCALE (the largest
attainable scaling of the demand increment, inf for none) together;
NAMED_VALUE_INT: CA_ITER, CA_WSET, CA_WRATE, CA_WSETC (CA1), CA_CONV, CA_ATTN (1: the demand increment was
attainable), FAULTS (and EKF_REJ) together; ODOMETRY with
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


@record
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


_TRIANGLE = [(row, col) for row in range(6) for col in range(row, 6)]  # row-major upper triangle of a 6 x 6
_POSE_AXES = ((0, 0, 1.0), (2, 1, -1.0), (4, 4, 1.0))  # ODOMETRY axis, estimate index, sign: x, z = -h, pitch
_VELOCITY_AXES = ((0, 2), (2, 3), (4, 5))  # ODOMETRY axis, estimate index: vx = u, vz = w, q


def _as_list(values: Any) -> list[Any]:
    """``values`` as a list of Python numbers: an array's ``tolist`` (one call, no numpy conversion first)."""
    return values.tolist() if type(values) is np.ndarray else np.asarray(values).tolist()


def _float_list(values: Any) -> list[float]:
    """``values`` as a list of Python floats (``np.asarray(values, dtype=float).tolist()`` without the conversion
    when they already are a float64 array)."""
    if type(values) is np.ndarray and values.dtype == np.float64:
        return values.tolist()
    return np.asarray(values, dtype=float).tolist()


def _upper_triangle(matrix: list[list[float]]) -> list[float]:
    """The 21 upper-triangular entries of a 6 x 6 matrix (nested lists of floats), row-major (MAVLink covariance
    layout)."""
    return [matrix[row][col] for row, col in _TRIANGLE]


def odometry_covariances(cov: list[list[float]]) -> tuple[list[float], list[float]]:
    """ODOMETRY pose [x, y, z, roll, pitch, yaw] and velocity [vx, vy, vz, p, q, r] covariances (21 each) from
    the estimate's covariance over [x, h, u, w, theta, q] (nested lists; z = -h; the out-of-plane axes are 0 by
    construction)."""
    pose = [[0.0] * 6 for _ in range(6)]
    for axis_a, ia, sa in _POSE_AXES:
        for axis_b, ib, sb in _POSE_AXES:
            pose[axis_a][axis_b] = sa * sb * cov[ia][ib]
    velocity = [[0.0] * 6 for _ in range(6)]
    for axis_a, ia in _VELOCITY_AXES:
        for axis_b, ib in _VELOCITY_AXES:
            velocity[axis_a][axis_b] = cov[ia][ib]
    return _upper_triangle(pose), _upper_triangle(velocity)


def _position_set(bounds: list[int]) -> int:
    """2 bits per actuator i of a working set: 01 at its upper bound, 10 at its lower bound."""
    word = 0
    for i, bound in enumerate(bounds):
        if bound > 0:
            word |= 1 << (2 * i)
        elif bound < 0:
            word |= 2 << (2 * i)
    return word


def pack_working_set(position_bound: np.ndarray, rate_bound: np.ndarray) -> tuple[int, int]:
    """CA_WSET and CA_WRATE (architecture §5): 2 bits per actuator i (01 upper, 10 lower; its position bound, else
    its rate bound), rate bit i (at a rate bound only)."""
    positions, rates = _as_list(position_bound), _as_list(rate_bound)
    wset = _position_set([int(p) if p != 0 else int(r) for p, r in zip(positions, rates)])
    wrate = 0
    for i, (p, r) in enumerate(zip(positions, rates)):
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


class TelemetryRates:
    """Per-stream send intervals in FCS time, and which streams are due.

    Parameters
    ----------
    default_interval_s
        Analysis streams (everything but HEARTBEAT): 0.01 s = 100 Hz.
    heartbeat_interval_s
        HEARTBEAT: 1 s.
    """

    def __init__(self, default_interval_s: float = CONTROL_PERIOD_S, heartbeat_interval_s: float = 1.0) -> None:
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

    def due_or_changed(self, msg_id: int, t_s: float, changed: bool) -> bool:
        """:meth:`due`, or at once (and its period restarted) when what the stream reports has ``changed``, unless
        the stream is disabled: HEARTBEAT says an arm or a mode switch in the step it happens, not up to 1 s later."""
        if changed and self._interval_s[msg_id] is not None:
            self._last_s[msg_id] = t_s
            return True
        return self.due(msg_id, t_s)


def _time_boot_ms(t_s: float) -> int:
    return max(0, min(int(round(t_s * 1000.0)), 0xFFFFFFFF))


def _name16(text: str) -> bytes:
    return text.encode("ascii")[:16]


def _name10(text: str) -> bytes:
    return text.encode("ascii")[:10]


Outgoing = tuple[type, tuple[Any, ...]]
"""One message to send: its pymavlink class and its field values in the class's constructor order (``fieldnames``;
arrays as sequences, char arrays as bytes), every field given. The link's codec (:meth:`plumbing.wire.Codec.encode_values`)
frames it; no pymavlink message object is built on the way (``cls(*values)`` is the same message)."""

_HEARTBEAT = mavlink2.MAVLink_heartbeat_message
_SYS_STATUS = mavlink2.MAVLink_sys_status_message
_ATTITUDE = mavlink2.MAVLink_attitude_message
_LOCAL_POSITION_NED = mavlink2.MAVLink_local_position_ned_message
_POSITION_TARGET_LOCAL_NED = mavlink2.MAVLink_position_target_local_ned_message
_ATTITUDE_TARGET = mavlink2.MAVLink_attitude_target_message
_ACTUATOR_OUTPUT_STATUS = mavlink2.MAVLink_actuator_output_status_message
_DEBUG_VECT = mavlink2.MAVLink_debug_vect_message
_NAMED_VALUE_INT = mavlink2.MAVLink_named_value_int_message
_NAMED_VALUE_FLOAT = mavlink2.MAVLink_named_value_float_message
_ODOMETRY = mavlink2.MAVLink_odometry_message
_DEBUG_FLOAT_ARRAY = mavlink2.MAVLink_debug_float_array_message
_ESTIMATOR_STATUS = mavlink2.MAVLink_estimator_status_message
_STATUSTEXT = mavlink2.MAVLink_statustext_message
_COMMAND_ACK = mavlink2.MAVLink_command_ack_message
_PARAM_VALUE = mavlink2.MAVLink_param_value_message
_HIL_ACTUATOR_CONTROLS = mavlink2.MAVLink_hil_actuator_controls_message
_COMMAND_LONG = mavlink2.MAVLink_command_long_message
_AUTOPILOT_VERSION = mavlink2.MAVLink_autopilot_version_message
_FILE_TRANSFER_PROTOCOL = mavlink2.MAVLink_file_transfer_protocol_message
_POSITION_TARGET_MASK = 0b110111000000  # position and velocity given; acceleration, force, yaw and yaw rate ignored
_ATTITUDE_TARGET_MASK = (mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                         | mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                         | mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
_TAU_C, _TAU_A, _TAU_U, _TAU_L = _name10("TAU_C"), _name10("TAU_A"), _name10("TAU_U"), _name10("TAU_L")
_CA_SCALE, _CA_ATTN = _name10("CA_SCALE"), _name10("CA_ATTN")
_CA_ITER, _CA_WSET, _CA_WRATE, _CA_ITERL = _name10("CA_ITER"), _name10("CA_WSET"), _name10("CA_WRATE"), _name10("CA_ITERL")
_CA_WSETC, _CA_CONV, _FAULTS, _EKF_REJ = _name10("CA_WSETC"), _name10("CA_CONV"), _name10("FAULTS"), _name10("EKF_REJ")


class TelemetryEncoder:
    """The FCS's MAVLink messages (MAVLink 2, common dialect) as :data:`Outgoing` ``(cls, values)`` pairs.

    Parameters
    ----------
    u_min, u_max
        (2n,) actuator position limits (for HIL_ACTUATOR_CONTROLS normalisation).
    has_sensors
        The FCS reads the plant's sensors (``estimator = "ekf"``): SYS_STATUS reports IMU, baro and GPS present.
    """

    def __init__(self, u_min: np.ndarray, u_max: np.ndarray, *, has_sensors: bool = False) -> None:
        self.has_sensors = has_sensors
        self._heartbeat_reported: tuple[int, bool] | None = None  # (mode, armed) of the last HEARTBEAT sent
        self._u_min = np.asarray(u_min, dtype=float)
        self._u_max = np.asarray(u_max, dtype=float)
        self._m = self._u_min.size
        self._text_id = 0
        self._u_min_list = self._u_min.tolist()
        self._span_list = (self._u_max - self._u_min).tolist()
        self._zeros16 = [0.0] * (16 - self._m)
        self._zeros32 = [0.0] * (32 - self._m)

    def autopilot_version(self) -> Outgoing:
        """AUTOPILOT_VERSION: the capabilities this FCS has (:data:`fcs.mavlink.services.CAPABILITIES`)."""
        return _AUTOPILOT_VERSION, (CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0,
                                    [0] * 18)

    def ftp_nak(self, request_payload: Any, target_system: int, target_component: int) -> Outgoing:
        """FILE_TRANSFER_PROTOCOL NAK answering a MAVFTP request (the FCS has no file server)."""
        return _FILE_TRANSFER_PROTOCOL, (0, target_system, target_component, ftp_nak_payload(request_payload))

    # ------------------------------------------------------------------ simulation link

    def actuator_controls(self, time_usec: int, command_u: np.ndarray, armed: bool) -> Outgoing:
        """HIL_ACTUATOR_CONTROLS answering the state ``time_usec`` (mode 128 when armed, flags 1 = lockstep)."""
        # c = 2 (u - u_min) / (u_max - u_min) - 1 clipped into [-1, 1] (architecture §5), -1 and 1 exact at the limits, a NaN
        # passed through; on Python floats, without four small numpy calls per step
        controls = []
        for u, u_min, span in zip(_float_list(command_u), self._u_min_list, self._span_list):
            c = 2.0 * (u - u_min) / span - 1.0
            controls.append(-1.0 if c < -1.0 else 1.0 if c > 1.0 else c)
        mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
        return _HIL_ACTUATOR_CONTROLS, (int(time_usec), controls + self._zeros16, mode, 1)

    def plant_command(self, command: PlantCommand, target_system: int, target_component: int) -> Outgoing:
        """COMMAND_LONG forwarded to the plant."""
        return _COMMAND_LONG, (target_system, target_component, command.command, 0, *command.params)

    # ------------------------------------------------------------------ ground link

    def heartbeat(self, mode: int, armed: bool) -> Outgoing:
        """HEARTBEAT (:func:`heartbeat_values`)."""
        return _HEARTBEAT, heartbeat_values(mode, armed)

    def status_text(self, status: StatusText) -> list[Outgoing]:
        """STATUSTEXT, chunked by 50 characters (MAVLink 2 id / chunk_seq) when longer."""
        raw = status.text.encode("ascii", errors="replace")
        severity = int(status.severity)
        if len(raw) <= STATUSTEXT_CHUNK:
            return [(_STATUSTEXT, (severity, raw, 0, 0))]
        self._text_id = self._text_id % 0xFFFF + 1
        chunks = [raw[i : i + STATUSTEXT_CHUNK] for i in range(0, len(raw), STATUSTEXT_CHUNK)]
        if len(chunks[-1]) == STATUSTEXT_CHUNK:
            chunks.append(b"")  # a final short chunk ends the text
        return [(_STATUSTEXT, (severity, c, self._text_id, k)) for k, c in enumerate(chunks)]

    def command_ack(self, ack: CommandAck) -> Outgoing:
        """COMMAND_ACK."""
        return _COMMAND_ACK, (ack.command, ack.result, 0, 0, ack.target_system, ack.target_component)

    def param_value(self, value: ParamValue) -> Outgoing:
        """PARAM_VALUE (REAL32)."""
        return _PARAM_VALUE, (_name16(value.name), float(value.value), mavlink2.MAV_PARAM_TYPE_REAL32, value.count,
                              value.index)

    def ground_message(self, message: GroundMessage) -> list[Outgoing]:
        """Encode any :data:`GroundMessage`."""
        if isinstance(message, StatusText):
            return self.status_text(message)
        if isinstance(message, CommandAck):
            return [self.command_ack(message)]
        if isinstance(message, ParamValue):
            return [self.param_value(message)]
        raise TypeError(f"not a ground message: {message!r}")

    def sys_status(self, *, armed: bool, faults: int, load_permille: int, errors_comm: int, drop_rate_comm: int,
                   plant_reachable: bool) -> Outgoing:
        """SYS_STATUS: the sensor bits (:func:`.services.sensor_bits`), ``load_permille`` of the 10 ms budget,
        ``errors_comm`` (malformed datagrams) and ``drop_rate_comm`` (simulation-link frames lost, per 10 000)."""
        present, enabled, health = sensor_bits(has_sensors=self.has_sensors, armed=armed, faults=int(faults),
                                               plant_reachable=plant_reachable)
        return _SYS_STATUS, (present, enabled, health, max(0, min(int(load_permille), 1000)), 0xFFFF, -1, -1,
                             max(0, min(int(drop_rate_comm), 10000)), max(0, min(int(errors_comm), 0xFFFF)),
                             0, 0, 0, 0, 0, 0, 0)

    def step(self, record: StepRecord, rates: TelemetryRates, load_permille: int, errors_comm: int,
             drop_rate_comm: int = 0, *, plant_reachable: bool) -> list[Outgoing]:
        """The streams due at ``record.t_s`` for one control step (HEARTBEAT first when due, or at once when the mode or
        the armed state changed since the last one).

        SYS_STATUS (:meth:`sys_status`) carries ``load_permille``, ``errors_comm``, ``drop_rate_comm`` and, in the
        motor outputs' health, ``plant_reachable`` (a plant has been heard on the simulation link).
        """
        t = record.t_s
        ms = _time_boot_ms(t)
        out: list[Outgoing] = []
        due = rates.due
        reported = (record.mode, record.armed)
        if rates.due_or_changed(MSG_HEARTBEAT, t, reported != self._heartbeat_reported):
            self._heartbeat_reported = reported
            out.append((_HEARTBEAT, heartbeat_values(record.mode, record.armed)))
        if due(MSG_SYS_STATUS, t):
            out.append(self.sys_status(armed=record.armed, faults=record.faults, load_permille=load_permille,
                                       errors_comm=errors_comm, drop_rate_comm=drop_rate_comm,
                                       plant_reachable=plant_reachable))
        x = record.state
        values = None if x is None else x.tolist()  # [u, w, q, theta, x, z], once for every stream that reads it
        if values is not None:
            u, w, q, theta, xn, zn = values
            if due(MSG_ATTITUDE, t):
                out.append((_ATTITUDE, (ms, 0.0, theta, 0.0, 0.0, q, 0.0)))
            if due(MSG_LOCAL_POSITION_NED, t):
                c, s = math.cos(theta), math.sin(theta)
                out.append((_LOCAL_POSITION_NED, (ms, xn, 0.0, zn, c * u + s * w, 0.0, -s * u + c * w)))
        ctl = record.control
        if ctl is not None:
            if due(MSG_POSITION_TARGET_LOCAL_NED, t):
                out.append((_POSITION_TARGET_LOCAL_NED, (
                    ms, mavlink2.MAV_FRAME_LOCAL_NED, _POSITION_TARGET_MASK, float(ctl.x_ref_m), 0.0,
                    -float(ctl.h_ref_m), float(ctl.vx_ref_m_per_s), 0.0, float(ctl.vz_ref_m_per_s), 0.0, 0.0, 0.0, 0.0,
                    0.0)))
            if due(MSG_ATTITUDE_TARGET, t):
                half = 0.5 * float(ctl.theta_ref_rad)
                out.append((_ATTITUDE_TARGET, (ms, _ATTITUDE_TARGET_MASK, [math.cos(half), 0.0, math.sin(half), 0.0],
                                               0.0, float(ctl.q_ref_rad_per_s), 0.0, 0.0)))
        time_usec = int(record.state_time_usec)
        if due(MSG_ACTUATOR_OUTPUT_STATUS, t):
            out.append((_ACTUATOR_OUTPUT_STATUS, (time_usec, self._m, _float_list(record.command_u) + self._zeros32)))
        alloc = record.allocation
        if alloc is not None and due(MSG_DEBUG_VECT, t):
            (tc0, tc1, tc2), (ta0, ta1, ta2) = alloc.tau_c.tolist(), alloc.tau_achieved.tolist()
            out.append((_DEBUG_VECT, (_TAU_C, time_usec, tc0, tc1, tc2)))
            out.append((_DEBUG_VECT, (_TAU_A, time_usec, ta0, ta1, ta2)))
            # AllocationResult.unallocated (tau_c - tau_achieved) on the floats at hand: the same IEEE differences
            out.append((_DEBUG_VECT, (_TAU_U, time_usec, tc0 - ta0, tc1 - ta1, tc2 - ta2)))
            if alloc.tau_linearised is not None:
                tl = alloc.tau_linearised.tolist()
                out.append((_DEBUG_VECT, (_TAU_L, time_usec, tl[0], tl[1], tl[2])))
            out.append((_NAMED_VALUE_FLOAT, (ms, _CA_SCALE, float(alloc.attainable_scaling))))
        if due(MSG_NAMED_VALUE_INT, t):
            if alloc is not None:
                wset, wrate = pack_working_set(alloc.position_bound, alloc.rate_bound)
                out.append((_NAMED_VALUE_INT, (ms, _CA_ITER, int(alloc.iterations))))
                out.append((_NAMED_VALUE_INT, (ms, _CA_WSET, wset)))
                out.append((_NAMED_VALUE_INT, (ms, _CA_WRATE, wrate)))
                if alloc.level_iterations:  # strict priority: 8 bits per level, first level lowest
                    out.append((_NAMED_VALUE_INT, (ms, _CA_ITERL, pack_level_iterations(alloc.level_iterations))))
                if alloc.solver_space == "cartesian":  # CA1's own W over [Tx_1..Tx_n, Tz_1..Tz_n], CA_WSET's layout
                    out.append((_NAMED_VALUE_INT, (ms, _CA_WSETC, _position_set(_as_list(alloc.solver_working_set)))))
                out.append((_NAMED_VALUE_INT, (ms, _CA_CONV, 1 if alloc.converged else 0)))
                out.append((_NAMED_VALUE_INT, (ms, _CA_ATTN, 1 if alloc.attainable else 0)))
            out.append((_NAMED_VALUE_INT, (ms, _FAULTS, to_int32(record.faults))))
            if record.estimate is not None:
                rejected = min(int(record.estimate.innovations_rejected), 0x7FFFFFFF)
                out.append((_NAMED_VALUE_INT, (ms, _EKF_REJ, rejected)))
        if record.estimate is not None and values is not None:
            out.extend(self._estimate(record, rates, values))
        return out

    def _estimate(self, record: StepRecord, rates: TelemetryRates, x: list[float]) -> list[Outgoing]:
        """ODOMETRY (estimate + covariances), DEBUG_FLOAT_ARRAY EKF_COV (the full 6 x 6 over [x, h, u, w, theta,
        q], 21 upper-triangular values, for the NEES), ESTIMATOR_STATUS (flags, test ratios, accuracies)."""
        estimate = record.estimate
        assert estimate is not None
        t, out = record.t_s, []
        time_usec = int(record.state_time_usec)
        cov = _float_list(estimate.covariance)  # nested lists: no numpy scalar per entry read
        if rates.due(MSG_ODOMETRY, t):
            u, w, q, theta, xn, zn = x
            pose, velocity = odometry_covariances(cov)
            out.append((_ODOMETRY, (
                time_usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, xn, 0.0, zn,
                [math.cos(0.5 * theta), 0.0, math.sin(0.5 * theta), 0.0], u, 0.0, w, 0.0, q, 0.0, pose, velocity, 0,
                mavlink2.MAV_ESTIMATOR_TYPE_GPS_INS, 0)))
            data = _upper_triangle(cov) + [0.0] * (58 - 21)
            out.append((_DEBUG_FLOAT_ARRAY, (time_usec, b"EKF_COV", 0, data)))
        if rates.due(MSG_ESTIMATOR_STATUS, t):
            flags = ESTIMATOR_FLAGS | (mavlink2.ESTIMATOR_GPS_GLITCH if estimate.gps_glitch else 0)
            ratio = float(min(estimate.gps_test_ratio, 1e6))
            out.append((_ESTIMATOR_STATUS, (
                time_usec, flags, ratio, ratio, float(min(estimate.baro_test_ratio, 1e6)), 0.0, 0.0, 0.0,
                math.sqrt(max(cov[0][0], 0.0)), math.sqrt(max(cov[1][1], 0.0)))))
        return out
