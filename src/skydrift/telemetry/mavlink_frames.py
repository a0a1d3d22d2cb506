"""MAVLink 1/2 frame decoding: bytes in, pymavlink message objects out, in time linear in the input.

``FastParser`` splits frames, checks each CRC (with the message's CRC extra) in C and
builds the same message objects (same fields, header, raw ``get_msgbuf()``) as
pymavlink's ``MAVLink.parse_buffer``.  It exists because pymavlink's parser is about
2-3x slower per frame (``bench/fuzz.py`` prints both) and, on a stream with garbage,
recovers fewer frames.

Resynchronisation is where a frame parser gets slow or wrong: after a start marker
(0xFD, 0xFE) that does not begin a valid frame, the parser moves one byte on.  Every
check at a position costs at most one frame length (<= 280 bytes, CRC in C), and a
frame of a message id unknown to the dialect (no CRC extra, so not checkable) is only
taken when no CRC-valid known frame starts inside it; that look-ahead scans each
position at most once per call (a monotone pointer), so the cost stays linear in the
input on every input, crafted or not.

Per the MAVLink 2 spec, a frame with an incompatibility flag other than 0x01 (SIGNED)
is dropped.  When a signature verifier is given (``signing.SignatureVerifier``),
unsigned and badly signed frames are dropped.  Every drop is counted by reason in
``FastParser.drops``.

Two ways to feed it: ``parse(data)`` for a stream (TCP, serial: a frame cut by a read
boundary is completed by the next read) and ``parse(data, final=True)`` for a UDP
datagram (complete on its own: a frame running past its end is truncated, and nothing
is carried over into the next datagram, which may come from another sender).  What a
stream decodes does not depend on where its reads end; after junk, a frame may come out
up to one frame length (280 bytes) of stream later than the read that completed it (so
that reads of a few bytes do not rescan the junk kept at every read).

One loop takes the frames; it asks each candidate start marker for its verdict either one
at a time or, after a bad candidate in a long buffer, gets every verdict at once from
``_Verdicts`` (numpy): the same rules either way (tests/unit/link checks they agree).
"""

from __future__ import annotations

import binascii
import functools
import math
import re
from bisect import bisect_left

import numpy as np

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from . import frame_walk

#: Incompatibility flags this decoder understands (MAVLINK_IFLAG_SIGNED); any other bit -> drop.
#: One definition for this module and the compiled walk of clean buffers.
KNOWN_INCOMPAT_FLAGS = frame_walk.KNOWN_INCOMPAT_FLAGS
SIGNATURE_LEN = frame_walk.SIGNATURE_LEN
#: Reasons a frame (or stretch of bytes) is dropped: keys of ``FastParser.drops``.
DROP_REASONS = ("bad_crc", "incompat_flags", "unsigned", "bad_signature", "truncated")

_STX = re.compile(b"[\xfd\xfe]")

# X.25 (CRC-16/MCRF4XX) is the bit-reflected twin of CRC-16/CCITT, which binascii computes in C:
# reflect every input byte, run crc_hqx, reflect the 16-bit result.
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def x25_crc(data: bytes) -> int:
    """CRC-16/MCRF4XX of ``data`` (MAVLink's checksum), computed in C via ``binascii.crc_hqx``."""
    x = binascii.crc_hqx(data.translate(_REV8), 0xFFFF)
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def _frame_crc_ok(buf: bytes, start: int, crc_at: int, crc_extra: int) -> bool:
    """True when the frame starting at ``start`` (its start marker) carries the right X.25 CRC at
    ``crc_at``: over the bytes after the marker up to the CRC, then the message's CRC extra."""
    calc = binascii.crc_hqx(crc_extra, binascii.crc_hqx(buf[start + 1 : crc_at].translate(_REV8), 0xFFFF))
    return ((_REV8[calc & 0xFF] << 8) | _REV8[calc >> 8]) == (buf[crc_at] | (buf[crc_at + 1] << 8))


# -- hostile data: every candidate at once ----------------------------------------------------------
# On valid traffic every frame's CRC is computed once, in C, and the loop below visits each
# frame once.  Crafted data can instead put a plausible header (start marker, known id, length
# 255) at every byte, and a byte-by-byte resync then costs a CRC over up to 264 bytes plus a
# pass of the Python loop per byte.  So once a buffer shows a bad frame, the rest of it is
# checked with numpy, all candidate positions at once: CRCs are linear, and with P[j] the CRC
# state after the first j (bit-reflected) bytes from state 0, the CRC of bytes [a, b) from
# state s is Z_(b-a)(s ^ P[a]) ^ P[b], where Z_k advances a state over k zero bytes (a linear
# map, kept as two 256-entry tables per k).  The Python loop then only visits the frames taken.
_MAX_CRC_LEN = 10 - 1 + 255  # header after the marker + payload
#: Below this many bytes left, one candidate at a time is cheaper than setting up the vector scan
#: (measured on junk datagrams of 128 B to 40 KB; ~40 numpy calls cost as much as ~400 candidates).
_VECTOR_MIN_BYTES = 512
_PREFIX_NUMPY_MIN_BYTES = 4096
# rough costs (µs, measured here) that choose between one CRC per candidate and the prefix states
_CRC_CALL_US, _CRC_BYTE_US, _PREFIX_BYTE_US = 0.4, 0.006, 0.3
#: The longest frame (MAVLink 2, signed, 255-byte payload).
_MAX_FRAME_LEN = 12 + 255 + SIGNATURE_LEN
#: On a stream, a frame of unknown id is decided once this many bytes from its start are in.
_UNKNOWN_LOOKAHEAD = 2 * (_MAX_CRC_LEN + 3 + SIGNATURE_LEN)
_CRC_TAB = [binascii.crc_hqx(bytes([x]), 0) for x in range(256)]
_VEC: dict[str, np.ndarray] = {}


def _vector_tables() -> dict[str, np.ndarray]:
    """Zero-advance tables (k = 0..264), the CRC table, and the known ids with their CRC extras."""
    if not _VEC:
        zt = np.zeros((_MAX_CRC_LEN + 1, 512), dtype=np.int32)
        for k in range(_MAX_CRC_LEN + 1):
            zeros = bytes(k)
            basis = [binascii.crc_hqx(zeros, 1 << bit) for bit in range(16)]
            for half in (0, 8):
                tab = [0] * 256
                for x in range(1, 256):
                    low = x & -x
                    tab[x] = tab[x ^ low] ^ basis[half + low.bit_length() - 1]
                off = 256 if half else 0
                zt[k, off : off + 256] = tab
        ids = np.array(sorted(mavlink2.mavlink_map), dtype=np.int32)
        extra = np.array([_REV8[mavlink2.mavlink_map[int(m)].crc_extra] for m in ids], dtype=np.int32)
        _VEC.update(zt=zt, tab=np.array(_CRC_TAB, dtype=np.int32), rev8=np.frombuffer(_REV8, np.uint8).astype(np.int32),
                    ids=ids, extra=extra)
    return _VEC


def _prefix_states(reflected: bytes, vec: dict) -> np.ndarray:
    """P[j] (j = 0..n, padded to whole blocks): crc_hqx state after reflected[:j] from state 0.

    Block-wise: the states inside every block from 0 (one vector step per byte offset, all
    blocks at once), the blocks chained (one step per block), then combined with Z_r.  The
    block size grows with n so that both loops stay short.
    """
    zt, tab = vec["zt"], vec["tab"]
    n = len(reflected)
    if n < _PREFIX_NUMPY_MIN_BYTES:  # a plain loop (~0.2 µs per byte) beats ~100 small numpy calls
        ptab = _CRC_TAB
        st = 0
        out = [0]
        append = out.append
        for b in reflected:
            st = ((st << 8) & 0xFFFF) ^ ptab[(st >> 8) ^ b]
            append(st)
        return np.array(out, dtype=np.int32)
    bsz = int(min(64, max(8, math.isqrt(n) // 2)))
    nb = max(1, -(-n // bsz))
    t2 = np.zeros(nb * bsz, dtype=np.int32)
    t2[:n] = np.frombuffer(reflected, dtype=np.uint8)
    t2 = t2.reshape(nb, bsz)
    g_in = np.zeros((nb, bsz + 1), dtype=np.int32)
    g = g_in[:, 0]
    for r in range(bsz):
        g = ((g << 8) & 0xFFFF) ^ tab[(g >> 8) ^ t2[:, r]]
        g_in[:, r + 1] = g
    zb = zt[bsz].tolist()
    starts = [0] * (nb + 1)
    st = 0
    for q, gq in enumerate(g_in[:, bsz].tolist()):
        starts[q] = st
        st = zb[st & 0xFF] ^ zb[256 + (st >> 8)] ^ gq
    starts[nb] = st
    sv = np.array(starts[:nb], dtype=np.int32)[:, None]
    r = np.arange(bsz)[None, :]
    p = zt[r, sv & 0xFF] ^ zt[r, 256 + (sv >> 8)] ^ g_in[:, :bsz]
    return np.concatenate((p.reshape(-1), np.array([st], dtype=np.int32)))


# Verdicts on a frame candidate (see FastParser.parse).
_TAKE, _CUT, _BAD_CRC, _JUNK, _SWITCH = range(5)


class _Verdicts:
    """The verdict on every candidate of ``buf[i:]`` at once (see the note above on hostile data).

    Only the candidates the parse loop must visit are kept, as Python lists in position
    order (``stops``): those that may be taken (``_TAKE``) and those that run past the end
    (``_CUT``, only in the last ~300 bytes; of a datagram, only the first).  The candidates with a bad CRC are counted in
    bulk by ``bad_crc_before`` (those inside a frame taken excluded, as the one-at-a-time
    path never visits them).
    """

    __slots__ = ("stops", "kind", "end", "hdr", "ln", "msgid", "incompat", "_failed", "taken_from", "taken_to")

    def __init__(self, buf: bytes, i: int, n: int, final: bool) -> None:
        vec = _vector_tables()
        arr = np.frombuffer(buf, dtype=np.uint8)
        a = np.zeros(n + _MAX_CRC_LEN + 16, dtype=np.int32)
        a[:n] = arr
        tail = arr[i:]
        c = i + np.flatnonzero((tail == 0xFD) | (tail == 0xFE))
        v2 = a[c] == 0xFD
        hdr = np.where(v2, 10, 6)
        ln = a[c + 1]
        incompat = np.where(v2, a[c + 2], 0)
        msgid = np.where(v2, a[c + 7] | (a[c + 8] << 8) | (a[c + 9] << 16), a[c + 5])
        end = c + hdr + 2 + ln + SIGNATURE_LEN * (incompat & 1)
        complete = (c + hdr <= n) & (end <= n)
        crc_at = np.minimum(c + hdr + ln, n)
        ids = vec["ids"]
        k = np.minimum(np.searchsorted(ids, msgid), len(ids) - 1)
        known = ids[k] == msgid
        # the CRC state over [c + 1, crc_at) of every complete candidate of a known id
        sel = np.flatnonzero(known & complete)
        lo, hi = c[sel] + 1, crc_at[sel]
        reflected = buf.translate(_REV8)
        if len(sel) * _CRC_CALL_US + int(np.sum(hi - lo)) * _CRC_BYTE_US < _PREFIX_BYTE_US * n:
            # few or short candidates: one C CRC each is cheaper than the prefix states
            crc_hqx = binascii.crc_hqx
            st = np.array([crc_hqx(reflected[x:y], 0xFFFF) for x, y in zip(lo.tolist(), hi.tolist())], dtype=np.int32)
        else:
            prefix = _prefix_states(reflected, vec)
            x = 0xFFFF ^ prefix[lo]
            zt = vec["zt"]
            span = hi - lo
            st = zt[span, x & 0xFF] ^ zt[span, 256 + (x >> 8)] ^ prefix[hi]
        st = ((st << 8) & 0xFFFF) ^ vec["tab"][(st >> 8) ^ vec["extra"][k[sel]]]
        rev8 = vec["rev8"]
        calc = (rev8[st & 0xFF] << 8) | rev8[st >> 8]
        valid_known = np.zeros(len(c), dtype=bool)
        valid_known[sel] = calc == (a[hi] | (a[hi + 1] << 8))
        # the unknown-id rule of FastParser._verdict, for all candidates at once
        vk = c[valid_known]
        next_vk = np.append(vk, n)[np.searchsorted(vk, c + 1)]
        end_c = np.minimum(end, n)
        followed = (a[end_c] == 0xFD) | (a[end_c] == 0xFE)
        if final:
            followed |= end == n
        else:  # an unknown id is decided only once every frame that may start inside it is complete
            complete &= known | (c + _UNKNOWN_LOOKAHEAD <= n)
        plain = (incompat & ~KNOWN_INCOMPAT_FLAGS) == 0
        take = valid_known | (~known & plain & complete & followed & (next_vk >= end))
        cut = ~complete
        if final:
            # a datagram counts one truncated frame at most and carries nothing over: past the
            # first cut candidate, the others (up to ~300 in the last bytes) are plain junk
            first_cut = np.flatnonzero(cut)[:1]
            cut[:] = False
            cut[first_cut] = True
        stop = take | cut
        self.stops = c[stop].tolist()
        self.kind = np.where(take[stop], _TAKE, _CUT).tolist()
        self.end = end[stop].tolist()
        self.hdr = hdr[stop].tolist()
        self.ln = ln[stop].tolist()
        self.msgid = msgid[stop].tolist()
        self.incompat = incompat[stop].tolist()
        self._failed = c[known & complete & ~valid_known]
        # the frames the parse loop took (their starts and ends), appended by the loop
        self.taken_from: list[int] = []
        self.taken_to: list[int] = []

    def bad_crc_before(self, stop: int) -> int:
        """Candidates with a bad CRC before ``stop``, not inside a frame taken."""
        failed = self._failed
        if not len(failed):
            return 0
        inside = 0
        if self.taken_from:
            inside = int(np.sum(np.searchsorted(failed, self.taken_to) - np.searchsorted(failed, self.taken_from)))
        return int(np.searchsorted(failed, stop)) - inside


def _frame_msgbuf(m) -> bytearray:
    return bytearray(m._frame)


def _frame_payload(m) -> bytearray:
    return bytearray(m._frame[6 : m._plen])


def _decoded_class(cls, constants: dict) -> type:
    """The class of the messages of ``cls`` that the parser builds itself: a subclass of
    pymavlink's, so every method and ``isinstance`` check works as on pymavlink's own.

    What is the same for every message of the type (``_type``, ``_fieldnames``, ...) is an
    attribute of the class instead of eight entries of each message's dict; the raw frame
    is kept as the bytes received, and ``_msgbuf`` / ``_payload`` (pymavlink's bytearray
    copies) are made from it on first use.  Registered in this module under its name, so
    that its messages pickle.
    """
    name = f"Decoded_{cls.__name__}"
    ns = dict(constants)
    ns.update(__module__=__name__, __qualname__=name, __doc__=f"{cls.msgname}, decoded by FastParser (see _decoded_class).",
              _msgbuf=functools.cached_property(_frame_msgbuf), _payload=functools.cached_property(_frame_payload))
    sub = type(name, (cls,), ns)
    globals()[name] = sub
    return sub


class _Layout:
    """How to turn one message type's wire payload into a pymavlink message (as pymavlink's decode does)."""

    __slots__ = ("cls", "unpack", "unpack_from", "size", "crc_extra", "plain", "orders", "slices", "has_bytes", "names",
                 "template", "direct", "build", "decoded_cls")

    def __init__(self, cls) -> None:
        self.cls = cls
        self.unpack = cls.unpacker.unpack
        self.unpack_from = cls.unpacker.unpack_from
        self.size = cls.unpacker.size
        self.crc_extra = bytes([cls.crc_extra]).translate(_REV8)
        lengths = cls.lengths
        self.plain = sum(lengths) == len(lengths)
        self.orders = list(cls.orders)
        self.slices = [(sum(lengths[:o]), lengths[o]) for o in cls.orders]
        self.has_bytes = any(f == "char" or f.startswith("char[") for f in cls.fieldtypes)
        self.names = list(cls.fieldnames)
        # The attributes pymavlink's constructors set besides the fields.  Filling the instance
        # dict directly is much faster than the constructor; it is only done for the message
        # types whose constructor provably does nothing else (checked here on a zero payload;
        # text fields, for one, get extra processing).
        self.template = {
            "_payload": None, "_msgbuf": None, "_crc": None, "_fieldnames": cls.fieldnames, "_type": cls.msgname,
            "_signed": False, "_link_id": None, "_instances": None, "_instance_field": cls.instance_field,
            "_instance_offset": cls.instance_offset,
        }
        self.direct = False
        if not self.has_bytes:
            try:
                probe = cls(*self.args(self.unpack(bytes(self.size))))
                d = probe.__dict__
                self.direct = set(d) == set(self.template) | set(self.names) | {"_header"} and all(
                    d[k] == v for k, v in self.template.items() if k not in ("_payload", "_msgbuf", "_crc")
                )
            except Exception:  # noqa: BLE001 - unusual type: use the constructor
                self.direct = False
        self.build = self._compile() if self.direct else None
        self.decoded_cls = None
        if self.build is not None:
            constants = {k: v for k, v in self.template.items() if k not in ("_payload", "_msgbuf", "_crc")}
            self.decoded_cls = _decoded_class(cls, constants)

    def _compile(self):
        """A function: (unpacked wire tuple, header, CRC, frame bytes, CRC offset in the frame) ->
        the message's instance dict, as one dict display.

        Generated from pymavlink's own field tables (names, wire order, array lengths); this
        is what makes decoding cheap.
        """
        items = ["'_header': h", "'_crc': crc", "'_frame': frame", "'_plen': plen"]
        for name, (tip, k) in zip(self.names, self.slices):
            if not name.isidentifier():
                return None
            items.append(f"{name!r}: t[{tip}]" if k == 1 else f"{name!r}: list(t[{tip}:{tip + k}])")
        return eval(f"lambda t, h, crc, frame, plen: {{{', '.join(items)}}}", {})  # noqa: S307 - code built from pymavlink's tables

    def args(self, t: tuple) -> list:
        """Constructor arguments from the unpacked wire tuple (wire order -> declaration order, arrays)."""
        if self.plain:
            args = [t[o] for o in self.orders]
        else:
            args = [t[tip] if (k == 1 or isinstance(t[tip], bytes)) else list(t[tip : tip + k]) for tip, k in self.slices]
        if self.has_bytes:
            args = [a.rstrip(b"\x00") if isinstance(a, bytes) else a for a in args]
        return args


class RawFrame:
    """A valid MAVLink frame that was not decoded (its raw bytes, for recording; its header fields)."""

    __slots__ = ("msgbuf", "msgid", "seq", "sysid", "compid")

    def __init__(self, msgbuf: bytes, msgid: int, seq: int, sysid: int, compid: int) -> None:
        self.msgbuf = msgbuf
        self.msgid = msgid
        self.seq = seq
        self.sysid = sysid
        self.compid = compid


_LAYOUTS: dict[int, _Layout | None] = {}
_CRC_EXTRA = frame_walk.crc_extra_table({msgid: cls.crc_extra for msgid, cls in mavlink2.mavlink_map.items()})
_NOTHING: frozenset[int] = frozenset()
_HEADER = mavlink2.MAVLink_header
_new_header = _HEADER.__new__
_UNKNOWN = mavlink2.MAVLink_unknown
_new_unknown = _UNKNOWN.__new__
_UNKNOWN_TEMPLATE = {"_header": None, "_payload": None, "_msgbuf": None, "_crc": None, "_fieldnames": None, "_type": None,
                     "_signed": False, "_link_id": None, "_instances": None, "_instance_field": None, "data": None}


def _layout(msgid: int) -> _Layout | None:
    lay = _LAYOUTS.get(msgid, 0)
    if lay == 0:
        cls = mavlink2.mavlink_map.get(msgid)
        lay = _Layout(cls) if cls is not None else None
        _LAYOUTS[msgid] = lay
    return lay


def __getattr__(name: str):
    """``Decoded_<pymavlink class>`` on demand: a pickled message loads in a process that has
    not decoded that type yet (the classes are otherwise made on a type's first frame)."""
    if name.startswith("Decoded_"):
        cls = getattr(mavlink2, name[len("Decoded_"):], None)
        lay = _layout(cls.id) if isinstance(cls, type) and issubclass(cls, mavlink2.MAVLink_message) else None
        if lay is not None and lay.decoded_cls is not None and lay.decoded_cls.__name__ == name:
            return lay.decoded_cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class FastParser:
    """A MAVLink 1/2 frame parser that decodes what pymavlink decodes, faster and in linear time.

    Parameters
    ----------
    decode_ids : set of int, optional
        Decode only these message ids; the other valid frames come out as ``RawFrame``
        (raw bytes and header only, for recording and sequence counting), and so do
        frames of ids unknown to the dialect.  Without it every frame is decoded
        (unknown ids as pymavlink's ``MAVLink_unknown``).
    verifier : signing.SignatureVerifier, optional
        When given, only frames with a valid MAVLink 2 signature are returned; the
        others are dropped and counted (``drops["unsigned"]``, ``drops["bad_signature"]``).

    Attributes
    ----------
    skip_by_sysid : dict
        ``sysid -> message ids``: valid frames of these ids from that system come out as
        ``RawFrame`` (checked, counted, not decoded); empty by default.  A consumer that
        knows it will not use a stream of one vehicle (a fallback whose primary it
        receives) saves its decoding this way.
    bad_data : int
        Stretches of bytes that were not a valid frame (each stretch counted once).
    bytes_skipped : int
        Bytes in those stretches.
    drops : dict
        Frames dropped, by reason (``DROP_REASONS``).
    """

    def __init__(self, decode_ids: set[int] | None = None, *, verifier=None) -> None:
        self._buf = b""
        self._need = 0  # a stream's kept bytes worth a new scan (see the end of ``parse``)
        self._decode_ids = None if decode_ids is None else frozenset(decode_ids)
        self._verifier = verifier
        self._skip: frozenset[int] | set[int] = frozenset()
        #: sysid -> message ids returned as ``RawFrame`` (checked and counted, not decoded) for that
        #: system only: the fallback streams a consumer already knows it will not use (see
        #: ``skip_by_sysid`` below); the live monitor keeps this mapping up to date
        self.skip_by_sysid: dict[int, frozenset[int]] = {}
        self.bad_data = 0
        self.bytes_skipped = 0
        self.drops = dict.fromkeys(DROP_REASONS, 0)
        self._rows = np.empty((0, frame_walk.N_COLS), dtype=np.int64)  # frame_walk.walk's output, grown as needed

    def reset(self) -> None:
        """Forget a partial frame (e.g. after a stream reconnected)."""
        self._buf = b""
        self._need = 0

    @staticmethod
    def _valid_known_at(buf: bytes, j: int, n: int) -> bool:
        """True when a complete, CRC-valid frame of a message id known to the dialect starts at j."""
        stx = buf[j]
        if stx == 0xFD:
            if j + 10 > n:
                return False
            ln, hdr, msgid = buf[j + 1], 10, buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
        else:
            if j + 6 > n:
                return False
            ln, hdr, msgid = buf[j + 1], 6, buf[j + 5]
        lay = _layout(msgid)
        crc_at = j + hdr + ln
        if lay is None or crc_at + 2 > n:
            return False
        return _frame_crc_ok(buf, j, crc_at, lay.crc_extra)

    def parse(self, data: bytes, final: bool = False, skip_ids: frozenset[int] | set[int] = frozenset()) -> list:
        """Feed bytes; return the complete frames they finish, decoded (or as ``RawFrame``).

        Parameters
        ----------
        data : bytes
            The bytes of one read.
        final : bool
            The data is complete on its own (a UDP datagram): a frame running past its end is
            dropped as truncated and nothing is kept for the next call.  Otherwise (a stream)
            a partial frame at the end is kept and completed by the next call.
        skip_ids : set of int
            For this call, also return the valid frames of these ids as ``RawFrame`` (checked
            and counted as any other, not decoded): e.g. the fallback streams a consumer
            already knows it will not use.

        Notes
        -----
        One loop walks the start markers and takes frames; what it asks of each candidate
        (complete? CRC-valid? an unknown id that may be taken?) is answered either one
        candidate at a time (``_verdict``: cheap on valid traffic, one CRC per frame) or,
        once a long buffer shows a bad candidate, for every remaining candidate at once
        (``_Verdicts``, numpy): then the loop only visits the candidates that end up taken
        or cut, and the bad ones are counted in bulk.  Both answer the same question the
        same way, so the frames taken do not depend on which one answered.
        """
        if not final and self._buf and len(self._buf) + len(data) < self._need:
            self._buf += data  # nothing can be decided yet: see the end of this method
            return []
        self._skip = skip_ids
        if not self._buf and self._verifier is None:
            out = self._parse_clean(data, final)
            if out is not None:
                return out
        buf = self._buf + data if self._buf else bytes(data)
        drops = self.drops
        out: list = []
        n = len(buf)
        i = 0
        keep = n
        bad = False  # inside a stretch of bytes that is not a frame
        truncated_seen = False  # one truncated frame per datagram at most: the rest is its tail
        search = _STX.search
        emit = self._emit
        look = [-1, -1]  # scalar look-ahead: no CRC-valid known frame starts in [look[0], look[1])
        vec: _Verdicts | None = None
        k = 0  # index into vec's stops
        while i < n:
            if vec is None:
                m = search(buf, i)
                g = m.start() if m is not None else n
            else:
                k = bisect_left(vec.stops, i, k)
                g = vec.stops[k] if k < len(vec.stops) else n
            if g > i:
                if not bad:
                    self.bad_data += 1
                    bad = True
                self.bytes_skipped += g - i
            if g >= n:
                break
            if vec is None:
                verdict, end, hdr, ln, msgid, incompat, lay = self._verdict(buf, g, n, final, look)
                if verdict == _SWITCH or (verdict == _BAD_CRC and n - g >= _VECTOR_MIN_BYTES):
                    vec = _Verdicts(buf, g, n, final)  # from here on: every candidate at once
                    k = 0
                    i = g
                    continue
            else:
                verdict = vec.kind[k]
                end, hdr, ln, msgid, incompat = vec.end[k], vec.hdr[k], vec.ln[k], vec.msgid[k], vec.incompat[k]
                lay = _LAYOUTS.get(msgid, 0)
                if lay == 0:
                    lay = _layout(msgid)
            if verdict == _TAKE:
                if emit(buf, g, end, hdr, ln, msgid, incompat, lay, out):
                    bad = False
                    if vec is not None:
                        vec.taken_from.append(g)
                        vec.taken_to.append(end)
                    i = end
                    continue
            elif verdict == _CUT:
                if not final:  # a frame that may finish with the next read: stop here
                    keep = g
                    break
                if not truncated_seen:
                    drops["truncated"] += 1
                    truncated_seen = True
            elif verdict == _BAD_CRC:
                drops["bad_crc"] += 1
            # not a frame (or a dropped one, maybe a chance CRC match in junk): move on by one
            # byte, not by the frame, so that it never hides a real frame starting inside it
            if not bad:
                self.bad_data += 1
                bad = True
            self.bytes_skipped += 1
            i = g + 1
        if vec is not None:
            drops["bad_crc"] += vec.bad_crc_before(keep)
        self._buf = b"" if final or keep >= n else buf[keep:]
        # A stream stopped at a frame it cannot decide yet re-examines what follows it on the
        # next call.  After an all-candidates scan that costs the whole kept tail, so the next
        # scan waits for a frame's length of new bytes: reads of a few bytes (a serial link)
        # then cost O(1) each instead of a scan of the tail each, and the total stays linear.
        self._need = len(self._buf) + _MAX_FRAME_LEN if vec is not None and self._buf else 0
        return out

    def _parse_clean(self, data: bytes, final: bool) -> list | None:
        """The frames of ``data`` when it is nothing but back-to-back valid frames of known ids
        (the traffic of a healthy link), None otherwise (then ``parse``'s general loop decides,
        from the start, with nothing counted here).

        The same frames as the general loop, for less: the headers are walked and every CRC
        checked by compiled code (``frame_walk.walk``) before anything is built, with no search
        for start markers; then the messages of the common types (``_Layout.build``) are built
        without ``_emit``'s checks that cannot fail here (no verifier, flags checked).  On a
        stream, a frame cut by the end of the read is kept for the next one, as the general
        loop keeps it.  At most one pass over the data before the general loop, so the cost
        stays linear.
        """
        buf = bytes(data)
        n = len(buf)
        rows = self._rows
        if len(rows) < frame_walk.rows_for(n):
            rows = self._rows = np.empty((frame_walk.rows_for(n), frame_walk.N_COLS), dtype=np.int64)
        count, stop = frame_walk.walk(buf, n, _CRC_EXTRA, rows)
        if count == frame_walk.NOT_CLEAN or (final and stop < n):
            return None  # not valid frames (or a truncated one): the general loop decides and counts
        layouts = _LAYOUTS
        decode_ids = self._decode_ids
        skip = self._skip
        skm = self.skip_by_sysid
        emit = self._emit
        new_header = _new_header
        header_cls = _HEADER
        raw_frame = RawFrame
        new_object = object.__new__
        out: list = []
        append = out.append
        for i, end, hdr, ln, msgid, incompat in rows[:count].tolist():
            lay = layouts.get(msgid, 0)
            if lay == 0:
                lay = _layout(msgid)
            crc_at = i + hdr + ln
            crc = buf[crc_at] | (buf[crc_at + 1] << 8)
            build = lay.build
            if hdr == 10:
                seq, sysid, compid, compat = buf[i + 4], buf[i + 5], buf[i + 6], buf[i + 3]
            else:
                seq, sysid, compid, compat = buf[i + 2], buf[i + 3], buf[i + 4], 0
            if msgid in skip or (skm and msgid in skm.get(sysid, _NOTHING)) or (decode_ids is not None and msgid not in decode_ids):
                append(raw_frame(buf[i:end], msgid, seq, sysid, compid))  # what _emit gives it here (a known id)
            elif build is None or ln > lay.size or incompat:
                emit(buf, i, end, hdr, ln, msgid, incompat, lay, out)  # never dropped here: no verifier, flags checked
            else:
                # _emit's decode of an unsigned frame of a common type, inline (MAVLink 2 drops the
                # payload's trailing zero bytes: put them back)
                size = lay.size
                h = new_header(header_cls)
                h.__dict__ = {"mlen": ln, "seq": seq, "srcSystem": sysid, "srcComponent": compid, "msgId": msgid,
                              "incompat_flags": 0, "compat_flags": compat}
                m = new_object(lay.decoded_cls)
                m.__dict__ = build(lay.unpack_from(buf, i + hdr) if ln == size else lay.unpack(buf[i + hdr : crc_at] + bytes(size - ln)),
                                   h, crc, buf[i:end], crc_at - i)
                append(m)
        self._buf = buf[stop:] if stop < n else b""
        self._need = 0
        return out

    @classmethod
    def _verdict(cls, buf: bytes, g: int, n: int, final: bool, look: list) -> tuple:
        """What the frame candidate at ``g`` (a start marker) is: ``(verdict, end, hdr, ln, msgid, incompat, layout)``.

        ``_CUT``: it runs past the end of the data (or, on a stream, is of an unknown id and
        a frame that may start inside it is not complete yet); ``_BAD_CRC``; ``_TAKE``: a
        CRC-valid frame of a known id, or a frame of an unknown id that may be taken;
        ``_JUNK``: an unknown id that may not; ``_SWITCH``: an unknown id in a long buffer
        (the look-ahead is cheaper for all candidates at once).
        """
        if buf[g] == 0xFD:
            if n - g < 10:
                return _CUT, 0, 0, 0, 0, 0, None
            ln = buf[g + 1]
            incompat = buf[g + 2]
            end = g + 12 + ln + (SIGNATURE_LEN if incompat & 0x01 else 0)
            msgid = buf[g + 7] | (buf[g + 8] << 8) | (buf[g + 9] << 16)
            hdr = 10
        else:
            if n - g < 6:
                return _CUT, 0, 0, 0, 0, 0, None
            ln = buf[g + 1]
            incompat = 0
            end = g + 8 + ln
            msgid = buf[g + 5]
            hdr = 6
        if end > n:
            return _CUT, end, hdr, ln, msgid, incompat, None
        lay = _LAYOUTS.get(msgid, 0)
        if lay == 0:
            lay = _layout(msgid)
        if lay is not None:
            crc_at = g + hdr + ln
            ok = _frame_crc_ok(buf, g, crc_at, lay.crc_extra)
            return (_TAKE if ok else _BAD_CRC), end, hdr, ln, msgid, incompat, lay
        if not final and n - g < _UNKNOWN_LOOKAHEAD:
            return _CUT, end, hdr, ln, msgid, incompat, None  # decide with more data
        if n - g >= _VECTOR_MIN_BYTES:
            return _SWITCH, end, hdr, ln, msgid, incompat, None
        # An unknown message id cannot be CRC-checked (no CRC extra), so a start marker inside
        # garbage would swallow real frames: take it only when another frame (or the end of the
        # data) follows and no valid frame of a known id starts inside it.  (With flags we do
        # not know either, nothing about it can be checked: junk.)
        if incompat & ~KNOWN_INCOMPAT_FLAGS or not (end == n or buf[end] == 0xFD or buf[end] == 0xFE):
            return _JUNK, end, hdr, ln, msgid, incompat, None
        if not (look[0] <= g + 1 <= look[1]):
            # g only grows, so each rescan starts past the previous one: linear in total
            look[0] = j = g + 1
            while True:
                m = _STX.search(buf, j)
                if m is None:
                    look[1] = n
                    break
                j = m.start()
                if cls._valid_known_at(buf, j, n):
                    look[1] = j
                    break
                j += 1
        return (_TAKE if look[1] >= end else _JUNK), end, hdr, ln, msgid, incompat, None

    def _emit(self, buf: bytes, i: int, end: int, hdr: int, ln: int, msgid: int, incompat: int, lay, out: list) -> bool:
        """Take the frame buf[i:end] (CRC-valid if its id is known): check flags and signature, decode.

        Returns False when the frame is dropped (counted by reason): the caller then moves on by
        one byte, not by the frame, so that a dropped frame (maybe a chance CRC match in junk)
        never hides a real frame that starts inside it.
        """
        drops = self.drops
        if incompat & ~KNOWN_INCOMPAT_FLAGS:
            drops["incompat_flags"] += 1
            return False
        if hdr == 10:
            seq, sysid, compid = buf[i + 4], buf[i + 5], buf[i + 6]
        else:
            seq, sysid, compid = buf[i + 2], buf[i + 3], buf[i + 4]
        link_id = None
        verifier = self._verifier
        if verifier is not None:
            if not incompat & 0x01:
                drops["unsigned"] += 1
                return False
            if not verifier.check(buf[i:end], sysid, compid):
                drops["bad_signature"] += 1
                return False
            link_id = buf[end - SIGNATURE_LEN]
        decode_ids = self._decode_ids
        skm = self.skip_by_sysid
        if (lay is None or (decode_ids is not None and msgid not in decode_ids) or msgid in self._skip
                or (skm and msgid in skm.get(sysid, _NOTHING))):
            if lay is None and decode_ids is None:
                # what MAVLink_unknown(msgid, frame) holds, filled in directly (its constructor
                # chain costs more than the rest of the frame: junk can be made of such frames);
                # pymavlink leaves an unknown message's header empty: it is filled in here
                h = _new_header(_HEADER)
                h.__dict__ = {"mlen": ln, "seq": seq, "srcSystem": sysid, "srcComponent": compid, "msgId": msgid,
                              "incompat_flags": incompat, "compat_flags": buf[i + 3] if hdr == 10 else 0}
                raw = buf[i:end]
                d = _UNKNOWN_TEMPLATE.copy()
                d["_header"] = h
                d["_msgbuf"] = bytearray(raw)
                d["data"] = bytearray(raw)
                d["_type"] = "UNKNOWN_%u" % msgid
                d["_fieldnames"] = ["data"]
                mu = _new_unknown(_UNKNOWN)
                mu.__dict__ = d
                out.append(mu)
            else:
                out.append(RawFrame(buf[i:end], msgid, seq, sysid, compid))
            return True
        crc_at = i + hdr + ln
        size = lay.size
        if ln == size:
            t = lay.unpack_from(buf, i + hdr)
        else:
            payload = buf[i + hdr : crc_at]
            t = lay.unpack(payload + bytes(size - ln) if ln < size else payload[:size])
        h = _new_header(_HEADER)
        h.__dict__ = {"mlen": ln, "seq": seq, "srcSystem": sysid, "srcComponent": compid, "msgId": msgid,
                      "incompat_flags": incompat, "compat_flags": buf[i + 3] if hdr == 10 else 0}
        crc = buf[crc_at] | (buf[crc_at + 1] << 8)
        build = lay.build
        if build is not None:
            m = object.__new__(lay.decoded_cls)
            m.__dict__ = d = build(t, h, crc, buf[i:end], crc_at - i)
        else:
            m = lay.cls(*lay.args(t))
            d = m.__dict__
            msgbuf = bytearray(buf[i:end])
            d["_msgbuf"] = msgbuf
            d["_payload"] = msgbuf[6 : crc_at - i]
            d["_crc"] = crc
            d["_header"] = h
        if link_id is not None:  # as pymavlink: _signed is True only for a verified signature
            d["_signed"] = True
            d["_link_id"] = link_id
        out.append(m)
        return True
