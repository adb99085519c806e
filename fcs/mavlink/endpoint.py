"""One UDP endpoint of the FCS with the wire codec: pinned peer, signing, one parse per datagram, counters.

Framing, signing and decoding are :mod:`plumbing.wire`'s; each UDP datagram is parsed on its own, and what cannot be
used is dropped and counted, never fatal. :class:`MavSocket` pins its peer (docs/decisions/wire.md WIR-11).
"""

from __future__ import annotations

import errno
import logging
import math
import time
from typing import Any, Callable

from plumbing.dialect import mavlink2
from fcs.mavlink.addresses import open_udp, parse_url
from fcs.mavlink.heartbeat import FCS_COMPID, FCS_SYSID, OpenedLink
from fcs.mavlink.telemetry import Outgoing
from plumbing.wire import Codec, message_codec

__all__ = ["MavSocket", "PLANT_SYSID", "PLANT_COMPID", "MAX_PACKED_BYTES", "warm_up"]

LOGGER = logging.getLogger(__name__)

PLANT_SYSID = 1
PLANT_COMPID = mavlink2.MAV_COMP_ID_USER1  # 25
REPIN_SILENCE_S = 1.0  # wall seconds of silence of the pinned peer before a signed frame may re-pin (udpin)
MAX_DATAGRAM = 65535
MAX_ACCEPTED_DATAGRAM = 4096  # bytes: ours pack to MAX_PACKED_BYTES, MAVProxy/QGC send one frame a datagram
MAX_FRAMES_PER_POLL = 32  # the most messages (and datagrams read) of one receive(): a flood waits in the socket
HOT_MESSAGES = (  # the codecs built at start: the simulation link both ways, the per-step ground telemetry
    mavlink2.MAVLink_actuator_output_status_message, mavlink2.MAVLink_odometry_message,
    mavlink2.MAVLink_hil_sensor_message, mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_hil_actuator_controls_message, mavlink2.MAVLink_command_long_message,
    mavlink2.MAVLink_command_ack_message, mavlink2.MAVLink_heartbeat_message, mavlink2.MAVLink_sys_status_message,
    mavlink2.MAVLink_attitude_message, mavlink2.MAVLink_local_position_ned_message,
    mavlink2.MAVLink_position_target_local_ned_message, mavlink2.MAVLink_attitude_target_message,
    mavlink2.MAVLink_debug_vect_message, mavlink2.MAVLink_named_value_int_message,
    mavlink2.MAVLink_named_value_float_message, mavlink2.MAVLink_statustext_message)
RECORD_IDS = frozenset({  # read by field only (no header methods): received as named tuples, not message objects
    mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    mavlink2.MAVLINK_MSG_ID_HIL_SENSOR, mavlink2.MAVLINK_MSG_ID_HIL_GPS})
MAX_PACKED_BYTES = 1400  # several frames per datagram up to this (one step's telemetry fits)


def warm_up() -> int:
    """Build the hot messages' codecs now (:func:`plumbing.wire.message_codec`, one per process): a warm start
    server's children share them instead of building them at each start. Returns how many."""
    for cls in HOT_MESSAGES:
        message_codec(cls.id)
    return len(HOT_MESSAGES)


class MavSocket:
    """One UDP endpoint of the FCS with the wire codec (:mod:`plumbing.wire`; sysid 1, compid 1).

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
        32-byte signing key (:func:`plumbing.keys.load_key`), None for unsigned traffic.
    accept_ids
        (sysid, compid) pairs whose frames are taken; None takes every sender (the ground link).
    opened
        An endpoint already open for ``url`` with its codec (:meth:`fcs.mavlink.heartbeat.BootHeartbeat.take`), taken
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
        else:  # the socket and codec that sent the start-up HEARTBEATs (heartbeat.py): same address, same streams
            self._sock, self.peer = opened.sock, opened.peer
            self.codec = opened.codec
        self.codec.prepare(*HOT_MESSAGES)
        self.codec.prepare_packed()  # the framing kernel loaded now, not in a step's send
        self.accept_ids = accept_ids
        self.received = 0
        self.sent = 0
        self.send_errors = 0
        self.unsent_no_peer = 0
        self.foreign = 0
        self.repins = 0
        self.lost_frames = 0
        self.oversize = 0
        self._last_seq: dict[tuple[int, int], int] = {}
        self._pending: list[Any] = []  # accepted messages beyond one poll's budget, handed on by the next
        self._clock = clock
        self._peer_heard_s = -math.inf

    @property
    def bad_packets(self) -> int:
        """Malformed frames and unknown message ids (every refused frame is in ``codec.rx``)."""
        return self.codec.rx.malformed + self.codec.rx.unknown

    @property
    def rejected(self) -> int:
        """Frames refused: foreign, unsigned, badly signed or replayed (malformed ones not included)."""
        return self.foreign + self.oversize + self.codec.rx.rejected_signing

    @property
    def pending(self) -> bool:
        """Whether accepted messages beyond the last poll's budget wait (the socket may not be readable)."""
        return bool(self._pending)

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
        """Encode (and sign) one ``(cls, values)`` message (:data:`.telemetry.Outgoing`) as its own datagram."""
        self.send_bytes(self.codec.encode_values(*message))

    def send_all(self, messages: list[Outgoing]) -> None:
        """Encode several messages and send them packed into as few datagrams as fit (usually one)."""
        if not messages:
            return
        data, ends = self.codec.encode_packed(messages)
        if len(data) <= MAX_PACKED_BYTES:
            self.send_bytes(data)
            return
        start = end = 0
        for frame_end in ends:
            if end > start and frame_end - start > MAX_PACKED_BYTES:
                self.send_bytes(data[start:end])
                start = end
            end = frame_end
        self.send_bytes(data[start:end])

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

    def receive(self, max_messages: int = MAX_FRAMES_PER_POLL) -> list[Any]:
        """The acceptable messages that have arrived (non-blocking), at most ``max_messages``: the plant's
        per-step messages (:data:`RECORD_IDS`) as named tuples of their fields (:meth:`plumbing.wire.Frame.record`),
        the rest as pymavlink message objects.

        The work of one call is bounded: it stops once ``max_messages`` are in hand (the rest of the last
        datagram waits for the next call, later datagrams in the socket) or ``max_messages`` datagrams were read
        (refused ones too), and a datagram longer than MAX_ACCEPTED_DATAGRAM is dropped unparsed (``oversize``)."""
        out = self._pending[:max_messages]
        del self._pending[:max_messages]
        reads = 0
        while len(out) < max_messages and reads < max_messages:
            reads += 1
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return out
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # ICMP from an earlier send: not an inbound packet
                LOGGER.debug("receive failed: %s", exc)
                return out
            if len(data) > MAX_ACCEPTED_DATAGRAM:
                self.oversize += 1
                continue
            frames = self.codec.parse(data, commit=False)  # streams advance below, for the frames kept
            if self.accept_ids is not None:
                kept = [f for f in frames if (f.sysid, f.compid) in self.accept_ids]
                self.foreign += len(frames) - len(kept)
                frames = kept
            if not frames:
                continue
            now = self._clock()
            new_peer = addr != self.peer
            if new_peer and self.peer is not None and not (
                    self.spec.listen and self.codec.key is not None and now - self._peer_heard_s >= REPIN_SILENCE_S):
                self.foreign += len(frames)
                LOGGER.debug("datagram from %s dropped (peer pinned at %s)", addr, self.peer)
                continue
            frames = [f for f in frames if self.codec.commit(f)]  # every check passed: now the timestamps move
            if not frames:
                continue
            if new_peer:
                if self.peer is None:
                    LOGGER.info("%s: peer pinned at %s:%d", self.url, *addr)
                else:
                    self.repins += 1
                    LOGGER.warning("%s: peer re-pinned from %s:%d to %s:%d by a signed message (the old one silent "
                                   "for %.1f s)", self.url, *self.peer, *addr, now - self._peer_heard_s)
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
        self._pending = out[max_messages:]
        return out[:max_messages]

    def drop_rate_comm(self) -> int:
        """Frames lost (sequence gaps) per 10 000 frames expected, as SYS_STATUS drop_rate_comm."""
        expected = self.received + self.lost_frames
        return 0 if expected == 0 else min(10000, round(10000 * self.lost_frames / expected))

    def report(self) -> dict[str, int]:
        """Every counter of this endpoint by name (exit summary, ``--stats``)."""
        rx = self.codec.rx
        return {"received": self.received, "sent": self.sent, "send_errors": self.send_errors,
                "foreign": self.foreign, "oversize": self.oversize, "repins": self.repins, "lost_frames": self.lost_frames,
                "malformed": rx.malformed, "unknown": rx.unknown, "unsigned": rx.unsigned,
                "bad_signature": rx.bad_signature, "replayed": rx.replayed}
