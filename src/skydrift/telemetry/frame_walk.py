"""The frame walk of a healthy link's bytes, compiled: where each MAVLink frame is, CRC checked.

``FastParser`` first tries a buffer as nothing but back-to-back valid frames of known ids
(what a healthy link sends); only when that fails does its general, resynchronising loop
run.  Walking the headers and checking each frame's CRC in interpreted Python cost about
3 µs per frame, more than decoding the frame's fields; compiled, the walk of a datagram of
nine frames costs about 5 µs in all.  ``walk`` answers one question about the buffer, the
same question ``FastParser`` asks of it (the rules are the ones the module docstring of
``mavlink_frames`` states): are the bytes from the start valid frames, one after the
other, and where does each one start and end?  It decides nothing about them.

CRC: MAVLink's X.25 (CRC-16/MCRF4XX) over the frame after its start marker, then the
message's CRC extra, byte by byte (the MAVLink ``crc_accumulate`` recurrence); a test holds
it to ``mavlink_frames.x25_crc``.

Compiled with numba (``cache=True``: kept in ``__pycache__``, compiled again only when this
file changes) without its reference-counting runtime (nothing here allocates).  Numba's
cache is checked against this file only, so this module imports nothing from skydrift.
Where numba finds no writable cache directory it compiles once per process instead.  With
``NUMBA_DISABLE_JIT=1`` the same function runs as plain Python.
"""

from __future__ import annotations

import logging

import numba
import numpy as np
from numba.core.cpu import CPUTargetOptions

log = logging.getLogger(__name__)

NOT_CLEAN = -1
"""``walk``'s count when the bytes from the start are not back-to-back valid frames of known ids."""

#: Columns of ``walk``'s output rows.
COL_START, COL_END, COL_HEADER, COL_LEN, COL_MSGID, COL_INCOMPAT = range(6)
N_COLS = 6
MIN_FRAME_LEN = 8
"""The shortest frame (MAVLink 1, empty payload): a buffer of n bytes holds at most n // 8 frames."""
KNOWN_INCOMPAT_FLAGS = 0x01
"""MAVLink 2 incompatibility flags understood (MAVLINK_IFLAG_SIGNED); any other bit is not clean.
Defined here, where the compiled walk reads it, and taken from here by ``mavlink_frames``."""
SIGNATURE_LEN = 13
"""Bytes of a MAVLink 2 signature (link id, 6-byte timestamp, 6-byte signature) after the CRC."""

_OPTIONS: dict[str, object] = {}
# every call would otherwise incref and decref its array arguments (see kernel.py); ``_nrt`` is a
# private numba option, passed only where numba's CPU target still lists it
if hasattr(CPUTargetOptions, "_nrt"):
    _OPTIONS["_nrt"] = False


def _walk(buf, n, crc_extra, out):
    """Walk ``buf[:n]`` frame by frame from its start.

    Parameters
    ----------
    buf : bytes
        The data.
    n : int
        Its length.
    crc_extra : int32 array of 65536
        The CRC extra of each known message id, -1 for an id the dialect does not know.
    out : int64 array (rows >= n // MIN_FRAME_LEN + 1, N_COLS)
        Filled with one row per frame: start, end (exclusive), header length (10 for MAVLink 2,
        6 for MAVLink 1), payload length, message id, incompatibility flags.

    Returns
    -------
    (count, stop) : (int, int)
        The frames found and the offset where the walk stopped: ``stop == n`` when the data
        ends on a frame boundary; ``stop < n`` when the last frame runs past the end (its
        header or its body is cut).  ``count == NOT_CLEAN`` when a frame from the start is not
        valid (a byte other than a start marker where a frame should start, an
        incompatibility flag other than SIGNED, an id the dialect does not know, a bad CRC);
        ``stop`` is then its offset.
    """
    i = 0
    k = 0
    while i < n:
        b = buf[i]
        if b == 0xFD:
            if n - i < 10:
                break
            ln = buf[i + 1]
            incompat = buf[i + 2]
            if incompat & ~KNOWN_INCOMPAT_FLAGS:
                return NOT_CLEAN, i
            end = i + 12 + ln + (SIGNATURE_LEN if incompat & 0x01 else 0)
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            hdr = 10
        elif b == 0xFE:
            if n - i < 6:
                break
            ln = buf[i + 1]
            incompat = 0
            end = i + 8 + ln
            msgid = buf[i + 5]
            hdr = 6
        else:
            return NOT_CLEAN, i
        if end > n:
            break
        if msgid >= 65536 or crc_extra[msgid] < 0:
            return NOT_CLEAN, i
        crc_at = i + hdr + ln
        crc = 0xFFFF
        for j in range(i + 1, crc_at + 1):
            x = buf[j] if j < crc_at else crc_extra[msgid]
            t = (x ^ crc) & 0xFF
            t = (t ^ (t << 4)) & 0xFF
            crc = ((crc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
        if crc != (buf[crc_at] | (buf[crc_at + 1] << 8)):
            return NOT_CLEAN, i
        out[k, 0] = i
        out[k, 1] = end
        out[k, 2] = hdr
        out[k, 3] = ln
        out[k, 4] = msgid
        out[k, 5] = incompat
        k += 1
        i = end
    return k, i


try:
    walk = numba.njit(cache=True, **_OPTIONS)(_walk)
except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
    log.info("no writable numba cache directory (%s); the frame walk is compiled in each process", exc)
    walk = numba.njit(**_OPTIONS)(_walk)


def crc_extra_table(crc_extras: dict[int, int]) -> np.ndarray:
    """``walk``'s table from ``msgid -> CRC extra`` (ids of 65536 and above stay unknown)."""
    table = np.full(1 << 16, -1, dtype=np.int32)
    for msgid, extra in crc_extras.items():
        if 0 <= msgid < 1 << 16:
            table[msgid] = extra
    return table


def rows_for(n: int) -> int:
    """The output rows ``walk`` may need for a buffer of ``n`` bytes."""
    return n // MIN_FRAME_LEN + 1
