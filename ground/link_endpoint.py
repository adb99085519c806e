"""The ground-link client: a raw UDP MAVLink endpoint with its own tlog recorder.

The FCS sends its ground link (``udpout``) to ``127.0.0.1:14550 + 20 N`` (docs/architecture.md §5); the ground
station listens there (``udpin``; sysid 255, compid 190) and answers to the address the FCS's packets come from.
It sends a HEARTBEAT at 1 Hz of wall time once the FCS is known.

Only the FCS is heard (sysid 1, compid 1, from the address of its first packet; with a key only packets
signed with it, the signature checked before the replay timestamp: :mod:`plumbing.signing`); what is refused is
counted and never recorded. Everything accepted (every datagram, split into its MAVLink packets) and everything
sent is written to the tlog (:mod:`ground.tlog`) by a receiver thread that does not decode telemetry: a lockstep run at maximum speed
streams many thousands of packets per second. Only the messages the link itself needs (HEARTBEAT, COMMAND_ACK,
PARAM_VALUE, STATUSTEXT) are decoded as they arrive; for the rest the newest raw packet of each kind is kept and
decoded on request (:meth:`LinkEndpoint.latest`). Lost packets are counted from MAVLink sequence gaps.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Callable, Self

from ground.closing import Closing
from ground.link_messages import LinkError, LinkStats, StatusText, StatusTextAssembler
from ground.link_packets import CONTROL_IDS, NAME_SLICES, TIME_BOOT_MS_IDS, U32, is_ready, msgid_of
from plumbing.dialect import mavlink2
from ground.ports import ground_port
from ground.tlog import SequenceTracker, TlogFormatError, TlogWriter, split_packets
from plumbing.signing import Verifier, refresh_timestamp, setup_signing
from plumbing.stop_event import StopEvent

LOG = logging.getLogger(__name__)

GROUND_SYSID = 255
GROUND_COMPID = 190
FCS_SYSID = 1
FCS_COMPID = 1
LOCALHOST = "127.0.0.1"
DEFAULT_RCVBUF_BYTES = 32 << 20
CONTROL_HISTORY = 4096
DRAIN_PERIOD_S = 0.005  # the receiver sleeps this long when the socket is empty (docs/decisions/ground.md GND-10)
CLOSE_DRAIN_S = 2.0  # at close, what is queued is recorded for at most this long (docs/decisions/ground.md GND-38)
_MAVLINK2_MAGIC = 0xFD
_IFLAG_SIGNED = 0x01  # MAVLink 2 incompat_flags: the packet carries a signature
REPIN_SILENCE_S = 1.0  # a signed FCS packet from a new address re-pins only after this much silence of the old
WRONG_KEY_AFTER_S = 1.0
"""wait_fcs gives up this long after it began once FCS heartbeats arrived that fail the signature check (the FCS
heartbeats at 1 Hz: a wrong key is diagnosed within 2 s)."""
WRONG_KEY = "heartbeats arrive but fail the signature check: wrong key?"
UNSIGNED = "heartbeats arrive unsigned: the FCS runs without --key? (this ground link signs and takes signed ones only)"



class LinkEndpoint(Closing):
    """The ground link's endpoint (udpin on 127.0.0.1:14550 + 20 N): its socket, receiver thread and tlog recorder.

    Parameters
    ----------
    instance
        SITL instance number N (ports 14550 + 20 N).
    port
        Explicit listening port (overrides ``instance``).
    tlog_path
        Where to record the tlog; None records nothing.
    rcvbuf_bytes
        Receive buffer requested from the kernel (SO_RCVBUFFORCE when permitted, else SO_RCVBUF).
    heartbeat_period_s
        Period of the ground HEARTBEAT (wall time), sent once the FCS's address is known.
    wall_clock_us
        Source of the tlog timestamps (microseconds since the Unix epoch); injectable for tests.
    key
        32-byte MAVLink 2 signing key (:func:`plumbing.keys.load_key`): everything sent is signed, and only packets
        signed with it are taken (checked before anything else, the signature before the replay timestamp).

    repin_silence_s
        With a key, a signed FCS packet from a new address re-pins only after the pinned one has been silent this
        long (an FCS restarted on a new port); a key holder elsewhere cannot take a live link over.

    Only the FCS (sysid 1, compid 1) is heard, from the address of its first packet. Everything refused is counted
    and never recorded.
    """

    def __init__(
        self,
        *,
        instance: int = 0,
        port: int | None = None,
        tlog_path: str | Path | None = None,
        rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
        heartbeat_period_s: float = 1.0,
        wall_clock_us: Callable[[], int] = lambda: time.time_ns() // 1000,
        key: bytes | None = None,
        repin_silence_s: float = REPIN_SILENCE_S,
    ) -> None:
        if port is None:
            port = ground_port(instance)
        if not isinstance(port, int) or not 1 <= port <= 65535:
            raise ValueError(f"port must be in 1..65535 (got {port!r})")
        if not heartbeat_period_s > 0.0:
            raise ValueError(f"heartbeat_period_s must be > 0 (got {heartbeat_period_s})")
        self.port = port
        self.address = f"{LOCALHOST}:{port}"
        self._tlog_path = Path(tlog_path) if tlog_path is not None else None
        self._rcvbuf_bytes = rcvbuf_bytes
        self._heartbeat_period_s = heartbeat_period_s
        self._wall_clock_us = wall_clock_us
        self._tx_mav = mavlink2.MAVLink(None, srcSystem=GROUND_SYSID, srcComponent=GROUND_COMPID)
        self._rx_mav = mavlink2.MAVLink(None, srcSystem=GROUND_SYSID, srcComponent=GROUND_COMPID)
        self._verifier = Verifier(key) if key is not None else None
        self._repin_silence_s = repin_silence_s
        if key is not None:
            setup_signing(self._tx_mav, key)
        self._foreign = 0
        self._bad_key_heartbeats = 0  # FCS HEARTBEATs refused: signed with another key
        self._unsigned_heartbeats = 0  # FCS HEARTBEATs refused: not signed (this link has a key)
        self._taps: tuple[TlogWriter, ...] = ()  # extra recorders (a station's `record`), beside the tlog
        self._tx_lock = threading.Lock()
        self._cond = threading.Condition()
        self._control: deque[tuple[int, object]] = deque(maxlen=CONTROL_HISTORY)
        self._control_count = 0
        self._latest: dict[tuple[int, bytes], bytes] = {}
        self._statustexts: list[StatusText] = []
        self._text_assembler = StatusTextAssembler()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = StopEvent()  # readable once set: ends the receiver's wait on the socket too
        self._wake = threading.Event()  # ends the receiver's sleep: a waiter came, or close()
        self._waiters = 0  # threads waiting for what the receiver hands over (under _cond): it then waits on the socket
        self._tlog: TlogWriter | None = None
        self._seq = SequenceTracker()
        self._peer: tuple[str, int] | None = None
        self._fcs_signs = False  # a signed FCS packet arrived while this link has no key (for error messages)
        self._fcs_heartbeat: object | None = None
        self._fcs_time_us = 0
        self._fcs_heard_s: float | None = None  # time.monotonic() of the last packet from the FCS
        self._datagrams = 0
        self._bad_datagrams = 0
        self._sent = 0
        self._next_heartbeat_s = 0.0
        self._rx_error: BaseException | None = None
        self._yield_per_datagram = False  # GroundLink.drain_beside_plant: give the core back after each datagram

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Self:
        """Bind the socket, open the tlog and start the receiver thread.

        Raises
        ------
        LinkError
            When the port cannot be bound (e.g. another ground station listens there).
        """
        if self._sock is not None:
            raise LinkError("link already started")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._set_rcvbuf(sock)
            sock.bind((LOCALHOST, self.port))
        except OSError as exc:
            sock.close()
            busy = " (another ground station listens there: vtol-gcs record or status, MAVProxy, QGroundControl?)"
            raise LinkError(f"cannot listen on {self.address}: {exc.strerror or exc}"
                            f"{busy if exc.errno == errno.EADDRINUSE else ''}") from None
        sock.setblocking(False)  # drained by the receiver thread, which sleeps instead of waiting on the socket
        self._sock = sock
        if self._tlog_path is not None:
            self._tlog = TlogWriter(self._tlog_path)
        self._stop.clear()
        self._thread = threading.Thread(target=self._receive_loop, name=f"ground-link-{self.port}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop the receiver thread once it has recorded what is queued in the socket (at most CLOSE_DRAIN_S), close
        the socket and flush the tlog (idempotent)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._tlog is not None:
            self._tlog.close()
        with self._cond:
            self._cond.notify_all()

    def __enter__(self) -> Self:
        return self.start()

    def _set_rcvbuf(self, sock: socket.socket) -> None:
        force = getattr(socket, "SO_RCVBUFFORCE", None)
        if force is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, force, self._rcvbuf_bytes)
                return
            except OSError:
                LOG.debug("SO_RCVBUFFORCE refused; falling back to SO_RCVBUF")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self._rcvbuf_bytes)

    # ------------------------------------------------------------------ state
    @property
    def stats(self) -> LinkStats:
        """Counters so far."""
        return LinkStats(
            datagrams_received=self._datagrams,
            packets_received=self._seq.packets,
            bad_datagrams=self._bad_datagrams,
            packets_sent=self._sent,
            lost_packets=self._seq.lost,
            out_of_order_packets=self._seq.out_of_order,
            tlog_records=self._tlog.records if self._tlog is not None else 0,
            foreign_packets=self._foreign,
            unsigned_packets=self._verifier.rx.unsigned if self._verifier is not None else 0,
            bad_signature_packets=self._verifier.rx.bad_signature if self._verifier is not None else 0,
            replayed_packets=self._verifier.rx.replayed if self._verifier is not None else 0,
        )

    @property
    def fcs_time_s(self) -> float:
        """Newest FCS time seen in telemetry (time_boot_ms of NAMED_VALUE_INT / ATTITUDE / LOCAL_POSITION_NED), s."""
        return self._fcs_time_us * 1e-6

    @property
    def fcs_silent_s(self) -> float | None:
        """Wall seconds since the last packet from the FCS (None before the first)."""
        heard = self._fcs_heard_s
        return None if heard is None else time.monotonic() - heard

    @property
    def fcs_address(self) -> tuple[str, int] | None:
        """Where the FCS's packets come from (None until the first one)."""
        return self._peer

    @property
    def fcs_heartbeat(self) -> object | None:
        """The newest FCS HEARTBEAT message (pymavlink object), None before the first."""
        return self._fcs_heartbeat

    def statustexts(self) -> list[StatusText]:
        """Every STATUSTEXT received so far, oldest first."""
        with self._cond:
            return list(self._statustexts)

    def latest(self, msg_type: str, name: str | None = None) -> object | None:
        """Decode the newest message of ``msg_type`` (e.g. "ATTITUDE"; with ``name`` for NAMED_VALUE_INT and
        DEBUG_VECT, e.g. ("NAMED_VALUE_INT", "CA_ITER")); None if none arrived yet."""
        msgid = msgid_of(msg_type)
        key_name = name.encode("ascii") if name is not None else b""
        if (msgid in NAME_SLICES) != (name is not None):
            raise ValueError(f"{msg_type}: a name is required exactly for NAMED_VALUE_* and DEBUG_VECT")
        key = (msgid, key_name)
        packet = self._latest[key] if key in self._latest else None
        if packet is None:
            return None
        return self._rx_mav.decode(bytearray(packet))

    @property
    def bad_key_heartbeats(self) -> int:
        """FCS HEARTBEATs refused because they are signed with another key (a wrong --key on one side)."""
        return self._bad_key_heartbeats

    @property
    def unsigned_heartbeats(self) -> int:
        """FCS HEARTBEATs refused because they are not signed (this link has a key, the FCS none)."""
        return self._unsigned_heartbeats

    def key_problem(self) -> str | None:
        """Why no FCS heartbeat is taken although some arrive (a wrong or missing key), or None."""
        if self._bad_key_heartbeats:
            return f"{WRONG_KEY} ({self._bad_key_heartbeats} FCS heartbeats on {self.address} signed with another key)"
        if self._unsigned_heartbeats:
            return f"{UNSIGNED} ({self._unsigned_heartbeats} on {self.address})"
        return None

    def add_tap(self, writer: TlogWriter) -> None:
        """Record everything the link records from now on to ``writer`` as well (until :meth:`remove_tap`)."""
        with self._tx_lock:
            self._taps = (*self._taps, writer)

    def remove_tap(self, writer: TlogWriter) -> None:
        """Stop recording to ``writer`` (it is not closed here)."""
        with self._tx_lock:
            self._taps = tuple(tap for tap in self._taps if tap is not writer)

    def raise_if_failed(self) -> None:
        """Re-raise an error that stopped the receiver thread."""
        if self._rx_error is not None:
            raise LinkError(f"ground-link receiver stopped: {self._rx_error}") from self._rx_error

    # ------------------------------------------------------------------ receiving
    def _receive_loop(self) -> None:
        sock = self._sock
        assert sock is not None
        drain_until_s: float | None = None  # once close() asked: what arrived before is still recorded
        try:
            while True:
                if drain_until_s is None:
                    if self._stop.is_set():
                        drain_until_s = time.monotonic() + CLOSE_DRAIN_S
                    else:
                        self._maybe_heartbeat()
                elif time.monotonic() > drain_until_s:
                    return
                try:
                    data, addr = sock.recvfrom(65535)
                except BlockingIOError:
                    if drain_until_s is not None:
                        return
                    if self._waiters:  # someone waits on what arrives (GND-10): hand it over as it comes
                        with self._cond:
                            self._cond.notify_all()
                        select.select([sock, self._stop], [], [], DRAIN_PERIOD_S)
                    else:
                        # empty: sleep rather than wait on the socket, so the FCS's sends never have a waiter to wake
                        self._wake.wait(DRAIN_PERIOD_S)
                        self._wake.clear()
                    continue
                except OSError:
                    if self._stop.is_set():
                        return
                    raise
                self._handle_datagram(data, addr)
                if self._yield_per_datagram:
                    os.sched_yield()
        except BaseException as exc:  # noqa: BLE001 - reported to the caller by raise_if_failed
            LOG.debug("ground-link receiver failed", exc_info=True)  # raise_if_failed reports it
            self._rx_error = exc
            with self._cond:
                self._cond.notify_all()

    def _handle_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """The one dispatch place for everything received on the ground link.

        Per packet: the signature (with a key) before anything else, then the source ids and the pinned address;
        what passes is recorded (one tlog write per datagram), sequence-counted and kept raw (decoded on request),
        or decoded at once for the few messages the link itself needs (:data:`CONTROL_IDS`).
        """
        self._datagrams += 1
        timestamp_us = self._wall_clock_us()
        try:
            packets = split_packets(data)
        except TlogFormatError as exc:
            self._bad_datagrams += 1
            LOG.debug("dropped a datagram from %s: %s", addr, exc)
            return
        verifier = self._verifier
        accepted: list[bytes] = []
        for packet in packets:
            if verifier is not None:
                bad_before = verifier.rx.bad_signature
                screened = verifier.screen(packet)  # its stream moves once every check passed (advance below)
                if screened is None:
                    self._count_refused_heartbeat(packet, verifier.rx.bad_signature > bad_before)
                    continue
            v2 = packet[0] == _MAVLINK2_MAGIC  # else MAVLink 1 (split_packets takes only the two magics)
            if ((packet[5], packet[6]) if v2 else (packet[3], packet[4])) != (FCS_SYSID, FCS_COMPID):
                self._foreign += 1
                continue
            if addr != self._peer:
                if self._peer is not None and (
                        verifier is None or time.monotonic() - self._fcs_heard_s < self._repin_silence_s):
                    # pinned at the FCS's first packet; a signed one re-pins only once the old address is silent
                    self._foreign += 1
                    continue
                if self._peer is not None:
                    LOG.warning("FCS re-pinned from %s to %s by a signed packet", self._peer, addr)
                self._peer = addr
            if verifier is not None:
                verifier.advance(*screened)  # nothing moved a stream since its screen: this packet's is still fresh
            elif v2 and packet[2] & _IFLAG_SIGNED:
                self._fcs_signs = True
            accepted.append(packet)
        if not accepted:
            return
        if self._tlog is not None:
            self._tlog.write_records(timestamp_us, accepted)  # recorded before anything acts on them
        for tap in self._taps:
            tap.write_records(timestamp_us, accepted)
        self._fcs_heard_s = time.monotonic()
        latest = self._latest
        seqs: list[int] = []
        for packet in accepted:
            if packet[0] == _MAVLINK2_MAGIC:
                msgid = packet[7] | (packet[8] << 8) | (packet[9] << 16)
                seqs.append(packet[4])
                payload_offset = 10
            else:
                msgid = packet[5]
                seqs.append(packet[2])
                payload_offset = 6
            if msgid in TIME_BOOT_MS_IDS:
                # MAVLink 2 trims trailing zero bytes: pad before reading time_boot_ms (the first 4 bytes)
                stamp = packet[payload_offset:payload_offset + min(packet[1], 4)]
                time_us = U32.unpack(stamp + bytes(4 - len(stamp)))[0] * 1000
                if time_us > self._fcs_time_us:
                    self._fcs_time_us = time_us
            if msgid in CONTROL_IDS:
                self._seq.observe_all(FCS_SYSID, FCS_COMPID, seqs)  # counted before a waiter is woken
                seqs = []
                self._handle_control(packet, FCS_SYSID, FCS_COMPID)
            elif msgid in NAME_SLICES:
                lo, hi = NAME_SLICES[msgid]
                name = packet[payload_offset + lo:payload_offset + min(hi, packet[1])].rstrip(b"\x00")
                latest[(msgid, name)] = packet
            else:
                latest[(msgid, b"")] = packet
        self._seq.observe_all(FCS_SYSID, FCS_COMPID, seqs)

    def _count_refused_heartbeat(self, packet: bytes, bad_signature: bool) -> None:
        """Count an FCS HEARTBEAT the signature check refused: signed with another key (``bad_signature``), or not
        signed at all (a replayed one counts as neither)."""
        if packet[0] == _MAVLINK2_MAGIC and len(packet) > 9:
            ids, msgid = (packet[5], packet[6]), packet[7] | (packet[8] << 8) | (packet[9] << 16)
            signed = bool(packet[2] & _IFLAG_SIGNED)
        elif len(packet) > 5:
            ids, msgid, signed = (packet[3], packet[4]), packet[5], False
        else:
            return
        if ids != (FCS_SYSID, FCS_COMPID) or msgid != mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
            return
        if not signed:
            self._unsigned_heartbeats += 1
        elif bad_signature:
            self._bad_key_heartbeats += 1

    def _handle_control(self, packet: bytes, sysid: int, compid: int) -> None:
        try:
            msg = self._rx_mav.decode(bytearray(packet))
        except Exception as exc:  # noqa: BLE001 - pymavlink raises MAVError and struct errors
            self._bad_datagrams += 1
            LOG.debug("undecodable control packet: %s", exc)
            return
        msg_type = msg.get_type()
        if msg_type == "HEARTBEAT" and sysid == FCS_SYSID and compid == FCS_COMPID:
            self._fcs_heartbeat = msg
            self._latest[(mavlink2.MAVLINK_MSG_ID_HEARTBEAT, b"")] = packet
        with self._cond:
            if msg_type == "STATUSTEXT":
                whole = self._text_assembler.add((sysid, compid), msg)
                if whole is not None:
                    text = StatusText(wall_time_s=time.time(), severity=int(msg.severity), text=whole)
                    self._statustexts.append(text)
                    LOG.info("FCS: %s", text.text)
            self._control.append((self._control_count, msg))
            self._control_count += 1
            self._cond.notify_all()

    def _maybe_heartbeat(self) -> None:
        now_s = time.monotonic()
        if now_s < self._next_heartbeat_s or self._peer is None:
            return
        self._next_heartbeat_s = now_s + self._heartbeat_period_s
        self.send(
            mavlink2.MAVLink_heartbeat_message(
                type=mavlink2.MAV_TYPE_GCS,
                autopilot=mavlink2.MAV_AUTOPILOT_INVALID,
                base_mode=0,
                custom_mode=0,
                system_status=mavlink2.MAV_STATE_ACTIVE,
                mavlink_version=3,
            )
        )

    # ------------------------------------------------------------------ waiting
    def _mark(self) -> int:
        with self._cond:
            return self._control_count

    def _wait_control(self, predicate: Callable[[object], bool], since: int, timeout_s: float) -> object | None:
        """The first control message received at or after mark ``since`` that satisfies ``predicate``."""
        deadline = time.monotonic() + timeout_s
        with self._waiting():
            while True:
                self.raise_if_failed()
                for index, msg in self._control:
                    if index >= since and predicate(msg):
                        return msg
                since = max(since, self._control_count)
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._sock is None:
                    return None
                self._cond.wait(remaining)

    @contextlib.contextmanager
    def _waiting(self) -> Iterator[None]:
        """Hold ``_cond`` as a waiter: meanwhile the receiver waits on the socket instead of sleeping, and notifies
        after each burst it has handled (GND-10)."""
        with self._cond:
            self._waiters += 1
            self._wake.set()
            try:
                yield
            finally:
                self._waiters -= 1

    def wait_fcs(self, timeout_s: float = 5.0) -> object:
        """Wait for a HEARTBEAT of the FCS (sysid 1, compid 1) that says it is ready: any system_status but
        MAV_STATE_BOOT (the FCS announces itself with BOOT while it starts, :mod:`fcs.heartbeat`).

        FCS heartbeats that fail the signature check end the wait early, :data:`WRONG_KEY_AFTER_S` after it began
        (or at ``timeout_s`` if sooner), with :meth:`key_problem` as the reason.

        Raises
        ------
        LinkError
            "no FCS heartbeat on 127.0.0.1:PORT within T s" (or "... the FCS is still starting" after BOOT ones),
            or "heartbeats arrive but fail the signature check: wrong key? (...)".
        """
        if is_ready(self._fcs_heartbeat):
            return self._fcs_heartbeat
        start = time.monotonic()
        deadline = start + timeout_s
        while True:
            msg = self._wait_control(
                lambda m: m.get_type() == "HEARTBEAT"
                and m.get_srcSystem() == FCS_SYSID
                and m.get_srcComponent() == FCS_COMPID
                and is_ready(m),
                0,
                min(0.1, max(deadline - time.monotonic(), 0.0)),
            )
            if msg is not None:
                return msg
            now = time.monotonic()
            problem = self.key_problem()
            if problem is not None and (now - start >= WRONG_KEY_AFTER_S or now >= deadline):
                raise LinkError(problem)
            if now >= deadline or self._sock is None:
                break
        booting = " (the FCS is still starting: its HEARTBEAT says MAV_STATE_BOOT)" if self._fcs_heartbeat else ""
        raise LinkError(f"no FCS heartbeat on {self.address} within {timeout_s:g} s{booting}")

    def wait_until(self, condition: Callable[[], bool], timeout_s: float, poll_s: float = 0.02) -> bool:
        """Until ``condition`` (of what the receiver has handled) is true or ``timeout_s`` passes; its last value. It
        is looked at again as the receiver hands each burst over (a waiter makes it wait on the socket, GND-10), and
        at least every ``poll_s``; False at once once the link is closed."""
        deadline = time.monotonic() + timeout_s
        with self._waiting():
            while True:
                self.raise_if_failed()
                if condition():
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self._sock is None:
                    return False
                self._cond.wait(min(remaining, poll_s))

    # ------------------------------------------------------------------ sending
    def send(self, msg: object) -> None:
        """Pack ``msg`` (a pymavlink message) as sysid 255 / compid 190, send it to the FCS, record it.

        Raises
        ------
        LinkError
            When the FCS's address is not known yet (no packet received from it).
        """
        peer = self._peer
        sock = self._sock
        if peer is None or sock is None:
            raise LinkError(f"no FCS heartbeat on {self.address} yet: nowhere to send {msg.get_type()}")
        with self._tx_lock:
            if self._verifier is not None:
                refresh_timestamp(self._tx_mav)  # the signing clock follows the wall clock (a long-lived station)
            packet = bytes(msg.pack(self._tx_mav))
            self._tx_mav.seq = (self._tx_mav.seq + 1) % 256
            sock.sendto(packet, peer)
            self._sent += 1
            if self._tlog is not None or self._taps:
                stamp_us = self._wall_clock_us()
                if self._tlog is not None:
                    self._tlog.write(stamp_us, packet)
                for tap in self._taps:
                    tap.write(stamp_us, packet)

