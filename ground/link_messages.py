"""What the ground link reports: its errors and counters, the COMMAND_ACKs, PARAM_VALUEs and STATUSTEXTs it
heard (a long STATUSTEXT assembled from its chunks), and the names of MAVLink command and result codes."""

from __future__ import annotations

from dataclasses import dataclass

from plumbing.dialect import mavlink2

MAV_RESULT_NAMES = {value: entry.name for value, entry in mavlink2.enums["MAV_RESULT"].items()}
MAV_CMD_NAMES = {value: entry.name for value, entry in mavlink2.enums["MAV_CMD"].items()}


class LinkError(RuntimeError):
    """A ground-link operation failed (no FCS, no answer after retries, answer refused)."""


@dataclass(frozen=True)
class LinkStats:
    """Counters of one ground link."""

    datagrams_received: int
    packets_received: int
    bad_datagrams: int
    packets_sent: int
    lost_packets: int
    out_of_order_packets: int
    tlog_records: int
    foreign_packets: int = 0       # not from the pinned FCS (other ids, or another address without a signature)
    unsigned_packets: int = 0      # with a key
    bad_signature_packets: int = 0
    replayed_packets: int = 0

    @property
    def rejected_packets(self) -> int:
        """Every packet refused by pinning or signing."""
        return self.foreign_packets + self.unsigned_packets + self.bad_signature_packets + self.replayed_packets


@dataclass(frozen=True)
class CommandAck:
    """One COMMAND_ACK answer."""

    command: int
    result: int

    @property
    def accepted(self) -> bool:
        """True for MAV_RESULT_ACCEPTED."""
        return self.result == mavlink2.MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        """MAV_RESULT name of the result."""
        return MAV_RESULT_NAMES[self.result] if self.result in MAV_RESULT_NAMES else f"MAV_RESULT {self.result}"


@dataclass(frozen=True)
class StatusText:
    """One STATUSTEXT received, with the wall time it arrived."""

    wall_time_s: float
    severity: int
    text: str


class StatusTextAssembler:
    """Joins chunked STATUSTEXTs (MAVLink 2: ``id`` != 0, ``chunk_seq`` 0, 1, ...; a chunk shorter than 50
    characters ends the text). Unchunked ones (``id`` == 0) are complete at once."""

    CHUNK_CHARS = 50

    def __init__(self) -> None:
        self._parts: dict[tuple[int, int, int], list[str]] = {}

    def add(self, source: tuple[int, int], msg: object) -> str | None:
        """Feed one STATUSTEXT from ``source`` (sysid, compid); the whole text when it is complete, else None."""
        raw = msg.text if isinstance(msg.text, bytes) else str(msg.text).encode("ascii", errors="replace")
        text = raw.rstrip(b"\x00").decode("ascii", errors="replace")
        text_id = int(msg.id) if hasattr(msg, "id") else 0
        if text_id == 0:
            return text
        key = (source[0], source[1], text_id)
        if int(msg.chunk_seq) == 0:
            self._parts[key] = []
        if key not in self._parts:
            return None  # the first chunk was lost: drop the rest of this text
        self._parts[key].append(text)
        if len(raw.rstrip(b"\x00")) < self.CHUNK_CHARS:
            return "".join(self._parts.pop(key))
        return None


def command_name(command: int) -> str:
    """MAV_CMD name of a command id."""
    return MAV_CMD_NAMES[command] if command in MAV_CMD_NAMES else f"MAV_CMD {command}"
