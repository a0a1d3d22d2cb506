"""MAVLink .tlog in: the recorded packets as records (pymavlink message + arrival time).

A .tlog is a sequence of MAVLink packets, each prefixed by its 8-byte
big-endian arrival time (µs UNIX).  The packets are parsed by pymavlink (its
mmap reader, decoding only the message types asked for, so the rest is never
decoded); each record is the message with ``_timestamp`` set to its arrival
time (s, UNIX).  Aligning them into samples is alignment's job, with the same
aligner as a live link (``skydrift.alignment.mavlink``).

pymavlink resynchronises on damage: an unknown byte where a packet should
start is skipped, a packet with a bad CRC comes back as ``BAD_DATA`` (counted
in ``stats["packets_undecodable"]``), and a truncated last packet is ignored (counted in
``stats["truncated_tail_bytes"]``).
"""

from __future__ import annotations

import logging
import os
import re
import struct
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from ..errors import TelemetryError
from .files import ProgressFn, plain_file

log = logging.getLogger(__name__)

TypeSelector = Callable[[Iterable[str]], Iterable[str]]
"""Given the message types present in a file, the ones to decode."""


START_PROBE_PACKETS = 64
"""The log's start time is checked against the median arrival time of this many first packets."""
START_AGREEMENT_S = 86400.0
"""A first packet's arrival time further than this (s) from that median is a damaged stamp."""


START_CHAIN_PACKETS = 4
"""Leading damage ends where this many packets follow one another (stamp, magic byte, length)."""
START_SEARCH_BYTES = 1 << 20
"""How far into the file the first such chain is looked for (bytes)."""


def first_timestamp_s(path: Path, stats: dict[str, Any] | None = None) -> float:
    """Arrival time the log starts at (s, UNIX): the first packet's.

    Unless that stamp is damaged (zeroed, or a wild value: more than a day from the median of
    the first ``START_PROBE_PACKETS`` packets' stamps); then the first packet's that agrees
    with them, so that one bad stamp cannot shift every later time (``read_tlog`` replaces
    the stamps that disagree with the start).  Damage at the very start of the file (the
    first packet zeroed with its stamp) is stepped over to the first chain of
    ``START_CHAIN_PACKETS`` packets; its length goes to ``stats["leading_damaged_bytes"]``.
    """
    with open(path, "rb") as f:
        # a MAVLink 2 packet is at most 280 bytes, plus the 8-byte stamp
        want = START_SEARCH_BYTES + START_PROBE_PACKETS * 288
        head = f.read(want)
    if len(head) < 8:
        raise TelemetryError(f"{path}: too short to be a tlog ({len(head)} bytes)")
    start = _chain_start(head, len(head) < want)
    if start and stats is not None:
        stats["leading_damaged_bytes"] = start
    stamps = [t * 1e-6 for t in _chained_stamps(head, start, START_PROBE_PACKETS)[0]]
    first = struct.unpack_from(">Q", head, start)[0] * 1e-6
    if len(stamps) < 3:
        return first
    median = float(np.median(stamps))
    return next((t for t in stamps if abs(t - median) <= START_AGREEMENT_S), first)


def _chain_start(head: bytes, whole_file: bool) -> int:
    """Offset of the first record that begins a chain of ``START_CHAIN_PACKETS`` packets (fewer
    when they end the file), whose stamps after the first are set and within
    ``START_AGREEMENT_S`` of each other (the first may be a damaged stamp, which
    ``first_timestamp_s`` steps over); 0 when there is none."""
    for m in re.finditer(b"[\xfd\xfe]", head[8:START_SEARCH_BYTES + 8]):
        o = m.start()
        stamps, p = _chained_stamps(head, o, START_CHAIN_PACKETS)
        later = stamps[1:]
        if ((len(stamps) == START_CHAIN_PACKETS or (stamps and whole_file and p == len(head)))
                and all(later) and (not later or (max(later) - min(later)) * 1e-6 <= START_AGREEMENT_S)):
            return o
    return 0


def _chained_stamps(head: bytes, o: int, most: int) -> tuple[list[int], int]:
    """The stamps (µs) of up to ``most`` records that follow one another from offset ``o`` (each a
    stamp, a magic byte and the length it gives), and the offset after the last."""
    stamps: list[int] = []
    while len(stamps) < most and o + 11 <= len(head) and head[o + 8] in (0xFE, 0xFD):
        stamps.append(struct.unpack_from(">Q", head, o)[0])
        o += _packet_len(head, o)
    return stamps, o


@contextmanager
def open_tlog(path: str | Path, stats: dict[str, Any] | None = None) -> Iterator[tuple[Path, float]]:
    """The tlog as a plain file (decompressed for .xz) and its first packet's time (s, UNIX)."""
    stats = {} if stats is None else stats
    with plain_file(Path(path), stats) as plain:
        yield plain, first_timestamp_s(plain, stats)


def iter_tlog_messages(path: Path, types: Iterable[str] | TypeSelector | None = None, stats: dict[str, Any] | None = None,
                       progress: ProgressFn | None = None):
    """Yield the pymavlink messages of ``types`` (plus BAD_DATA) in file order, ``_timestamp`` set.

    ``types``: the type names, or a function of the types present in the file
    returning those to decode; None yields every message.  pymavlink's mmap
    reader indexes every packet first (it skips bytes that cannot start a
    packet, which is how it resynchronises after damage); each wanted packet is
    then decoded on its own with a CRC check, so a damaged packet can never
    swallow the ones after it.  A packet that fails to decode is yielded as
    ``BAD_DATA``; a last packet cut short is counted in
    ``stats["truncated_tail_bytes"]``.  ``progress`` is called with the fraction
    of the file read now and then.
    """
    stats = {} if stats is None else stats
    cut_copy = None
    try:
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except Exception as exc:  # pymavlink raises bare Exceptions on unreadable files
        cut = _cut_short_record(path)
        if cut is None:
            raise TelemetryError(f"{path}: pymavlink cannot open it as a tlog ({exc})") from exc
        # pymavlink's indexer reads back the first packet of each type and fails when that
        # packet is the one cut short at the end of the file: index the file without it
        fd, name = tempfile.mkstemp(suffix=".tlog", prefix="skydrift-")
        cut_copy = Path(name)
        with os.fdopen(fd, "wb") as f, open(path, "rb") as src:
            f.write(src.read(cut))
        try:
            conn = mavutil.mavlink_connection(name, dialect="ardupilotmega")
        except Exception as exc2:
            cut_copy.unlink(missing_ok=True)
            raise TelemetryError(f"{path}: pymavlink cannot open it as a tlog ({exc2})") from exc2
        stats["truncated_tail_bytes"] = path.stat().st_size - cut
    if getattr(conn, "data_map", None) is None:
        raise TelemetryError(f"{path}: empty tlog")
    try:
        present = list(getattr(conn, "name_to_id", {}))
        if types is None:
            ids = list(conn.offsets)
        else:
            wanted = types(present) if callable(types) else types
            ids = [conn.name_to_id[t] for t in wanted if t in conn.name_to_id]
        parts = [np.asarray(conn.offsets[i], dtype=np.int64) for i in ids if conn.offsets.get(i)]
        offsets = np.sort(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int64)
        data = conn.data_map
        size = int(conn.data_len)
        decode = conn.mav.decode
        unpack_ts = struct.Struct(">Q").unpack_from
        stats["truncated_tail_bytes"] = 0
        bad = 0
        for k, o in enumerate(offsets.tolist()):
            if progress is not None and k % 4096 == 0:
                progress(o / size)
            if o + 11 > size or o + _packet_len(data, o) > size:
                stats["truncated_tail_bytes"] = size - o  # the last packet is cut short
                break
            buf = bytearray(data[o + 8:o + _packet_len(data, o)])
            try:
                msg = decode(buf)
            except Exception as exc:  # bad CRC, unknown id, garbage: one packet lost
                bad += 1
                msg = mavlink.MAVLink_bad_data(buf, str(exc))
            msg._timestamp = unpack_ts(data, o)[0] * 1e-6
            yield msg
        stats["packets_undecodable"] = bad
        if cut_copy is not None:
            stats["truncated_tail_bytes"] = path.stat().st_size - size
        elif not stats["truncated_tail_bytes"]:
            stats["truncated_tail_bytes"] = _tail_bytes(conn)
        stats["skipped_bytes"], stats["packets_of_unknown_types"] = _unindexed_bytes(conn)
    finally:
        stats["packets_indexed"] = int(getattr(conn, "_count", 0))
        conn.close()
        if cut_copy is not None:
            cut_copy.unlink(missing_ok=True)


def _cut_short_record(path: Path) -> int | None:
    """Offset of a last record that the file's end cuts short (None if there is none).

    Walks the records as pymavlink's mmap indexer does (stamp + packet; a byte that cannot
    start a packet is skipped), only to find where the file was cut.
    """
    data = path.read_bytes()
    n, o = len(data), 0
    while o + 14 < n:
        if data[o + 8] not in (0xFE, 0xFD):
            o += 1
            continue
        end = o + _packet_len(data, o)
        if end > n:
            return o
        o = end
    return None


def _packet_len(data: Any, o: int) -> int:
    n = data[o + 9] + (8 if data[o + 8] == 0xFE else 12)
    if data[o + 8] == 0xFD and data[o + 10] & 0x01:
        n += 13
    return 8 + n


def _unindexed_bytes(conn: Any) -> tuple[int, int]:
    """(damaged bytes, packets of ids the dialect does not know) between the packets pymavlink
    indexed, up to its last one (a cut-short tail is counted apart, ``_tail_bytes``).

    The indexer steps over both: a stretch between two indexed packets is walked here, a
    complete frame (time stamp, magic, its length) at a time where one fits, a byte at a time
    where none does; only the latter is damage."""
    parts = [np.asarray(offs, dtype=np.int64) for offs in conn.offsets.values() if offs]
    size = int(conn.data_len)
    if not parts:
        return 0, 0
    o = np.sort(np.concatenate(parts))
    data = conn.data_map
    raw = np.frombuffer(data, dtype=np.uint8, count=size)
    inside = o + 11 <= size
    oi = o[inside]
    magic = raw[oi + 8]
    ends = np.full(len(o), size, dtype=np.int64)
    ends[inside] = (oi + 8 + raw[oi + 9].astype(np.int64) + np.where(magic == 0xFE, 8, 12)
                    + 13 * ((magic == 0xFD) & ((raw[oi + 10] & 0x01) == 1)))  # as ``_packet_len``
    # the view of the file mapping goes now, not with this frame: a frame object can outlive the
    # call (a sampling profiler holds the frames it sees, as a Dask worker's does), and while it
    # keeps the view alive the reader's mapping cannot be closed
    del raw
    starts = np.r_[0, ends[:-1]]  # from the start of the file, then after each packet
    holes = np.flatnonzero(o > starts)
    stamp = struct.Struct(">Q").unpack_from
    junk = unknown = 0
    for h in holes.tolist():  # only the stretches no packet covers
        pos, b = int(starts[h]), int(o[h])
        # a packet of an unknown id carries an arrival stamp between its neighbours' (noise rarely does)
        lo = stamp(data, int(o[h - 1]))[0] if h > 0 else 0
        hi = stamp(data, b)[0]
        while pos < b:
            if (pos + 11 <= b and data[pos + 8] in (0xFD, 0xFE) and pos + _packet_len(data, pos) <= b
                    and lo <= stamp(data, pos)[0] <= hi):
                unknown += 1
                pos += _packet_len(data, pos)
            else:
                junk += 1
                pos += 1
    return junk, unknown


def _tail_bytes(conn: Any) -> int:
    """Bytes after the last complete packet (a log cut while writing)."""
    last = max((offs[-1] for offs in conn.offsets.values() if offs), default=None)
    size = int(conn.data_len)
    if last is None:
        return size
    if last + 11 > size:
        return size - last
    end = last + _packet_len(conn.data_map, last)
    return size - last if end > size else size - end
