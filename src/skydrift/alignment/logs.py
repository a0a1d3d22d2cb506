"""Flight logs to aligned samples: ``read_log(path) -> LogData``, whatever the file type.

The file type is chosen by name (``.tlog``, ``.ulg``, ``.bin``, each optionally
``.xz``-compressed) or, for other names, by the first bytes.  The telemetry
readers yield records; this module aligns them (``mavlink`` for tlogs, the
zero-order hold of ``zoh`` for ULog and DataFlash), drops physically impossible
samples, applies the airborne rule (``airborne``) and measures the state rate
over every state interval (``rate``).  Every kind returns the same ``LogData``.
A file that cannot be used raises ``TelemetryError`` with the reason — the
only error ``read_log`` raises.  See docs/telemetry.md for the exact messages /
topics behind each field.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from ..errors import TelemetryError
from ..telemetry.files import ProgressFn, check_file, detect_kind, xz_notes
from ..telemetry.tlog import iter_tlog_messages, open_tlog
from .airborne import in_air_flags
from .ardupilot import read_dataflash
from .logdata import LogData, autopilot_name, build_logdata
from .mavlink import ESTIMATOR_RATIO_FIELDS, MAV_AUTOPILOT_INVALID, MavlinkAligner, rows_to_arrays
from .modes import ModeLog
from .px4 import read_ulog
from .streams import STATE_STREAM, feed_types

__all__ = ["LogData", "read_log", "read_tlog", "read_ulog", "read_dataflash"]

log = logging.getLogger(__name__)



LOSS_NOTE_FRACTION = 0.05
"""Drops above this fraction of a stream get a note of their own (below it they are only counted)."""


def read_log(path: str | os.PathLike, *, progress: ProgressFn | None = None, **kwargs: Any) -> LogData:
    """Read a flight log (.tlog, .ulg, .bin; optionally .xz) into aligned airborne samples.

    Parameters
    ----------
    path : str or path-like
        The log file.
    progress : callable, optional
        Called with the fraction read (0..1) now and then.
    **kwargs
        Passed to the aligner of the kind (e.g. ``sysid`` for tlogs).

    Raises
    ------
    TelemetryError
        Missing or unreadable file, unknown type, damaged beyond use, no usable
        state/control data, no airborne samples.  Nothing else.
    """
    p = Path(path)
    check_file(p)
    kind = detect_kind(p)
    align = {"tlog": read_tlog, "ulog": read_ulog, "dataflash": read_dataflash}[kind]
    if kwargs.get("sysid") is not None and kind != "tlog":
        raise TelemetryError(f"{p}: a system id picks one vehicle of a MAVLink log (.tlog); a {kind} log holds one vehicle")
    if kind != "tlog":
        kwargs.pop("sysid", None)
    try:
        return align(p, progress=progress, **kwargs)
    except TelemetryError:
        raise
    except (MemoryError, KeyboardInterrupt):
        raise
    except Exception as exc:  # damaged input reaching a library (pymavlink, pyulog, numpy): the documented error
        log.debug("reading %s failed", p, exc_info=True)
        raise TelemetryError(f"{p}: damaged {kind} log ({type(exc).__name__}: {exc})") from exc


def read_tlog(path: str | Path, *, sysid: int | None = None, progress: ProgressFn | None = None) -> LogData:
    """A MAVLink .tlog (or .tlog.xz) through the live monitor's aligner into ``LogData``.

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
    with open_tlog(path, stats) as (plain, t0):
        al = MavlinkAligner(sysid=sysid, t0_s=t0, make_samples=False)
        autopilot_ids: set[int] = set()
        autopilot_sysids: set[int] = set()
        modes = ModeLog()
        mode_src: int | None = sysid
        update = al.update
        for msg in iter_tlog_messages(plain, types=feed_types, stats=stats, progress=progress):
            ts = msg._timestamp
            if ts - t0 > 7 * 86400 or ts < t0 - 86400:
                # A damaged timestamp prefix: keep the vehicle data, take the previous arrival time.
                stats["bad_timestamps"] = stats.get("bad_timestamps", 0) + 1
                ts = t0 + (al.rows[-1][0] if al.rows else 0.0)
            update(msg, ts)
            if msg.get_type() == "HEARTBEAT" and msg.autopilot != MAV_AUTOPILOT_INVALID:
                autopilot_ids.add(int(msg.autopilot))
                autopilot_sysids.add(msg.get_srcSystem())
                if mode_src is None:
                    mode_src = msg.get_srcSystem()
                if msg.get_srcSystem() == mode_src:
                    # pymavlink names PX4's and ArduPilot's custom modes (unknown ones as "Mode(0x..)")
                    modes.update(ts - t0, mavutil.mode_string_v10(msg))
        al.flush()
    if progress is not None:
        progress(1.0)
    stats.update(al.stats.to_dict())
    arrays = rows_to_arrays(al.rows)
    landed = arrays.pop("landed_state")
    armed = arrays.pop("armed")
    in_air = in_air_flags(landed)
    est_t, est_r = al.estimator_ratios
    notes = xz_notes(stats)
    if stats.get("bad_data"):
        notes.append(f"{stats.get('bad_data', 0)} damaged packets skipped (bad CRC / garbage), reading resynchronised")
    if stats.get("bad_timestamps"):
        notes.append(f"{stats['bad_timestamps']} damaged arrival time stamps replaced by the previous one")
    notes += _arrival_clock(arrays, stats) + _loss_notes(stats)
    if stats.get("truncated_tail_bytes"):
        notes.append(f"truncated tail: last {stats['truncated_tail_bytes']} bytes are not a complete packet")
    lead = int(stats.get("leading_damaged_bytes", 0))
    if stats.get("skipped_bytes"):
        at_start = f"; {min(lead, stats['skipped_bytes'])} of them at the start, before the first intact packet" if lead else ""
        notes.append(f"{stats['skipped_bytes']} bytes between packets skipped (damage{at_start}), "
                     "reading resynchronised after them")
    elif lead:
        notes.append(f"the first {lead} bytes are damaged packets: the log's start time is the first intact packet's")
    if not np.any(landed >= 0):
        notes.append("no EXTENDED_SYS_STATE: airborne decided by armed + thrust")
    if len(arrays["t_s"]) and not np.isfinite(arrays["imu_t_boot_s"]).any():
        notes.append("no SCALED_IMU / HIGHRES_IMU: IMU fields unknown")
    if sysid is not None and sysid not in autopilot_sysids and not len(arrays["t_s"]):
        heard = ", ".join(map(str, sorted(autopilot_sysids))) or "none"
        raise TelemetryError(f"{path}: no autopilot of system {sysid} on this log (autopilots heard: {heard})")
    if len(autopilot_sysids) > 1:
        others = sorted(autopilot_sysids - {al.locked_sysid})
        picked = "the first heard" if sysid is None else "as asked"
        notes.append(f"autopilots of {len(autopilot_sysids)} systems on this log: system {al.locked_sysid} read ({picked}); "
                     f"the others ({', '.join(map(str, others))}) left out: --sysid N reads one of them")
    if not autopilot_ids:
        notes.append("no HEARTBEAT from an autopilot: the vehicle type and autopilot are unknown, so a profile "
                     "cannot check that this log is of its vehicle")
    named = {autopilot_name(a) for a in autopilot_ids}
    autopilot = "px4" if "px4" in named else ("ardupilot" if "ardupilot" in named else "unknown")
    data = build_logdata(
        arrays, in_air=in_air, armed=armed,
        estimator_t_s=est_t, estimator_test_ratios=np.array(est_r, dtype=float).reshape(-1, len(ESTIMATOR_RATIO_FIELDS)),
        stats=stats, t0_unix_s=t0, source=path, kind="tlog", autopilot=autopilot, notes=notes,
        missing=al.missing_streams(), vehicle_type=al.mav_type, state_stream=STATE_STREAM,
    )
    data.flight_modes = modes.changes
    return data


def _arrival_clock(arrays: dict[str, np.ndarray], stats: dict[str, Any]) -> list[str]:
    """Notes on the host's arrival stamps; stamps that do not advance are replaced by the vehicle clock."""
    t_arr, t_boot = arrays["t_s"], arrays["t_boot_s"]
    if len(t_arr) < 2:
        return []
    boot_span = float(np.nanmax(t_boot) - np.nanmin(t_boot)) if np.isfinite(t_boot).any() else 0.0
    if float(np.max(t_arr) - np.min(t_arr)) < 0.01 * boot_span and stats.get("clock_resets", 0) == 0:
        # the host stamped every packet alike (zeros, a constant): keep the vehicle's own clock
        arrays["t_s"] = t_boot - t_boot[np.isfinite(t_boot)][0]
        return ["the arrival time stamps do not advance: times are the vehicle clock since the first sample"]
    if back := int(np.count_nonzero(np.diff(t_arr) < -1.0)):
        return [f"the arrival clock went back by more than 1 s {back} time(s) (host clock set back?): "
                "times in the outputs are not monotonic there"]
    return []


def _loss_notes(stats: dict[str, Any]) -> list[str]:
    """Notes on packets the aligner dropped in numbers worth saying (they are all counted in ``stats``)."""
    notes = []
    n_state = int(stats.get("per_type", {}).get(STATE_STREAM, 0))
    if stats.get("clock_outliers"):
        notes.append(f"{stats['clock_outliers']} state packets on another vehicle clock dropped (no reboot followed: "
                     "damaged or injected packets)")
    if n_state and stats.get("out_of_order", 0) > LOSS_NOTE_FRACTION * n_state:
        notes.append(f"{stats['out_of_order']} packets dropped as out of order ({100 * stats['out_of_order'] / n_state:.0f} % "
                     f"of the {STATE_STREAM} count): vehicle time went back a little, a reordering link or packets "
                     "stamped ahead of the vehicle's clock")
    if stats.get("other_source", 0) > LOSS_NOTE_FRACTION * max(stats.get("messages", 0), 1):
        notes.append(f"{stats['other_source']} messages from other systems or components left out "
                     "(a ground station or radio on the link, another vehicle, or a changed system id)")
    return notes
