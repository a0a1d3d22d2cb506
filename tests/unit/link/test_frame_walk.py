"""frame_walk.walk: the compiled frame walk finds every frame of clean data, checks each CRC as
x25_crc does, and refuses anything else at the offset where it stops being clean."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from linkframes import attitude, heartbeat, pack
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.telemetry import frame_walk
from skydrift.telemetry.mavlink_frames import _CRC_EXTRA, x25_crc

KEY = bytes(range(32))


def _walk(buf: bytes, compiled: bool = True):
    out = np.zeros((frame_walk.rows_for(len(buf)), frame_walk.N_COLS), dtype=np.int64)
    fn = frame_walk.walk if compiled else frame_walk._walk
    k, stop = fn(buf, len(buf), _CRC_EXTRA, out)
    return k, stop, out[: max(k, 0)].tolist()


def _frames(kinds: list[int]) -> list[bytes]:
    out = []
    for j, kind in enumerate(kinds):
        if kind == 0:
            out.append(attitude(j, seq=j))
        elif kind == 1:
            out.append(heartbeat(seq=j))
        elif kind == 2:
            out.append(pack(mavlink2.MAVLink_attitude_message(j, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), seq=j, v1=True))
        else:
            out.append(attitude(j, seq=j, key=KEY, timestamp=1000 + j))
    return out


def test_every_frame_found_with_its_header_length_and_id():
    frames = _frames([0, 1, 2, 3, 0])
    buf = b"".join(frames)
    k, stop, rows = _walk(buf)
    assert (k, stop) == (5, len(buf))
    starts = np.cumsum([0] + [len(f) for f in frames[:-1]]).tolist()
    assert [r[frame_walk.COL_START] for r in rows] == starts
    assert [r[frame_walk.COL_END] for r in rows] == [s + len(f) for s, f in zip(starts, frames)]
    assert [r[frame_walk.COL_HEADER] for r in rows] == [10, 10, 6, 10, 10]
    assert [r[frame_walk.COL_MSGID] for r in rows] == [30, 0, 30, 30, 30]
    assert [r[frame_walk.COL_INCOMPAT] for r in rows] == [0, 0, 0, 1, 0]  # the signed frame's flag


def test_crc_is_x25_with_the_crc_extra():
    # a frame whose CRC is x25_crc's, but over a wrong CRC extra, must be refused
    good = bytearray(attitude(4))
    wrong = bytearray(good)
    crc = x25_crc(bytes(wrong[1:-2]) + bytes([(mavlink2.MAVLink_attitude_message.crc_extra + 1) & 0xFF]))
    wrong[-2:] = crc.to_bytes(2, "little")
    assert _walk(bytes(good))[0] == 1
    assert _walk(bytes(wrong))[:2] == (frame_walk.NOT_CLEAN, 0)


def test_a_cut_frame_stops_the_walk_where_it_starts():
    frames = _frames([0, 0])
    buf = b"".join(frames)
    for cut in (1, 5, 11, len(frames[1]) - 1):
        k, stop, _ = _walk(buf[: len(buf) - cut])
        assert (k, stop) == (1, len(frames[0]))


def test_junk_unknown_ids_and_flags_are_not_clean_at_their_offset():
    a = attitude(1)
    unknown = bytearray(a)
    unknown[7:10] = (60000).to_bytes(3, "little")  # an id the dialect does not know
    flagged = bytearray(a)
    flagged[2] = 0x02
    for bad in (b"\x00", bytes(unknown), bytes(flagged)):
        assert _walk(a + bad + a)[:2] == (frame_walk.NOT_CLEAN, len(a))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(0, 3), min_size=1, max_size=12), st.integers(0, 10_000), st.integers(0, 255))
def test_one_changed_byte_never_passes_as_clean(kinds, where, value):
    """Flipping one byte of clean data: either the walk refuses it, or it still reads as valid
    frames whose CRCs x25_crc confirms (a changed byte that lands in a length or an id may make
    another valid reading only by chance of the 16-bit CRC); the interpreted walk agrees."""
    buf = bytearray(b"".join(_frames(kinds)))
    j = where % len(buf)
    if buf[j] == value:
        return
    buf[j] = value
    data = bytes(buf)
    got = _walk(data)
    assert got == _walk(data, compiled=False)
    k, stop, rows = got
    if k == frame_walk.NOT_CLEAN:
        return
    for s, e, hdr, ln, msgid, _ in rows:
        crc = x25_crc(data[s + 1 : s + hdr + ln] + bytes([mavlink2.mavlink_map[msgid].crc_extra]))
        assert crc == data[s + hdr + ln] | (data[s + hdr + ln + 1] << 8)
