"""FastParser properties: chunking never changes what is decoded; garbage never crashes it."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.telemetry.link import FastParser


def _packets() -> list[bytes]:
    enc = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    out = []
    for i in range(40):
        out.append(mavlink2.MAVLink_local_position_ned_message(i, 0.5 * i, -1.0, -10.0, 0.0, 0.1, 0.0).pack(enc))
        out.append(mavlink2.MAVLink_actuator_output_status_message(i, 4, [1500.0 + i] * 4 + [900.0] * 28).pack(enc))
        out.append(mavlink2.MAVLink_statustext_message(4, f"text {i}".encode(), 0, 0).pack(enc, force_mavlink1=i % 2 == 0))
    return out


PACKETS = _packets()
STREAM = b"".join(PACKETS)


def _decode(chunks) -> list[bytes]:
    p = FastParser()
    out = []
    for c in chunks:
        out += [bytes(m.get_msgbuf()) for m in p.parse(c)]
    # the end of the stream: what the parser still holds back (a candidate frame of an unknown id
    # near the end waits for the bytes that could decide it) is decided now
    out += [bytes(m.get_msgbuf()) for m in p.parse(b"", final=True)]
    return out


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=len(STREAM)), max_size=30))
def test_chunking_does_not_change_the_messages(cuts):
    cuts = sorted(set(cuts))
    chunks = [STREAM[a:b] for a, b in zip([0] + cuts, cuts + [len(STREAM)])]
    assert _decode(chunks) == PACKETS


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(min_value=0, max_value=len(PACKETS)), st.binary(min_size=1, max_size=40)), max_size=8))
def test_garbage_is_skipped_and_never_fatal(insertions):
    pieces = list(PACKETS)
    hit = set()
    for pos, junk in sorted(insertions, reverse=True):
        pieces.insert(pos, junk)
        hit.add(pos)
    got = _decode([b"".join(pieces)])
    # every packet not right after inserted garbage comes through; a packet right after junk
    # can be swallowed only when the junk ends in what looks like a frame start
    assert set(got) <= set(PACKETS)
    survivors = [p for i, p in enumerate(PACKETS) if i not in hit]
    missing = [p for p in survivors if p not in got]
    assert len(missing) <= len(insertions)
