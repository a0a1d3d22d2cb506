"""Fuzz the three log readers: a damaged log gives a result or ``TelemetryError``, nothing else.

Hypothesis mutates the small logs in tests/data (and, for DataFlash, the head of a shared
ArduPilot log when ../shared/data is present): flipped bytes, truncation, duplicated chunks.
Bounded so that the whole file runs in well under 30 s.
"""

from __future__ import annotations

import lzma
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skydrift.alignment.logs import LogData, read_log
from skydrift.errors import TelemetryError

DATA = Path(__file__).resolve().parents[1] / "data"
HEAD_BYTES = 120_000  # a prefix keeps each read fast; the mutations matter, not the length

_cache: dict[str, bytes] = {}


def _head(name: str) -> bytes:
    if name not in _cache:
        _cache[name] = lzma.decompress((DATA / name).read_bytes())[:HEAD_BYTES]
    return _cache[name]


@st.composite
def mutated(draw, raw: bytes) -> bytes:
    b = bytearray(raw)
    for _ in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(["flip", "truncate", "duplicate", "zero"]))
        if not b:
            break
        i = draw(st.integers(0, len(b) - 1))
        if kind == "flip":
            for k in range(draw(st.integers(1, 16))):
                j = (i + 97 * k) % len(b)
                b[j] ^= 1 << draw(st.integers(0, 7))
        elif kind == "truncate":
            del b[i:]
        elif kind == "duplicate":
            n = draw(st.integers(1, 4096))
            b[i:i] = b[i:i + n]
        else:
            n = draw(st.integers(1, 512))
            b[i:i + n] = bytes(len(b[i:i + n]))
    return bytes(b)


def _check(tmp_path: Path, suffix: str, data: bytes) -> None:
    p = tmp_path / f"fuzz{suffix}"
    p.write_bytes(data)
    try:
        out = read_log(p)
    except TelemetryError:
        return
    assert isinstance(out, LogData) and len(out.samples) >= 2


FUZZ = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@FUZZ
@given(data=st.data())
def test_tlog_reader_keeps_its_promise(tmp_path, data):
    _check(tmp_path, ".tlog", data.draw(mutated(_head("hover_nominal_01_first26s.tlog.xz"))))


@FUZZ
@given(data=st.data())
def test_ulog_reader_keeps_its_promise(tmp_path, data):
    _check(tmp_path, ".ulg", data.draw(mutated(_head("sample_px4_events.ulg.xz"))))


@pytest.fixture(scope="module")
def dataflash_head(shared_data) -> bytes:
    p = shared_data / "real" / "ardupilot_sitl_motor_fault" / "quad-x_m1.bin"
    if not p.exists():
        pytest.skip(f"{p} not present")
    return p.read_bytes()[:300_000]


@FUZZ
@given(data=st.data())
def test_dataflash_reader_keeps_its_promise(tmp_path, dataflash_head, data):
    _check(tmp_path, ".bin", data.draw(mutated(dataflash_head)))


def test_dataflash_without_a_fallback_stream_is_read_and_says_so(shared_data, tmp_path):
    """A valid log without RCOU (or IMU) is read without it, with a note (it used to be rejected)."""
    p = shared_data / "real" / "ardupilot_sitl_motor_fault" / "quad-x_m1.bin"
    if not p.exists():
        pytest.skip(f"{p} not present")
    raw = p.read_bytes()
    full = read_log(p)
    for drop in ("RCOU", "IMU"):
        out = _without_messages(raw, drop)
        path = tmp_path / f"no_{drop}.bin"
        path.write_bytes(out)
        d = read_log(path)
        assert any(f"no {drop}" in n for n in d.notes), d.notes
        assert len(d.samples) == pytest.approx(len(full.samples), rel=0.05)


def _without_messages(raw: bytes, name: str) -> bytes:
    """The DataFlash log with every record of message ``name`` removed (formats parsed from FMT)."""
    fmt_len = {128: 89}
    names = {}
    i = 0
    out = bytearray()
    # FMT: head(3) type(1) length(1) name(4) format(16) columns(64)
    while i + 3 <= len(raw):
        if raw[i] != 0xA3 or raw[i + 1] != 0x95:
            out.append(raw[i])
            i += 1
            continue
        t = raw[i + 2]
        if t == 128:
            ftype, flen = raw[i + 3], raw[i + 4]
            fmt_len[ftype] = flen
            names[ftype] = raw[i + 5:i + 9].rstrip(b"\0").decode("ascii", "replace")
        n = fmt_len.get(t)
        if n is None:
            out.append(raw[i])
            i += 1
            continue
        if names.get(t) != name:
            out += raw[i:i + n]
        i += n
    return bytes(out)
