"""Telemetry log (``.tlog``) writing and reading, and cheap MAVLink framing.

A ``.tlog`` (docs/architecture.md §5) is a sequence of records, each an 8-byte big-endian timestamp in microseconds
(wall clock, Unix epoch) followed by one raw MAVLink packet, so pymavlink's ``mavlogdump.py`` and
``mavutil.mavlink_connection(path)`` read it. pymavlink's ``setup_logfile`` does not log UDP links, so the
ground station records every datagram it receives and every packet it sends through this module.

Framing is done here without decoding payloads: a packet's length, sequence number, source and message id
come from its header (MAVLink 1: magic 0xFE, 6-byte header; MAVLink 2: magic 0xFD, 10-byte header, optional
13-byte signature), which is cheap enough for the many thousands of packets per second of a lockstep run at
maximum speed. Payload decoding is left to the consumers that need it.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path
from typing import BinaryIO, Iterator, NamedTuple, Sequence

from ground.closing import Closing

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
TIMESTAMP = struct.Struct(">Q")
WRITE_BUFFER_BYTES = 1 << 20
FLUSH_INTERVAL_S = 0.5  # longest a record waits in the buffer: a killed run loses at most this much tlog


class TlogFormatError(ValueError):
    """A ``.tlog`` file or a datagram that is not a sequence of whole MAVLink packets."""

    def __init__(self, where: str, offset: int, reason: str) -> None:
        super().__init__(f"{where}: byte {offset}: {reason}")
        self.where = where
        self.offset = offset
        self.reason = reason


class PacketHeader(NamedTuple):
    """The header fields of one MAVLink packet (no payload decoding; a named tuple: cheap to make per packet)."""

    version: int      # 1 or 2
    length: int       # whole packet, bytes (header + payload + CRC [+ signature])
    seq: int
    sysid: int
    compid: int
    msgid: int
    payload_offset: int
    payload_length: int


def parse_header(buf: bytes, offset: int = 0, origin: int = 0) -> PacketHeader:
    """Parse the MAVLink header at ``buf[offset:]`` (``payload_offset`` counted from ``buf[origin]``).

    Raises
    ------
    TlogFormatError
        When the bytes there are not the start of a whole MAVLink packet.
    """
    available = len(buf) - offset
    if available < 1:
        raise TlogFormatError("packet", offset, "no bytes left")
    magic = buf[offset]
    if magic == MAGIC_V2:
        if available < HEADER_LEN_V2:
            raise TlogFormatError("packet", offset, f"truncated MAVLink 2 header ({available} bytes)")
        version, header_length, seq_at = 2, HEADER_LEN_V2, offset + 4
        signed = bool(buf[offset + 2] & IFLAG_SIGNED)
        trailer_length = CRC_LEN + (SIGNATURE_LEN if signed else 0)
        msgid = buf[offset + 7] | (buf[offset + 8] << 8) | (buf[offset + 9] << 16)
    elif magic == MAGIC_V1:
        if available < HEADER_LEN_V1:
            raise TlogFormatError("packet", offset, f"truncated MAVLink 1 header ({available} bytes)")
        version, header_length, seq_at = 1, HEADER_LEN_V1, offset + 2
        trailer_length = CRC_LEN
        msgid = buf[offset + 5]
    else:
        raise TlogFormatError("packet", offset, f"not a MAVLink magic byte (0x{magic:02X})")
    payload_length = buf[offset + 1]
    header = PacketHeader(
        version=version,
        length=header_length + payload_length + trailer_length,
        seq=buf[seq_at],
        sysid=buf[seq_at + 1],
        compid=buf[seq_at + 2],
        msgid=msgid,
        payload_offset=offset - origin + header_length,
        payload_length=payload_length,
    )
    if header.length > available:
        raise TlogFormatError("packet", offset, f"truncated packet ({available} of {header.length} bytes)")
    return header


def split_datagram(data: bytes) -> list[tuple[PacketHeader, bytes]]:
    """Split one UDP datagram into its MAVLink packets (usually exactly one).

    Returns
    -------
    list of (header, packet)
        Each packet's bytes with its parsed header (offsets relative to the packet's first byte).

    Raises
    ------
    TlogFormatError
        When the datagram is not a whole number of MAVLink packets (nothing is returned then).
    """
    return [(parse_header(packet), packet) for packet in split_packets(data)]


def split_packets(data: bytes) -> list[bytes]:
    """The MAVLink packets of one UDP datagram, as bytes, framed from their headers' lengths only (the receiver's
    per-datagram path: no header object is made; :func:`split_datagram` gives the headers too).

    Raises
    ------
    TlogFormatError
        When the datagram is not a whole number of MAVLink packets (nothing is returned then).
    """
    size = len(data)
    if size == 0:
        raise TlogFormatError("datagram", 0, "empty datagram")
    packets: list[bytes] = []
    offset = 0
    while offset < size:
        magic = data[offset]
        available = size - offset
        if magic == MAGIC_V2 and available >= HEADER_LEN_V2:
            length = HEADER_LEN_V2 + data[offset + 1] + CRC_LEN + (SIGNATURE_LEN if data[offset + 2] & IFLAG_SIGNED else 0)
        elif magic == MAGIC_V1 and available >= HEADER_LEN_V1:
            length = HEADER_LEN_V1 + data[offset + 1] + CRC_LEN
        else:
            parse_header(data, offset)  # raises, naming what is wrong
            raise AssertionError("unreachable")  # pragma: no cover
        if length > available:
            raise TlogFormatError("datagram", offset, f"truncated packet ({available} of {length} bytes)")
        packets.append(bytes(data[offset:offset + length]))
        offset += length
    return packets


class SequenceTracker:
    """Count lost packets from MAVLink sequence-number gaps, per source (sysid, compid).

    A gap of g (1 <= g <= 128) between consecutive packets of one source counts g lost packets. A jump
    "backwards" (a gap above 128 modulo 256) is counted as out of order or duplicate, not as 200-odd losses:
    on loopback UDP that only happens when a source restarts. Bursts of more than 128 consecutive lost packets
    of one source are therefore under-counted; the step-gap count of the analysis catches those.
    """

    def __init__(self) -> None:
        self._last_seq: dict[tuple[int, int], int] = {}
        self.lost = 0
        self.out_of_order = 0
        self.packets = 0

    def observe(self, sysid: int, compid: int, seq: int) -> int:
        """Account one packet; return the number of packets found lost just before it."""
        return self.observe_all(sysid, compid, (seq,))

    def observe_all(self, sysid: int, compid: int, seqs: Sequence[int]) -> int:
        """Account packets of one source, in order (a datagram's: one call); return the packets found lost."""
        if not seqs:
            return 0
        key = (sysid, compid)
        last = self._last_seq.get(key)
        found = 0
        for seq in seqs:
            if last is not None:
                gap = (seq - last - 1) & 0xFF
                if gap > 128:
                    self.out_of_order += 1
                else:
                    found += gap
            last = seq  # the first packet of a source has no gap to count
        self._last_seq[key] = last
        self.packets += len(seqs)
        self.lost += found
        return found


class TlogWriter(Closing):
    """Append-only ``.tlog`` writer, safe to call from several threads.

    Records are buffered (1 MiB) and written in the caller's thread, at the latest ``flush_interval_s`` (on the
    monotonic clock) after the first record of the buffer, so a process killed mid-run leaves all but the last
    fraction of a second on disk; :meth:`close` flushes.
    """

    def __init__(self, path: str | Path, flush_interval_s: float = FLUSH_INTERVAL_S) -> None:
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "wb", buffering=WRITE_BUFFER_BYTES)  # noqa: SIM115
        self._lock = threading.Lock()
        self.records = 0
        self._closed = False
        self._flush_interval_s = flush_interval_s
        self._flush_due_s: float | None = None

    def write(self, timestamp_us: int, packet: bytes) -> None:
        """Write one record: 8-byte big-endian ``timestamp_us`` then the raw packet bytes."""
        self.write_records(timestamp_us, (packet,))

    def write_records(self, timestamp_us: int, packets: Sequence[bytes]) -> None:
        """Write one record per packet, all with the same ``timestamp_us`` (the packets of one datagram), in one
        buffered write."""
        if timestamp_us < 0:
            raise ValueError(f"timestamp_us must be >= 0 (got {timestamp_us})")
        if not packets:
            return
        stamp = TIMESTAMP.pack(timestamp_us)
        data = stamp + stamp.join(packets)
        with self._lock:
            if self._closed:
                raise ValueError(f"{self.path}: write after close")
            self._file.write(data)
            self.records += len(packets)
            now_s = time.monotonic()
            if self._flush_due_s is None:
                self._flush_due_s = now_s + self._flush_interval_s
            elif now_s >= self._flush_due_s:
                self._flush_due_s = None
                self._file.flush()

    def flush(self) -> None:
        """Push buffered records to the file."""
        with self._lock:
            if not self._closed:
                self._file.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._file.close()


class TlogRecord(NamedTuple):
    """One ``.tlog`` record: wall-clock timestamp and one raw MAVLink packet with its parsed header."""

    timestamp_us: int
    packet: bytes
    header: PacketHeader


def iter_tlog(path: str | Path) -> Iterator[TlogRecord]:
    """Read a ``.tlog`` record by record.

    Raises
    ------
    TlogFormatError
        At the first record that is not a timestamp followed by a whole MAVLink packet (the message names the
        file and the byte offset).
    """
    path = Path(path)
    yield from iter_records(path.read_bytes(), str(path))


def iter_records(data: bytes, where: str, offset: int = 0) -> Iterator[TlogRecord]:
    """The records of a tlog's bytes from ``offset`` on (:func:`iter_tlog`; an error names ``where``)."""
    size = len(data)
    while offset < size:
        if size - offset < TIMESTAMP.size + 1:
            raise TlogFormatError(where, offset, "truncated record")
        (timestamp_us,) = TIMESTAMP.unpack_from(data, offset)
        start = offset + TIMESTAMP.size
        try:
            header = parse_header(data, start, start)  # payload offset from the packet's own first byte
        except TlogFormatError as exc:
            raise TlogFormatError(where, start, exc.reason) from None
        packet = data[start:start + header.length]
        yield TlogRecord(timestamp_us, packet, header)
        offset = start + header.length
