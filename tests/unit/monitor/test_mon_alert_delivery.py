"""Which topology brings the monitor's STATUSTEXT to the operator: loopback with MAVProxy as the router.

    vehicle (a thread) --udp--> mavproxy --master=udpin:P_M --out=udpout:P_SKY --out=udpout:P_GCS
                                               |                               |
                      skydrift monitor udpin:P_SKY                       "GCS" socket on P_GCS
                      (--alert-to udpout:127.0.0.1:P_GCS) ---------------------^

What the monitor sends on its link goes back through MAVProxy to the *vehicle only*: MAVProxy
passes what an --out peer sends to its master and to no other output.  ``--alert-to`` the ground
station's own port is what delivers the alert there: each alert arrives exactly once (the copy
sent on the vehicle link is not forwarded to the GCS).

MAVProxy is a test dependency (the ``test`` extra); under CI=true its absence is an error.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest
from monitor_streams import encode_flight
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from typer.testing import CliRunner

from skydrift.cli import app

pytestmark = pytest.mark.slow

SPEED = 4.0


def _mavproxy_available() -> None:
    if importlib.util.find_spec("MAVProxy") is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI=true but MAVProxy is not installed (it is in the test extra: pip install -e '.[test]')")
        pytest.skip("MAVProxy is not installed (pip install MAVProxy)")


class Collector(threading.Thread):
    """Receives on a bound UDP socket and decodes every datagram (a GCS, or the vehicle's replies)."""

    def __init__(self, sock: socket.socket):
        super().__init__(daemon=True)
        self.sock = sock
        self.sock.settimeout(0.1)
        self.msgs: list = []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            try:
                data = self.sock.recv(65535)
            except (socket.timeout, OSError):
                continue
            parser = mavlink2.MAVLink(None)
            self.msgs += parser.parse_buffer(data) or []


def _bound() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _statustexts(msgs) -> list[tuple[int, int, int, str]]:
    return [(m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]


def test_alert_reaches_the_gcs_behind_mavproxy_only_with_alert_to(tmp_path, free_udp_port, profile, short_drift_flight):
    _mavproxy_available()
    prof_path = profile.save(tmp_path / "profile.json")
    p_master, p_sky = free_udp_port(), free_udp_port()
    gcs_sock, veh_sock = _bound(), _bound()
    p_gcs = gcs_sock.getsockname()[1]
    state = tmp_path / "mavproxy"
    state.mkdir()
    mavproxy = subprocess.Popen(
        [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{p_master}",
         f"--out=udpout:127.0.0.1:{p_sky}", f"--out=udpout:127.0.0.1:{p_gcs}", "--daemon", "--nowait",
         "--default-modules=link", f"--state-basedir={state}"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=state,
    )
    gcs = Collector(gcs_sock)
    gcs.start()
    packets = encode_flight(short_drift_flight)
    hb = packets[0][1]
    try:
        # wait until MAVProxy forwards the vehicle's heartbeat to the GCS (its start-up takes seconds)
        deadline = time.monotonic() + 60
        while not any(m.get_type() == "HEARTBEAT" for m in gcs.msgs):
            assert time.monotonic() < deadline and mavproxy.poll() is None, "MAVProxy did not start forwarding"
            veh_sock.sendto(hb, ("127.0.0.1", p_master))
            time.sleep(0.2)

        def stream():
            time.sleep(1.0)  # the monitor binds P_SKY meanwhile
            t0_wall, t0 = time.monotonic(), packets[0][0]
            i = 0
            while i < len(packets):
                t = packets[i][0]
                j = i
                while j < len(packets) and packets[j][0] == t:
                    j += 1
                delay = t0_wall + (t - t0) / SPEED - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                veh_sock.sendto(b"".join(p for _, p in packets[i:j]), ("127.0.0.1", p_master))
                i = j

        vehicle = Collector(veh_sock)  # what MAVProxy passes on to the vehicle
        vehicle.start()
        sender = threading.Thread(target=stream, daemon=True)
        sender.start()
        alerts_path = tmp_path / "alerts.jsonl"
        result = CliRunner().invoke(app, [
            "monitor", f"udpin:127.0.0.1:{p_sky}", "--profile", str(prof_path), "--alert-to", f"udpout:127.0.0.1:{p_gcs}",
            "--alert-jsonl", str(alerts_path), "--jsonl", str(tmp_path / "w.jsonl"), "--exit-on-idle", "2",
            "--heartbeat-timeout", "30", "--no-live", "--statustext-interval", "0", "--all-samples",
        ])
        sender.join(timeout=30)
        time.sleep(0.5)  # let the last datagrams through MAVProxy
    finally:
        gcs.stop.set()
        mavproxy.terminate()
        try:
            mavproxy.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            mavproxy.kill()
    vehicle.stop.set()
    assert result.exit_code == 0, result.output
    alerts = [json.loads(line) for line in alerts_path.read_text().splitlines()]
    assert "WARNING" in [a["severity_name"] for a in alerts], result.output
    assert all(a["sent_to"] == ["vehicle link", f"udpout:127.0.0.1:{p_gcs}"] for a in alerts)
    expected = [(255, 191, a["severity"], a["text"]) for a in alerts]
    # the GCS gets each alert exactly once: the --alert-to copy; MAVProxy does not forward the link's copy
    assert _statustexts(gcs.msgs) == expected
    # the copy sent on the monitor's link went through MAVProxy to the vehicle
    assert _statustexts(vehicle.msgs) == expected
    # and the GCS did see the vehicle through MAVProxy all along
    assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in gcs.msgs) > len(short_drift_flight) // 2


def test_without_alert_to_the_gcs_behind_mavproxy_sees_no_alert_but_a_second_master_forwards(tmp_path, free_udp_port):
    """The other topologies, without a flight: a STATUSTEXT sent back on MAVProxy's --out reaches the master
    only; one sent to a second MAVProxy master (``--alert-to`` that master's port) is forwarded to every --out."""
    _mavproxy_available()
    from skydrift.telemetry.link import MavlinkLink

    p_master, p_master2, p_sky = free_udp_port(), free_udp_port(), free_udp_port()
    gcs_sock, veh_sock = _bound(), _bound()
    p_gcs = gcs_sock.getsockname()[1]
    state = tmp_path / "mavproxy"
    state.mkdir()
    mavproxy = subprocess.Popen(
        [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{p_master}",
         f"--master=udpin:127.0.0.1:{p_master2}", f"--out=udpout:127.0.0.1:{p_sky}", f"--out=udpout:127.0.0.1:{p_gcs}",
         "--daemon", "--nowait", "--default-modules=link", f"--state-basedir={state}"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=state,
    )
    gcs, vehicle = Collector(gcs_sock), Collector(veh_sock)
    gcs.start()
    vehicle.start()
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0x81, 0,
                                            mavlink2.MAV_STATE_ACTIVE, 3)
    try:
        with MavlinkLink(f"udpin:127.0.0.1:{p_sky}") as link, MavlinkLink(f"udpout:127.0.0.1:{p_master2}") as alert_to:
            deadline = time.monotonic() + 60
            while link.peer is None:
                assert time.monotonic() < deadline and mavproxy.poll() is None, "MAVProxy did not start forwarding"
                veh_sock.sendto(hb.pack(enc), ("127.0.0.1", p_master))
                try:
                    link.wait_heartbeat(0.2)
                except Exception:  # noqa: BLE001 - not up yet
                    pass
            for k in range(3):
                assert link.send_statustext(f"skydrift: on the out {k}", 4)
                assert alert_to.send_statustext(f"skydrift: to master 2 {k}", 2)
                veh_sock.sendto(hb.pack(enc), ("127.0.0.1", p_master))
                time.sleep(0.3)
        time.sleep(0.5)
    finally:
        gcs.stop.set()
        vehicle.stop.set()
        mavproxy.terminate()
        try:
            out = mavproxy.communicate(timeout=15)[0]
        except subprocess.TimeoutExpired:
            mavproxy.kill()
            out = ""
    on_out = [(255, 191, 4, f"skydrift: on the out {k}") for k in range(3)]
    to_master2 = [(255, 191, 2, f"skydrift: to master 2 {k}") for k in range(3)]
    assert _statustexts(vehicle.msgs) == on_out  # the vehicle (first master) gets what came on the --out
    assert _statustexts(gcs.msgs) == to_master2  # the GCS only what came in on the second master
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in gcs.msgs)  # though it hears the vehicle
    assert "skydrift" not in out  # MAVProxy's own console prints neither (only the target autopilot's texts)
