"""The frame batch that travels from ingest to worker (msgpack), and its decoding.

One batch holds the frames of one flush interval (``skydrift ingest --batch-ms``) of every
vehicle of one shard that sent something (one broker message per shard and flush, not one
per vehicle: the broker, the ingest's publishing and the worker's delivery cost per message,
and at 20 ms per flush a vehicle's frames alone are a few hundred bytes).  Each record is the
frames of one vehicle from one datagram (or stream read), exactly as received, with

* ``sysid``: the vehicle (every frame of the record has this system id in its header; the
  worker checks it, and scores a record only if the vehicle belongs to the batch's shard);
* ``t_arrival_us``: arrival time at the ingest (µs, UNIX; kernel receive time for UDP),
  the time the monitor uses for latency and link loss;
* ``t_vehicle_us``: the vehicle clock of the record's last timestamped frame (µs since
  boot: ``time_boot_ms`` or ``time_usec`` of the message; -1 when none carries one);
* the sender (index into the batch's source labels: ``host:port`` or the endpoint).

The records of one vehicle keep their arrival order.  The batch also carries
``origin_unix_s``, the arrival time of the ingest's first frame: the origin of the warnings'
``t_s`` (as ``skydrift monitor`` counts from its first message).

msgpack (a C-accelerated, well-kept format) rather than JSON: the payload is binary
frames and this path runs thousands of times per second.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

import msgpack
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

VERSION = 2
_TIME_FIELDS = {"time_boot_ms": 1000, "time_usec": 1}
_TYPES = {"uint32_t": struct.Struct("<I"), "uint64_t": struct.Struct("<Q")}


def _clock_table() -> dict[int, tuple[struct.Struct, int]]:
    """msgid -> (struct of its first wire field, µs per unit) for messages whose first wire
    field is the vehicle clock (MAVLink sorts fields by size, so a 64-bit ``time_usec`` or a
    32-bit ``time_boot_ms`` without 64-bit fields comes first)."""
    out = {}
    for msgid, cls in mavlink2.mavlink_map.items():
        names = getattr(cls, "ordered_fieldnames", None)
        if not names or names[0] not in _TIME_FIELDS:
            continue
        ftype = cls.fieldtypes[cls.fieldnames.index(names[0])]
        if ftype in _TYPES:
            out[msgid] = (_TYPES[ftype], _TIME_FIELDS[names[0]])
    return out


_CLOCK = _clock_table()


def vehicle_clock_us(msgbuf: bytes, msgid: int) -> int:
    """The vehicle clock (µs since boot) carried by one frame, -1 if it carries none."""
    spec = _CLOCK.get(msgid)
    if spec is None:
        return -1
    st, scale = spec
    hdr = 10 if msgbuf[0] == 0xFD else 6
    ln = msgbuf[1]
    raw = msgbuf[hdr : hdr + min(ln, st.size)]
    if len(raw) < st.size:  # MAVLink 2 drops trailing zero bytes of the payload
        raw = raw + bytes(st.size - len(raw))
    return st.unpack(raw)[0] * scale


def split_datagram(data: bytes, wanted: frozenset[int]) -> list[tuple[int, bytes, int]]:
    """``[(sysid, frames, t_vehicle_us), ...]``: the frames of the ``wanted`` message ids in one
    datagram, grouped by system id in order (usually one group: the whole datagram, not copied).

    Frame boundaries come from the headers (start marker, payload length, signature flag); no
    CRC is checked here — the worker's parser checks every frame it scores, so a bad frame costs
    broker bytes, never a wrong sample.  Written by hand because it runs per datagram on the
    ingest's hot path, where splitting through a full parser costs ~10x more.
    """
    n = len(data)
    i = 0
    parts: list[tuple[int, int, int, int]] = []  # (sysid, start, end, msgid)
    whole = True  # every byte of the datagram is in a wanted frame
    first = -1
    one = True  # every frame is of the first frame's system
    while i < n:
        b = data[i]
        if b == 0xFD and i + 10 <= n:
            end = i + 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
            sysid, msgid = data[i + 5], data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif b == 0xFE and i + 6 <= n:
            end = i + 8 + data[i + 1]
            sysid, msgid = data[i + 3], data[i + 5]
        else:
            i += 1  # not a frame start: skip the byte (the worker's parser would drop it too)
            whole = False
            continue
        if end > n:
            whole = False
            break
        if msgid in wanted:
            parts.append((sysid, i, end, msgid))
            if sysid != first:
                if first < 0:
                    first = sysid
                else:
                    one = False
        else:
            whole = False
        i = end
    if not parts:
        return []
    if whole and one:
        return [(first, data, _clock_of(data, parts))]
    groups: dict[int, list] = {}
    for p in parts:
        groups.setdefault(p[0], []).append(p)
    return [(sysid, b"".join([data[a:e] for _, a, e, _ in ps]), _clock_of(data, ps)) for sysid, ps in groups.items()]


def _clock_of(data: bytes, parts) -> int:
    for _, a, e, msgid in reversed(parts):
        if msgid in _CLOCK:
            return vehicle_clock_us(data[a:e], msgid)
    return -1


class Record(NamedTuple):
    """The frames of one vehicle from one read."""

    sysid: int
    t_arrival_us: int
    t_vehicle_us: int
    source: str
    frames: bytes


def encode_batch(origin_unix_s: float, records: list[tuple[int, int, int, str, bytes]]) -> bytes:
    """msgpack of ``[VERSION, origin_unix_s, sources, [[sysid, t_arrival_us, t_vehicle_us, source_index, frames], ...]]``
    from ``records`` ``(sysid, t_arrival_us, t_vehicle_us, source, frames)``."""
    sources: dict[str, int] = {}
    rows = []
    for sysid, t_us, tv_us, src, frames in records:
        k = sources.get(src)
        if k is None:
            k = sources[src] = len(sources)
        rows.append((sysid, t_us, tv_us, k, frames))
    return msgpack.packb((VERSION, origin_unix_s, list(sources), rows), use_bin_type=True)


def decode_batch(data: bytes) -> tuple[float, list[Record]]:
    """(origin_unix_s, records); ``ValueError`` for a batch this version cannot read (malformed,
    another version, a system id outside 0..255)."""
    try:
        obj: Any = msgpack.unpackb(data, raw=False, use_list=False)
        version = obj[0]
        if version != VERSION:
            raise ValueError(f"frame batch version {version} (this skydrift reads {VERSION})")
        _, origin, sources, rows = obj
        out = [Record(int(sid), int(t), int(tv), str(sources[k]), bytes(f)) for sid, t, tv, k, f in rows]
    except (ValueError, TypeError, IndexError, KeyError, msgpack.UnpackException) as exc:
        raise ValueError(f"not a skydrift frame batch: {exc}") from exc
    for r in out:
        if not 0 <= r.sysid <= 255:
            raise ValueError(f"not a skydrift frame batch: system id {r.sysid}")
    return float(origin), out
