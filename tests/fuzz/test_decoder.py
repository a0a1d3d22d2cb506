"""Fuzzing the MAVLink frame decoder (hypothesis, bounded): never raises, loses no valid frame, linear work.

The oracle for "valid" is pymavlink's own encoder and parser.  Work is measured by counting
CRC computations (the only per-candidate cost that grows with a frame's length), never by
timing: the decoder must do at most one per frame it returns plus a constant.
"""

from __future__ import annotations

import binascii

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.telemetry import mavlink_frames
from skydrift.telemetry.mavlink_frames import FastParser

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# bytes that make the decoder work: start markers, plausible lengths and ids, zeros
HOSTILE = st.sampled_from([0xFD, 0xFE, 0x00, 0x01, 0x1E, 0xFF, 0x09, 0x21])


def _frame(kind: int, k: int, seq: int, v1: bool) -> bytes:
    enc = mavlink2.MAVLink(None, srcSystem=1 + kind, srcComponent=1)
    enc.seq = seq % 256
    if kind == 0:
        m = mavlink2.MAVLink_heartbeat_message(2, 12, 0x81, 0, 4, 3)
    elif kind == 1:
        m = mavlink2.MAVLink_attitude_message(k, 0.001 * k, -0.5, 3.0, 0.0, 0.1, 0.0)
    elif kind == 2:
        m = mavlink2.MAVLink_statustext_message(4, f"t{k}".encode(), 0, 0)
    else:
        m = mavlink2.MAVLink_actuator_output_status_message(k, 4, [1500.0 + k] * 4 + [900.0] * 28)
    return m.pack(enc, force_mavlink1=v1 and kind < 3)


FRAMES = st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10**6), st.booleans()), min_size=1, max_size=25)
GARBAGE = st.one_of(st.binary(max_size=80), st.lists(HOSTILE, max_size=300).map(bytes))


class _CountingBinascii:
    """binascii with crc_hqx calls counted (the decoder looks it up on the module at each parse)."""

    def __init__(self) -> None:
        self.calls = 0

    def crc_hqx(self, data, value):
        self.calls += 1
        return binascii.crc_hqx(data, value)


def _stream(spec, junk) -> tuple[list[bytes], bytes]:
    frames = [_frame(kind, k, i, v1) for i, (kind, k, v1) in enumerate(spec)]
    pieces = []
    for i, f in enumerate(frames):
        pieces.append(junk[i % len(junk)] if junk else b"")
        pieces.append(f)
    return frames, b"".join(pieces)


def _in_order(sub: list[bytes], seq: list[bytes]) -> bool:
    it = iter(seq)
    return all(any(x == y for y in it) for x in sub)


@SETTINGS
@given(st.binary(max_size=3000), st.booleans())
def test_random_bytes_never_raise_and_return_only_real_frames(data, final):
    p = FastParser()
    out = p.parse(data, final=final)
    for m in out:
        assert bytes(m.get_msgbuf()) in data


@SETTINGS
@given(st.lists(HOSTILE, min_size=0, max_size=4000).map(bytes))
def test_hostile_bytes_cost_at_most_one_crc_per_frame_plus_a_constant(data):
    counter = _CountingBinascii()
    saved = mavlink_frames.binascii
    mavlink_frames._vector_tables()  # built once, outside the count
    mavlink_frames.binascii = counter
    try:
        out = FastParser().parse(data, final=True)
    finally:
        mavlink_frames.binascii = saved
    assert counter.calls <= 2 * len(out) + 3 * mavlink_frames._VECTOR_MIN_BYTES + 4


@SETTINGS
@given(FRAMES, st.lists(GARBAGE, max_size=6), st.lists(st.integers(0, 10**5), max_size=20))
def test_every_valid_frame_survives_garbage_and_any_read_boundaries(spec, junk, cuts):
    frames, stream = _stream(spec, junk)
    # the link keeps reading: pending decisions finish once an unknown id's look-ahead is in, and a
    # stream that stopped after an all-candidates scan rescans after a frame's length of new bytes
    stream += bytes(mavlink_frames._UNKNOWN_LOOKAHEAD + mavlink_frames._MAX_FRAME_LEN)
    cuts = sorted({c % len(stream) for c in cuts})
    p = FastParser()
    got = []
    for a, b in zip([0] + cuts, cuts + [len(stream)]):
        got += p.parse(stream[a:b])
    got_bufs = [bytes(m.get_msgbuf()) for m in got]
    assert _in_order(frames, got_bufs)
    # as one datagram: the same frames
    whole = [bytes(m.get_msgbuf()) for m in FastParser().parse(stream, final=True)]
    assert whole == got_bufs


@SETTINGS
@given(FRAMES, st.lists(st.integers(0, 10**5), max_size=10))
def test_valid_streams_decode_exactly_like_pymavlink(spec, cuts):
    frames, stream = _stream(spec, [])
    cuts = sorted({c % len(stream) for c in cuts})
    ours, ref = FastParser(), mavlink2.MAVLink(None)
    got, want = [], []
    for a, b in zip([0] + cuts, cuts + [len(stream)]):
        got += ours.parse(stream[a:b])
        want += ref.parse_buffer(stream[a:b]) or []
    assert len(got) == len(want) == len(frames)
    for m, r in zip(got, want):
        assert m.get_type() == r.get_type() and m.to_dict() == r.to_dict()
        assert (m.get_srcSystem(), m.get_srcComponent(), m.get_seq()) == (r.get_srcSystem(), r.get_srcComponent(), r.get_seq())
        assert bytes(m.get_msgbuf()) == bytes(r.get_msgbuf())


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(HOSTILE, min_size=600, max_size=1500).map(bytes), st.integers(1, 8))
def test_a_stream_read_a_few_bytes_at_a_time_does_not_rescan_its_tail_at_every_read(data, step):
    """Small reads (a serial link): the all-candidates scans cover each byte a bounded number of times."""
    scanned = [0]

    class CountingVerdicts(mavlink_frames._Verdicts):
        __slots__ = ()

        def __init__(self, buf, i, n, final):
            scanned[0] += n - i  # a scan costs the bytes it covers
            super().__init__(buf, i, n, final)

    saved = mavlink_frames._Verdicts
    mavlink_frames._Verdicts = CountingVerdicts
    try:
        p = FastParser()
        for k in range(0, len(data), step):
            p.parse(data[k : k + step])
    finally:
        mavlink_frames._Verdicts = saved
    # (without the wait for new bytes after a scan, 1-8 byte reads scan each byte 20-30 times)
    assert scanned[0] <= 4 * len(data) + mavlink_frames._UNKNOWN_LOOKAHEAD
