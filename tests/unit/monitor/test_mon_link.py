"""MAVLink link: arrival timestamps, tlog recording on the same clock, heartbeat wait, read-only, bad data."""

from __future__ import annotations

import socket
import time

import pytest
from monitor_streams import encode_flight
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.errors import TelemetryError
from skydrift.telemetry.link import MavlinkLink, is_vehicle_heartbeat, message_id


def _hb(sysid, mav_type=mavlink2.MAV_TYPE_QUADROTOR, autopilot=mavlink2.MAV_AUTOPILOT_PX4, compid=1):
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return mavlink2.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 4, 3).pack(enc)


def _drain(link, want, timeout_s=3.0):
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        got += link.recv(timeout_s=0.05)
    return got


@pytest.fixture
def sender():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield s
    s.close()


def test_record_replays_with_identical_timestamps(tmp_path, nominal_flight, sender):
    tlog = tmp_path / "rec.tlog"
    link = MavlinkLink("udpin:127.0.0.1:0", record=tlog, rcvbuf_bytes=1 << 20)
    addr = link.local_address
    packets = encode_flight(nominal_flight.slice(0, 40))
    # PX4 packs several messages in one datagram: send them per cycle
    for i in range(0, len(packets), 3):
        sender.sendto(b"".join(p for _, p in packets[i : i + 3]), addr)
    got = _drain(link, len(packets))
    link.close()
    assert len(got) == len(packets)
    assert [m.get_type() for m, _, _ in got] == [mavlink2.MAVLink(None).parse_buffer(p)[0].get_type() for _, p in packets]
    t_now = time.time()
    assert all(abs(t - t_now) < 10 for _, t, _ in got)  # arrival on the UNIX clock
    assert all(float(round(t * 1e6)) * 1e-6 == t for _, t, _ in got)  # whole microseconds
    replay = mavutil.mavlink_connection(str(tlog))
    back = []
    while (m := replay.recv_msg()) is not None:
        back.append((m.get_type(), m.get_msgbuf(), m._timestamp))
    assert [(m.get_type(), bytes(m.get_msgbuf()), t) for m, t, _ in got] == [(a, bytes(b), t) for a, b, t in back]
    assert link.stats.recorded == len(packets) and link.stats.messages == len(packets)


def test_wait_heartbeat_picks_the_autopilot_and_keeps_what_came_before(sender):
    link = MavlinkLink("udpin:127.0.0.1:0")
    addr = link.local_address
    sender.sendto(_hb(255, mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, compid=190), addr)
    enc = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    sender.sendto(mavlink2.MAVLink_attitude_message(10, 0, 0, 0, 0, 0, 0).pack(enc), addr)
    sender.sendto(_hb(7, compid=1), addr)
    info = link.wait_heartbeat(timeout_s=3.0)
    assert (info.sysid, info.compid, info.mav_type) == (7, 1, mavlink2.MAV_TYPE_QUADROTOR)
    assert "PX4" in info.description and "QUADROTOR" in info.description
    first = link.recv(timeout_s=0.0)
    assert [m.get_type() for m, _, _ in first] == ["HEARTBEAT", "ATTITUDE", "HEARTBEAT"]
    link.close()


def test_wait_heartbeat_timeout_says_what_was_heard(sender):
    link = MavlinkLink("udpin:127.0.0.1:0")
    sender.sendto(_hb(255, mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, compid=190), link.local_address)
    with pytest.raises(TelemetryError, match="no HEARTBEAT from an autopilot.*sysid 255"):
        link.wait_heartbeat(timeout_s=0.4)
    with pytest.raises(TelemetryError, match="from sysid 9"):
        link.wait_heartbeat(timeout_s=0.2, sysid=9)
    link.close()


def _listener():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.3)
    return s


def test_rate_requests_and_statustext_are_the_only_things_sent():
    gcs = _listener()
    port = gcs.getsockname()[1]
    link = MavlinkLink(f"udpout:127.0.0.1:{port}")
    assert link.send_statustext("skydrift: drift " + "x" * 80, sysid=3)
    parser = mavlink2.MAVLink(None)
    data, link_addr = gcs.recvfrom(2048)
    (text,) = parser.parse_buffer(data)
    assert text.get_type() == "STATUSTEXT" and text.severity == mavlink2.MAV_SEVERITY_WARNING
    # the monitor's own identity, never the sysid asked for (that would impersonate a vehicle)
    assert (text.get_srcSystem(), text.get_srcComponent()) == (255, 191) and len(text.text) == 50
    # requests only go to a system that sent an autopilot heartbeat on the link
    assert link.request_streams(1, 1, ["LOCAL_POSITION_NED"], 50.0) == []
    gcs.sendto(_hb(1), link_addr)
    assert [m.get_type() for m, _, _ in _drain(link, 1)] == ["HEARTBEAT"]
    assert link.request_streams(1, 1, ["LOCAL_POSITION_NED", "NOT_A_MESSAGE"], 50.0) == ["LOCAL_POSITION_NED"]
    (cmd,) = parser.parse_buffer(gcs.recv(2048))
    assert cmd.get_type() == "COMMAND_LONG" and cmd.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (cmd.target_system, cmd.param1, cmd.param2) == (1, message_id("LOCAL_POSITION_NED"), 20000.0)
    assert cmd.get_srcSystem() == 255
    assert (text.get_seq(), cmd.get_seq()) == (0, 1)  # a running sequence number
    link.close()
    gcs.close()


def test_read_only_sends_nothing_at_all():
    gcs = _listener()
    link = MavlinkLink(f"udpout:127.0.0.1:{gcs.getsockname()[1]}", read_only=True)
    assert link.request_streams(1, 1, ["LOCAL_POSITION_NED"], 50.0) == []
    assert not link.send_statustext("hello")
    with pytest.raises(socket.timeout):
        gcs.recv(2048)
    assert link.stats.messages_sent == 0
    link.close()
    gcs.close()


def test_garbage_is_counted_and_the_next_packet_still_decodes(sender):
    link = MavlinkLink("udpin:127.0.0.1:0")
    addr = link.local_address
    good = _hb(1)
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # bad CRC
    sender.sendto(bytes(corrupt), addr)
    sender.sendto(b"\x00\x01not mavlink at all\xff" * 3, addr)
    sender.sendto(good, addr)
    got = _drain(link, 1)
    assert [m.get_type() for m, _, _ in got] == ["HEARTBEAT"]
    assert link.stats.bad_data >= 1
    link.close()


@pytest.mark.parametrize(
    "endpoint, match",
    [
        ("flight.tlog", "log file"),
        ("http://example.com:80", "unsupported connection string"),
        ("/dev/does-not-exist-skydrift,57600", "does not exist|pyserial"),
        ("/dev/ttyUSB0,fast", "bad baud rate"),
        ("", "empty"),
        ("tcp:127.0.0.1:1", "cannot open"),
    ],
)
def test_bad_endpoints_raise_clear_errors(endpoint, match):
    with pytest.raises(TelemetryError, match=match):
        MavlinkLink(endpoint)


def test_vehicle_heartbeat_classification():
    parser = mavlink2.MAVLink(None)
    assert is_vehicle_heartbeat(parser.parse_buffer(_hb(1))[0])
    assert not is_vehicle_heartbeat(parser.parse_buffer(_hb(255, mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID))[0])
    assert not is_vehicle_heartbeat(parser.parse_buffer(_hb(1, mavlink2.MAV_TYPE_CAMERA, mavlink2.MAV_AUTOPILOT_INVALID, 100))[0])


def _same(a, b) -> bool:
    import math

    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if hasattr(a, "__dict__") and not isinstance(a, type):
        # pymavlink's class or the parser's subclass of it; every attribute pymavlink's object
        # holds, with its value (the parser keeps per-type constants on the class)
        return isinstance(a, type(b)) and all(hasattr(a, k) and _same(getattr(a, k), v) for k, v in b.__dict__.items())
    return a == b


def _varied_packets(seed: int) -> list[bytes]:
    """Many message types (text, arrays, v1 and v2, zero-truncated payloads), random values."""
    import numpy as np

    rng = np.random.default_rng(seed)
    enc = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    out = []
    for i in range(300):
        f = [float(x) for x in rng.normal(0, 10, 8)]
        k = i % 7
        if k == 0:
            m = mavlink2.MAVLink_statustext_message(4, b"drift " + bytes(str(i), "ascii"), i, 0)
        elif k == 1:
            m = mavlink2.MAVLink_actuator_output_status_message(i, 4, [float(x) for x in rng.random(32)])
        elif k == 2:
            m = mavlink2.MAVLink_attitude_target_message(i, 7, f[:4], f[4], f[5], f[6], 0.5)
        elif k == 3:
            m = mavlink2.MAVLink_local_position_ned_message(i, 0.0, 0.0, f[2], 0.0, 0.0, 0.0)  # zeros: truncated payload
        elif k == 4:
            m = mavlink2.MAVLink_servo_output_raw_message(i, 0, 1500, 1500, 1600, 1400, 0, 0, 0, 0)
        elif k == 5:
            m = mavlink2.MAVLink_param_value_message(b"CAL_GYRO0_XOFF", f[0], 9, 100, i)
        else:
            m = mavlink2.MAVLink_heartbeat_message(2, 12, 0x81, 0, 4, 3)
        out.append(m.pack(enc, force_mavlink1=(i % 5 == 0 and k in (3, 6))))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_parser_decodes_exactly_like_pymavlink(seed):
    from skydrift.telemetry.link import FastParser

    pk = _varied_packets(seed)
    corrupt = bytearray(pk[100])
    corrupt[-1] ^= 0xFF  # bad CRC
    # garbage (with a false start marker) and a corrupted packet in between, a frame split over two reads
    stream = b"".join(pk[:100]) + b"\x01\x02junk\xfd\x03" + bytes(corrupt) + b"".join(pk[101:])
    cut = len(stream) // 2 + 3
    fast = FastParser()
    got = fast.parse(stream[:cut]) + fast.parse(stream[cut:])
    # ground truth: every intact packet, decoded on its own by pymavlink
    truth = []
    for i, p in enumerate(pk):
        if i != 100:
            truth.append(mavlink2.MAVLink(None).parse_buffer(p)[0])
    assert len(got) == len(truth)
    for a, b in zip(got, truth):
        assert _same(a, b), (a, b)
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert fast.bad_data >= 1
    # pymavlink's own stream parser recovers no more than that
    ref_parser = mavlink2.MAVLink(None)
    ref_parser.robust_parsing = True
    ref = [m for m in (ref_parser.parse_buffer(stream[:cut]) or []) + (ref_parser.parse_buffer(stream[cut:]) or []) if m.get_type() != "BAD_DATA"]
    assert len(ref) <= len(got)


def test_fast_parser_on_shared_tlogs(shared_data):
    from skydrift.telemetry.link import FastParser

    paths = sorted((shared_data / "px4sitl").glob("hover_nominal_0*.tlog"))[:1] + sorted((shared_data / "real").glob("*/*.tlog"))[:1]
    if not paths:
        pytest.skip("no tlogs in the shared data")
    for path in paths:
        conn = mavutil.mavlink_connection(str(path))
        pk = []
        while (m := conn.recv_msg()) is not None and len(pk) < 20000:
            if m.get_type() != "BAD_DATA":
                pk.append(m)
        fast = FastParser()
        ref_parser = mavlink2.MAVLink(None)  # the same dialect (ardupilotmega) as the log reader
        ref_parser.robust_parsing = True
        got, ref = [], []
        for i in range(0, len(pk), 7):
            chunk = b"".join(bytes(m.get_msgbuf()) for m in pk[i : i + 7])
            got += fast.parse(chunk)
            ref += ref_parser.parse_buffer(chunk) or []
        assert len(got) == len(ref) == len(pk)
        for a, b in zip(got, ref):
            assert a.get_type() == b.get_type() and _same(a.to_dict(), b.to_dict())
            assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
            if not a.get_type().startswith("UNKNOWN"):
                assert _same(a, b)
        for a, b in zip(got, pk):  # headers, also of messages unknown to our dialect (not to pymavlink's)
            assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
            if not b.get_type().startswith("UNKNOWN"):  # pymavlink leaves those headers empty
                assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (b.get_srcSystem(), b.get_srcComponent(), b.get_seq())


def test_decode_only_still_records_everything(tmp_path, sender):
    tlog = tmp_path / "rec.tlog"
    link = MavlinkLink("udpin:127.0.0.1:0", record=tlog, decode_only=["ATTITUDE"])
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mavlink2.MAVLink_attitude_message(10, 0.1, 0, 0, 0, 0, 0).pack(enc)
    imu = mavlink2.MAVLink_highres_imu_message(10, *([0.5] * 13), 0).pack(enc)
    sender.sendto(att + imu + _hb(1), link.local_address)
    got = _drain(link, 2)
    link.close()
    assert [m.get_type() for m, _, _ in got] == ["ATTITUDE", "HEARTBEAT"]  # HEARTBEAT is always decoded
    assert link.stats.not_decoded == 1
    replay = mavutil.mavlink_connection(str(tlog))
    types = []
    while (m := replay.recv_msg()) is not None:
        types.append(m.get_type())
    assert types == ["ATTITUDE", "HIGHRES_IMU", "HEARTBEAT"]
