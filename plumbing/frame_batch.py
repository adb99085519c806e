"""A codec's compiled path for several messages at once: one ``struct`` call packs every payload, one kernel call
(:mod:`plumbing.frame_kernel`) frames, checksums and signs them (docs/decisions/wire.md WIR-24).

A *plan* is built once per sequence of message classes (a step's telemetry is the same sequence step after step):
the concatenated ``struct`` format of their payloads, a packer generated from pymavlink's tables (the values of
every message in wire order, arrays spread in place, as :meth:`plumbing.wire.MessageCodec.pack_values` does for
one), each payload's offset, size, message id and CRC extra, and the output buffers. At most MAX_PLANS sequences
are kept per codec, of at most MAX_PLANNED_MESSAGES messages each; any other sequence is framed by the interpreted
path (:meth:`plumbing.wire.Codec.encode_all`), which gives the same bytes. A plan costs ~0.4 ms once, in the first
send of its sequence.

A framer, like its codec, belongs to one thread: its buffers are reused by every call (the kernel releases the
GIL). It copies the codec's ids, link id and key when it is built (:meth:`plumbing.wire.Codec.prepare_packed`).
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from plumbing import frame_kernel

__all__ = ["BatchFramer", "MAX_PLANNED_MESSAGES", "MAX_PLANS"]

MAX_PLANS = 64
MAX_PLANNED_MESSAGES = 32  # longer batches (a parameter list's answer: one-offs) are not planned
_UNPLANNED = object()  # a sequence not seen yet (None in the cache: seen, left to the interpreted path)


class _Plan:
    """Packer, message table and buffers of one sequence of message classes."""

    def __init__(self, codecs: list[Any]) -> None:
        fmt = struct.Struct("<" + "".join(c.struct.format.lstrip("<") for c in codecs))
        # the payloads are packed into this writable buffer: the kernel's one argument type (a read-only array from
        # bytes would be another specialisation, compiled in the first send)
        self.payloads = np.zeros(fmt.size, dtype=np.uint8)
        args: list[str] = []
        for i, c in enumerate(codecs):
            args += [f"*m{i}[{field}]" if is_array else f"m{i}[{field}]"
                     for field, is_array in zip(c._wire_to_field, c._arrays)]
        names = ", ".join(f"(_, m{i})" for i in range(len(codecs)))
        namespace: dict[str, Any] = {"pack_into": fmt.pack_into, "buffer": self.payloads}
        source = f"def pack_all(ms):\n    {names}, = ms\n    pack_into(buffer, 0, {', '.join(args)})\n"
        exec(source, namespace)  # noqa: S102 - generated from pymavlink's tables
        self.pack_all = namespace["pack_all"]
        offsets = np.cumsum([0] + [c.size for c in codecs[:-1]])
        self.meta = np.array([[int(o), c.size, c.msgid, c.crc_extra, 0] for o, c in zip(offsets, codecs)],
                             dtype=np.int64)  # the last column: where each frame ends (the kernel's)
        self.count = len(codecs)
        longest = sum(c.size for c in codecs) + len(codecs) * (frame_kernel.FRAME_OVERHEAD
                                                                + frame_kernel.SIGNATURE_BYTES)
        self.out = np.empty(longest, dtype=np.uint8)


class BatchFramer:
    """The compiled :meth:`plumbing.wire.Codec.encode_packed` of one codec (its ids, key, sequence and timestamp).

    Build with :meth:`for_codec`; :meth:`encode` returns ``(datagram bytes, frame ends)``, or None when the batch is
    left to the interpreted path (an unknown message class, more than MAX_PLANNED_MESSAGES messages, or MAX_PLANS
    sequences already planned).
    """

    def __init__(self, codec: Any, kernel: Any) -> None:
        self._codec = codec
        self._kernel = kernel
        self._plans: dict[tuple[type, ...], _Plan | None] = {}
        signed = codec.key is not None
        self._ids = np.array([0, codec.sysid, codec.compid, 1 if signed else 0, codec.link_id, 0], dtype=np.int64)
        self._signed = signed
        self._work = frame_kernel.new_work(codec.key)

    @classmethod
    def for_codec(cls, codec: Any) -> BatchFramer | bool:
        """The framer of ``codec`` with its kernel loaded (numba's cache; compiled when it is not there), or False when
        kernels are not compiled here (numba missing or disabled)."""
        if frame_kernel.warm_up() != "compiled":
            return False
        return cls(codec, frame_kernel.framer())

    def _plan(self, classes: tuple[type, ...]) -> _Plan | None:
        if len(self._plans) >= MAX_PLANS or len(classes) > MAX_PLANNED_MESSAGES:
            return None
        codecs = [self._codec.codec(cls.id) for cls in classes]
        plan = None if any(c is None for c in codecs) else _Plan(codecs)
        self._plans[classes] = plan
        return plan

    def encode(self, messages: list[tuple[type, tuple[Any, ...]]]) -> tuple[bytes, list[int]] | None:
        """``(bytes, ends)`` of ``messages`` framed (the codec's sequence number and timestamp advanced), or None."""
        classes = tuple([cls for cls, _ in messages])
        plan = self._plans.get(classes, _UNPLANNED)
        if plan is _UNPLANNED:
            plan = self._plan(classes)
        if plan is None:
            return None
        plan.pack_all(messages)
        codec = self._codec
        ids = self._ids
        ids[0] = codec.seq
        ids[5] = stamp = codec.local_timestamp() if self._signed else codec.timestamp
        size = self._kernel(plan.payloads, plan.meta, ids, plan.out, self._work)
        codec.seq = (codec.seq + plan.count) & 0xFF
        if self._signed:
            codec.timestamp = stamp + plan.count
        return plan.out[:size].tobytes(), plan.meta[:, 4].tolist()
