"""MAVLink 2 signing for the ground station: key files, outgoing signing, the signature-first check.

The ground link does not decode telemetry as it arrives (:mod:`ground.link`), so it needs no codec: it
splits datagrams with :func:`ground.tlog.split_packets`, checks each packet's signature here, and signs what
it sends with pymavlink's own ``sign_packet`` (set up by :func:`setup_signing`). The rules are those of
``fcs/wire.py`` and ``sitl/wire.py`` (docs/decisions/wire.md WIR-8): the signature is checked
before the stream's timestamp is compared and advanced, never the other way round as in pymavlink 2.4.50.
"""

from __future__ import annotations

import hashlib
import os
import stat
import time
from dataclasses import dataclass, fields as dc_fields
from pathlib import Path
from typing import Any

__all__ = ["KeyFileError", "load_key", "mavutil_timestamp", "RxCounters", "Verifier", "setup_signing"]

MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
NEW_STREAM_SLACK = 60 * 100_000    # a new stream may start up to 60 s (10 us units) behind our own clock


class KeyFileError(ValueError):
    """A key file that cannot be used (the message names the file and the reason)."""


def load_key(path: str | Path) -> bytes:
    """Read a signing key file: its first line is the passphrase; the key is SHA-256 of its ASCII bytes.

    The convention of MAVProxy's ``signing key PASSPHRASE``. The line's trailing ``\\n`` or ``\\r\\n`` is
    stripped; the passphrase must be printable ASCII without spaces. The file must have mode 0600.

    Raises
    ------
    KeyFileError
        Missing or unreadable file, wrong mode, empty or non-printable passphrase (names file and reason).
    """
    p = Path(path)
    try:
        mode = stat.S_IMODE(os.stat(p).st_mode)
        raw = p.read_bytes()
    except OSError as exc:
        raise KeyFileError(f"{p}: cannot read key file: {exc.strerror or exc}") from None
    if mode != 0o600:
        raise KeyFileError(f"{p}: key file must have mode 0600 (has {mode:04o}): chmod 600 {p}")
    line = raw.split(b"\n", 1)[0]
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line:
        raise KeyFileError(f"{p}: the first line (the passphrase) is empty")
    if not all(0x21 <= b <= 0x7E for b in line):
        raise KeyFileError(f"{p}: the passphrase must be printable ASCII without spaces")
    return hashlib.sha256(line).digest()


def mavutil_timestamp(wall_s: float | None = None) -> int:
    """A signing timestamp as mavutil starts one: 10 us units since 2015-01-01 UTC, from the wall clock."""
    now = max(time.time() if wall_s is None else wall_s, SIGNING_EPOCH_UNIX_S)
    return int((now - SIGNING_EPOCH_UNIX_S) * 100_000)


def setup_signing(mav: Any, key: bytes, link_id: int = 0) -> None:
    """Sign everything ``mav`` (a pymavlink ``MAVLink``) packs from now on, timestamps by mavutil's rule.

    Only outgoing signing is pymavlink's; incoming packets are checked by :class:`Verifier`.
    """
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = mavutil_timestamp()


@dataclass
class RxCounters:
    """Packets refused by the signing rules on the ground link."""

    unsigned: int = 0       # no signature (MAVLink 1 included)
    bad_signature: int = 0
    replayed: int = 0       # a valid signature whose timestamp is not newer than its stream's

    @property
    def rejected_signing(self) -> int:
        """Every packet refused by the signing rules."""
        return self.unsigned + self.bad_signature + self.replayed

    def summary(self) -> str:
        """One line with every counter."""
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in dc_fields(self))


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
        self.rx = RxCounters()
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
