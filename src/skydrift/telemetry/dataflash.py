"""ArduPilot DataFlash (.bin, .bin.xz) in: per-message-type arrays of time stamps and fields.

Read with pymavlink's DFReader, asking only for the message types in ``TYPES``
(the others are skipped undecoded).  Each type becomes columns named as in the
log (``TimeUS`` in µs on the vehicle clock, ``Roll``, ``AccX``...); only
instance/core 0 of the multi-instance messages (IMU, XKF1/NKF1) is kept.
Turning them into samples is alignment's job (``skydrift.alignment.ardupilot``).
Damaged records are skipped and counted; anything else that goes wrong while
reading raises ``TelemetryError``, the only error this reader raises.
"""

from __future__ import annotations

import io
import logging
import os
import re
import shutil
import struct
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from pymavlink import mavutil
from pymavlink.DFReader import FORMAT_TO_STRUCT

from ..errors import TelemetryError
from .files import library_output, plain_file, xz_notes

log = logging.getLogger(__name__)

FIELDS = {
    "ATT": ("Roll", "Pitch", "Yaw"),
    "RATE": ("R", "P", "Y", "RDes", "PDes", "YDes"),
    "XKF1": ("PN", "PE", "PD", "VN", "VE", "VD"),
    "NKF1": ("PN", "PE", "PD", "VN", "VE", "VD"),
    "CTUN": ("ThO",),
    "RCOU": ("C1", "C2", "C3", "C4"),
    "IMU": ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"),
    "EV": ("Id",),
    "MODE": ("Mode",),
}
TYPES = tuple(FIELDS) + ("PARM", "MSG")
_MAX_TIME_US = 1 << 62  # a damaged TimeUS beyond this cannot be a boot time (and would overflow int64)

# ArduCopter FRAME_CLASS -> MAV_TYPE
_FRAME_CLASS_MAV_TYPE = {1: 2, 2: 13, 3: 14, 4: 14, 5: 13, 7: 15, 10: 2, 12: 2, 14: 14, 15: 2}
_FIRMWARE_MAV_TYPE = {"arduplane": 1, "ardurover": 10, "ardusub": 12}


@dataclass
class DataflashRecords:
    """What a DataFlash log holds for skydrift.

    Attributes
    ----------
    streams : dict
        Message type -> {``TimeUS`` and the fields of ``FIELDS``} as arrays (instance 0).
    t_first_us : int or None
        TimeUS of the first time-stamped record.
    vehicle_type : int or None
        MAV_TYPE derived from the firmware name (MSG) and FRAME_CLASS (PARM), if known.
    firmware : str
        The firmware banner (e.g. ``ArduCopter V4.3.0``), "" if none.
    stats : dict
        Counters of what was read and skipped.
    notes : list[str]
        Damage skipped.
    """

    streams: dict[str, dict[str, np.ndarray]]
    t_first_us: int | None
    vehicle_type: int | None
    firmware: str
    stats: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def read_dataflash_records(path: str | Path) -> DataflashRecords:
    """Read the message types skydrift uses from a DataFlash log (see the module docstring)."""
    path = Path(path)
    try:
        return _read(path)
    except TelemetryError:
        raise
    except (MemoryError, KeyboardInterrupt):
        raise
    except Exception as exc:  # DFReader on damaged data: ValueError, OverflowError, IndexError, struct.error...
        raise TelemetryError(f"{path}: damaged DataFlash log ({type(exc).__name__}: {exc})") from exc


def _read(path: Path) -> DataflashRecords:
    stats: dict[str, Any] = {}
    cols: dict[str, tuple[list[int], list[tuple]]] = {k: ([], []) for k in FIELDS}
    params: dict[str, float] = {}
    firmware = ""
    with plain_file(path, stats) as plain, _named_bin(plain) as plain:
        name = str(plain)
        junk = io.StringIO()  # DFReader prints every skipped byte ("bad header"); count them instead
        conn, blanked, stop, copy, repaired = _open_indexed(path, Path(name), junk)
        if blanked:
            stats["unknown_type_records_blanked"] = blanked
        if repaired:
            stats["formats_neutralised"] = repaired
        if stop is not None:
            stats["unread_bytes"] = int(conn.data_len) - stop
        t_first: int | None = None
        n = errors = 0
        wanted = list(TYPES)
        while True:
            try:
                # DFReader reports undecodable records with print(): counted, never on stdout
                with library_output(junk):
                    m = conn.recv_match(type=wanted)
            except Exception as exc:  # a damaged record pymavlink could not skip by itself
                errors += 1
                if errors <= 3:
                    log.warning("%s: skipping a damaged record (%s)", path, exc)
                if errors > 10000:
                    break
                continue
            if m is None:
                break
            n += 1
            try:
                typ = m.get_type()
                if typ == "PARM":
                    params[str(m.Name)] = float(m.Value)
                    continue
                if typ == "MSG":
                    text = str(m.Message)
                    if not firmware and text.lower().startswith(("arducopter", "arduplane", "ardurover", "ardusub", "apm:copter")):
                        firmware = text
                    continue
                t = int(m.TimeUS)
                if not 0 <= t < _MAX_TIME_US:
                    raise ValueError(f"TimeUS {t} out of range")
                if typ in ("XKF1", "NKF1") and getattr(m, "C", 0) != 0:
                    continue
                if typ == "IMU" and getattr(m, "I", 0) != 0:
                    continue
                row = tuple(float(getattr(m, f)) for f in FIELDS[typ])
                if t_first is None:
                    t_first = t
                cols[typ][0].append(t)
                cols[typ][1].append(row)
            except (AttributeError, TypeError, ValueError, OverflowError):
                stats["malformed_records"] = stats.get("malformed_records", 0) + 1
        stats["records_read"] = n
        stats["bad_header_bytes_skipped"] = junk.getvalue().count("bad header")
        stats["undecodable_records"] = junk.getvalue().count("bad msg at offset")
        stats["decode_errors"] = errors
        cut = _cut_last_record(conn)
        if cut:
            stats["truncated_tail_bytes"] = cut
        conn.close()
        if copy is not None:
            copy.unlink(missing_ok=True)
    streams = {}
    for typ, (t, rows) in cols.items():
        v = np.asarray(rows, dtype=float).reshape(len(t), len(FIELDS[typ]))
        d = {"TimeUS": np.asarray(t, dtype=np.int64)}
        for j, f in enumerate(FIELDS[typ]):
            d[f] = v[:, j]
        streams[typ] = d
    notes = xz_notes(stats)
    if stats.get("unknown_type_records_blanked"):
        notes.append(f"{stats['unknown_type_records_blanked']} records of an unknown type (damage) stepped over: "
                     "DFReader stops indexing at such a record")
    if stats.get("formats_neutralised"):
        notes.append(f"damaged FMT of {', '.join(stats['formats_neutralised'])}: its records were stepped over"
                     + (" (PARM/MSG: the vehicle type may be unknown)" if {"PARM", "MSG"} & set(stats["formats_neutralised"])
                        else ""))
    if stats.get("truncated_tail_bytes"):
        notes.append(f"truncated tail: the log ends inside its last record ({stats['truncated_tail_bytes']} bytes of it): "
                     "written until power-off, or cut short")
    if stats.get("unread_bytes"):
        notes.append(f"reading stopped {stats['unread_bytes']} bytes before the end of the log (more damaged records "
                     f"than the {MAX_UNKNOWN_RECORDS} stepped over): the rest of the log is not read")
    if errors:
        notes.append(f"{errors} damaged records skipped")
    if stats["bad_header_bytes_skipped"]:
        notes.append(f"{stats['bad_header_bytes_skipped']} bytes of damaged records skipped (DFReader resynchronised)")
    fw = firmware.lower()
    vehicle_type = next((v for k, v in _FIRMWARE_MAV_TYPE.items() if fw.startswith(k)), None)
    if vehicle_type is None and "FRAME_CLASS" in params:
        vehicle_type = _FRAME_CLASS_MAV_TYPE.get(int(params["FRAME_CLASS"]))
    if vehicle_type is None and params.get("Q_ENABLE", 0) > 0:
        vehicle_type = 1
    return DataflashRecords(streams=streams, t_first_us=t_first, vehicle_type=vehicle_type, firmware=firmware,
                            stats=stats, notes=notes)


MAX_UNKNOWN_RECORDS = 50
"""At most this many records of an unknown type are stepped over (each costs one more index pass)."""
_FMT_NAME = re.compile(rb"[A-Z0-9]{1,4}\0*")  # what an FMT's name is, undamaged (a stray header match is not)
_FMT_HEAD = b"\xa3\x95\x80"
_FMT_LEN = 89  # header 3, Type 1, Length 1, Name 4, Format 16, Columns 64
_UNKNOWN_TYPE = re.compile(r"unknown msg type 0x[0-9a-f]+ \(\d+\) at (\d+)")


@contextmanager
def _named_bin(path: Path) -> Iterator[Path]:
    """``path`` under a name ending in .bin (pymavlink chooses its DataFlash reader by the name):
    the file itself, or a symbolic link to it in a temporary folder (a log found by its content)."""
    if path.name.lower().endswith(".bin"):
        yield path
        return
    with tempfile.TemporaryDirectory(prefix="skydrift-") as tmp:
        link = Path(tmp) / "log.bin"
        try:
            link.symlink_to(path.resolve())
        except OSError:  # no symbolic links here (some Windows setups): a copy
            shutil.copyfile(path, link)
        yield link


def _open_indexed(path: Path, plain: Path, junk: io.StringIO):
    """pymavlink's DataFlash reader on ``plain``, stepping over records of an unknown type.

    DFReader's indexer stops at the first record whose type has no FMT (a damaged type byte)
    and says so only on stderr, so the rest of the log would be lost without a word.  Its
    messages (printed from C by the compiled indexer, hence the fd-level capture) name the
    record's offset; that record's first sync byte is cleared in a copy of the log, which
    makes DFReader skip it byte by byte and read on.  When DFReader refuses the log, whatever
    it raised, the damaged FMTs are found on the records (``_damaged_formats``): those of
    types not read are neutralised, one of a type read is a ``TelemetryError`` naming it.
    Returns (connection, records stepped over, offset where reading still stops or None, the
    copy to delete or None, the types whose damaged FMT was neutralised: ``_neutralise_format``).
    """
    data: bytearray | None = None
    copy: Path | None = None
    name = str(plain)
    blanked = 0
    repaired: list[str] = []
    for _ in range(2 * MAX_UNKNOWN_RECORDS + 1):
        captured = io.StringIO()
        try:
            with library_output(captured, c_level=True):
                conn = mavutil.mavlink_connection(name)
        except Exception as exc:
            # whatever DFReader raised (an unknown format character, struct.error on a format whose
            # instance field it cannot size...), the FMT records themselves say which are damaged
            if data is None:
                data = bytearray(plain.read_bytes())
            bad = _damaged_formats(data)
            needed = [b for b in bad if b in FIELDS]
            fixed = [] if needed else [b for b in bad if _neutralise_format(data, b)]
            if not fixed:
                if copy is not None:
                    copy.unlink(missing_ok=True)
                what = (f"damaged FMT of {', '.join(needed)}, a message type skydrift reads: " if needed else "")
                raise TelemetryError(f"{path}: {what}pymavlink cannot read it as DataFlash "
                                     f"({type(exc).__name__}: {exc})") from exc
            # a damaged FMT of a type skydrift does not read: its records keep their length, unread
            junk.write(captured.getvalue())
            repaired += [b for b in fixed if b not in repaired]
        else:
            text = captured.getvalue()
            junk.write(text)
            unfit = [f for f in conn.formats.values() if f.name in FIELDS and _record_size(f.format) != f.len - 3]
            if unfit:  # DFReader opens it, but every record of that type would fail to decode
                conn.close()
                if copy is not None:
                    copy.unlink(missing_ok=True)
                raise TelemetryError(f"{path}: damaged FMT of {', '.join(f.name for f in unfit)}, a message type skydrift "
                                     f"reads: its format ({', '.join(f.format for f in unfit)}) does not fit the length "
                                     "of its records")
            found = _UNKNOWN_TYPE.findall(text)
            if not found:
                return conn, blanked, None, copy, repaired
            stop = int(found[-1])
            if blanked == MAX_UNKNOWN_RECORDS:
                return conn, blanked, stop, copy, repaired
            conn.close()
            if data is None:
                data = bytearray(plain.read_bytes())
            data[stop] = 0
            blanked += 1
        if copy is None:
            fd, tmp = tempfile.mkstemp(suffix=".bin", prefix="skydrift-")
            os.close(fd)
            copy, name = Path(tmp), tmp
        copy.write_bytes(data)
    if copy is not None:
        copy.unlink(missing_ok=True)
    raise TelemetryError(f"{path}: too many damaged formats and records to read on")


def _cut_last_record(conn) -> int:
    """Bytes of the log's last indexed record when the file ends inside it (0 when it is whole or
    the reader does not say): DFReader drops such a record without a word."""
    offsets, formats = getattr(conn, "offsets", None), getattr(conn, "formats", {})
    if not offsets:
        return 0
    ends = [(offs[-1], t) for t, offs in enumerate(offsets) if offs and t in formats]
    if not ends:
        return 0
    last, mtype = max(ends)
    left = int(conn.data_len) - int(last)
    return left if left < int(formats[mtype].len) else 0


def _format_records(data: bytearray) -> Iterator[tuple[int, int, int, str, str, str]]:
    """(offset, type, length, name, format, columns) of each FMT record with a plausible name."""
    for o in (m.start() for m in re.finditer(re.escape(_FMT_HEAD), data)):
        rec = bytes(data[o:o + _FMT_LEN])
        if len(rec) < _FMT_LEN or not _FMT_NAME.fullmatch(rec[5:9]):
            continue
        text = [rec[a:b].split(b"\0", 1)[0].decode("latin-1") for a, b in ((5, 9), (9, 25), (25, 89))]
        yield o, rec[3], rec[4], text[0], text[1], text[2]


def _body_struct(fmt: str) -> struct.Struct | None:
    """A record body of DataFlash format ``fmt`` as DFReader unpacks it; None for an unknown character."""
    try:
        return struct.Struct("<" + "".join(FORMAT_TO_STRUCT[c][0] for c in fmt))
    except (KeyError, struct.error):
        return None


def _record_size(fmt: str) -> int:
    """Bytes of a record body of format ``fmt`` as DFReader unpacks it; -1 for an unknown character."""
    body = _body_struct(fmt)
    return -1 if body is None else body.size


def _damaged_formats(data: bytearray) -> list[str]:
    """Names of the message types whose FMT DFReader cannot use, in file order.

    Checked on the records themselves, whatever DFReader raised: a format character it does not
    know, a format whose size is not the record's length (one flipped bit turns ``B`` into ``C``,
    a byte into a centi-scaled half-word), or an instance field (the ``#`` of the type's FMTU
    units) whose format character cannot be sized.
    """
    bad: list[str] = []
    fmts: dict[int, tuple[str, str, str]] = {}
    for _, typ, length, name, fmt, cols in _format_records(data):
        fmts[typ] = (name, fmt, cols)
        if _record_size(fmt) != length - 3 and name not in bad:
            bad.append(name)
    fmtu = next(((t, f, c.split(",")) for t, (n, f, c) in fmts.items() if n == "FMTU"), None)
    body = None if fmtu is None else _body_struct(fmtu[1])
    if body is None or not {"FmtType", "UnitIds"} <= set(fmtu[2]):
        return bad
    typ, _, cols = fmtu
    head = _FMT_HEAD[:2] + bytes([typ])
    for o in (m.start() for m in re.finditer(re.escape(head), data)):
        if o + 3 + body.size > len(data):
            break
        try:
            el = body.unpack_from(data, o + 3)
            ftype, units = int(el[cols.index("FmtType")]), el[cols.index("UnitIds")]
        except (struct.error, IndexError, TypeError, ValueError):
            continue
        if ftype not in fmts or not isinstance(units, bytes):
            continue
        name, f, _ = fmts[ftype]
        i = units.split(b"\0", 1)[0].find(b"#")
        if i < 0 or name in bad:
            continue
        try:
            struct.calcsize(f[i])
        except (IndexError, struct.error):
            bad.append(name)
    return bad


def _neutral_format(size: int) -> bytes:
    """A format of ``size`` bytes that DFReader reads as plain fields: 1-, 4-, 16- and 64-byte ones,
    as many as 16 characters allow, the small ones first (an instance field named by FMTU is then
    still one DFReader can size)."""
    parts = [64] * (size // 64) + [16] * (size % 64 // 16) + [4] * (size % 16 // 4) + [1] * (size % 4)
    while len(parts) + 3 <= 16 and any(p > 1 for p in parts):
        k = min(p for p in parts if p > 1)
        parts.remove(k)
        parts += [k // 4] * 4
    return "".join({1: "B", 4: "n", 16: "N", 64: "Z"}[p] for p in sorted(parts)).encode()


def _neutralise_format(data: bytearray, name: str) -> bool:
    """Give the FMT of message ``name`` a plain format of the same record length (True if found).

    DFReader refuses the whole log when one FMT is damaged (``_damaged_formats``).
    For a type skydrift does not need (any but those of ``FIELDS``), a format of the same size
    (``_neutral_format``) keeps its records' length, so that the reader steps over
    them as before.  Each FMT of that name not yet neutralised is, once (False when none is left).
    """
    for o, _, length, rec_name, fmt_text, _ in list(_format_records(data)):
        if rec_name != name:
            continue
        fmt = _neutral_format(length - 3)
        if fmt_text.encode("latin-1") == fmt:
            continue  # neutralised already
        cols = ",".join(f"c{i}" for i in range(len(fmt)))
        data[o + 9:o + 25] = fmt.ljust(16, b"\0")
        data[o + 25:o + 89] = cols.encode().ljust(64, b"\0")
        return True
    return False
