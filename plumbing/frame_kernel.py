"""MAVLink 2 framing of several payloads at once, in one compiled call: header, CRC and signature.

Why (docs/decisions/wire.md WIR-24): the FCS frames ~18 messages a lockstep step (its step telemetry) and the
plant 2, each frame a dozen Python calls (trim, header, CRC, signing timestamp, hash copy / update / digest,
concatenations). On a live flight the FCS's telemetry took 60-100 us a step, more than the plant's whole turn, so
the plant's next state waited for it. This kernel does what those calls did, on bytes:

- the payload trimmed of trailing zero bytes (at least one byte kept: MAVLink 2's truncation, as pymavlink sends);
- the header (magic 0xFD, length, incompat flags, compat flags 0, sequence, system and component id, the message
  id's three bytes);
- the CRC-16/MCRF4XX (MAVLink's X.25 checksum) over the frame after the magic byte and the message's CRC extra;
- signed: the link id, the 48-bit timestamp (little endian) and the first 6 bytes of SHA-256(key + frame)
  (the MAVLink signing specification).

The SHA-256 here (FIPS 180-4, written out) is checked against :mod:`hashlib` and the frames byte for byte against
:meth:`plumbing.wire.Codec.encode_all` (which is the interpreted path and the reference) in
tests/test_frame_kernel.py. Without numba this kernel is not used (:func:`framer` returns None): the hashlib path
is the faster one in plain Python.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from plumbing import compiled

__all__ = ["SHA256_K", "SHA256_H0", "frame_all", "framer", "new_work", "sha256_into", "warm_up", "KEY_BYTES",
           "scratch_bytes"]

KEY_BYTES = 32
MAX_PAYLOAD = 255
FRAME_OVERHEAD = 12      # magic, 9 header bytes, 2 CRC bytes
SIGNATURE_BYTES = 13     # link id, 6 timestamp bytes, 6 signature bytes

SHA256_K = np.array([
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2,
], dtype=np.uint32)
"""SHA-256's round constants (FIPS 180-4 §4.2.2)."""

SHA256_H0 = np.array([0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
                      0x5be0cd19], dtype=np.uint32)
"""SHA-256's initial hash value (FIPS 180-4 §5.3.3)."""

_MASK32 = 0xFFFFFFFF

# the kernel's one work array (int64): SHA-256 state, message schedule, constants, the message buffer (whose first
# KEY_BYTES hold the signing key, put there once: a signature is SHA-256(key + frame))
STATE, SCHEDULE, K_AT, H0_AT, SCRATCH_AT = 0, 8, 72, 136, 144


def scratch_bytes() -> int:
    """Bytes of the message buffer :func:`sha256_into` needs for the longest signed frame: key, frame, padding."""
    return KEY_BYTES + FRAME_OVERHEAD + MAX_PAYLOAD + 7 + 72


def new_work(key: bytes | None) -> np.ndarray:
    """The work array of :func:`frame_all` for ``key`` (None: unsigned; the key's place stays zero)."""
    work = np.zeros(SCRATCH_AT + scratch_bytes(), dtype=np.int64)
    work[K_AT:K_AT + 64] = SHA256_K
    work[H0_AT:H0_AT + 8] = SHA256_H0
    if key is not None:
        work[SCRATCH_AT:SCRATCH_AT + KEY_BYTES] = np.frombuffer(key, dtype=np.uint8)
    return work


def _rotr(x: int, n: int) -> int:
    """``x`` (32 bits) rotated right by ``n``."""
    return ((x >> n) | (x << (32 - n))) & _MASK32


def sha256_into(work: Any, length: int) -> None:
    """SHA-256 of the ``length`` bytes at ``work[SCRATCH_AT:]`` (one byte an element): the message is padded in
    place (there is room for it, :func:`scratch_bytes`) and the eight 32-bit words of the digest are left in
    ``work[STATE:STATE + 8]`` (big-endian words). FIPS 180-4 §6.2, on integers masked to 32 bits, so numba and
    CPython compute the same words."""
    for i in range(8):
        work[STATE + i] = work[H0_AT + i]
    total = ((length + 9 + 63) // 64) * 64
    m = SCRATCH_AT
    work[m + length] = 0x80
    for i in range(length + 1, total - 8):
        work[m + i] = 0
    bits = length * 8
    for i in range(8):
        work[m + total - 1 - i] = (bits >> (8 * i)) & 0xFF
    w = SCHEDULE
    for offset in range(0, total, 64):
        for i in range(16):
            j = m + offset + 4 * i
            work[w + i] = (work[j] << 24) | (work[j + 1] << 16) | (work[j + 2] << 8) | work[j + 3]
        for i in range(16, 64):
            x = work[w + i - 15]
            y = work[w + i - 2]
            s0 = _rotr(x, 7) ^ _rotr(x, 18) ^ (x >> 3)
            s1 = _rotr(y, 17) ^ _rotr(y, 19) ^ (y >> 10)
            work[w + i] = (work[w + i - 16] + s0 + work[w + i - 7] + s1) & _MASK32
        a, b, c, d = work[STATE], work[STATE + 1], work[STATE + 2], work[STATE + 3]
        e, f, g, h = work[STATE + 4], work[STATE + 5], work[STATE + 6], work[STATE + 7]
        for i in range(64):
            t1 = (h + (_rotr(e, 6) ^ _rotr(e, 11) ^ _rotr(e, 25)) + ((e & f) ^ ((e ^ _MASK32) & g)) + work[K_AT + i]
                  + work[w + i]) & _MASK32
            t2 = ((_rotr(a, 2) ^ _rotr(a, 13) ^ _rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c))) & _MASK32
            h = g
            g = f
            f = e
            e = (d + t1) & _MASK32
            d = c
            c = b
            b = a
            a = (t1 + t2) & _MASK32
        work[STATE] = (work[STATE] + a) & _MASK32
        work[STATE + 1] = (work[STATE + 1] + b) & _MASK32
        work[STATE + 2] = (work[STATE + 2] + c) & _MASK32
        work[STATE + 3] = (work[STATE + 3] + d) & _MASK32
        work[STATE + 4] = (work[STATE + 4] + e) & _MASK32
        work[STATE + 5] = (work[STATE + 5] + f) & _MASK32
        work[STATE + 6] = (work[STATE + 6] + g) & _MASK32
        work[STATE + 7] = (work[STATE + 7] + h) & _MASK32


def _crc_accumulate(byte: int, crc: int) -> int:
    """One byte into the CRC-16/MCRF4XX ``crc`` (MAVLink's ``crc_accumulate``)."""
    tmp = (byte ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def frame_all(payloads: Any, meta: Any, ids: Any, out: Any, work: Any) -> int:
    """Frame the payloads ``meta`` describes into ``out``; returns the bytes written.

    ``payloads``: the untrimmed payloads one after another (bytes). ``meta[i]``: offset, size, message id and CRC
    extra of message ``i``; its last column is set to where frame ``i`` ends in ``out``. ``ids``: sequence number
    of the first frame, system id, component id, signed (1 or 0), link id, signing timestamp of the first frame;
    the sequence numbers and timestamps advance by one per frame. ``work``: :func:`new_work` (the key in its message
    buffer).
    """
    seq, sysid, compid, signed, link_id, stamp = ids[0], ids[1], ids[2], ids[3], ids[4], ids[5]
    pos = 0
    for i in range(meta.shape[0]):
        offset, size, msgid, crc_extra = meta[i, 0], meta[i, 1], meta[i, 2], meta[i, 3]
        length = size
        while length > 1 and payloads[offset + length - 1] == 0:
            length -= 1
        start = pos
        out[start] = 0xFD
        out[start + 1] = length
        out[start + 2] = 1 if signed else 0
        out[start + 3] = 0
        out[start + 4] = (seq + i) & 0xFF
        out[start + 5] = sysid
        out[start + 6] = compid
        out[start + 7] = msgid & 0xFF
        out[start + 8] = (msgid >> 8) & 0xFF
        out[start + 9] = (msgid >> 16) & 0xFF
        for j in range(length):
            out[start + 10 + j] = payloads[offset + j]
        crc = 0xFFFF
        for j in range(start + 1, start + 10 + length):
            crc = _crc_accumulate(int(out[j]), crc)
        crc = _crc_accumulate(int(crc_extra), crc)
        pos = start + 10 + length
        out[pos] = crc & 0xFF
        out[pos + 1] = crc >> 8
        pos += 2
        if signed:
            out[pos] = link_id
            value = stamp + i
            for j in range(6):
                out[pos + 1 + j] = (value >> (8 * j)) & 0xFF
            pos += 7
            for j in range(start, pos):  # after the key (new_work): padding never reaches back over it
                work[SCRATCH_AT + KEY_BYTES + j - start] = out[j]
            sha256_into(work, KEY_BYTES + pos - start)
            for j in range(6):
                out[pos + j] = (work[STATE + (j >> 2)] >> (24 - 8 * (j & 3))) & 0xFF
            pos += 6
        meta[i, 4] = pos
    return pos


_HELPERS = (_rotr, _crc_accumulate, sha256_into)


def framer() -> Any:
    """:func:`frame_all` compiled (numba), or None on the interpreted path (the caller frames with hashlib then)."""
    return compiled.compiled(frame_all, *_HELPERS)


_loaded = False


def warm_up() -> str:
    """Load (or compile) the kernel now for the one argument type it is called with (writable C arrays: uint8
    payloads, int64 table, int64 ids, uint8 output, int64 work), then close it to compilation, so no frame pays for
    it; returns ``"compiled"`` or ``"python"``."""
    global _loaded
    kernel = framer()
    if kernel is None:
        return "python"
    if not _loaded:
        meta = np.array([[0, 4, 0, 50, 0]], dtype=np.int64)
        kernel(np.zeros(4, np.uint8), meta, np.array([0, 1, 1, 1, 0, 0], dtype=np.int64), np.zeros(64, np.uint8),
               new_work(bytes(KEY_BYTES)))
        kernel.disable_compile()  # another argument type would be a compile in a step: a TypeError instead
        _loaded = True
    return "compiled"
