"""FastParser: drops by reason, incompat flags, signed frames, truncation, the vector path = the byte path."""

from __future__ import annotations

import pickle
import subprocess
import sys
import random

import pytest
from linkframes import attitude, heartbeat, pack
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.telemetry import mavlink_frames
from skydrift.telemetry.mavlink_frames import FastParser, x25_crc
from skydrift.telemetry.signing import SignatureVerifier, signing_timestamp_now

KEY = bytes(range(32))


def _bufs(msgs) -> list[bytes]:
    return [bytes(m.get_msgbuf()) for m in msgs]


def test_x25_matches_the_mcrf4xx_check_value():
    assert x25_crc(b"123456789") == 0x6F91  # CRC-16/MCRF4XX catalogue check value


def test_unknown_incompat_flag_is_dropped_and_counted():
    good = attitude(1)
    flagged = bytearray(attitude(2))
    flagged[2] |= 0x02  # an incompatibility flag we do not understand (with a valid CRC)
    crc = x25_crc(bytes(flagged[1:-2]) + bytes([mavlink2.MAVLink_attitude_message.crc_extra]))
    flagged[-2:] = crc.to_bytes(2, "little")
    p = FastParser()
    got = p.parse(bytes(flagged) + good, final=True)
    assert _bufs(got) == [good]
    assert p.drops["incompat_flags"] == 1


def test_signed_frames_decode_next_to_noise_without_a_key():
    frames = [attitude(k, seq=k, key=KEY, timestamp=100 + k) for k in range(20)]
    noise = [b"\xfd" * 7, b"\xfe\x09", bytes(range(250, 256)), b"\x00junk\xfd\x05\x01"]
    stream = b"".join(f + noise[k % 4] for k, f in enumerate(frames))
    got = FastParser().parse(stream, final=True)
    assert _bufs(got) == frames
    ref = mavlink2.MAVLink(None).parse_buffer(frames[3])[0]
    assert got[3].to_dict() == ref.to_dict() and got[3]._signed is False  # as pymavlink without a key


def test_with_a_verifier_only_valid_signatures_pass():
    now = signing_timestamp_now()
    signed = attitude(1, seq=1, key=KEY, timestamp=now)
    other_key = attitude(2, seq=2, key=bytes(32), timestamp=now + 1)
    unsigned = attitude(3, seq=3)
    later = attitude(4, seq=4, key=KEY, timestamp=now + 2)
    p = FastParser(verifier=SignatureVerifier(KEY))
    got = p.parse(signed + other_key + unsigned + later, final=True)
    assert _bufs(got) == [signed, later]
    assert got[0]._signed is True and got[0]._link_id == 0
    assert (p.drops["bad_signature"], p.drops["unsigned"]) == (1, 1)
    # a replay of an accepted frame is refused (its timestamp is not newer)
    assert p.parse(signed, final=True) == [] and p.drops["bad_signature"] == 2
    # a stream starting far in the past (a recorded old flight replayed) is refused
    assert p.parse(attitude(5, sysid=9, key=KEY, timestamp=now - 100 * 60 * 100_000), final=True) == []


def test_forged_future_timestamp_does_not_lock_out_the_real_stream():
    v = SignatureVerifier(KEY)
    forged = bytearray(attitude(1, key=KEY, timestamp=2**47))
    forged[-1] ^= 0x01  # wrong signature, far-future timestamp
    p = FastParser(verifier=v)
    assert p.parse(bytes(forged), final=True) == []
    real = attitude(2, seq=1, key=KEY, timestamp=signing_timestamp_now())
    assert _bufs(p.parse(real, final=True)) == [real]


def test_a_datagram_cut_short_counts_as_truncated_and_carries_nothing_over():
    a, b = attitude(1), attitude(2)
    p = FastParser()
    assert _bufs(p.parse(a + b[:10], final=True)) == [a]
    assert p.drops["truncated"] == 1
    # the next datagram (maybe another sender) does not complete the cut frame
    assert p.parse(b[10:], final=True) == []


def test_a_stream_completes_frames_across_reads():
    frames = [attitude(k, seq=k) for k in range(10)] + [heartbeat(seq=10, v1=True)]
    stream = b"".join(frames)
    p = FastParser()
    got = []
    for k in range(0, len(stream), 7):
        got += p.parse(stream[k : k + 7])
    assert _bufs(got) == frames


def test_unknown_id_is_taken_only_when_it_swallows_no_valid_frame():
    real = attitude(5)
    # a fake v2 header of an unknown id whose length would cover the real frame
    fake = bytes([0xFD, len(real) + 3, 0, 0, 0, 9, 9, 0x33, 0x33, 0x33])
    got = FastParser().parse(fake + real + b"\x00" * 8, final=True)
    assert _bufs(got) == [real]
    # a genuine frame of an unknown id, followed by another frame: taken (as pymavlink does)
    unk = bytearray(attitude(6))
    unk[7:10] = (0x3333).to_bytes(3, "little")
    got = FastParser().parse(bytes(unk) + real, final=True)
    assert [m.get_type() for m in got] == ["UNKNOWN_13107", "ATTITUDE"]
    assert got[0].get_srcSystem() == 1


def _mixed_stream(rng: random.Random) -> bytes:
    pieces = []
    for k in range(60):
        r = rng.random()
        if r < 0.3:
            pieces.append(bytes(rng.choice([0xFD, 0xFE, 0x00, 0x01, 0x55, 0x09]) for _ in range(rng.randint(0, 60))))
        elif r < 0.4:
            pieces.append(rng.randbytes(rng.randint(1, 300)))
        f = attitude(k, seq=k) if k % 3 else heartbeat(seq=k, v1=k % 2 == 0)
        if rng.random() < 0.1:
            f = bytearray(f)
            f[rng.randrange(len(f))] ^= 0xFF
            f = bytes(f)
        pieces.append(f)
    return b"".join(pieces)


@pytest.mark.parametrize("seed", range(6))
def test_vector_path_decides_exactly_like_the_byte_path(seed, monkeypatch):
    data = _mixed_stream(random.Random(seed)) + b"\xfe" * 300 + attitude(99) + b"\xfd" * 700
    results = []
    for threshold in (10**9, 0):  # never / always switch to the vector scan
        monkeypatch.setattr(mavlink_frames, "_VECTOR_MIN_BYTES", threshold)
        p = FastParser()
        results.append((_bufs(p.parse(data, final=True)), p.drops["bad_crc"] > 0))
        chunked = FastParser()
        got = []
        for k in range(0, len(data), 333):
            got += chunked.parse(data[k : k + 333])
        got += chunked.parse(bytes(700))
        results.append((_bufs(got), True))
    assert all(r[0] == results[0][0] for r in results)
    assert attitude(99) in results[0][0]


def test_decode_only_returns_raw_frames_with_header_fields():
    p = FastParser({mavlink2.MAVLINK_MSG_ID_HEARTBEAT})
    (raw,) = p.parse(attitude(3, sysid=7, seq=42), final=True)
    assert (raw.msgid, raw.sysid, raw.compid, raw.seq) == (30, 7, 1, 42)
    assert raw.msgbuf == attitude(3, sysid=7, seq=42)


def test_v1_and_v2_decode_like_pymavlink():
    frames = [heartbeat(seq=1, v1=True), attitude(2, seq=2), pack(mavlink2.MAVLink_statustext_message(4, b"hi"), seq=3)]
    got = FastParser().parse(b"".join(frames), final=True)
    for m, f in zip(got, frames):
        ref = mavlink2.MAVLink(None).parse_buffer(f)[0]
        assert m.to_dict() == ref.to_dict() and m.get_seq() == ref.get_seq() and bytes(m.get_msgbuf()) == f


def test_an_unknown_id_frame_holds_what_pymavlinks_unknown_message_holds():
    unk = bytearray(attitude(6, seq=9, sysid=4))
    unk[7:10] = (0x3333).to_bytes(3, "little")
    (got,) = FastParser().parse(bytes(unk) + attitude(7), final=True)[:1]
    ref = mavlink2.MAVLink_unknown(0x3333, bytearray(unk))
    mine = dict(got.__dict__)
    header = mine.pop("_header")
    ref_d = dict(ref.__dict__)
    ref_d.pop("_header")
    assert mine == ref_d
    assert got.data is not got._msgbuf  # two buffers, as pymavlink's constructor makes
    assert (header.msgId, header.srcSystem, header.srcComponent, header.seq, header.mlen) == (0x3333, 4, 1, 9, unk[1])
    assert got.get_type() == "UNKNOWN_13107" and got.get_srcSystem() == 4 and got.get_seq() == 9


def _monitor_stream_messages(rng: random.Random) -> list:
    """One message of every type the monitor decodes, random field values (zeros too: MAVLink 2
    then truncates the payload)."""
    from skydrift.alignment.streams import MESSAGE_TYPES

    out = []
    for name in MESSAGE_TYPES:
        if name == "BAD_DATA":
            continue
        cls = mavlink2.mavlink_map[getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")]
        args = []
        wire_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        for name_, ftype in zip(cls.fieldnames, cls.fieldtypes):
            alen = wire_len[name_]
            if ftype.startswith("float"):
                v = [rng.choice((0.0, rng.uniform(-100, 100))) for _ in range(max(alen, 1))]
            elif ftype == "char":
                v = [b"x"]
            else:
                bits = int("".join(c for c in ftype if c.isdigit()) or 8)
                v = [rng.choice((0, rng.randrange(0, 2 ** (bits - 1)))) for _ in range(max(alen, 1))]
            args.append(v if alen else v[0])
        out.append(cls(*args))
    return out


@pytest.mark.parametrize("seed", range(5))
def test_the_inline_clean_datagram_path_decodes_exactly_like_pymavlink(seed):
    """The clean-datagram fast path builds the message objects itself (no constructor): every
    attribute pymavlink's decoder sets must come out the same, for every type the monitor reads."""
    rng = random.Random(seed)
    msgs = _monitor_stream_messages(rng)
    frames = [pack(m, seq=k, sysid=rng.randrange(1, 255)) for k, m in enumerate(msgs)]
    frames.append(heartbeat(seq=99, v1=True))
    got = FastParser().parse(b"".join(frames), final=True)
    assert len(got) == len(frames)
    # both kinds of frame: full-length payloads and truncated ones (trailing zeros dropped)
    full = [f[1] == type(m).unpacker.size for m, f in zip(msgs, frames)]
    assert any(full) and not all(full)
    for m, f in zip(got, frames):
        ref = mavlink2.MAVLink(None).parse_buffer(f)[0]
        # pymavlink's class (or the parser's subclass of it) and everything pymavlink's methods read
        assert isinstance(m, type(ref)) and m.to_dict() == ref.to_dict() and m == ref
        assert m._header.__dict__ == ref._header.__dict__
        assert bytes(m.get_msgbuf()) == f == bytes(ref.get_msgbuf()) and type(m.get_msgbuf()) is bytearray
        assert (m.get_fieldnames(), m.get_signed(), m.get_link_id()) == (ref.get_fieldnames(), False, None)
        assert pickle.loads(pickle.dumps(m)) == m
        assert bytes(m.get_payload()) == bytes(ref.get_payload()) and m.get_crc() == ref.get_crc()
        assert (m._signed, m._link_id, m._type, m._fieldnames) == (ref._signed, ref._link_id, ref._type, ref._fieldnames)
        # every attribute pymavlink's message holds, with its value (constants may live on the class)
        assert all(getattr(m, k) == v for k, v in ref.__dict__.items() if k != "_header")


def test_decoded_messages_unpickle_in_a_process_that_never_decoded_their_type():
    """A worker process gets messages by pickle before its own parser has seen the type: the
    parser's subclass must come back by name, equal to what was sent."""
    m = FastParser().parse(attitude(7, seq=3), final=True)[0]
    assert type(m).__name__.startswith("Decoded_")
    code = ("import pickle, sys\n"
            "m = pickle.loads(sys.stdin.buffer.read())\n"
            "print(type(m).__name__, m.get_type(), m.roll, m.get_seq(), bytes(m.get_msgbuf()).hex())")
    res = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(m), capture_output=True, timeout=120)
    assert res.returncode == 0, res.stderr.decode()
    assert res.stdout.decode().split() == [type(m).__name__, "ATTITUDE", repr(m.roll), "3", bytes(m.get_msgbuf()).hex()]


def test_an_unknown_decoded_name_is_an_attribute_error():
    with pytest.raises(AttributeError):
        mavlink_frames.Decoded_MAVLink_no_such_message  # noqa: B018
    with pytest.raises(AttributeError):
        mavlink_frames.Decoded_x25crc  # a pymavlink name that is no message class  # noqa: B018
