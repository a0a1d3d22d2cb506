"""PX4 ULog (.ulg, .ulg.xz) in: per-topic arrays of time stamps and fields.

Read with pyulog, asking only for the topics in ``TOPICS`` (instance 0 of
each).  A record set is what the file holds, nothing more: time stamps stay in
µs on the vehicle clock, fields keep their ULog names
(``accelerometer_m_s2[0]``); turning them into samples is alignment's job
(``skydrift.alignment.px4``).  pyulog's corruption flag and logger dropouts
are passed on, and a file that ends inside a message (cut short, or written until
power-off) is counted: pyulog stops there without a word.  A file pyulog cannot
read raises ``TelemetryError``.
"""

from __future__ import annotations

import io
import logging
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pyulog import ULog

from ..errors import TelemetryError
from .files import decompress_xz, library_output

log = logging.getLogger(__name__)

TOPICS = (
    "vehicle_local_position", "vehicle_attitude", "vehicle_angular_velocity", "vehicle_thrust_setpoint",
    "vehicle_torque_setpoint", "actuator_motors", "actuator_outputs", "actuator_controls_0",
    "vehicle_rates_setpoint", "sensor_combined", "estimator_status", "vehicle_land_detected", "vehicle_status",
)


@dataclass
class UlogRecords:
    """What a ULog holds for skydrift.

    Attributes
    ----------
    topics : dict
        Topic name -> {field name -> array}, instance 0, including ``timestamp`` (µs, vehicle clock).
    start_us : int
        pyulog's ``start_timestamp`` (µs).
    dropouts_us : list of int
        Logger dropout times (µs).
    file_corruption : bool
        pyulog's corruption flag.
    vehicle_type : int or None
        MAV_TYPE parameter, if logged.
    stats : dict
        Counters (e.g. ``xz_corrupt``, ``truncated_tail_bytes``).
    """

    topics: dict[str, dict[str, np.ndarray]]
    start_us: int
    dropouts_us: list[int]
    file_corruption: bool
    vehicle_type: int | None = None
    stats: dict[str, Any] = field(default_factory=dict)


def read_ulog_records(path: str | Path) -> UlogRecords:
    """Read the topics skydrift uses from a ULog (see the module docstring)."""
    path = Path(path)
    stats: dict[str, Any] = {}
    src: Any = str(path)
    if path.name.lower().endswith(".xz"):
        raw = decompress_xz(path, stats)
        src = io.BytesIO(raw)
        cut = _cut_last_message(raw)
    else:
        cut = _cut_file(path)
    try:
        said = io.StringIO()  # pyulog prints what it finds damaged to stdout, which is a --json run's output
        with library_output(said):
            ulog = ULog(src, message_name_filter_list=list(TOPICS))
        if said.getvalue().strip():
            stats["reader_messages"] = [line for line in said.getvalue().splitlines() if line.strip()][:5]
            log.warning("%s: pyulog: %s", path, "; ".join(stats["reader_messages"]))
        topics: dict[str, dict[str, np.ndarray]] = {}
        for d in ulog.data_list:
            if d.multi_id == 0 and d.name in TOPICS and len(d.data.get("timestamp", ())):
                topics[d.name] = dict(d.data)
        corrupt = bool(getattr(ulog, "file_corruption", False))
        if cut and not corrupt:  # after damage the message walk is lost: the corruption flag says it
            stats["truncated_tail_bytes"] = cut
        mav_type = ulog.initial_parameters.get("MAV_TYPE")
        return UlogRecords(
            topics=topics, start_us=int(ulog.start_timestamp),
            dropouts_us=[int(x.timestamp) for x in getattr(ulog, "dropouts", [])],
            file_corruption=corrupt,
            vehicle_type=None if mav_type is None else int(mav_type), stats=stats,
        )
    except TelemetryError:
        raise
    except Exception as exc:  # pyulog raises many kinds of errors on damaged headers/definitions
        raise TelemetryError(f"{path}: not a readable ULog ({type(exc).__name__}: {exc})") from exc


_HEADER_LEN = 16  # "ULog" magic, version, start timestamp
_MESSAGE_HEADER = struct.Struct("<HB")  # payload size (bytes), message type


def _cut_last_message(buf: Any) -> int:
    """Bytes of the last message when the log ends inside it (0 when it ends on a message's end).

    Every ULog message after the file header is framed alike (size, type, payload), so
    walking the sizes finds where the file was cut.
    """
    o, n = _HEADER_LEN, len(buf)
    unpack = _MESSAGE_HEADER.unpack_from
    while o + 3 <= n:
        size, _ = unpack(buf, o)
        if o + 3 + size > n:
            return n - o
        o += 3 + size
    return n - o if n > _HEADER_LEN else 0


def _cut_file(path: Path) -> int:
    with open(path, "rb") as f:
        try:
            m = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:  # an empty file
            return 0
        with m:
            return _cut_last_message(m)
