"""MavlinkLink on loopback UDP: sources, loss accounting, binding, whom it replies to, signing, silence."""

from __future__ import annotations

import hashlib
import json
import socket
import time

import pytest
from linkframes import attitude, heartbeat, recv_all
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from skydrift.errors import TelemetryError
from skydrift.telemetry.link import MavlinkLink, Received, parse_endpoint
from skydrift.telemetry.signing import load_signing_key, passphrase_to_key, signing_timestamp_now

KEY = bytes(range(32))


def _drain(link, want, timeout_s=3.0):
    got = []
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        got += link.recv(timeout_s=0.05)
    return got


def test_each_datagram_keeps_its_sender_and_a_cut_frame_never_joins_another_sender(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0")
    a, b = udp_socket(), udp_socket()
    frame = attitude(1, sysid=1, seq=0)
    a.sendto(frame[:12], link.local_address)  # first half from a ...
    b.sendto(frame[12:] + attitude(2, sysid=2, seq=0), link.local_address)  # ... the rest from b
    a.sendto(attitude(3, sysid=1, seq=1), link.local_address)
    got = _drain(link, 2)
    link.close()
    assert all(isinstance(r, Received) for r in got)
    assert [(m.time_boot_ms, src) for m, _, src in got] == [(2, b.getsockname()), (3, a.getsockname())]
    assert link.stats.drops["truncated"] == 1


def test_sequence_gaps_duplicates_and_reorders_are_counted_per_source(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0")
    s = udp_socket()
    for seq in (0, 1, 2, 6, 6, 5, 7, 8):  # 3 lost (3, 4, 5 -> 5 comes late), 1 duplicate, 1 reordered
        s.sendto(attitude(seq, seq=seq), link.local_address)
    got = _drain(link, 8)
    link.close()
    assert len(got) == 8
    d = link.stats.to_dict()
    src = d["sources"][f"127.0.0.1:{s.getsockname()[1]}"]
    assert (src["seq_lost"], src["seq_duplicates"], src["seq_reordered"]) == (3, 1, 1)
    assert src["systems"]["1/1"]["frames"] == 8
    assert d["seq_lost"] == 3
    json.dumps(d)  # the stats file is JSON


def test_replies_go_to_the_vehicle_only_with_the_monitor_identity(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0")
    stranger, vehicle = udp_socket(), udp_socket()
    stranger.sendto(b"\x00\x01 junk from a stranger", link.local_address)
    stranger.sendto(heartbeat(sysid=255, compid=190, mav_type=mavlink2.MAV_TYPE_GCS,
                              autopilot=mavlink2.MAV_AUTOPILOT_INVALID), link.local_address)
    assert not link.send_statustext("before any vehicle")  # no peer yet: nothing goes out
    vehicle.sendto(heartbeat(sysid=1), link.local_address)
    info = link.wait_heartbeat(timeout_s=3.0)
    assert info.source == vehicle.getsockname() and link.peer == vehicle.getsockname()
    assert link.send_statustext("skydrift: drift", sysid=1)  # the sysid argument is not used as identity
    assert link.request_streams(1, 1, ["ATTITUDE", "LOCAL_POSITION_NED"], 50.0) == ["ATTITUDE", "LOCAL_POSITION_NED"]
    assert link.request_streams(77, 1, ["ATTITUDE"], 50.0) == []  # never heard from sysid 77
    assert link.request_streams(255, 190, ["ATTITUDE"], 50.0) == []  # a GCS heartbeat is not a vehicle's
    assert not link.request_message_interval(1, 1, 30, 0.0)  # interval -1 would disable the stream
    sent = recv_all(vehicle)
    link.close()
    assert recv_all(stranger) == []
    assert [m.get_type() for m in sent] == ["STATUSTEXT", "COMMAND_LONG", "COMMAND_LONG"]
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in sent} == {(255, 191)}
    assert [m.get_seq() for m in sent] == [0, 1, 2]
    assert link.stats.sends_refused == 4


def test_a_second_source_claiming_the_vehicle_does_not_take_the_replies(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0")
    vehicle, rogue = udp_socket(), udp_socket()
    vehicle.sendto(heartbeat(sysid=1), link.local_address)
    link.wait_heartbeat(timeout_s=3.0)
    rogue.sendto(heartbeat(sysid=1, seq=9), link.local_address)
    _drain(link, 2)
    assert link.stats.heartbeat_conflicts == 1 and link.vehicle_source(1) == vehicle.getsockname()
    link.request_streams(1, 1, ["ATTITUDE"], 10.0)
    link.close()
    assert recv_all(rogue) == [] and len(recv_all(vehicle)) == 1


def test_binding_a_taken_port_fails_clearly_unless_sharing_is_asked(free_udp_port):
    port = free_udp_port()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as pymavlink's udpin does
    holder.bind(("127.0.0.1", port))
    try:
        with pytest.raises(TelemetryError, match=f"UDP port {port} is already in use"):
            MavlinkLink(f"udpin:127.0.0.1:{port}")
        first = MavlinkLink(f"udpin:127.0.0.1:{free_udp_port()}")
        with pytest.raises(TelemetryError, match="already in use"):  # nor can anyone take ours (we do not share)
            MavlinkLink(f"udpin:{first.local_address[0]}:{first.local_address[1]}")
        first.close()
    finally:
        holder.close()
    sharer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sharer.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sharer.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sharer.bind(("127.0.0.1", port))
    try:
        MavlinkLink(f"udpin:127.0.0.1:{port}", reuse_port=True).close()
    finally:
        sharer.close()


@pytest.mark.parametrize(
    "endpoint, match",
    [
        ("udpin:127.0.0.1:70000", "out of range 0..65535"),
        ("udpout:127.0.0.1:0", "out of range 1..65535"),
        ("udpout:127.0.0.1:-5", "out of range"),
        ("tcp:127.0.0.1:99999", "out of range 1..65535"),
        ("udpin:127.0.0.1:port", "bad port"),
        ("udpout:127.0.0.1", "needs a port"),
        ("udpout::14550", "needs a host"),
        ("udpout:no.such.host.invalid:14550", "cannot resolve"),
    ],
)
def test_malformed_endpoints_raise_telemetry_errors(endpoint, match):
    with pytest.raises(TelemetryError, match=match):
        MavlinkLink(endpoint)


def test_parse_endpoint():
    assert parse_endpoint("udp:0.0.0.0:14550") == parse_endpoint("udpin:0.0.0.0:14550")
    assert parse_endpoint("udpin::14550").host == "0.0.0.0"
    ep = parse_endpoint("/dev/ttyUSB0,921600")
    assert (ep.kind, ep.device, ep.baud) == ("serial", "/dev/ttyUSB0", 921600)


def test_read_only_udpin_sends_nothing_even_to_the_vehicle(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0", read_only=True)
    vehicle = udp_socket()
    vehicle.sendto(heartbeat(sysid=1), link.local_address)
    link.wait_heartbeat(timeout_s=3.0)
    assert link.request_streams(1, 1, ["ATTITUDE"], 50.0) == [] and not link.send_statustext("x")
    link.close()
    assert recv_all(vehicle) == [] and link.stats.messages_sent == 0


def test_kernel_drops_are_read_from_the_socket(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0", rcvbuf_bytes=4096)
    if link.stats.kernel_drops is None:
        link.close()
        pytest.skip("SO_RXQ_OVFL is not supported here")
    s = udp_socket()
    for k in range(400):  # far more than a 4 KiB buffer holds while nobody reads
        s.sendto(attitude(k, seq=k % 256), link.local_address)
    time.sleep(0.1)
    got = _drain(link, 10**6, timeout_s=0.3)
    s.sendto(attitude(400, seq=144), link.local_address)  # the kernel reports the count with the next datagram
    got += _drain(link, 1)
    link.close()
    assert link.stats.kernel_drops > 0
    assert len(got) + link.stats.kernel_drops == 401
    assert link.stats.to_dict()["kernel_drops"] == link.stats.kernel_drops


def test_signing_key_refuses_unsigned_and_signs_what_is_sent(udp_socket):
    link = MavlinkLink("udpin:127.0.0.1:0", signing_key=KEY, signing_link_id=3)
    vehicle = udp_socket()
    vehicle.sendto(heartbeat(sysid=1), link.local_address)  # unsigned: refused
    with pytest.raises(TelemetryError, match="1 unsigned"):
        link.wait_heartbeat(timeout_s=0.5)
    vehicle.sendto(heartbeat(sysid=1, key=KEY, timestamp=signing_timestamp_now()), link.local_address)
    info = link.wait_heartbeat(timeout_s=3.0)
    assert info.sysid == 1
    assert link.send_statustext("signed warning")
    data = vehicle.recv(4096)
    link.close()
    checker = mavlink2.MAVLink(None)
    checker.signing.secret_key = KEY
    (msg,) = checker.parse_buffer(data)
    assert msg.get_type() == "STATUSTEXT" and msg._signed and msg._link_id == 3
    tampered = bytearray(data)
    tampered[-1] ^= 1
    strict = mavlink2.MAVLink(None)
    strict.signing.secret_key = KEY
    strict.robust_parsing = True
    assert [m.get_type() for m in strict.parse_buffer(bytes(tampered)) or []] in ([], ["BAD_DATA"])


def test_signing_key_files(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexed = tmp_path / "hex.key"
    hexed.write_text(KEY.hex().upper() + "\n")
    phrase = tmp_path / "phrase.key"
    phrase.write_text("correct horse battery staple\n")
    assert load_signing_key(raw) == KEY and load_signing_key(hexed) == KEY
    assert load_signing_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    assert passphrase_to_key("abc") == hashlib.sha256(b"abc").digest()
    (tmp_path / "empty.key").write_text("\n")
    with pytest.raises(TelemetryError, match="empty"):
        load_signing_key(tmp_path / "empty.key")
    with pytest.raises(TelemetryError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")
    with pytest.raises(TelemetryError, match="32 bytes"):
        MavlinkLink("udpin:127.0.0.1:0", signing_key=b"short")


def test_tcp_stream_keeps_frames_cut_by_reads_and_names_the_endpoint_as_source():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    endpoint = f"tcp:127.0.0.1:{server.getsockname()[1]}"
    link = MavlinkLink(endpoint)
    conn, _ = server.accept()
    frames = [heartbeat(seq=0)] + [attitude(k, seq=k + 1) for k in range(30)]
    stream = b"".join(frames)
    try:
        for k in range(0, len(stream), 5):  # 5-byte writes: almost every frame is cut by a read boundary
            conn.sendall(stream[k : k + 5])
            time.sleep(0.0005)
        got = _drain(link, len(frames))
    finally:
        link.close()
        conn.close()
        server.close()
    assert [bytes(m.get_msgbuf()) for m, _, _ in got] == frames
    assert {src for _, _, src in got} == {endpoint}
    assert link.stats.to_dict()["sources"][endpoint]["seq_lost"] == 0


def test_an_implausible_heartbeat_does_not_make_a_vehicle(udp_socket):
    from linkframes import pack

    from skydrift.telemetry.link import is_vehicle_heartbeat

    junk_like = [  # CRC-valid HEARTBEATs with fields no autopilot sends (what junk floods produce)
        mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 0xFD),  # mavlink_version is always 3
        mavlink2.MAVLink_heartbeat_message(200, 12, 0, 0, 4, 3),  # no such MAV_TYPE
        mavlink2.MAVLink_heartbeat_message(2, 99, 0, 0, 4, 3),  # no such MAV_AUTOPILOT
        mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 77, 3),  # no such MAV_STATE
    ]
    parser = mavlink2.MAVLink(None)
    assert is_vehicle_heartbeat(parser.parse_buffer(heartbeat(sysid=5))[0])
    link = MavlinkLink("udpin:127.0.0.1:0")
    flood = udp_socket()
    for k, m in enumerate(junk_like):
        frame = pack(m, sysid=100 + k)
        assert not is_vehicle_heartbeat(parser.parse_buffer(frame)[0])
        flood.sendto(frame, link.local_address)
    assert len(_drain(link, len(junk_like))) == len(junk_like)
    assert all(link.request_streams(100 + k, 1, ["ATTITUDE"], 10.0) == [] for k in range(len(junk_like)))
    link.close()
    assert recv_all(flood) == []


def test_the_taken_port_advice_names_an_option_every_listening_command_has(free_udp_port):
    """The error says '--reuse-port'; `ingest` listens on udpin ports too and had no such option."""
    import re

    import typer

    from skydrift.cli import app

    port = free_udp_port()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", port))
    try:
        with pytest.raises(TelemetryError) as err:
            MavlinkLink(f"udpin:127.0.0.1:{port}")
    finally:
        holder.close()
    named = set(re.findall(r"--[a-z][a-z-]+", str(err.value)))
    assert named == {"--reuse-port"}
    cli = typer.main.get_command(app)
    for name in ("monitor", "ingest"):
        options = {o for p in cli.commands[name].params for o in p.opts}
        assert named <= options, name
