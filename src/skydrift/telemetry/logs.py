"""Flight log files in, as records: ``read_records(path)`` whatever the file type.

Type detection and .xz handling are in ``files``; each reader returns what its
file holds (tlog packets, ULog topics, DataFlash messages).  Turning records
into samples is ``skydrift.alignment.logs.read_log``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from .dataflash import read_dataflash_records
from .files import check_file, detect_kind
from .tlog import iter_tlog_messages, open_tlog
from .ulog import read_ulog_records

__all__ = ["detect_kind", "read_records", "check_file"]


def read_records(path: str | Path) -> tuple[str, Any]:
    """``(kind, records)`` of a log: a list of tlog messages, ``UlogRecords`` or ``DataflashRecords``."""
    p = Path(path)
    check_file(p)
    kind = detect_kind(p)
    if kind == "ulog":
        return kind, read_ulog_records(p)
    if kind == "dataflash":
        return kind, read_dataflash_records(p)
    with open_tlog(p) as (plain, _t0):
        return kind, list(iter_tlog_messages(plain))
