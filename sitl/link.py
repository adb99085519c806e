"""The plant's MAVLink endpoint on the simulation link (its loops: :mod:`sitl.loops`).

Wire protocol: ``docs/architecture.md`` §5. Per step k (time_usec = k * 10000) the plant
sends ``ACTUATOR_OUTPUT_STATUS`` (actual actuator positions, SI, ordered as u) and then ``ODOMETRY`` (the state of
step k is complete), and takes ``HIL_ACTUATOR_CONTROLS`` back. With sensors (``sitl.sensors``) it sends
``ACTUATOR_OUTPUT_STATUS``, ``HIL_GPS`` when a fix is due, and ``HIL_SENSOR`` last instead of ODOMETRY
(:func:`sitl.step_messages.step_values` gives a step's messages as field values, encoded straight into frames;
:func:`sitl.step_messages.step_messages` the same as pymavlink objects), all of a step in one datagram. Framing,
signing and decoding are :mod:`plumbing.wire`'s, on a plain non-blocking socket (:class:`sitl.transport.UdpTransport`);
each datagram is parsed on its own, only the FCS's address and ids are heard (docs/decisions/wire.md WIR-11),
and every accepted frame goes through :meth:`PlantEndpoint.dispatch_frame` (a pymavlink object through
:meth:`PlantEndpoint.dispatch`): the handlers behind those two are the one place where inbound traffic is judged. A
lockstep state is re-sent after :class:`sitl.loops.ResendTimer`'s timeout; :class:`sitl.transport.LossyTransport` is
``--sim-loss``.

The physics is not in this module: the loops drive any object with the :class:`sitl.loops.PlantLike` interface.
"""

from __future__ import annotations

import logging
import math
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.failure_requests import FailureQueue, FailureRequestError, make_failure_request
from plumbing.dialect import mavlink2
from plumbing.wrong_key import WrongKeyWatch
from sitl.sensors import SensorFrame
from sitl.step_messages import step_values
from plumbing.control_period import CONTROL_PERIOD_S, CONTROL_PERIOD_US
from sitl.transport import LossyTransport, Transport, UdpTransport
from plumbing.ports import instance_ports
from plumbing.wire import Codec, Frame, message_codec

LOGGER = logging.getLogger(__name__)

PLANT_SYSID = 1
PLANT_COMPID = mavlink2.MAV_COMP_ID_USER1  # 25
FCS_SYSID = 1
FCS_COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
SIM_LINK_MESSAGES = (  # the codec's hot set on the simulation link, both directions
    mavlink2.MAVLink_actuator_output_status_message, mavlink2.MAVLink_odometry_message,
    mavlink2.MAVLink_hil_sensor_message, mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_hil_actuator_controls_message, mavlink2.MAVLink_command_long_message,
    mavlink2.MAVLink_command_ack_message)
STEP_S = CONTROL_PERIOD_S  # one lockstep step: the control period
STEP_USEC = CONTROL_PERIOD_US
MAX_ACTUATORS = 16  # HIL_ACTUATOR_CONTROLS.controls has 16 channels
ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED  # 128
CONTROL_CLIP_TOLERANCE = 1e-6


def warm_up() -> int:
    """Build the simulation link's codecs now (:func:`plumbing.wire.message_codec`, one per process): a warm start
    server's children share them instead of building them at each start. Returns how many."""
    for cls in SIM_LINK_MESSAGES:
        message_codec(cls.id)
    return len(SIM_LINK_MESSAGES)


def sim_url_for_instance(instance: int) -> str:
    """Return the plant's default connection URL for instance ``instance`` (FCS port 14560 + 20 N).

    Raises
    ------
    ValueError
        If ``instance`` is not an integer in 0..MAX_INSTANCE (:mod:`plumbing.ports`).
    """
    return f"udpout:127.0.0.1:{instance_ports(instance).sim}"


@dataclass
class LinkCounters:
    """What happened on the link; reported at exit."""

    steps: int = 0
    states_sent: int = 0
    resends: int = 0
    answers: int = 0
    stale_answers: int = 0
    rejected_nonfinite: int = 0
    clipped_controls: int = 0
    disarmed_answers: int = 0
    bad_packets: int = 0
    unexpected: int = 0
    failures_accepted: int = 0
    failures_rejected: int = 0
    failures_applied: int = 0
    commands_unsupported: int = 0
    overruns: int = 0
    foreign: int = 0          # frames from another address than the FCS's, or from other ids
    malformed: int = 0        # truncated or corrupt frames, bytes that are no frame (bad_packets = + unknown)
    unknown: int = 0          # message ids the dialect does not know
    unsigned: int = 0         # with a key: frames without a signature
    bad_signature: int = 0    # with a key: frames whose signature does not match
    replayed: int = 0         # with a key: frames whose signing timestamp is not newer than their stream's
    loss_dropped_out: int = 0  # --sim-loss: datagrams not sent
    loss_dropped_in: int = 0   # --sim-loss: datagrams not taken
    run_wall_us: int = 0       # lockstep: wall time from the first answer to the last step (steps/s = steps / it)

    @property
    def rejected_signing(self) -> int:
        """Frames refused by the signing rules."""
        return self.unsigned + self.bad_signature + self.replayed

    @property
    def dropped(self) -> int:
        """Every received packet that was not used: malformed, unexpected, stale, non-finite, foreign or
        refused by the signing rules."""
        return (self.bad_packets + self.unexpected + self.stale_answers + self.rejected_nonfinite + self.foreign
                + self.rejected_signing)

    def summary(self) -> str:
        """One line with every counter."""
        return (
            f"steps={self.steps} states_sent={self.states_sent} resends={self.resends} answers={self.answers} "
            f"dropped={self.dropped} (bad={self.bad_packets} unexpected={self.unexpected} "
            f"stale={self.stale_answers} nonfinite={self.rejected_nonfinite} foreign={self.foreign} "
            f"unsigned={self.unsigned} bad_signature={self.bad_signature} replayed={self.replayed}) "
            f"clipped={self.clipped_controls} "
            f"disarmed={self.disarmed_answers} failures accepted={self.failures_accepted} "
            f"rejected={self.failures_rejected} applied={self.failures_applied} "
            f"unsupported_commands={self.commands_unsupported} overruns={self.overruns} "
            f"loss_dropped out={self.loss_dropped_out} in={self.loss_dropped_in}"
        )

    def as_dict(self) -> dict[str, int]:
        """Every counter by name (the ``--stats`` file)."""
        out = {f.name: int(getattr(self, f.name)) for f in dataclasses.fields(self)}
        out["dropped"] = self.dropped
        out["rejected_signing"] = self.rejected_signing
        return out


@dataclass(frozen=True)
class ActuatorAnswer:
    """A validated ``HIL_ACTUATOR_CONTROLS``: echoed time and normalised controls (2n,)."""

    time_usec: int
    controls: np.ndarray
    armed: bool


def denormalise_controls(controls: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """Map normalised controls c in [-1, 1] to SI: u = u_min + (c + 1) / 2 (u_max - u_min).

    Controls outside [-1, 1] are clipped first, and the result is clipped into [u_min, u_max] (rounding), so -1 gives
    u_min and 1 gives u_max exactly. On Python floats (a few actuators: a fraction of the cost of numpy's calls).
    """
    out = []
    for c, low, high in zip(np.asarray(controls, dtype=float).tolist(), u_min.tolist(), u_max.tolist()):
        c = c if c > -1.0 else -1.0
        c = c if c < 1.0 else 1.0
        u = low + 0.5 * (c + 1.0) * (high - low)
        u = u if u > low else low
        out.append(u if u < high else high)
    return np.array(out)


class PlantEndpoint:
    """The plant's end of the simulation link (sysid 1, compid MAV_COMP_ID_USER1).

    Only the FCS is heard: datagrams from any address but the transport's peer, and frames from any ids but the
    FCS's (1/1), are dropped and counted; with a key every unsigned, badly signed or replayed frame too
    (:mod:`plumbing.wire`). MAV_CMD_INJECT_FAILURE is taken only from the FCS unless ``allow_inject`` (tests).

    Parameters
    ----------
    url : str
        ``udpout:127.0.0.1:<14560 + 20 N>`` (the FCS listens with udpin), or ``udpin:HOST:PORT``.
    u_min, u_max : numpy.ndarray
        (2n,) the plant's actuator limits, ordered as u = [T_1..T_n, Gamma_1..Gamma_n] (failure requests are
        validated against them).
    queue : FailureQueue
        Where accepted MAV_CMD_INJECT_FAILURE requests go.
    counters : LinkCounters
        Updated by everything the endpoint does.
    transport : Transport, optional
        An already open transport (tests, benchmarks); ``url`` is then only a label.
    key : bytes, optional
        32-byte signing key: sign everything, accept only frames signed with it.
    allow_inject : bool
        Accept MAV_CMD_INJECT_FAILURE from any sender that reaches the socket (today's behaviour, for tests).
    gps_available : bool
        The plant sends sensors: GPS failures are accepted (:func:`make_failure_request`).
    """

    def __init__(
        self,
        url: str,
        u_min: np.ndarray,
        u_max: np.ndarray,
        queue: FailureQueue,
        counters: LinkCounters,
        transport: Transport | None = None,
        key: bytes | None = None,
        allow_inject: bool = False,
        gps_available: bool = False,
    ) -> None:
        if transport is None and not any(url.startswith(prefix) for prefix in ("udpout:", "udpin:", "udp:")):
            raise ValueError(f"connection URL must be udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}")
        if u_min.ndim != 1 or u_min.shape != u_max.shape or u_min.shape[0] % 2:
            raise ValueError(f"u_min and u_max must have one shape (2n,), got {u_min.shape} and {u_max.shape}")
        if not 2 <= u_min.shape[0] <= MAX_ACTUATORS:
            raise ValueError(f"the link carries 2..{MAX_ACTUATORS} actuators, the vehicle has {u_min.shape[0]}")
        self._n = u_min.shape[0] // 2
        self._u_min = u_min
        self._u_max = u_max
        self._queue = queue
        self.counters = counters
        self.allow_inject = allow_inject
        self.transport: Transport = UdpTransport(url) if transport is None else transport
        self.codec = Codec(PLANT_SYSID, PLANT_COMPID, key=key)
        self.codec.prepare(*SIM_LINK_MESSAGES)
        self._gps_available = gps_available
        self._pending_state: list[tuple[type, tuple[Any, ...]]] | None = None
        self.expected_time_usec: int | None = None
        self.answer: ActuatorAnswer | None = None
        self._fcs_heard = False
        self._wrong_key = WrongKeyWatch("frames from the FCS")

    def close(self) -> None:
        """Close the socket."""
        self.transport.close()

    # ---------------------------------------------------------------- sending

    def send_state(self, time_usec: int, state: np.ndarray, actuator_position: np.ndarray,
                   frame: SensorFrame | None = None) -> None:
        """Send the messages of one step (:func:`step_values`; the last one completes the step) as one datagram.

        The values are kept so that :meth:`resend_state` sends exactly the same content (re-encoded and
        re-signed: a fresh sequence number and signing timestamp).
        """
        self._pending_state = step_values(self._n, time_usec, state, actuator_position, frame)
        self._send_pending()
        self.counters.states_sent += 1

    def resend_state(self) -> None:
        """Send the last state again (same time_usec, same content)."""
        if self._pending_state is None:
            raise RuntimeError("no state has been sent yet")
        self._send_pending()
        self.counters.resends += 1

    def _send_pending(self) -> None:
        assert self._pending_state is not None
        # a fresh sequence number and signature each time, a re-send too
        self.transport.send(b"".join(self.codec.encode_all(self._pending_state)))

    def _send_ack(self, command: int, result: int, target_system: int, target_component: int,
                  reason: str = "") -> None:
        """COMMAND_ACK, after a STATUSTEXT with ``reason`` when given (one datagram: the FCS relays both)."""
        frames = [self.codec.encode(mavlink2.MAVLink_statustext_message, mavlink2.MAV_SEVERITY_WARNING,
                                    reason.encode("ascii", "replace")[:50], 0, 0)] if reason else []
        frames.append(self.codec.encode(mavlink2.MAVLink_command_ack_message, command, result, 0, 0,
                                        target_system, target_component))
        self.transport.send(b"".join(frames))

    # ---------------------------------------------------------------- receiving

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for traffic, then dispatch everything that has arrived (each datagram on
        its own: a truncated or corrupt frame never costs the next datagram)."""
        transport = self.transport
        if timeout_s > 0.0:
            transport.wait(timeout_s)
        while True:
            got = transport.receive()
            if got is None:
                if (text := self._wrong_key.check(self.codec.rx.bad_signature, self._fcs_heard)) is not None:
                    LOGGER.error("%s", text)  # plumbing.wrong_key: at once, not only in the exit counters
                return
            data, address = got
            pinned = transport.peer
            from_fcs_address = pinned is None or address == pinned
            frames = self.codec.parse(data, commit=False)  # signing first: a forged frame counts from any address
            for frame in frames:
                from_fcs = from_fcs_address and (frame.sysid, frame.compid) == (FCS_SYSID, FCS_COMPID)
                if not from_fcs and not (self.allow_inject and frame.msgid == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG):
                    self.counters.foreign += 1
                    LOGGER.debug("frame from %s ids %d/%d dropped (the FCS is %s)", address, frame.sysid,
                                 frame.compid, pinned)
                    continue
                if not self.codec.commit(frame):  # its stream moves only now, every check passed
                    continue
                if from_fcs and pinned is None:
                    transport.peer = pinned = address  # udpin: the first frame of the FCS pins its address
                    LOGGER.info("FCS pinned at %s", address)
                self._fcs_heard = self._fcs_heard or from_fcs
                self.dispatch_frame(frame)
            self.sync_counters()

    def sync_counters(self) -> None:
        """Copy the codec's and the lossy transport's counts into ``counters``."""
        rx, c = self.codec.rx, self.counters
        c.bad_packets = rx.malformed + rx.unknown
        c.malformed, c.unknown = rx.malformed, rx.unknown
        c.unsigned, c.bad_signature, c.replayed = rx.unsigned, rx.bad_signature, rx.replayed
        if isinstance(self.transport, LossyTransport):
            c.loss_dropped_out, c.loss_dropped_in = self.transport.dropped_out, self.transport.dropped_in

    def dispatch_frame(self, frame: Frame) -> None:
        """Judge one received frame: the entry point for inbound traffic (the per-step answer is read from the
        frame's field values, without building a pymavlink object)."""
        if frame.msgid == mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
            time_usec, controls, mode, _ = frame.fields()
            self._on_actuator_controls(time_usec, controls, mode)
        else:
            self.dispatch(frame.message())

    def dispatch(self, message: Any) -> None:
        """Judge one received pymavlink message (the handlers of :meth:`dispatch_frame`)."""
        kind = message.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self._on_actuator_controls(message.time_usec, message.controls, message.mode)
        elif kind == "COMMAND_LONG":
            self._on_command_long(message)
        else:
            LOGGER.debug("unexpected %s dropped", kind)
            self.counters.unexpected += 1

    def _on_actuator_controls(self, time_usec: int, all_controls: Any, mode: int) -> None:
        values = all_controls[: 2 * self._n]
        if not all(map(math.isfinite, values)):
            LOGGER.debug("non-finite HIL_ACTUATOR_CONTROLS for t=%d us rejected", time_usec)
            self.counters.rejected_nonfinite += 1
            return
        if self.expected_time_usec is not None and time_usec != self.expected_time_usec:
            LOGGER.debug("answer for t=%d us ignored (waiting for %d)", time_usec, self.expected_time_usec)
            self.counters.stale_answers += 1
            return
        if max(map(abs, values)) > 1.0 + CONTROL_CLIP_TOLERANCE:
            self.counters.clipped_controls += 1
        controls = np.array(values, dtype=float)
        armed = bool(mode & ARMED_FLAG)
        if not armed:
            self.counters.disarmed_answers += 1
        self.counters.answers += 1
        controls.flags.writeable = False
        self.answer = ActuatorAnswer(int(time_usec), controls, armed)

    def _on_command_long(self, message: Any) -> None:
        if message.target_system not in (0, PLANT_SYSID) or message.target_component not in (0, PLANT_COMPID):
            LOGGER.debug("COMMAND_LONG for %d/%d dropped", message.target_system, message.target_component)
            self.counters.unexpected += 1
            return
        sender = (message.get_srcSystem(), message.get_srcComponent())
        if message.command != mavlink2.MAV_CMD_INJECT_FAILURE:
            self.counters.commands_unsupported += 1
            self._send_ack(message.command, mavlink2.MAV_RESULT_UNSUPPORTED, *sender)
            return
        target = message.param6
        if not (math.isnan(target) or target == 0.0):
            self.counters.failures_rejected += 1
            LOGGER.warning("INJECT_FAILURE with param6=%r (not physical) denied", target)
            self._send_ack(message.command, mavlink2.MAV_RESULT_DENIED, *sender)
            return
        try:
            request = make_failure_request(
                message.param1, message.param2, message.param3, message.param4, message.param5,
                self._u_min, self._u_max, self._gps_available,
            )
        except FailureRequestError as exc:
            self.counters.failures_rejected += 1
            LOGGER.warning("INJECT_FAILURE rejected: %s", exc)
            self._send_ack(message.command, exc.result, *sender, reason=str(exc))
            return
        self._queue.push(request)
        self.counters.failures_accepted += 1
        LOGGER.info("failure accepted: %s", request)
        self._send_ack(message.command, mavlink2.MAV_RESULT_ACCEPTED, *sender)
