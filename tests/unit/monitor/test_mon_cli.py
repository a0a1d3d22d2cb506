"""`skydrift monitor` end to end on loopback: warnings, recording on the same clock, read-only, exit codes."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest
from monitor_streams import encode_flight
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from typer.testing import CliRunner

from skydrift.cli import app
from skydrift.detector import StabilityDriftDetector
from skydrift.alignment import MavlinkAligner, rows_to_arrays
from skydrift.samples import SampleArrays
from skydrift.telemetry.tlog import iter_tlog_messages

SPEED = 8.0


class Vehicle(threading.Thread):
    """Streams encoded cycles to the monitor (SPEED x real time) and collects what the monitor sends back.

    ``pause=(t0, t1)``: nothing is sent for packets stamped in [t0, t1) s of the flight (a link outage),
    and the link is silent for at least (t1 - t0) / SPEED wall seconds even when the sender had fallen
    behind its schedule (a loaded machine): it does not catch up across the outage.
    """

    def __init__(self, packets, port, start_delay_s=0.5, pause=None):
        super().__init__(daemon=True)
        self.packets, self.port, self.start_delay_s, self.pause = packets, port, start_delay_s, pause
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.received = []

    def run(self):
        time.sleep(self.start_delay_s)
        parser = mavlink2.MAVLink(None)
        t0_wall, t0_pk = time.monotonic(), self.packets[0][0]
        t_first = t0_pk  # the flight's origin (the schedule's origin moves after an outage)
        i = 0
        last_sent_wall = None
        paused = False
        while i < len(self.packets):
            t = self.packets[i][0]
            j = i
            while j < len(self.packets) and self.packets[j][0] == t:
                j += 1
            in_pause = self.pause is not None and self.pause[0] <= t - t_first < self.pause[1]
            if paused and not in_pause and last_sent_wall is not None:
                # the first packet after the outage: keep the silence whole, then follow the schedule from here
                silence = (self.pause[1] - self.pause[0]) / SPEED
                rest = last_sent_wall + silence - time.monotonic()
                if rest > 0:
                    time.sleep(rest)
                t0_wall, t0_pk = time.monotonic(), t
            paused = in_pause
            delay = t0_wall + (t - t0_pk) / SPEED - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if not in_pause:
                self.sock.sendto(b"".join(p for _, p in self.packets[i:j]), ("127.0.0.1", self.port))
                last_sent_wall = time.monotonic()
            i = j
            try:
                while True:
                    self.received += parser.parse_buffer(self.sock.recv(4096)) or []
            except BlockingIOError:
                pass


def reference_warnings(tlog, profile):
    """The recorded tlog read back as the log reader does, every aligned sample, batch detector.

    (The stream is sped up, so the airborne rule's 3 s lift-off settling on the arrival clock would
    cover most of it: this test scores all samples, live and offline alike; the airborne rule is
    tested in test_mon_monitor.py.)
    """
    t0 = None
    al = None
    for m in iter_tlog_messages(tlog):  # the log reader's own message iteration
        if al is None:
            t0 = m._timestamp
            al = MavlinkAligner(t0_s=t0)
        al.update(m, m._timestamp)
    cols = rows_to_arrays(al.rows)
    cols.pop("landed_state"), cols.pop("armed")
    return StabilityDriftDetector(profile).run(SampleArrays(**cols)).warnings


@pytest.mark.parametrize("read_only", [False, True])
def test_monitor_cli_warns_and_recording_gives_the_same_warnings(tmp_path, free_udp_port, profile, short_drift_flight, read_only):
    prof_path = profile.save(tmp_path / "profile.json")
    port = free_udp_port()
    vehicle = Vehicle(encode_flight(short_drift_flight), port)
    vehicle.start()
    args = ["monitor", f"udpin:127.0.0.1:{port}", "--profile", str(prof_path), "--jsonl", str(tmp_path / "w.jsonl"),
            "--record", str(tmp_path / "rec.tlog"), "--exit-on-idle", "1.0", "--heartbeat-timeout", "10",
            "--no-live", "--stats-json", str(tmp_path / "stats.json"), "--statustext-interval", "0", "--all-samples"]
    hook_out = tmp_path / "hook.jsonl"
    if read_only:
        args.append("--read-only")
    else:
        args += ["--on-warning", f"cat >> {hook_out}", "--alert-jsonl", str(tmp_path / "alerts.jsonl")]
    result = CliRunner().invoke(app, args)
    vehicle.join(timeout=10)
    assert result.exit_code == 0, result.output
    warnings = [json.loads(line) for line in (tmp_path / "w.jsonl").read_text().splitlines()]
    assert warnings, result.output
    ref = reference_warnings(tmp_path / "rec.tlog", profile)
    assert [w["t_s"] for w in warnings] == pytest.approx([w.t_s for w in ref], abs=1e-9)
    assert [w["sd"] for w in warnings] == pytest.approx([w.sd for w in ref], rel=1e-9)
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["monitor"]["samples"] == len(short_drift_flight)
    assert stats["link"]["recorded"] == stats["link"]["messages"]
    sent = {m.get_type() for m in vehicle.received}
    if read_only:
        assert vehicle.received == []
    else:
        assert sent == {"COMMAND_LONG", "STATUSTEXT"}
        assert all(m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL for m in vehicle.received if m.get_type() == "COMMAND_LONG")
        texts = [m for m in vehicle.received if m.get_type() == "STATUSTEXT"]
        alerts = [json.loads(line) for line in (tmp_path / "alerts.jsonl").read_text().splitlines()]
        assert [(m.severity, m.text) for m in texts] == [(a["severity"], a["text"]) for a in alerts]
        assert "WARNING" in [a["severity_name"] for a in alerts]  # at least the warning itself
        assert all(m.get_srcSystem() == 255 and m.get_srcComponent() == 191 for m in texts)  # the monitor's own id
        hooked = [json.loads(line) for line in hook_out.read_text().splitlines()]
        assert [h["t_s"] for h in hooked] == [w["t_s"] for w in warnings]


def _text(result) -> str:
    return " ".join(result.output.split())  # rich wraps long lines


def test_monitor_cli_unusable_input_exits_2(tmp_path, profile):
    runner = CliRunner()
    r = runner.invoke(app, ["monitor", "udpin:127.0.0.1:0", "--profile", str(tmp_path / "none.json")])
    assert r.exit_code == 2 and "does not exist" in _text(r)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    r = runner.invoke(app, ["monitor", "udpin:127.0.0.1:0", "--profile", str(bad)])
    assert r.exit_code == 2 and "cannot use profile" in _text(r)
    prof_path = profile.save(tmp_path / "profile.json")
    r = runner.invoke(app, ["monitor", "udpin:127.0.0.1:0", "--profile", str(prof_path), "--heartbeat-timeout", "0.3"])
    assert r.exit_code == 2 and "no HEARTBEAT" in _text(r)
    r = runner.invoke(app, ["monitor", "nonsense://x", "--profile", str(prof_path)])
    assert r.exit_code == 2 and "unsupported connection string" in _text(r)


def test_monitor_cli_several_vehicles_and_a_link_outage(tmp_path, free_udp_port, profile, short_drift_flight, nominal_flight):
    from monitor_streams import T0_UNIX_S

    prof_path = profile.save(tmp_path / "profile.json")
    port = free_udp_port()
    # two vehicles interleaved in one stream; 5 s of flight (0.625 s at 8x) missing: a link outage
    # well beyond the 0.25 s link timeout, so a loaded machine's scheduling cannot hide it
    a = encode_flight(short_drift_flight, sysid=4)
    b = encode_flight(nominal_flight.slice(0, len(short_drift_flight)), sysid=9, t0_unix_s=T0_UNIX_S + 0.004)
    stream = sorted(a + b, key=lambda p: p[0])
    outage_s = 5.0
    vehicle = Vehicle(stream, port, pause=(1.0, 1.0 + outage_s))
    vehicle.start()
    args = ["monitor", f"udpin:127.0.0.1:{port}", "--profile", str(prof_path), "--all-vehicles", "--read-only",
            # the idle exit is far longer than the outage: a sender stalled by a loaded machine is not the end
            "--exit-on-idle", "3.0", "--heartbeat-timeout", "10", "--no-live", "--all-samples", "--link-timeout", "0.25",
            "--stats-json", str(tmp_path / "stats.json"), "--jsonl", str(tmp_path / "w.jsonl")]
    result = CliRunner().invoke(app, args)
    vehicle.join(timeout=10)
    assert result.exit_code == 0, result.output
    out = _text(result)
    assert "link_lost sysid 4" in out and "link_resumed sysid 4" in out and "link_lost sysid 9" in out, out
    st = json.loads((tmp_path / "stats.json").read_text())["monitor"]
    assert sorted(st["vehicles"]) == ["4", "9"]
    for sid in ("4", "9"):
        v = st["vehicles"][sid]
        # the outage, and the end of the stream before the monitor stops (not resumed); a sender
        # stalled by a loaded machine for more than the link timeout is a real (reported) loss too
        assert v["link_losses"] == len(v["gaps_s"]) + 1 >= 2
        # the outage's gap on the arrival clock (the sender keeps it at least outage / SPEED of wall time; a
        # loaded machine can only stretch it), not on the vehicle clock (which would give the 5 s of flight)
        assert [g for g in v["gaps_s"] if 0.25 < g < outage_s / SPEED + 1.5], v["gaps_s"]
        assert v["samples"] == len(short_drift_flight) - int(outage_s / 0.02)
    warned = {json.loads(line)["sysid"] for line in (tmp_path / "w.jsonl").read_text().splitlines()}
    assert 4 in warned


def test_monitor_cli_refuses_a_vehicle_the_profile_is_not_for(tmp_path, free_udp_port, profile):
    prof_path = profile.save(tmp_path / "profile.json")
    port = free_udp_port()
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_FIXED_WING, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4, 3).pack(enc)
    vehicle = Vehicle([(float(i), hb) for i in range(3)], port, start_delay_s=0.3)
    vehicle.start()
    # the vehicle is named (--sysid): a profile for another vehicle type is unusable input, exit 2
    r = CliRunner().invoke(app, ["monitor", f"udpin:127.0.0.1:{port}", "--profile", str(prof_path), "--sysid", "1",
                                 "--heartbeat-timeout", "10", "--no-live", "--duration", "20"])
    vehicle.join(timeout=10)
    assert r.exit_code == 2 and "fixed_wing" in _text(r)


def test_monitor_cli_refuses_to_overwrite_a_recording_and_bad_alert_options(tmp_path, free_udp_port, profile):
    prof_path = profile.save(tmp_path / "profile.json")
    rec = tmp_path / "rec.tlog"
    rec.write_bytes(b"earlier flight")
    base = ["monitor", f"udpin:127.0.0.1:{free_udp_port()}", "--profile", str(prof_path), "--no-live", "--heartbeat-timeout", "0.2"]
    r = CliRunner().invoke(app, base + ["--record", str(rec)])
    assert r.exit_code == 2 and "--force" in _text(r)
    assert rec.read_bytes() == b"earlier flight"
    r = CliRunner().invoke(app, base + ["--record", str(rec), "--force"])
    assert r.exit_code == 2 and "no HEARTBEAT" in _text(r)  # got past the check: the file was opened for writing
    assert rec.read_bytes() == b""
    warnings_file = tmp_path / "warnings.jsonl"
    warnings_file.write_text('{"t_s": 1.0}\n')
    r = CliRunner().invoke(app, base + ["--jsonl", str(warnings_file)])
    assert r.exit_code == 2 and "--jsonl" in _text(r) and "--force" in _text(r)
    assert warnings_file.read_text() == '{"t_s": 1.0}\n'  # an earlier session's warnings are kept
    for bad in (["--alert-severity", "warning=shout"], ["--alert-severity", "notice=emergency"],
                ["--alert-to", "udpout:127.0.0.1"], ["--link-budget", "0"]):
        r = CliRunner().invoke(app, base + bad)
        assert r.exit_code == 2, (bad, r.output)


def test_monitor_cli_without_sysid_refuses_a_vehicle_of_another_autopilot_and_leaves_its_rates(tmp_path, free_udp_port, profile,
                                                                                               short_drift_flight):
    """Without --sysid the followed vehicle is known only from its state stream: a profile of another
    autopilot is reported, no stream rate of that vehicle is changed, and nothing scored is exit 2."""
    from dataclasses import replace

    prof_path = replace(profile, autopilot="ardupilot").save(tmp_path / "ardupilot.json")
    port = free_udp_port()
    vehicle = Vehicle(encode_flight(short_drift_flight), port)
    vehicle.start()
    r = CliRunner().invoke(app, ["monitor", f"udpin:127.0.0.1:{port}", "--profile", str(prof_path), "--no-live",
                                 "--heartbeat-timeout", "10", "--exit-on-idle", "1.0", "--stats-json", str(tmp_path / "s.json")])
    vehicle.join(timeout=10)
    out = _text(r)
    assert r.exit_code == 2, r.output
    assert "ardupilot" in out and "px4" in out and "no vehicle was scored" in out
    assert "requested" not in out
    assert not [m for m in vehicle.received if m.get_type() == "COMMAND_LONG"]  # no MAV_CMD_SET_MESSAGE_INTERVAL
    st = json.loads((tmp_path / "s.json").read_text())["monitor"]
    assert st["samples"] == 0 and st["vehicles"]["1"]["not_scored_reason"]


def test_monitor_cli_waits_for_any_of_the_vehicles_asked_for_and_names_them_in_alerts(tmp_path, free_udp_port, profile,
                                                                                      short_drift_flight):
    prof_path = profile.save(tmp_path / "profile.json")
    port = free_udp_port()
    vehicle = Vehicle(encode_flight(short_drift_flight, sysid=4), port)
    vehicle.start()
    # sysid 7 never comes; 4 does: the monitor starts on 4 (it refused to before, waiting for the first id only)
    r = CliRunner().invoke(app, ["monitor", f"udpin:127.0.0.1:{port}", "--profile", str(prof_path), "--no-live",
                                 "--sysid", "7", "--sysid", "4", "--heartbeat-timeout", "10", "--exit-on-idle", "1.0",
                                 "--all-samples", "--alert-jsonl", str(tmp_path / "alerts.jsonl")])
    vehicle.join(timeout=10)
    assert r.exit_code == 0, r.output
    texts = [m.text for m in vehicle.received if m.get_type() == "STATUSTEXT" and m.text.startswith(("#", "skydrift #"))]
    alerts = [json.loads(line) for line in (tmp_path / "alerts.jsonl").read_text().splitlines()]
    assert alerts and all(a["sysid"] == 4 for a in alerts)
    # two vehicles asked for, one ground station: each text says which vehicle it is about
    assert texts and all(t.startswith(("skydrift #4: ", "#4 ")) for t in texts), texts
    assert [a["text"] for a in alerts] == texts


def test_monitor_cli_stops_cleanly_on_a_signal_before_any_heartbeat(tmp_path, free_udp_port, profile):
    import os
    import signal as signal_

    prof_path = profile.save(tmp_path / "profile.json")
    timer = threading.Timer(1.0, lambda: os.kill(os.getpid(), signal_.SIGINT))
    timer.start()
    try:
        r = CliRunner().invoke(app, ["monitor", f"udpin:127.0.0.1:{free_udp_port()}", "--profile", str(prof_path), "--no-live",
                                     "--heartbeat-timeout", "30", "--stats-json", str(tmp_path / "s.json")])
    finally:
        timer.cancel()
    assert r.exit_code == 0 and "stopping before any vehicle was heard" in _text(r), r.output
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["monitor"] is None and st["link"]["messages"] == 0


def test_monitor_cli_a_taken_web_port_is_refused_before_waiting_for_a_vehicle(tmp_path, free_udp_port, profile):
    prof_path = profile.save(tmp_path / "profile.json")
    held = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    held.bind(("127.0.0.1", 0))
    held.listen(1)
    try:
        t0 = time.monotonic()
        r = CliRunner().invoke(app, ["monitor", f"udpin:127.0.0.1:{free_udp_port()}", "--profile", str(prof_path), "--no-live",
                                     "--heartbeat-timeout", "30", "--web", f"127.0.0.1:{held.getsockname()[1]}"])
        waited = time.monotonic() - t0
    finally:
        held.close()
    assert r.exit_code == 2 and "--web" in _text(r) and "no HEARTBEAT" not in _text(r), r.output
    assert waited < 25  # refused at once, not after the 30 s heartbeat wait


def test_monitor_cli_requests_the_imu_stream_when_the_profile_scores_it(tmp_path, free_udp_port):
    """A profile with the accelerometer and gyroscope groups needs SCALED_IMU: it is requested with the
    other streams (a PX4 GCS link does not stream it by default)."""
    import lzma
    from pathlib import Path

    from pymavlink import mavutil

    from skydrift.alignment.logs import read_log
    from skydrift.calibration import calibrate

    src = Path(__file__).resolve().parents[2] / "data" / "hover_nominal_01_first26s.tlog.xz"
    prof = calibrate([read_log(src).samples])
    assert {"specific_force", "angular_rate"} <= set(prof.evidence.group_names)
    prof_path = prof.save(tmp_path / "px4.json")
    raw = tmp_path / "hover.tlog"
    raw.write_bytes(lzma.decompress(src.read_bytes()))
    mf = mavutil.mavlink_connection(str(raw), dialect="ardupilotmega")
    packets = []
    while (m := mf.recv_msg()) is not None and len(packets) < 3000:  # the first seconds are enough
        packets.append((m._timestamp, m.get_msgbuf()))
    mf.close()
    port = free_udp_port()
    vehicle = Vehicle(packets, port)
    vehicle.start()
    r = CliRunner().invoke(app, ["monitor", f"udpin:127.0.0.1:{port}", "--profile", str(prof_path), "--no-live",
                                 "--heartbeat-timeout", "10", "--exit-on-idle", "1.0"])
    vehicle.join(timeout=20)
    assert r.exit_code == 0, r.output
    asked = {int(m.param1) for m in vehicle.received if m.get_type() == "COMMAND_LONG"}
    assert mavlink2.MAVLINK_MSG_ID_SCALED_IMU in asked and mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED in asked


def test_monitor_and_fleet_output_files_that_cannot_be_written_are_refused_before_the_session(tmp_path, free_udp_port, profile):
    """Was exit 3 (an internal error) once a vehicle was heard, or at the session's end for
    --stats-json (the statistics lost); now exit 2 at once, naming the option."""
    prof_path = profile.save(tmp_path / "profile.json")
    a_file = tmp_path / "hover.json"
    a_file.write_text("{}")
    base = ["monitor", f"udpin:127.0.0.1:{free_udp_port()}", "--profile", str(prof_path), "--no-live", "--heartbeat-timeout", "5"]
    for opt in ("--jsonl", "--alert-jsonl", "--stats-json", "--record"):
        r = CliRunner().invoke(app, base + [opt, str(a_file / "out.jsonl")])
        assert r.exit_code == 2 and opt in _text(r) and "is a file, not a folder" in _text(r), (opt, r.output)
        assert "waiting for a vehicle" not in _text(r)
    r = CliRunner().invoke(app, base + ["--stats-json", str(tmp_path)])
    assert r.exit_code == 2 and "is a directory" in _text(r)
    # a folder the checks pass but the system refuses (as root only /proc does): still exit 2, at once
    for opt in ("--jsonl", "--alert-jsonl", "--record"):
        r = CliRunner().invoke(app, base + [opt, "/proc/skydrift-cannot-write-here"])
        assert r.exit_code == 2 and "cannot write" in _text(r) and "waiting for a vehicle" not in _text(r), (opt, r.output)
    pytest.importorskip("nats")
    for cmd in (["warnings", "--nats", "nats://127.0.0.1:1", "--jsonl", str(a_file / "w.jsonl")],
                ["worker", "--nats", "nats://127.0.0.1:1", "--profiles", str(tmp_path), "--journal", str(a_file / "j.jsonl")],
                ["ingest", "udpin:127.0.0.1:0", "--nats", "nats://127.0.0.1:1", "--stats-json", str(a_file / "s.json")]):
        r = CliRunner().invoke(app, cmd)
        assert r.exit_code == 2 and "is a file, not a folder" in _text(r), (cmd, r.output)
