"""MAVLink .tlog replay: a ground station's telemetry log through the streaming aligner.

A .tlog is a sequence of MAVLink packets, each prefixed by its 8-byte
big-endian arrival time (µs UNIX).  The packets are parsed by pymavlink (its
mmap reader, asking only for the message types the aligner uses, so the rest
is never decoded) and fed to ``MavlinkAligner`` exactly as the live monitor
does, so a replay and a live run give the same samples.  ``t_s`` counts from
the first packet's timestamp.

pymavlink resynchronises on damage: an unknown byte where a packet should
start is skipped, a packet with a bad CRC comes back as ``BAD_DATA`` (counted
in ``stats["bad_data"]``), and a truncated last packet is ignored (counted in
``stats["truncated_tail_bytes"]``).
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path
from typing import Any

import numpy as np

from ..alignment import ESTIMATOR_RATIO_FIELDS, MESSAGE_TYPES, MavlinkAligner, rows_to_arrays
from ..errors import TelemetryError
from .logs import LogData, ProgressFn, build_logdata, plain_file

log = logging.getLogger(__name__)

MAV_LANDED_STATE_IN_AIR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3


def _first_timestamp_s(path: Path) -> float:
    with open(path, "rb") as f:
        head = f.read(8)
    if len(head) < 8:
        raise TelemetryError(f"{path}: too short to be a tlog ({len(head)} bytes)")
    return struct.unpack(">Q", head)[0] * 1e-6


def _types_present(conn: Any, types: tuple[str, ...]) -> list[str]:
    """Drop fallback streams the file does not need (fewer packets to decode).

    ATTITUDE is only a fallback for ATTITUDE_QUATERNION and VFR_HUD throttle
    only one for ATTITUDE_TARGET / motor outputs; IMU messages are not used
    for the samples.  The pymavlink mmap reader has indexed every packet
    type already, so this is known before decoding anything.
    """
    present = set(getattr(conn, "name_to_id", {}))
    out = [t for t in types if t not in ("HIGHRES_IMU", "SCALED_IMU")]
    if "ATTITUDE_QUATERNION" in present:
        out.remove("ATTITUDE")
    if "ATTITUDE_TARGET" in present and "VFR_HUD" in out:
        out.remove("VFR_HUD")
    return out


def iter_tlog_messages(path: Path, types: tuple[str, ...] | None = MESSAGE_TYPES, stats: dict[str, Any] | None = None,
                       progress: ProgressFn | None = None):
    """Yield the pymavlink messages of ``types`` (plus BAD_DATA) in file order, ``_timestamp`` set.

    ``types=None`` yields every message.  pymavlink's mmap reader indexes every
    packet first (it skips bytes that cannot start a packet, which is how it
    resynchronises after damage); each wanted packet is then decoded on its own
    with a CRC check, so a damaged packet can never swallow the ones after it.
    A packet that fails to decode is yielded as ``BAD_DATA`` (counted by the
    aligner); a last packet cut short is counted in ``stats["truncated_tail_bytes"]``.
    ``progress`` is called with the fraction of the file read now and then.
    """
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    stats = {} if stats is None else stats
    try:
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except Exception as exc:  # pymavlink raises bare Exceptions on unreadable files
        raise TelemetryError(f"{path}: pymavlink cannot open it as a tlog ({exc})") from exc
    if getattr(conn, "data_map", None) is None:
        raise TelemetryError(f"{path}: empty tlog")
    try:
        if types is None:
            ids = list(conn.offsets)
        else:
            ids = [conn.name_to_id[t] for t in _types_present(conn, types) if t in conn.name_to_id]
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
        if not stats["truncated_tail_bytes"]:
            stats["truncated_tail_bytes"] = _tail_bytes(conn)
    finally:
        stats["packets_indexed"] = int(getattr(conn, "_count", 0))
        conn.close()


def _packet_len(data: Any, o: int) -> int:
    n = data[o + 9] + (8 if data[o + 8] == 0xFE else 12)
    if data[o + 8] == 0xFD and data[o + 10] & 0x01:
        n += 13
    return 8 + n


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


def read_tlog(path: str | Path, *, sysid: int | None = None, progress: ProgressFn | None = None) -> LogData:
    """Read a MAVLink .tlog (or .tlog.xz) into ``LogData``.

    Parameters
    ----------
    path : str or Path
        The tlog.
    sysid : int, optional
        Vehicle system id; default: the first autopilot seen.
    progress : callable, optional
        Called with the fraction of the file read (0..1) now and then.
    """
    path = Path(path)
    stats: dict[str, Any] = {}
    with plain_file(path, stats) as plain:
        t0 = _first_timestamp_s(plain)
        al = MavlinkAligner(sysid=sysid, t0_s=t0, collect_imu=False, make_samples=False)
        autopilot_ids: set[int] = set()
        update = al.update
        for msg in iter_tlog_messages(plain, stats=stats, progress=progress):
            ts = msg._timestamp
            if ts - t0 > 7 * 86400 or ts < t0 - 86400:
                # A damaged timestamp prefix: keep the vehicle data, take the previous arrival time.
                stats["bad_timestamps"] = stats.get("bad_timestamps", 0) + 1
                ts = t0 + (al.rows[-1][0] if al.rows else 0.0)
            update(msg, ts)
            if msg.get_type() == "HEARTBEAT" and msg.autopilot != 8:
                autopilot_ids.add(int(msg.autopilot))
        al.flush()
    if progress is not None:
        progress(1.0)
    stats.update(al.stats.to_dict())
    arrays = rows_to_arrays(al.rows)
    landed = arrays.pop("landed_state")
    armed = arrays.pop("armed")
    in_air = np.where(landed >= 0, (landed == MAV_LANDED_STATE_IN_AIR).astype(np.int64), -1)
    est_t, est_r = al.estimator_ratios
    notes = []
    if stats.get("bad_data"):
        notes.append(f"{stats.get('bad_data', 0)} damaged packets skipped (bad CRC / garbage), reading resynchronised")
    if stats.get("truncated_tail_bytes"):
        notes.append(f"truncated tail: last {stats['truncated_tail_bytes']} bytes are not a complete packet")
    if not np.any(landed >= 0):
        notes.append("no EXTENDED_SYS_STATE: airborne decided by armed + thrust")
    autopilot = "px4" if MAV_AUTOPILOT_PX4 in autopilot_ids else ("ardupilot" if MAV_AUTOPILOT_ARDUPILOTMEGA in autopilot_ids else "unknown")
    return build_logdata(
        arrays, in_air=in_air, armed=armed,
        estimator_t_s=est_t, estimator_test_ratios=np.array(est_r, dtype=float).reshape(-1, len(ESTIMATOR_RATIO_FIELDS)),
        stats=stats, t0_unix_s=t0, source=path, kind="tlog", autopilot=autopilot, notes=notes,
        missing=al.missing_streams(),
    )
