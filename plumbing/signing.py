"""MAVLink 2 signing without a codec (the ground station's): outgoing signing, the signature-first check.

The ground link does not decode telemetry as it arrives (``ground.link``), so it needs no codec: it splits
datagrams into packets, checks each packet's signature here, and signs what it sends with pymavlink's own
``sign_packet`` (set up by :func:`setup_signing`). The rules are the codec's (:mod:`plumbing.wire`; docs/decisions/wire.md
WIR-19): the signature is checked before the stream's timestamp is compared and advanced, never
the other way round as in pymavlink 2.4.50. Key files: :mod:`plumbing.keys`.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, fields as dc_fields
from typing import Any, Callable

from plumbing.keys import MAX_STREAMS, NEW_STREAM_SLACK, mavutil_timestamp

__all__ = ["SigningCounters", "SigningTally", "Verifier", "fresh_timestamp", "refresh_timestamp", "setup_signing"]

MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01


def setup_signing(mav: Any, key: bytes, link_id: int = 0) -> None:
    """Sign everything ``mav`` (a pymavlink ``MAVLink``) packs from now on, timestamps by mavutil's rule.

    Only outgoing signing is pymavlink's; incoming packets are checked by :class:`Verifier`.
    """
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = mavutil_timestamp()


def refresh_timestamp(mav: Any, wall_s: Callable[[], float] = time.time) -> None:
    """Bring ``mav``'s outgoing signing timestamp up to the wall clock (never back): pymavlink only adds one per
    packet, so a long-lived sender would fall behind and look like a replay to a peer started later."""
    mav.signing.timestamp = max(mav.signing.timestamp, mavutil_timestamp(wall_s()))


class SigningTally:
    """What counter dataclasses with ``unsigned``, ``bad_signature``, ``replayed`` and ``streams_full`` fields share.

    Here :class:`SigningCounters` and :class:`plumbing.wire.RxCounters` (the codec's) use it.
    """

    unsigned: int
    bad_signature: int
    replayed: int
    streams_full: int

    @property
    def rejected_signing(self) -> int:
        """Every packet refused by the signing rules (unsigned, badly signed, replayed, streams full)."""
        return self.unsigned + self.bad_signature + self.replayed + self.streams_full

    def summary(self) -> str:
        """One line with every counter."""
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in dc_fields(self))


def fresh_timestamp(streams: dict[tuple[int, int, int], int], stream: tuple[int, int, int], stamp: int,
                    local_timestamp: Callable[[], int], rx: SigningTally) -> bool:
    """The replay rule of MAVLink signing: whether ``stamp`` may advance ``stream`` (sysid, compid, link id).

    A known stream only forwards; a new one is taken only while fewer than MAX_STREAMS are remembered and only at
    most one minute (NEW_STREAM_SLACK) behind ``local_timestamp()``. A refusal is counted in ``rx`` (``streams_full``
    or ``replayed``); nothing is stored here: the caller commits the stamp once every other check has passed."""
    last = streams.get(stream)
    if last is not None:
        if stamp > last:
            return True
    elif len(streams) >= MAX_STREAMS:
        rx.streams_full += 1
        return False
    elif stamp + NEW_STREAM_SLACK >= local_timestamp():
        return True
    rx.replayed += 1
    return False


@dataclass
class SigningCounters(SigningTally):
    """Packets refused by the signing rules (a :class:`Verifier`'s)."""

    unsigned: int = 0       # no signature (MAVLink 1 included)
    bad_signature: int = 0
    replayed: int = 0       # a valid signature whose timestamp is not newer than its stream's (a new stream:
    #                         more than one minute behind the local signing clock)
    streams_full: int = 0   # a valid signature opening a stream beyond MAX_STREAMS


class Verifier:
    """Signature-first acceptance of whole MAVLink packets, replay rejection per (sysid, compid, link id).

    Parameters
    ----------
    key
        32-byte signing key.
    wall_s
        Wall clock (seconds since the Unix epoch): the local signing clock a new stream is judged against.

    A stream's timestamp advances only for a packet that passed every check: a caller that also judges the
    sender's ids and address calls :meth:`check` first and :meth:`commit` once the packet is kept;
    :meth:`accept` is both for a caller with nothing more to judge.
    """

    def __init__(self, key: bytes, wall_s: Callable[[], float] = time.time) -> None:
        if len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes (got {len(key)})")
        self.key = key
        self.rx = SigningCounters()
        self._streams: dict[tuple[int, int, int], int] = {}
        self._wall_s = wall_s
        self._keyed = hashlib.sha256(key)  # copied per packet: the key is hashed in once, not per packet

    def accept(self, packet: bytes) -> bool:
        """Whether one whole packet (header to signature) is signed with the key and not a replay (its stream
        then advanced)."""
        return self.check(packet) and self.commit(packet)

    def check(self, packet: bytes) -> bool:
        """Whether one whole packet is signed with the key and fresh; changes no stream."""
        return self.screen(packet) is not None

    def screen(self, packet: bytes) -> tuple[tuple[int, int, int], int] | None:
        """:meth:`check` giving what :meth:`advance` needs of a packet that passed: its stream (sysid, compid,
        link id) and timestamp; None (counted) for one that did not."""
        if packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED or len(packet) < 25:
            self.rx.unsigned += 1
            return None
        digest = self._keyed.copy()
        digest.update(packet[:-6])
        if digest.digest()[:6] != packet[-6:]:
            self.rx.bad_signature += 1
            return None
        stream = (packet[5], packet[6], packet[-13])
        stamp = int.from_bytes(packet[-12:-6], "little")
        if not fresh_timestamp(self._streams, stream, stamp, self._local_timestamp, self.rx):
            return None
        return stream, stamp

    def advance(self, stream: tuple[int, int, int], stamp: int) -> None:
        """Move ``stream`` to ``stamp``, as :meth:`screen` gave them for a packet kept since (no stream moved in
        between: :meth:`commit` checks again where one may have)."""
        self._streams[stream] = stamp

    def commit(self, packet: bytes) -> bool:
        """Advance a checked packet's stream to its timestamp, if still fresh (a packet checked twice is not)."""
        if not self._fresh(packet):
            return False
        self._streams[(packet[5], packet[6], packet[-13])] = int.from_bytes(packet[-12:-6], "little")
        return True

    def _fresh(self, packet: bytes) -> bool:
        return fresh_timestamp(self._streams, (packet[5], packet[6], packet[-13]),
                               int.from_bytes(packet[-12:-6], "little"), self._local_timestamp, self.rx)

    def _local_timestamp(self) -> int:
        return mavutil_timestamp(self._wall_s())
