"""The FCS's MAVLink endpoints, the one dispatch place per link, and the two runtime loops.

Simulation link (``udpin:127.0.0.1:14560 + 10 N``): the plant sends ``ACTUATOR_OUTPUT_STATUS`` and
``ODOMETRY`` for each step (with sensors: ``HIL_GPS`` when a fix is due and ``HIL_SENSOR`` last, decoded by
:mod:`fcs.sensor_messages`), one datagram; the FCS answers ``HIL_ACTUATOR_CONTROLS`` and forwards
MAV_CMD_INJECT_FAILURE, one datagram. Ground link (``udpout:127.0.0.1:14550 + 10 N``): each step's telemetry in
one datagram out; parameters, setpoints and commands in.

Framing, signing and decoding are :mod:`fcs.wire`'s; each UDP datagram is parsed on its own, and what cannot be
used is dropped and counted, never fatal. :class:`MavSocket` pins its peer (docs/decisions/wire.md WIR-11);
every accepted message then goes through :meth:`FcsLinks.dispatch_sim` or :meth:`FcsLinks.dispatch_ground`, the
single place per link where inbound traffic is judged. A lockstep state whose time is neither a re-send nor one
period on, or a real-time state more than 1 s ahead, is dropped (``time_jumps``).

Loops (:class:`FcsRuntime`):

- lockstep: wait on both sockets (``select``, never a clock sleep); each new state is answered with exactly
  one command (:class:`fcs.scheduler.LockstepScheduler`), duplicates from the cache; states are not answered
  until the FCS has been armed once (simulation time starts at arm) but the ground link is served meanwhile.
- real time: absolute 10 ms ticks (:class:`fcs.scheduler.RealTimeScheduler`); each tick drains both sockets,
  steps with the newest state and sends the command.

Ground link lost (no HEARTBEAT from a ground station for FS_GCS_TIMEOUT_S of the monotonic clock, after one was
heard): GROUND_LINK_LOST, and in real time the position-hold failsafe (:mod:`fcs.failsafe`).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from fcs.addresses import MAX_INSTANCE, LinkError, UrlSpec, gcs_url, open_udp, parse_url, sim_url
from fcs.app import CommandLong, FlightControlApp, PlantState, StepOutput
from fcs.clock import Clock, LockstepClock
from fcs.faults import Severity
from fcs.heartbeat import FCS_COMPID, FCS_SYSID, OpenedLink
from fcs.mav import mavlink2
from fcs.mav_services import requested_message
from fcs.params import param_id_text
from fcs.scheduler import LockstepScheduler, LoopStats, RealTimeScheduler
from fcs.sensor_messages import SensorState, carry_over, decode_hil_gps, decode_hil_sensor
from fcs.setpoints import (
    PitchSetpoint,
    PositionSetpoint,
    Setpoint,
    SetpointError,
    VelocitySetpoint,
)
from fcs.telemetry import CommandAck, Outgoing, StatusText, TelemetryEncoder
from fcs.wire import Codec

__all__ = [
    "LinkError",
    "MavSocket",
    "FcsLinks",
    "FcsRuntime",
    "LinkCounters",
    "parse_url",
    "sim_url",
    "gcs_url",
    "decode_position_target",
    "decode_attitude_target",
    "decode_odometry",
    "FCS_SYSID",
    "FCS_COMPID",
    "PLANT_SYSID",
    "PLANT_COMPID",
]

LOGGER = logging.getLogger(__name__)

PLANT_SYSID = 1
PLANT_COMPID = mavlink2.MAV_COMP_ID_USER1  # 25
REALTIME_JUMP_USEC = 1_000_000  # real time: a state more than 1 s ahead of the newest is a jump
REPIN_SILENCE_S = 1.0  # wall seconds of silence of the pinned peer before a signed frame may re-pin (udpin)
REJECT_REPORT_S = 5.0  # wall seconds between two STATUSTEXTs about refused traffic
WALL_HEARTBEAT_S = 1.0
WAIT_SLICE_S = 0.05
MAX_DATAGRAM = 65535
HOT_MESSAGES = (  # the codecs built at start: the simulation link both ways, the per-step ground telemetry
    mavlink2.MAVLink_actuator_output_status_message, mavlink2.MAVLink_odometry_message,
    mavlink2.MAVLink_hil_sensor_message, mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_hil_actuator_controls_message, mavlink2.MAVLink_command_long_message,
    mavlink2.MAVLink_command_ack_message, mavlink2.MAVLink_heartbeat_message, mavlink2.MAVLink_sys_status_message,
    mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_local_position_ned_message,
    mavlink2.MAVLink_position_target_local_ned_message, mavlink2.MAVLink_attitude_target_message,
    mavlink2.MAVLink_debug_vect_message, mavlink2.MAVLink_named_value_int_message,
    mavlink2.MAVLink_statustext_message)
RECORD_IDS = frozenset({  # read by field only (no header methods): received as named tuples, not message objects
    mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    mavlink2.MAVLINK_MSG_ID_HIL_SENSOR, mavlink2.MAVLINK_MSG_ID_HIL_GPS})
MAX_PACKED_BYTES = 1400  # several frames per datagram up to this (one step's telemetry fits)

_TM_X, _TM_Y, _TM_Z = 1, 2, 4
_TM_VX, _TM_VY, _TM_VZ = 8, 16, 32
_AT_PITCH_RATE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
_AT_ATTITUDE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


def spin_select(readers: list[Any], spin_s: float) -> list[Any]:
    """Poll ``readers`` without blocking for up to ``spin_s`` (lockstep's busy-poll window, docs/decisions/wire.md
    WIR-15); the readable ones, or [] once the window has passed with none."""
    end_s = time.perf_counter() + spin_s
    while True:
        readable, _, _ = select.select(readers, [], [], 0.0)
        if readable or time.perf_counter() >= end_s:
            return readable
        os.sched_yield()  # a runnable process on this core (the plant, another run) goes first


class MavSocket:
    """One UDP endpoint of the FCS with the wire codec (:mod:`fcs.wire`; sysid 1, compid 1).

    The peer is pinned: ``udpout`` sends to (and hears only) its configured address; ``udpin`` pins the first
    address whose datagram carries a frame from ``accept_ids``. Datagrams from any other address are dropped
    and counted (``foreign``); a ``udpin`` socket with a key re-pins to a new address only by a frame signed
    with it, and only after the pinned peer has been silent for REPIN_SILENCE_S (a peer restarted on a new
    port), so a key holder on another port cannot take a live link over. Every datagram is parsed on its own;
    with a key only signed, fresh frames pass.

    Parameters
    ----------
    url
        ``udpin:HOST:PORT`` or ``udpout:HOST:PORT``.
    key
        32-byte signing key (:func:`fcs.wire.load_key`), None for unsigned traffic.
    accept_ids
        (sysid, compid) pairs whose frames are taken; None takes every sender (the ground link).
    opened
        An endpoint already open for ``url`` with its codec (:meth:`fcs.heartbeat.BootHeartbeat.take`), taken
        over instead of opening a new one.
    """

    def __init__(self, url: str, src_system: int = FCS_SYSID, src_component: int = FCS_COMPID,
                 key: bytes | None = None, accept_ids: frozenset[tuple[int, int]] | None = None,
                 clock: Callable[[], float] = time.monotonic, opened: OpenedLink | None = None) -> None:
        self.spec = parse_url(url)
        self.url = url
        if opened is None:
            self._sock, self.peer = open_udp(self.spec)
            self.codec = Codec(src_system, src_component, key=key)
        else:  # the socket and codec that sent the start-up HEARTBEATs (fcs.heartbeat): same address, same streams
            self._sock, self.peer = opened.sock, opened.peer
            self.codec = opened.codec
        self.codec.prepare(*HOT_MESSAGES)
        self.accept_ids = accept_ids
        self.received = 0
        self.sent = 0
        self.send_errors = 0
        self.unsent_no_peer = 0
        self.foreign = 0
        self.repins = 0
        self.lost_frames = 0
        self._last_seq: dict[tuple[int, int], int] = {}
        self._clock = clock
        self._peer_heard_s = -math.inf

    @property
    def bad_packets(self) -> int:
        """Malformed frames and unknown message ids (every refused frame is in ``codec.rx``)."""
        return self.codec.rx.malformed + self.codec.rx.unknown

    @property
    def rejected(self) -> int:
        """Frames refused: foreign, unsigned, badly signed or replayed (malformed ones not included)."""
        return self.foreign + self.codec.rx.rejected_signing

    def fileno(self) -> int:
        """The socket's descriptor (for ``select``)."""
        return self._sock.fileno()

    @property
    def local_address(self) -> tuple[str, int]:
        """Where this endpoint's socket is bound (``udpout``: its ephemeral port)."""
        return self._sock.getsockname()

    @property
    def has_peer(self) -> bool:
        """Whether there is someone to send to (udpin: once a packet has been heard)."""
        return self.peer is not None

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def send(self, message: Outgoing) -> None:
        """Encode (and sign) one ``(cls, values)`` message (:data:`fcs.telemetry.Outgoing`) as its own datagram."""
        self.send_bytes(self.codec.encode_values(*message))

    def send_all(self, messages: list[Outgoing]) -> None:
        """Encode several messages and send them packed into as few datagrams as fit (usually one)."""
        if not messages:
            return
        frames = self.codec.encode_all(messages)
        data = b"".join(frames)
        if len(data) <= MAX_PACKED_BYTES:
            self.send_bytes(data)
            return
        chunk = b""
        for frame in frames:
            if chunk and len(chunk) + len(frame) > MAX_PACKED_BYTES:
                self.send_bytes(chunk)
                chunk = b""
            chunk += frame
        self.send_bytes(chunk)

    def send_bytes(self, data: bytes) -> None:
        """Send one datagram to the peer (dropped and counted when there is no peer yet)."""
        if self.peer is None:
            self.unsent_no_peer += 1
            return
        try:
            self._sock.sendto(data, self.peer)
            self.sent += 1
        except OSError as exc:  # e.g. ECONNREFUSED from a previous datagram: count, never fatal
            self.send_errors += 1
            LOGGER.debug("send to %s failed: %s", self.peer, exc)

    def receive(self) -> list[Any]:
        """Every acceptable message that has arrived (non-blocking): the plant's per-step messages
        (:data:`RECORD_IDS`) as named tuples of their fields (:meth:`fcs.wire.Frame.record`), the rest as pymavlink
        message objects."""
        out: list[Any] = []
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return out
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # ICMP from an earlier send: not an inbound packet
                LOGGER.debug("receive failed: %s", exc)
                return out
            frames = self.codec.parse(data)
            if self.accept_ids is not None:
                kept = [f for f in frames if (f.sysid, f.compid) in self.accept_ids]
                self.foreign += len(frames) - len(kept)
                frames = kept
            if not frames:
                continue
            now = self._clock()
            if addr != self.peer:
                if self.peer is None:
                    LOGGER.info("%s: peer pinned at %s:%d", self.url, *addr)
                elif self.spec.listen and self.codec.key is not None and now - self._peer_heard_s >= REPIN_SILENCE_S:
                    self.repins += 1
                    LOGGER.warning("%s: peer re-pinned from %s:%d to %s:%d by a signed message (the old one silent "
                                   "for %.1f s)", self.url, *self.peer, *addr, now - self._peer_heard_s)
                else:
                    self.foreign += len(frames)
                    LOGGER.debug("datagram from %s dropped (peer pinned at %s)", addr, self.peer)
                    continue
                self.peer = addr
            self._peer_heard_s = now
            for frame in frames:
                source = (frame.sysid, frame.compid)
                last = self._last_seq.get(source)
                if last is not None and frame.seq != last:  # the same number again: a sender not counting
                    self.lost_frames += (frame.seq - last - 1) & 0xFF
                self._last_seq[source] = frame.seq
            self.received += len(frames)
            out.extend(frame.record() if frame.msgid in RECORD_IDS else frame.message() for frame in frames)

    def drop_rate_comm(self) -> int:
        """Frames lost (sequence gaps) per 10 000 frames expected, as SYS_STATUS drop_rate_comm."""
        expected = self.received + self.lost_frames
        return 0 if expected == 0 else min(10000, round(10000 * self.lost_frames / expected))

    def report(self) -> dict[str, int]:
        """Every counter of this endpoint by name (exit summary, ``--stats``)."""
        rx = self.codec.rx
        return {"received": self.received, "sent": self.sent, "send_errors": self.send_errors,
                "foreign": self.foreign, "repins": self.repins, "lost_frames": self.lost_frames,
                "malformed": rx.malformed, "unknown": rx.unknown, "unsigned": rx.unsigned,
                "bad_signature": rx.bad_signature, "replayed": rx.replayed}


# ====================================================================== decoding (pure functions)


def decode_odometry(msg: Any, actuator: tuple[int, np.ndarray] | None) -> PlantState:
    """ODOMETRY (+ the ACTUATOR_OUTPUT_STATUS of the same time_usec) -> :class:`PlantState`.

    theta from the pitch-only quaternion q = [cos(theta/2), 0, sin(theta/2), 0] (architecture §5).

    Raises
    ------
    ValueError
        Wrong frames.
    """
    if msg.frame_id != mavlink2.MAV_FRAME_LOCAL_NED or msg.child_frame_id != mavlink2.MAV_FRAME_BODY_FRD:
        raise ValueError(f"ODOMETRY frames {msg.frame_id}/{msg.child_frame_id}, expected LOCAL_NED/BODY_FRD")
    q = msg.q
    theta = 2.0 * math.atan2(float(q[2]), float(q[0]))
    theta = math.atan2(math.sin(theta), math.cos(theta))
    x = np.array([msg.vx, msg.vz, msg.pitchspeed, theta, msg.x, msg.z], dtype=float)
    readings = None
    if actuator is not None and actuator[0] == msg.time_usec:
        readings = actuator[1]
    return PlantState(int(msg.time_usec), x, readings)


def decode_position_target(msg: Any) -> tuple[float, Setpoint]:
    """SET_POSITION_TARGET_LOCAL_NED -> (effect time s, setpoint) per architecture §5.

    Raises
    ------
    SetpointError
        Wrong frame, nothing usable, a velocity setpoint missing vx or vz, non-finite values.
    """
    if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
        raise SetpointError(f"position target frame {msg.coordinate_frame} (only MAV_FRAME_LOCAL_NED)")
    mask = int(msg.type_mask)
    use_x, use_z = not mask & _TM_X, not mask & _TM_Z
    use_vx, use_vz = not mask & _TM_VX, not mask & _TM_VZ
    effect_s = msg.time_boot_ms * 1e-3
    if use_x or use_z:
        sp: Setpoint = PositionSetpoint(
            x_m=float(msg.x) if use_x else None,
            h_m=-float(msg.z) if use_z else None,
            x_rate_m_per_s=abs(float(msg.vx)) if (use_vx and use_x) else None,
            h_rate_m_per_s=abs(float(msg.vz)) if (use_vz and use_z) else None,
        )
        if (use_vx and not use_x) or (use_vz and not use_z):
            raise SetpointError("a ramp rate (vx / vz) needs its position (x / z) in the same setpoint")
        return effect_s, sp
    if use_vx and use_vz:
        return effect_s, VelocitySetpoint(vx_m_per_s=float(msg.vx), vz_m_per_s=float(msg.vz))
    if use_vx or use_vz:
        raise SetpointError("a velocity setpoint needs both vx and vz")
    raise SetpointError("position target with every field ignored")


def decode_attitude_target(msg: Any) -> tuple[float, Setpoint]:
    """SET_ATTITUDE_TARGET -> (effect time s, pitch setpoint): pitch from q, ramp rate |body_pitch_rate|.

    Raises
    ------
    SetpointError
        Attitude ignored, or a non-finite / zero quaternion.
    """
    mask = int(msg.type_mask)
    if mask & _AT_ATTITUDE_IGNORE:
        raise SetpointError("attitude target with the attitude ignored")
    q = np.array(msg.q, dtype=float)
    norm = float(np.linalg.norm(q)) if np.all(np.isfinite(q)) else math.nan
    if not math.isfinite(norm) or norm < 1e-6:
        raise SetpointError(f"attitude target quaternion unusable ({q.tolist()})")
    w, x, y, z = q / norm
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    rate = None if mask & _AT_PITCH_RATE_IGNORE else abs(float(msg.body_pitch_rate))
    return msg.time_boot_ms * 1e-3, PitchSetpoint(theta_rad=theta, rate_rad_per_s=rate)


def _addressed_to_fcs(target_system: int, target_component: int) -> bool:
    return target_system in (0, FCS_SYSID) and target_component in (0, FCS_COMPID)


# ====================================================================== dispatch


@dataclass
class LinkCounters:
    """What happened on the links (reported at exit)."""

    states: int = 0
    gated_states: int = 0
    answers: int = 0
    duplicates: int = 0
    unexpected_sim: int = 0
    unexpected_ground: int = 0
    refused_states: int = 0
    ignored_not_for_us: int = 0
    time_jumps: int = 0

    def summary(self) -> str:
        """One line."""
        return (f"states={self.states} gated={self.gated_states} answers={self.answers} "
                f"duplicates={self.duplicates} refused_states={self.refused_states} time_jumps={self.time_jumps} "
                f"unexpected sim={self.unexpected_sim} ground={self.unexpected_ground} "
                f"not_for_us={self.ignored_not_for_us}")


class FcsLinks:
    """Both endpoints, the encoder and the dispatch of each link.

    Parameters
    ----------
    app
        The flight-control app.
    sim, gcs
        Simulation and ground endpoints.
    wall
        Wall-clock source (seconds) for the ground-link watchdog and the idle heartbeat only.
    """

    def __init__(self, app: FlightControlApp, sim: MavSocket, gcs: MavSocket,
                 wall: Callable[[], float] = time.monotonic) -> None:
        self.app = app
        self.sim = sim
        self.gcs = gcs
        self._wall = wall
        self.counters = LinkCounters()
        self.encoder = TelemetryEncoder(app.vehicle.u_min, app.vehicle.u_max,
                                        has_sensors=app.control.estimator_kind == "ekf")
        self.sim_encoder = TelemetryEncoder(app.vehicle.u_min, app.vehicle.u_max)
        self._reported_rejections = 0
        self._last_rejection_report_wall = -math.inf
        self._actuator: tuple[int, np.ndarray] | None = None
        self._gps_fixes: list[Any] = []  # HIL_GPS fixes waiting for their step's HIL_SENSOR
        self._m = 2 * app.vehicle.n_thrusters
        self._last_heartbeat_wall = -math.inf
        self.on_state: Callable[[PlantState | SensorState], None] = lambda state: None
        self.load_permille = 0

    # ------------------------------------------------------------------ simulation link

    def dispatch_sim(self, msg: Any) -> None:
        """Judge one message from the plant: the single entry point of the simulation link."""
        kind = msg.get_type()
        if kind == "ACTUATOR_OUTPUT_STATUS":
            if msg.active != self._m:
                self.counters.unexpected_sim += 1
                LOGGER.debug("ACTUATOR_OUTPUT_STATUS with %d actuators (expected %d) dropped", msg.active, self._m)
                return
            self._actuator = (int(msg.time_usec), np.array(msg.actuator[: self._m], dtype=float))
        elif kind == "ODOMETRY":
            try:
                state = decode_odometry(msg, self._actuator)
            except ValueError as exc:
                self.counters.refused_states += 1
                LOGGER.debug("ODOMETRY refused: %s", exc)
                return
            self.counters.states += 1
            self.on_state(state)
        elif kind in ("HIL_GPS", "HIL_SENSOR"):
            self._dispatch_sensor(msg)
        elif kind == "COMMAND_ACK":
            if msg.result != mavlink2.MAV_RESULT_ACCEPTED:
                text = f"plant refused command {msg.command}: result {msg.result}"
                LOGGER.warning("%s", text)
                self.send_ground([StatusText(int(Severity.WARNING), text)])
            else:
                LOGGER.info("plant accepted command %d", msg.command)
        elif kind in ("HEARTBEAT", "STATUSTEXT"):
            return
        else:
            self.counters.unexpected_sim += 1
            LOGGER.debug("unexpected %s on the simulation link dropped", kind)

    def _dispatch_sensor(self, msg: Any) -> None:
        """HIL_GPS waits for its step; HIL_SENSOR completes the step (with the fixes that came before it)."""
        try:
            if msg.get_type() == "HIL_GPS":
                self._gps_fixes.append(decode_hil_gps(msg))
                return
            state = decode_hil_sensor(msg, tuple(self._gps_fixes), self._actuator)
        except ValueError as exc:
            self.counters.refused_states += 1
            LOGGER.debug("%s refused: %s", msg.get_type(), exc)
            return
        self._gps_fixes.clear()
        self.counters.states += 1
        self.on_state(state)

    def send_answer(self, out: StepOutput) -> None:
        """HIL_ACTUATOR_CONTROLS for a step and anything to forward to the plant, in one datagram (encoded
        and signed afresh each time, a re-sent answer too)."""
        answer = self.sim_encoder.actuator_controls(out.record.state_time_usec, np.asarray(out.command_u), out.armed)
        self.sim.send_all([answer] + self._plant_commands())
        self.counters.answers += 1

    def flush_plant(self) -> None:
        """Forward pending commands (MAV_CMD_INJECT_FAILURE) to the plant."""
        self.sim.send_all(self._plant_commands())

    def _plant_commands(self) -> list[Outgoing]:
        return [self.sim_encoder.plant_command(c, FCS_SYSID, PLANT_COMPID) for c in self.app.drain_plant_commands()]

    # ------------------------------------------------------------------ ground link

    def dispatch_ground(self, msg: Any) -> None:
        """Judge one message from a ground station: the single entry point of the ground link."""
        kind = msg.get_type()
        app = self.app
        if kind == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS:
                app.ground_heartbeat(self._wall())
            return
        if kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg):
                self.send_ground(app.param_list())
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(msg):
                self.send_ground(app.param_read(param_id_text(msg.param_id), int(msg.param_index)))
        elif kind == "PARAM_SET":
            if self._for_us(msg):
                self.send_ground(app.param_set(param_id_text(msg.param_id), float(msg.param_value)))
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"):
            if not self._for_us(msg):
                return
            decode = decode_position_target if kind == "SET_POSITION_TARGET_LOCAL_NED" else decode_attitude_target
            try:
                effect_s, setpoint = decode(msg)
            except SetpointError as exc:
                self.send_ground(app.reject_setpoint(f"{kind} refused: {exc}"))
                return
            self.send_ground(app.submit(effect_s, setpoint))
        elif kind == "FILE_TRANSFER_PROTOCOL":  # no file server: a NAK, so the ground falls back to PARAM_* at once
            if _addressed_to_fcs(int(msg.target_system), int(msg.target_component)):
                self.gcs.send(self.encoder.ftp_nak(msg.payload, msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "COMMAND_LONG" and (wanted := requested_message(int(msg.command), float(msg.param1))) is not None:
            if self._for_us(msg):  # the message, then its ACCEPTED, in one datagram
                reply = (self.encoder.autopilot_version() if wanted == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                         else self.sys_status())
                ack = CommandAck(int(msg.command), 0, msg.get_srcSystem(), msg.get_srcComponent())
                self.gcs.send_all([reply] + self._ground_messages([ack]))
        elif kind == "COMMAND_LONG":
            if not self._for_us(msg):
                return
            command = CommandLong(int(msg.command), (float(msg.param1), float(msg.param2), float(msg.param3),
                                                     float(msg.param4), float(msg.param5), float(msg.param6),
                                                     float(msg.param7)), msg.get_srcSystem(), msg.get_srcComponent())
            self.send_ground(app.command(command, plant_reachable=self.sim.has_peer))
            self.flush_plant()
        else:
            self.counters.unexpected_ground += 1
            LOGGER.debug("unexpected %s on the ground link dropped", kind)

    def _for_us(self, msg: Any) -> bool:
        if _addressed_to_fcs(int(msg.target_system), int(msg.target_component)):
            return True
        self.counters.ignored_not_for_us += 1
        return False

    def send_ground(self, messages: list[Any]) -> None:
        """Encode and send ground messages (records from the app), packed into one datagram."""
        self.gcs.send_all(self._ground_messages(messages))

    def _ground_messages(self, records: list[Any]) -> list[Outgoing]:
        return [msg for record in records for msg in self.encoder.ground_message(record)]

    def sys_status(self) -> Outgoing:
        """SYS_STATUS now (MAV_CMD_REQUEST_MESSAGE; the motor outputs healthy once a plant has been heard)."""
        return self.encoder.sys_status(armed=self.app.armed, faults=self.app.faults.bits,
                                       load_permille=self.load_permille,
                                       errors_comm=self.sim.bad_packets + self.gcs.bad_packets,
                                       drop_rate_comm=self.sim.drop_rate_comm(), plant_reachable=self.sim.has_peer)

    def send_step_telemetry(self, out: StepOutput) -> None:
        """The streams due for one step and the step's STATUSTEXTs: one datagram."""
        errors = self.sim.bad_packets + self.gcs.bad_packets
        messages = self.encoder.step(out.record, self.app.rates, self.load_permille, errors,
                                     self.sim.drop_rate_comm(), plant_reachable=self.sim.has_peer)
        if messages and messages[0][0] is mavlink2.MAVLink_heartbeat_message:
            self._last_heartbeat_wall = self._wall()
        self.gcs.send_all(messages + self._ground_messages(self.app.drain_ground_messages()))

    def rejected(self) -> int:
        """Everything refused on both links: foreign, unsigned, badly signed, replayed, time jumps."""
        return self.sim.rejected + self.gcs.rejected + self.counters.time_jumps

    def report(self) -> dict[str, Any]:
        """Counters of both links by name (exit summary, ``--stats``)."""
        return {"sim_link": {**self.sim.report(), "states": self.counters.states,
                             "duplicates": self.counters.duplicates, "time_jumps": self.counters.time_jumps,
                             "refused_states": self.counters.refused_states, "answers": self.counters.answers,
                             "drop_rate_comm": self.sim.drop_rate_comm()},
                "ground_link": {**self.gcs.report(), "not_for_us": self.counters.ignored_not_for_us},
                "rejected": self.rejected()}

    def _report_rejections(self, now: float) -> None:
        """A STATUSTEXT when something was refused since the last one, at most every REJECT_REPORT_S."""
        total = self.rejected()
        if total == self._reported_rejections or now - self._last_rejection_report_wall < REJECT_REPORT_S:
            return
        self._reported_rejections = total
        self._last_rejection_report_wall = now
        sim, gcs = self.sim.codec.rx, self.gcs.codec.rx
        text = (f"LINK rejected: sim foreign {self.sim.foreign} unsigned {sim.unsigned} badsig {sim.bad_signature} "
                f"replay {sim.replayed} jumps {self.counters.time_jumps}; ground foreign {self.gcs.foreign} "
                f"unsigned {gcs.unsigned} badsig {gcs.bad_signature} replay {gcs.replayed}")
        LOGGER.warning("%s", text)
        self.gcs.send_all(self.encoder.status_text(StatusText(int(Severity.WARNING), text)))

    def housekeeping(self) -> None:
        """Wall-time duties: heartbeat while no steps run (lockstep before arming), ground-link watchdog."""
        now = self._wall()
        if now - self._last_heartbeat_wall >= WALL_HEARTBEAT_S:
            self.gcs.send(self.encoder.heartbeat(int(self.app.mode), self.app.armed))
            self._last_heartbeat_wall = now
        self.app.watch_ground_link(now)
        self._report_rejections(now)
        self.send_ground(self.app.drain_ground_messages())

    def poll(self, endpoint: MavSocket) -> None:
        """Dispatch everything that has arrived on ``endpoint``."""
        dispatch = self.dispatch_sim if endpoint is self.sim else self.dispatch_ground
        for msg in endpoint.receive():
            dispatch(msg)


# ====================================================================== loops


class FcsRuntime:
    """The FCS process loop on either clock.

    Parameters
    ----------
    links
        Endpoints and dispatch.
    stop
        Set to end the loop (signal handlers, tests).
    """

    def __init__(self, links: FcsLinks, stop: threading.Event, spin_s: float = 0.0) -> None:
        self.links = links
        self.app = links.app
        self.stop = stop
        self.stats = LoopStats()
        self.spin_s = spin_s  # lockstep: busy-poll this long before blocking (0: block at once)

    def run_lockstep(self) -> None:
        """Lockstep: answer each state once (after the first arm), serve the ground link meanwhile."""
        clock = LockstepClock()
        sched: LockstepScheduler[StepOutput] = LockstepScheduler(clock, stats=self.stats)
        links = self.links
        period_ms = self.app.config.control_period_s * 1000.0

        period_usec = int(round(self.app.config.control_period_s * 1e6))

        def on_state(state: PlantState | SensorState) -> None:
            if not self.app.armed_once:
                links.counters.gated_states += 1
                return
            last = sched.cached_time_usec
            if last is not None and state.time_usec != last and state.time_usec != last + period_usec:
                links.counters.time_jumps += 1  # lockstep: a re-send or exactly one period later, nothing else
                LOGGER.debug("state at t=%d us dropped (last answered %d us)", state.time_usec, last)
                return

            def step() -> StepOutput:
                out = self.app.step(state, state.time_usec * 1e-6)
                if out is None:
                    raise _NoAnswer()
                return out

            try:
                out, fresh = sched.answer(state.time_usec, step)
            except _NoAnswer:
                return
            links.send_answer(out)
            if fresh:
                links.load_permille = int(round(self.stats.last_compute_s * 1000.0 / period_ms * 1000.0))
                links.send_step_telemetry(out)
            else:
                links.counters.duplicates += 1

        links.on_state = on_state
        LOGGER.info("lockstep: simulation %s, ground %s (states answered once armed)", links.sim.url, links.gcs.url)
        readers = [links.sim, links.gcs]
        while not self.stop.is_set():
            links.housekeeping()
            readable = spin_select(readers, self.spin_s) if self.spin_s > 0.0 else []
            if not readable:
                readable, _, _ = select.select(readers, [], [], WAIT_SLICE_S)
            if links.gcs in readable:
                links.poll(links.gcs)
            if links.sim in readable:
                links.poll(links.sim)

    def run_realtime(self, clock: Clock) -> None:
        """Real time: absolute 10 ms ticks; each tick uses the newest state; no command before the first arm."""
        links = self.links
        period = self.app.config.control_period_s
        sched = RealTimeScheduler(clock, period_s=period, stats=self.stats)
        newest: list[PlantState | SensorState] = []
        last_used = [-1]

        def on_state(state: PlantState | SensorState) -> None:
            if newest:
                if state.time_usec > newest[0].time_usec + REALTIME_JUMP_USEC:
                    links.counters.time_jumps += 1
                    LOGGER.debug("state at t=%d us dropped (newest %d us)", state.time_usec, newest[0].time_usec)
                    return
                if newest[0].time_usec != last_used[0]:
                    state = carry_over(newest[0], state)  # GPS fixes of a step never stepped are kept
                newest[0] = state
            else:
                newest.append(state)

        links.on_state = on_state
        LOGGER.info("real time: simulation %s, ground %s", links.sim.url, links.gcs.url)
        sched.start()  # tick 0 due one period from now (fcs/scheduler.py)
        while not self.stop.is_set():
            tick = sched.wait_next_tick()
            t_s = tick.index * period
            links.poll(links.gcs)
            links.poll(links.sim)
            state = None
            if newest and newest[0].time_usec != last_used[0]:
                state = newest[0]
                last_used[0] = state.time_usec
            out = self.app.step(state, t_s)
            if out is not None:
                if self.app.armed_once:  # as in lockstep, no command before the first arm (docs/decisions/fcs-loop.md FCS-15)
                    links.send_answer(out)
                elif state is not None:
                    links.counters.gated_states += 1
                links.send_step_telemetry(out)
            links.housekeeping()
            overran = sched.finish_tick(tick)
            self.app.report_overrun(t_s, overran)
            links.load_permille = int(round(self.stats.last_compute_s / period * 1000.0))


class _NoAnswer(Exception):
    """The app could not produce a command for this state (no valid state yet)."""
