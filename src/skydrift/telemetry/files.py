"""Log files in: type detection and transparent .xz decompression (shared by the readers)."""

from __future__ import annotations

import contextlib
import io
import logging
import lzma
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

from ..errors import TelemetryError

log = logging.getLogger(__name__)

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"

ProgressFn = Callable[[float], None]


def check_file(path: Path) -> None:
    """Raise ``TelemetryError`` for a missing, empty or directory path."""
    if not path.exists():
        raise TelemetryError(f"{path}: no such file")
    if path.is_dir():
        raise TelemetryError(f"{path}: is a directory, not a log file")
    if path.stat().st_size == 0:
        raise TelemetryError(f"{path}: empty file")


def detect_kind(path: Path) -> str:
    """"tlog", "ulog" or "dataflash": from the first bytes where they say it (a ULog's magic, a
    DataFlash log's first FMT record), whatever the file is named; else from the name (.tlog, .ulg,
    .bin, optionally .xz); else a tlog when its first record looks like one (a time stamp, then a
    MAVLink magic byte).  A ULog or DataFlash log renamed .tlog is read as what it is."""
    name = path.name.lower()
    if name.endswith(".xz"):
        name = name[:-3]
    try:
        with opened(path) as f:
            head = f.read(16)
    except (OSError, lzma.LZMAError, EOFError) as exc:
        raise TelemetryError(f"{path}: cannot read it ({exc})") from exc
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC + b"\x80"):  # the FMT record that opens every DataFlash log
        return "dataflash"
    by_name = {".tlog": "tlog", ".ulg": "ulog", ".bin": "dataflash"}
    for ext, kind in by_name.items():
        if name.endswith(ext):
            return kind  # a damaged start of a named log: its reader says what is wrong
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if len(head) >= 10 and head[8] in (0xFD, 0xFE):
        return "tlog"
    raise TelemetryError(f"{path}: unknown log type (expected .tlog, .ulg, .bin or .xz of one of them)")


@contextmanager
def opened(path: Path) -> Iterator[Any]:
    """The file opened for binary reading, decompressed on the fly for .xz."""
    if path.name.lower().endswith(".xz"):
        with lzma.open(path, "rb") as f:
            yield f
    else:
        with open(path, "rb") as f:
            yield f


def decompress_xz(path: Path, stats: dict[str, Any]) -> bytes:
    """Decompress an .xz file; a damaged or truncated stream keeps what came before (counted)."""
    dec = lzma.LZMADecompressor()
    out = []
    raw = path.read_bytes()
    try:
        out.append(dec.decompress(raw))
        if not dec.eof:
            stats["xz_truncated"] = 1
            log.warning("%s: compressed stream is truncated; using the %d bytes recovered", path, sum(map(len, out)))
    except lzma.LZMAError as exc:
        # Decompress in small pieces to recover everything before the damage.
        dec = lzma.LZMADecompressor()
        out = []
        step = 1 << 16
        try:
            for i in range(0, len(raw), step):
                out.append(dec.decompress(raw[i:i + step]))
        except lzma.LZMAError:
            pass
        n = sum(map(len, out))
        if n == 0:
            raise TelemetryError(f"{path}: not a readable .xz file ({exc})") from exc
        stats["xz_corrupt"] = 1
        log.warning("%s: compressed stream is damaged (%s); using the %d bytes before the damage", path, exc, n)
    return b"".join(out)


def xz_notes(stats: dict[str, Any]) -> list[str]:
    """The notes on a damaged or truncated compressed stream (``decompress_xz``'s counts)."""
    if stats.get("xz_corrupt"):
        return ["the compressed (.xz) stream is damaged: only the data before the damage were read"]
    if stats.get("xz_truncated"):
        return ["the compressed (.xz) stream is truncated: only the data it holds were read (the log was cut short)"]
    return []


@contextmanager
def plain_file(path: Path, stats: dict[str, Any]) -> Iterator[Path]:
    """The log as an uncompressed file on disk (a temporary copy for .xz)."""
    if not path.name.lower().endswith(".xz"):
        yield path
        return
    data = decompress_xz(path, stats)
    suffix = Path(path.name[:-3]).suffix
    fd, tmp = tempfile.mkstemp(suffix=suffix, prefix="skydrift-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield Path(tmp)
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


@contextmanager
def library_output(sink: io.StringIO, c_level: bool = False) -> Iterator[None]:
    """Send what a reading library prints (to stdout or stderr) into ``sink`` instead.

    pyulog and pymavlink print the damage they meet; on stdout that would break a ``--json``
    run's output, and the readers count it instead.  ``c_level``: also what compiled code
    writes to the process's stderr (fd 2; pymavlink's compiled DataFlash indexer), through
    wurlitzer where it is installed (not on Windows: there such lines reach the terminal).

    The fd-level capture goes to a temporary file, not through a pipe: the compiled indexer
    writes while it holds the GIL, so once its lines fill a pipe's buffer (64 KiB: about 40 kB
    of zeroed log) the write blocks and the thread that would drain the pipe never runs (a
    hang for good). A file never blocks; what it got is copied into ``sink`` afterwards.
    """
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        if not c_level:
            yield
            return
        try:
            from wurlitzer import pipes  # here: not installed on Windows (POSIX file descriptors only)
        except ImportError:
            yield
            return
        with tempfile.TemporaryFile(prefix="skydrift-") as captured:
            try:
                with pipes(stdout=None, stderr=captured):  # a file with fileno(): dup2 onto it, no pipe
                    yield
            finally:
                captured.seek(0)
                sink.write(captured.read().decode("utf-8", errors="replace"))
