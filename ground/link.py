"""The ground-link client: :class:`GroundLink`, the endpoint (:mod:`ground.link_endpoint`) with its requests.

Commands wait for their COMMAND_ACK, parameter requests for their PARAM_VALUE, with a timeout and retries;
failures raise :class:`ground.link_messages.LinkError` with a message meant for a person.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Sequence

from plumbing.float32 import FLOAT32_MAX, as_float32
from ground.link_endpoint import FCS_COMPID, FCS_SYSID, LinkEndpoint
from ground.link_packets import msgid_of
from ground.link_messages import CommandAck, LinkError, command_name
from plumbing.affinity import pin_lockstep
from plumbing.dialect import ParamValue, mavlink2

LOG = logging.getLogger(__name__)


class GroundLink(LinkEndpoint):
    """MAVLink ground-link client recording a tlog (:class:`LinkEndpoint`, whose parameters it takes), with its
    requests: commands answered by COMMAND_ACK, messages requested, parameters read, set and listed; and where its
    receiver runs in a busy-polling lockstep run."""

    def drain_beside_plant(self, sim_port: int) -> int | None:
        """A busy-polling lockstep run (docs/decisions/timing.md TIM-13): the receiver thread moves to the core the
        plant of ``sim_port`` pins itself to (plumbing/affinity.py, the same rule) and yields it after each datagram,
        so that it drains while the plant waits for the FCS's answer and gives the core back within one datagram.
        The core, or None: not pinned (a busy machine, an opt-out, a restricted affinity), and nothing changes."""
        thread = self._thread
        if thread is None or thread.native_id is None:
            return None
        core = pin_lockstep("ground", sim_port, thread.native_id)
        self._yield_per_datagram = core is not None
        return core

    def command_long(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float = 1.0,
        retries: int = 3,
    ) -> CommandAck:
        """Send COMMAND_LONG ``command`` with up to 7 params and wait for its COMMAND_ACK.

        Retries (confirmation 1, 2, ...) after ``timeout_s`` without an answer; IN_PROGRESS answers keep waiting.

        Raises
        ------
        LinkError
            When no COMMAND_ACK arrives after ``retries`` + 1 attempts.
        """
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG has 7 params (got {len(params)})")
        values = [float(p) for p in params] + [0.0] * (7 - len(params))
        for attempt in range(retries + 1):
            mark = self._mark()
            self.send(
                mavlink2.MAVLink_command_long_message(
                    FCS_SYSID, FCS_COMPID, command, min(attempt, 255), *values
                )
            )
            while True:
                ack = self._wait_control(
                    lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, mark, timeout_s
                )
                if ack is None:
                    break
                if ack.result == mavlink2.MAV_RESULT_IN_PROGRESS:
                    mark = self._index_after(ack)
                    continue
                return CommandAck(command=command, result=int(ack.result))
            LOG.debug("no COMMAND_ACK for %s (attempt %d)", command_name(command), attempt + 1)
        raise LinkError(
            f"no COMMAND_ACK for {command_name(command)} from {self._fcs_where()} "
            f"after {retries + 1} attempts of {timeout_s:g} s"
        )

    def _fcs_where(self) -> str:
        """The FCS named by its address (where its packets come from), for error messages."""
        peer = self._peer
        if peer is None:
            return f"the FCS (not heard on {self.address})"
        where = f"the FCS at {peer[0]}:{peer[1]}"
        if self._fcs_signs:
            where += " (it signs its link and drops what is not signed: give this command the FCS's --key)"
        return where

    def require_accepted(self, ack: CommandAck, what: str) -> None:
        """Raise LinkError naming ``what`` and the result unless ``ack`` is ACCEPTED."""
        if not ack.accepted:
            reason = self._recent_reason(containing="refused")  # not a fault text that came meanwhile
            raise LinkError(f"{what}: FCS answered {ack.result_name}{reason}")

    def request_message(self, msg_type: str, *, timeout_s: float = 1.0, retries: int = 3) -> object:
        """MAV_CMD_REQUEST_MESSAGE for one ``msg_type`` (e.g. "SYS_STATUS"), acknowledged: the message it brought.

        The FCS sends the message before its COMMAND_ACK, in one datagram, so once the ACK is in the newest message
        of that kind is the answer (or one the FCS streamed after it).

        Raises
        ------
        LinkError
            No COMMAND_ACK, a refusal (e.g. UNSUPPORTED from an FCS that does not answer this request), or an
            ACCEPTED without the message.
        """
        ack = self.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, (float(msgid_of(msg_type)),),
                                timeout_s=timeout_s, retries=retries)
        self.require_accepted(ack, f"REQUEST_MESSAGE {msg_type}")
        msg = self.latest(msg_type)
        if msg is None:
            raise LinkError(f"REQUEST_MESSAGE {msg_type}: {self._fcs_where()} acknowledged it but sent no {msg_type}")
        return msg

    def _index_after(self, msg: object) -> int:
        with self._cond:
            for index, candidate in self._control:
                if candidate is msg:
                    return index + 1
            return self._control_count

    def _recent_reason(self, prefix: str = "", containing: str = "") -> str:
        """`` (TEXT)``: the newest STATUSTEXT of the last 2 s that starts with ``prefix`` and contains ``containing``
        (the FCS's reason for refusing a request: a parameter's names it, every refusal says "refused"), or ""."""
        now = time.time()
        for text in reversed(self.statustexts()):
            if now - text.wall_time_s > 2.0:
                break
            if text.text.startswith(prefix) and containing in text.text:
                return f" ({text.text})"
        return ""

    # ------------------------------------------------------------------ parameters
    def param_read(self, name: str, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """PARAM_REQUEST_READ ``name`` and wait for its PARAM_VALUE.

        Raises
        ------
        LinkError
            When no PARAM_VALUE for ``name`` arrives after the retries.
        """
        param_id = _param_id(name)
        for attempt in range(retries + 1):
            mark = self._mark()
            self.send(mavlink2.MAVLink_param_request_read_message(FCS_SYSID, FCS_COMPID, param_id, -1))
            msg = self._wait_control(lambda m: _is_param(m, name), mark, timeout_s)
            if msg is not None:
                return _param_value(msg)
            LOG.debug("no PARAM_VALUE for %s (attempt %d)", name, attempt + 1)
        raise LinkError(
            f"no PARAM_VALUE for {name} (unknown parameter?) from {self._fcs_where()} after {retries + 1} attempts "
            f"of {timeout_s:g} s{self._recent_reason('PARAM_REQUEST_READ', name)}"
        )

    def param_set(self, name: str, value: float, *, timeout_s: float = 1.0, retries: int = 3) -> ParamValue:
        """PARAM_SET ``name`` = ``value`` and wait for the PARAM_VALUE echo.

        Raises
        ------
        LinkError
            When no answer arrives, or the FCS answers with a different value (it refused the change; the
            message carries the FCS's STATUSTEXT reason when one arrived).
        """
        if not (math.isfinite(value) and abs(value) <= FLOAT32_MAX):
            raise ValueError(f"{name}: value must be finite and within +-{FLOAT32_MAX:.7g}, a 32-bit float's range "
                             f"(got {value})")
        param_id = _param_id(name)
        wanted = as_float32(value)
        for attempt in range(retries + 1):
            mark = self._mark()
            self.send(
                mavlink2.MAVLink_param_set_message(
                    FCS_SYSID, FCS_COMPID, param_id, float(value), mavlink2.MAV_PARAM_TYPE_REAL32
                )
            )
            msg = self._wait_control(lambda m: _is_param(m, name), mark, timeout_s)
            if msg is not None:
                answer = _param_value(msg)
                if answer.value != wanted:
                    raise LinkError(
                        f"PARAM_SET {name} = {value:g} refused: the FCS kept {answer.value:g}"
                        f"{self._recent_reason('PARAM_SET', name)}"
                    )
                return answer
            LOG.debug("no PARAM_VALUE echo for %s (attempt %d)", name, attempt + 1)
        raise LinkError(
            f"no PARAM_VALUE for {name} (unknown parameter?) from {self._fcs_where()} after {retries + 1} attempts "
            f"of {timeout_s:g} s{self._recent_reason('PARAM_SET', name)}"
        )

    def param_list(self, *, timeout_s: float = 2.0, retries: int = 3) -> list[ParamValue]:
        """PARAM_REQUEST_LIST; collect every parameter (missing indices re-read one by one), sorted by index.

        Raises
        ------
        LinkError
            When the list cannot be completed.
        """
        mark = self._mark()
        self.send(mavlink2.MAVLink_param_request_list_message(FCS_SYSID, FCS_COMPID))
        by_index: dict[int, ParamValue] = {}
        count: int | None = None
        deadline = time.monotonic() + timeout_s
        while count is None or len(by_index) < count:
            remaining = deadline - time.monotonic()
            msg = self._wait_control(lambda m: m.get_type() == "PARAM_VALUE", mark, max(remaining, 0.0))
            if msg is None:
                break
            mark = self._index_after(msg)
            value = _param_value(msg)
            count = value.count
            if 0 <= value.index < value.count:
                by_index[value.index] = value
        if count is None:
            raise LinkError(f"no PARAM_VALUE from {self._fcs_where()} within {timeout_s:g} s")
        for index in range(count):
            if index in by_index:
                continue
            by_index[index] = self._param_read_index(index, timeout_s=1.0, retries=retries)
        return [by_index[i] for i in range(count)]

    def _param_read_index(self, index: int, *, timeout_s: float, retries: int) -> ParamValue:
        for _attempt in range(retries + 1):
            mark = self._mark()
            self.send(mavlink2.MAVLink_param_request_read_message(FCS_SYSID, FCS_COMPID, b"", index))
            msg = self._wait_control(
                lambda m: m.get_type() == "PARAM_VALUE" and m.param_index == index, mark, timeout_s
            )
            if msg is not None:
                return _param_value(msg)
        raise LinkError(f"no PARAM_VALUE for parameter index {index} after {retries + 1} attempts")


def _param_id(name: str) -> bytes:
    if not isinstance(name, str) or not 0 < len(name) <= 16 or not name.isascii():
        raise ValueError(f"parameter name must be 1..16 ASCII characters (got {name!r})")
    return name.encode("ascii")


def _text(value: object) -> str:
    if isinstance(value, bytes):
        return value.decode("ascii", errors="replace").rstrip("\x00")
    return str(value).rstrip("\x00")


def _is_param(msg: object, name: str) -> bool:
    return msg.get_type() == "PARAM_VALUE" and _text(msg.param_id) == name


def _param_value(msg: object) -> ParamValue:
    return ParamValue(
        name=_text(msg.param_id),
        value=float(msg.param_value),
        index=int(msg.param_index),
        count=int(msg.param_count),
    )
