"""MAVLink 2 on the wire for the FCS and the plant: framing, signing and a codec built from pymavlink's message
tables.

Why and where (docs/decisions/wire.md WIR-19): pymavlink's ``MAVLink`` object parses a byte
stream one character at a time and records a signed stream's timestamp before it checks the signature; this
module frames whole UDP datagrams, checks the CRC, then the signature, and only then the stream's timestamp.
Every message is encoded and decoded with the tables pymavlink generates for it (``unpacker`` -- its
``struct.Struct`` --, ``orders``, ``lengths``, ``crc_extra``, ``fieldnames``), so the bytes on the wire are
pymavlink's (tests check both directions, signed and unsigned).

API (key files and signing timestamps: :mod:`plumbing.keys`; the ground station's check of whole packets, which
needs no codec: :mod:`plumbing.signing`):

- ``Codec(sysid, compid, key=None, link_id=0)``: ``encode(cls, *values)`` / ``encode_values(cls, values)`` /
  ``pack(message)`` -> one frame (``bytes``; sequence number and signing timestamp advance by one);
  ``encode_all([(cls, values), ...])`` -> the frames of several (the signing clock read once, WIR-24);
  ``encode_packed(...)`` -> the same joined, with each frame's end (batches of 4 or more framed by one compiled
  call: :mod:`plumbing.frame_batch`); ``parse(datagram) -> list[Frame]``, everything
  rejected is counted in ``codec.rx`` (:class:`RxCounters`). Replay rules as MAVLink's signing specification
  gives them: a stream's timestamp advances only for a frame that passed every check, so an endpoint that also
  judges the sender's address and ids parses with ``commit=False`` and calls ``commit(frame)`` for each frame it
  keeps; a new stream is taken only with a timestamp at most one minute behind the local signing clock (the wall
  clock, never behind the last timestamp used); at most MAX_STREAMS streams are remembered. The per-step paths encode from values (each message's
  precompiled ``struct`` packer, :attr:`MessageCodec.pack_values`): no pymavlink message object is built.
- ``Frame``: header fields, ``fields()`` (values in pymavlink's constructor order), ``record()`` (the same as a
  named tuple with ``get_type()``: the cheap view of the hot paths) and ``message()`` (a pymavlink message object).
"""

from __future__ import annotations

from hashlib import sha256
import operator
import struct
import time
from collections import namedtuple
from dataclasses import dataclass
from itertools import accumulate
from typing import Any, Callable, Iterable

from plumbing.dialect import mavlink2
from plumbing.frame_batch import BatchFramer
from plumbing.keys import mavutil_timestamp
from plumbing.signing import SigningTally, fresh_timestamp

__all__ = ["RxCounters", "Frame", "Codec", "MessageCodec", "crc16", "message_codec"]

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
IFLAG_SIGNED = 0x01
HEADER_V2_LEN = 10
HEADER_V1_LEN = 6
SIGNATURE_LEN = 13
_HEADER_V2_CORE = struct.Struct("<BBBB")  # length, incompat flags, compat flags, sequence (after the magic byte)
_MAGIC_V2_BYTE = bytes((MAGIC_V2,))
_CRC = struct.Struct("<H")
_STAMP_MASK = (1 << 48) - 1  # the signing timestamp's 6 bytes on the wire
PACKED_MIN_FRAMES = 4  # encode_packed: smaller batches are framed by encode_all (faster for them, WIR-24)

try:  # fastcrc (a declared dependency) is the C CRC pymavlink also uses when present
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx

    _crc = _mcrf4xx  # (data, initial value): the hot paths call it directly

    def crc16(data: bytes) -> int:
        """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``."""
        return _mcrf4xx(data, 0xFFFF)
except ImportError:  # pragma: no cover - the same answer, slower
    from pymavlink.generator.mavcrc import x25crc_slow

    def crc16(data: bytes) -> int:
        """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``."""
        return x25crc_slow(data).crc

    def _crc(data: bytes, initial: int) -> int:  # noqa: ARG001 - MAVLink's initial value is always 0xFFFF
        return x25crc_slow(data).crc


@dataclass
class RxCounters(SigningTally):
    """What a :class:`Codec` dropped while parsing (per link)."""

    datagrams: int = 0
    frames: int = 0
    malformed: int = 0      # truncated frames, bytes that are no frame, CRC errors
    unknown: int = 0        # message ids the dialect does not know (CRC cannot be checked)
    unsigned: int = 0       # a key is set and the frame carries no signature (MAVLink 1 included)
    bad_signature: int = 0
    replayed: int = 0       # a valid signature whose timestamp is not newer than its stream's (or, for a new
    #                         stream, more than one minute behind the local signing clock)
    streams_full: int = 0   # a valid signature opening a stream beyond MAX_STREAMS


class Frame:
    """One accepted MAVLink frame: header fields, the (zero-padded) payload and the raw bytes."""

    __slots__ = ("msgid", "seq", "sysid", "compid", "signed", "raw", "payload", "codec")

    def __init__(self, msgid: int, seq: int, sysid: int, compid: int, signed: bool, raw: bytes,
                 payload: bytes, codec: "MessageCodec") -> None:
        self.msgid = msgid
        self.seq = seq
        self.sysid = sysid
        self.compid = compid
        self.signed = signed
        self.raw = raw
        self.payload = payload
        self.codec = codec

    @property
    def name(self) -> str:
        """The message name (``"ODOMETRY"``)."""
        return self.codec.name

    def fields(self) -> tuple[Any, ...]:
        """The field values in pymavlink's constructor order (``fieldnames``)."""
        return self.codec.decode(self.payload)

    def record(self) -> Any:
        """The fields as a named tuple (``record.time_usec``, ``record.get_type()``): what the hot paths read
        instead of a pymavlink message object (no header methods; use :meth:`message` for those)."""
        return self.codec.record_type._make(self.codec.decode(self.payload))

    def message(self) -> Any:
        """The pymavlink message object (``get_type``, ``get_srcSystem``... work as after pymavlink's decode)."""
        msg = self.codec.cls(*self.fields())
        msg._header = mavlink2.MAVLink_header(self.msgid, IFLAG_SIGNED if self.signed else 0, 0,
                                              len(self.payload), self.seq, self.sysid, self.compid)
        msg._signed = self.signed
        return msg


def _record_type(cls: type) -> type:
    """A named tuple of ``cls``'s fields (constructor order) whose ``get_type()`` is the message name."""
    base = namedtuple(cls.msgname.title().replace("_", "") + "Fields", cls.fieldnames, rename=True)  # type: ignore[misc]
    name = cls.msgname
    return type(base.__name__, (base,), {"__slots__": (), "get_type": lambda self: name})


class MessageCodec:
    """Encoder and decoder of one message class, from the tables pymavlink generated for it.

    ``encode(*values)`` takes the values in pymavlink's constructor order (``cls.fieldnames``; arrays as
    sequences, char arrays as bytes) and returns the payload as pymavlink sends it (MAVLink 2: trailing
    zero bytes trimmed, at least one byte). ``decode(payload)`` is the inverse (char arrays stripped of
    trailing NULs, arrays as tuples).
    """

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.name: str = cls.msgname
        self.msgid: int = cls.id
        self.crc_extra: int = cls.crc_extra
        self.struct: struct.Struct = cls.unpacker
        self.size: int = cls.unpacker.size
        lengths = list(cls.lengths)                    # struct items per wire-ordered field
        starts = [sum(lengths[:j]) for j in range(len(lengths))]
        wire_to_field = [0] * len(cls.orders)          # orders[i] = wire position of fieldnames[i]
        for i, j in enumerate(cls.orders):
            wire_to_field[j] = i
        self._arrays = tuple(lengths[j] > 1 for j in range(len(lengths)))
        self._wire_to_field = tuple(wire_to_field)
        self._gather = tuple((starts[j], lengths[j]) for j in cls.orders)
        self._strings = tuple(i for i, kind in enumerate(cls.fieldtypes) if kind == "char")
        self._getter: Callable[[Any], tuple[Any, ...]] | None = None
        self.record_type = _record_type(cls)
        # what the frame of this message needs besides the payload: its id (3 bytes) and the CRC extra byte
        self.msgid_bytes = bytes((self.msgid & 0xFF, (self.msgid >> 8) & 0xFF, self.msgid >> 16))
        self.crc_extra_byte = bytes((self.crc_extra,))
        self.pack_values: Callable[[tuple[Any, ...]], bytes] = self._packer()
        self._from_wire = self._unpacker()

    def _packer(self) -> Callable[[tuple[Any, ...]], bytes]:
        """The payload packer of this message: values (constructor order) -> struct-packed, wire order, untrimmed.

        One precompiled ``struct`` call per message: a function generated once per message class that passes the
        values in wire order, each array spread in place (``pack(v[2], v[0], *v[1])``), so no list is built per call.
        """
        args = ", ".join(f"*v[{field}]" if is_array else f"v[{field}]"
                         for field, is_array in zip(self._wire_to_field, self._arrays))
        namespace: dict[str, Any] = {"pack": self.struct.pack}
        exec(f"def pack_values(v):\n    return pack({args})\n", namespace)  # noqa: S102 - generated from the tables
        return namespace["pack_values"]  # type: ignore[no-any-return]

    def encode(self, *values: Any) -> bytes:
        """Payload bytes of the message with these field values (constructor order)."""
        payload = self.pack_values(values)
        return payload.rstrip(b"\x00") or payload[:1]

    def values_of(self, message: Any) -> tuple[Any, ...]:
        """A message object's field values (constructor order) as pymavlink packs them: char arrays from the
        raw bytes pymavlink keeps beside their text (``_<name>_raw``) when it does, else encoded as ASCII."""
        if self._getter is None:
            names = [f"_{n}_raw" if i in self._strings and hasattr(message, f"_{n}_raw") else n
                     for i, n in enumerate(self.cls.fieldnames)]
            getter = operator.attrgetter(*names)
            self._getter = getter if len(names) > 1 else (lambda m: (getter(m),))
        values = self._getter(message)
        if self._strings:
            values = tuple(v.encode("ascii") if isinstance(v, str) else v for v in values)
        return values

    def decode(self, payload: bytes) -> tuple[Any, ...]:
        """Field values (constructor order) of a payload (shorter ones are zero-padded, longer cut)."""
        size = self.size
        if len(payload) != size:
            payload = (payload + bytes(size - len(payload))) if len(payload) < size else payload[:size]
        return self._from_wire(self.struct.unpack(payload))

    def _unpacker(self) -> Callable[[tuple[Any, ...]], tuple[Any, ...]]:
        """The inverse of :meth:`_packer`: the unpacked struct items (wire order) -> the field values (constructor
        order; arrays as tuples, char arrays stripped of trailing NULs), one generated tuple expression per message."""
        items = []
        for i, (start, n) in enumerate(self._gather):
            item = f"t[{start}]" if n == 1 else f"t[{start}:{start + n}]"
            items.append(item + ".rstrip(b'\\x00')" if i in self._strings else item)
        namespace: dict[str, Any] = {}
        exec(f"def from_wire(t):\n    return ({', '.join(items)},)\n", namespace)  # noqa: S102 - from the tables
        return namespace["from_wire"]  # type: ignore[no-any-return]


_MESSAGE_CODECS: dict[int, MessageCodec] = {}


def message_codec(msgid: int) -> MessageCodec | None:
    """The process's one :class:`MessageCodec` of ``msgid``, built on first use and shared by every :class:`Codec`
    (a codec holds no per-link state; a warm start server builds the hot ones, so its children do not: the FCS built
    34 at each start, ~10 ms of CPU); None for an id the dialect lacks."""
    c = _MESSAGE_CODECS.get(msgid)
    if c is None:
        cls = mavlink2.mavlink_map.get(msgid)
        if cls is None:
            return None
        c = _MESSAGE_CODECS[msgid] = MessageCodec(cls)
    return c


class Codec:
    """Frames, signs and parses MAVLink 2 for one endpoint (source ``sysid``/``compid``).

    Parameters
    ----------
    sysid, compid
        Source ids of every frame sent.
    key
        32-byte signing key (:func:`plumbing.keys.load_key`), or None for unsigned traffic. With a key every frame
        sent is signed, and every frame received must carry a valid signature whose timestamp is newer than the
        last one of its (sysid, compid, link id) stream (a new stream: at most one minute behind
        :meth:`local_timestamp`).
    link_id
        Signing link id of the frames sent.
    wall_s
        Wall clock (seconds since the Unix epoch) of the signing timestamps (mavutil's rule); injectable for tests.
    """

    def __init__(self, sysid: int, compid: int, key: bytes | None = None, link_id: int = 0,
                 wall_s: Callable[[], float] = time.time) -> None:
        if key is not None and len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes (got {len(key)})")
        self.sysid = sysid
        self.compid = compid
        self.key = key
        self.link_id = link_id
        self.seq = 0
        self._wall_s = wall_s
        self.timestamp = mavutil_timestamp(wall_s())  # the least timestamp the next signed frame may carry
        self.rx = RxCounters()
        self._streams: dict[tuple[int, int, int], int] = {}
        self._codecs: dict[int, MessageCodec] = {}
        self._senders: dict[type, tuple[Callable[[tuple[Any, ...]], bytes], bytes, bytes]] = {}
        self._ids = bytes((sysid, compid))
        self._incompat_flags = IFLAG_SIGNED if key is not None else 0
        self._keyed = sha256(key) if key is not None else None  # copied per frame signed: the key hashed in once
        self._batch: BatchFramer | bool | None = None  # encode_packed's compiled framer (False: none here)

    def codec(self, msgid: int) -> MessageCodec | None:
        """The :class:`MessageCodec` of ``msgid`` (:func:`message_codec`), None for an id the dialect lacks."""
        c = self._codecs.get(msgid)
        if c is None:
            c = message_codec(msgid)
            if c is None:
                return None
            self._codecs[msgid] = c
        return c

    def prepare(self, *classes: type) -> None:
        """Build the :class:`MessageCodec` of these message classes now (the hot ones), not on first use."""
        for cls in classes:
            self.codec(cls.id)

    # ------------------------------------------------------------------ sending

    def encode(self, cls: type, *values: Any) -> bytes:
        """One frame of message class ``cls`` (e.g. ``mavlink2.MAVLink_odometry_message``) with these field
        values in its constructor order; signed when there is a key."""
        return self.encode_values(cls, values)

    def encode_values(self, cls: type, values: tuple[Any, ...]) -> bytes:
        """:meth:`encode` with the field values as one tuple (constructor order): no message object is built."""
        c = self._codecs.get(cls.id) or self.codec(cls.id)
        assert c is not None
        payload = c.pack_values(values)
        return self.frame(c, payload.rstrip(b"\x00") or payload[:1])

    def encode_all(self, messages: Iterable[tuple[type, tuple[Any, ...]]]) -> list[bytes]:
        """The frames of several ``(cls, values)`` messages, in order: the bytes and sequence numbers of
        :meth:`encode_values` called on each in turn, and its signing timestamps while the clock stands still (a
        batch reads the clock once, then + 1 a frame: docs/decisions/wire.md WIR-24). One loop, the per-frame
        lookups hoisted: per class, its packer and the frame's constant bytes are looked up once (:meth:`_sender`)."""
        out: list[bytes] = []
        append = out.append
        senders = self._senders
        header = _HEADER_V2_CORE.pack
        crc_pack = _CRC.pack
        flags = self._incompat_flags
        keyed = self._keyed
        link = bytes((self.link_id,))
        seq = self.seq
        timestamp = self.local_timestamp() if keyed is not None else self.timestamp  # read once a batch (WIR-24)
        for cls, values in messages:
            pack_values, ids, crc_extra = senders.get(cls) or self._sender(cls)
            payload = pack_values(values)
            payload = payload.rstrip(b"\x00") or payload[:1]
            core = header(len(payload), flags, 0, seq) + ids + payload
            seq = (seq + 1) & 0xFF
            frame = _MAGIC_V2_BYTE + core + crc_pack(_crc(core + crc_extra, 0xFFFF))
            if keyed is not None:
                frame += link + (timestamp & _STAMP_MASK).to_bytes(6, "little")
                timestamp += 1
                signature = keyed.copy()  # sha256(key + frame)
                signature.update(frame)
                frame += signature.digest()[:6]
            append(frame)
        self.seq = seq
        self.timestamp = timestamp
        return out

    def prepare_packed(self) -> None:
        """Load :meth:`encode_packed`'s compiled framer now (numba's cache: a few ms; a compile when it is not
        there), not in the first step's send."""
        if self._batch is None:
            self._batch = BatchFramer.for_codec(self)

    def encode_packed(self, messages: list[tuple[type, tuple[Any, ...]]]) -> tuple[bytes, list[int]]:
        """The frames of several messages as one byte string (one datagram's worth) and where each frame ends in
        it: the bytes of ``b"".join(encode_all(messages))``, framed in one compiled call when numba is there and
        the batch has at least PACKED_MIN_FRAMES messages (:mod:`plumbing.frame_kernel`,
        :class:`plumbing.frame_batch.BatchFramer`)."""
        if len(messages) >= PACKED_MIN_FRAMES:  # fewer: the interpreted path is the faster (WIR-24)
            if self._batch is None:  # not prepared ahead (MavSocket prepares it when it opens)
                self.prepare_packed()
            packed = self._batch.encode(messages) if self._batch else None  # False: no kernels here
            if packed is not None:
                return packed
        frames = self.encode_all(messages)
        return b"".join(frames), list(accumulate(map(len, frames)))

    def _sender(self, cls: type) -> tuple[Callable[[tuple[Any, ...]], bytes], bytes, bytes]:
        """What :meth:`encode_all` needs of ``cls``: its packer, the frame's ids and message id, its CRC extra byte."""
        c = self._codecs.get(cls.id) or self.codec(cls.id)
        assert c is not None
        sender = self._senders[cls] = (c.pack_values, self._ids + c.msgid_bytes, c.crc_extra_byte)
        return sender

    def pack(self, message: Any) -> bytes:
        """One frame of a pymavlink message object (fresh sequence number and signature)."""
        c = self.codec(type(message).id)
        assert c is not None
        return self.frame(c, c.encode(*c.values_of(message)))

    def frame(self, c: MessageCodec, payload: bytes) -> bytes:
        """Header + payload + CRC (+ signature) of one frame (the same bytes as :meth:`encode_all`'s loop)."""
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        core = _HEADER_V2_CORE.pack(len(payload), self._incompat_flags, 0, seq) + self._ids + c.msgid_bytes + payload
        out = _MAGIC_V2_BYTE + core + _CRC.pack(_crc(core + c.crc_extra_byte, 0xFFFF))
        if self._keyed is None:
            return out
        stamp = self.local_timestamp()
        out += bytes((self.link_id,)) + (stamp & _STAMP_MASK).to_bytes(6, "little")
        self.timestamp = stamp + 1
        signature = self._keyed.copy()  # sha256(key + frame)
        signature.update(out)
        return out + signature.digest()[:6]

    def local_timestamp(self) -> int:
        """The local signing clock: 10 us units since 2015-01-01 from the wall clock, never behind the last
        timestamp used (MAVLink's signing specification); a batch's first frame takes it, the next ones + 1 each
        (docs/decisions/wire.md WIR-24)."""
        return max(self.timestamp, mavutil_timestamp(self._wall_s()))

    # ------------------------------------------------------------------ receiving

    def parse(self, data: bytes, commit: bool = True) -> list[Frame]:
        """Every acceptable frame of one UDP datagram, in order; the rest is dropped and counted in ``rx``.

        A truncated or corrupt frame costs only the rest of its own datagram, never the next datagram. With
        ``commit=False`` no stream's timestamp moves: the caller judges the frames further and calls
        :meth:`commit` for each one it keeps (a frame that fails any check changes no state).
        """
        rx = self.rx
        rx.datagrams += 1
        out: list[Frame] = []
        n = len(data)
        if n == 0:
            rx.malformed += 1  # an empty datagram carries no frame: dropped and counted like any broken one
        i = 0
        while i < n:
            magic = data[i]
            if magic == MAGIC_V2:
                if n - i < HEADER_V2_LEN:
                    rx.malformed += 1
                    break
                plen = data[i + 1]
                signed = bool(data[i + 2] & IFLAG_SIGNED)
                end = i + HEADER_V2_LEN + plen + 2
                if signed:
                    end += SIGNATURE_LEN
                if end > n:
                    rx.malformed += 1
                    break
                raw = bytes(data[i:end])
                i = end
                frame = self._accept_v2(raw, plen, signed, commit)
            elif magic == MAGIC_V1:
                if n - i < HEADER_V1_LEN:
                    rx.malformed += 1
                    break
                end = i + HEADER_V1_LEN + data[i + 1] + 2
                if end > n:
                    rx.malformed += 1
                    break
                raw = bytes(data[i:end])
                i = end
                frame = self._accept_v1(raw)
            else:
                rx.malformed += 1
                nxt = [k for k in (data.find(b"\xfd", i), data.find(b"\xfe", i)) if k >= 0]
                if not nxt:
                    break
                i = min(nxt)
                continue
            if frame is not None:
                rx.frames += 1
                out.append(frame)
        return out

    def commit(self, frame: Frame) -> bool:
        """Advance ``frame``'s stream to its timestamp if it is still fresh (False, counted ``replayed``, if an
        earlier committed frame took it); always True without a key."""
        if self.key is None or not frame.signed:
            return True
        raw = frame.raw
        stream = (frame.sysid, frame.compid, raw[-13])
        stamp = int.from_bytes(raw[-12:-6], "little")
        if not self._fresh(stream, stamp):
            return False
        self._streams[stream] = stamp
        return True

    def _fresh(self, stream: tuple[int, int, int], stamp: int) -> bool:
        """Whether ``stamp`` may advance ``stream`` (refusals counted; :func:`plumbing.signing.fresh_timestamp`)."""
        return fresh_timestamp(self._streams, stream, stamp, self.local_timestamp, self.rx)

    def _accept_v2(self, raw: bytes, plen: int, signed: bool, commit: bool = True) -> Frame | None:
        rx = self.rx
        msgid = raw[7] | (raw[8] << 8) | (raw[9] << 16)
        c = self._codecs.get(msgid) or self.codec(msgid)
        if c is None:
            rx.unknown += 1
            return None
        crc_at = HEADER_V2_LEN + plen
        if _CRC.unpack_from(raw, crc_at)[0] != _crc(raw[1:crc_at] + c.crc_extra_byte, 0xFFFF):
            rx.malformed += 1
            return None
        sysid, compid = raw[5], raw[6]
        if self.key is not None:
            if not signed:
                rx.unsigned += 1
                return None
            if sha256(self.key + raw[:-6]).digest()[:6] != raw[-6:]:
                rx.bad_signature += 1
                return None
            # Only a genuine signature may move the stream's timestamp (pymavlink 2.4.50 moves it first).
            stream = (sysid, compid, raw[-13])
            stamp = int.from_bytes(raw[-12:-6], "little")
            if not self._fresh(stream, stamp):
                return None
            if commit:
                self._streams[stream] = stamp
        return Frame(msgid, raw[4], sysid, compid, signed, raw, raw[HEADER_V2_LEN:crc_at], c)

    def _accept_v1(self, raw: bytes) -> Frame | None:
        rx = self.rx
        if self.key is not None:
            rx.unsigned += 1
            return None
        c = self.codec(raw[5])
        if c is None:
            rx.unknown += 1
            return None
        crc_at = HEADER_V1_LEN + raw[1]
        if _CRC.unpack_from(raw, crc_at)[0] != _crc(raw[1:crc_at] + c.crc_extra_byte, 0xFFFF):
            rx.malformed += 1
            return None
        return Frame(raw[5], raw[2], raw[3], raw[4], False, raw, raw[HEADER_V1_LEN:crc_at], c)
