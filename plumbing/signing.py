"""MAVLink 2 signing without a codec (the ground station's): outgoing signing, the signature-first check.

The ground link does not decode telemetry as it arrives (``ground.link``), so it needs no codec: it splits
datagrams into packets, checks each packet's signature here, and signs what it sends with pymavlink's own
``sign_packet`` (set up by :func:`setup_signing`). The rules are the codec's (:mod:`plumbing.wire`; docs/decisions/wire.md
WIR-8): the signature is checked before the stream's timestamp is compared and advanced, never
the other way round as in pymavlink 2.4.50. Key files: :mod:`plumbing.keys`.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, fields as dc_fields
from typing import Any

from plumbing.keys import NEW_STREAM_SLACK, mavutil_timestamp

__all__ = ["SigningCounters", "SigningTally", "Verifier", "setup_signing"]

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


class SigningTally:
    """What counter dataclasses with ``unsigned``, ``bad_signature`` and ``replayed`` fields share.

    Here :class:`SigningCounters` and :class:`plumbing.wire.RxCounters` (the codec's) use it.
    """

    unsigned: int
    bad_signature: int
    replayed: int

    @property
    def rejected_signing(self) -> int:
        """Every packet refused by the signing rules (unsigned, badly signed, replayed)."""
        return self.unsigned + self.bad_signature + self.replayed

    def summary(self) -> str:
        """One line with every counter."""
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in dc_fields(self))


@dataclass
class SigningCounters(SigningTally):
    """Packets refused by the signing rules (a :class:`Verifier`'s)."""

    unsigned: int = 0       # no signature (MAVLink 1 included)
    bad_signature: int = 0
    replayed: int = 0       # a valid signature whose timestamp is not newer than its stream's


class Verifier:
    """Signature-first acceptance of whole MAVLink packets, replay rejection per (sysid, compid, link id).

    Parameters
    ----------
    key
        32-byte signing key.
    """

    def __init__(self, key: bytes) -> None:
        if len(key) != 32:
            raise ValueError(f"a signing key has 32 bytes (got {len(key)})")
        self.key = key
        self.rx = SigningCounters()
        self._streams: dict[tuple[int, int, int], int] = {}
        self._own_timestamp = mavutil_timestamp()

    def accept(self, packet: bytes) -> bool:
        """Whether one whole packet (header to signature) is signed with the key and not a replay."""
        if packet[0] != MAGIC_V2 or not packet[2] & IFLAG_SIGNED or len(packet) < 25:
            self.rx.unsigned += 1
            return False
        if hashlib.sha256(self.key + packet[:-6]).digest()[:6] != packet[-6:]:
            self.rx.bad_signature += 1
            return False
        stream = (packet[5], packet[6], packet[-13])
        stamp = int.from_bytes(packet[-12:-6], "little")
        last = self._streams.get(stream)
        if (stamp <= last) if last is not None else (stamp + NEW_STREAM_SLACK < self._own_timestamp):
            self.rx.replayed += 1
            return False
        self._streams[stream] = stamp
        return True
