"""`skydrift monitor /dev/pts/N,57600`: a serial link (a pseudo-terminal pair) carrying a simulated stream.

The link budget of a serial endpoint comes from its baud rate: at 57600 baud the aligner's four
streams fit at about 15 Hz, not at the profile's 50 Hz; the monitor requests the rate that fits
and says loudly that the profile cannot score it.  With an explicit ``--link-budget`` large
enough, the profile's rate is requested.
"""

from __future__ import annotations

import json
import os
import select
import threading
import time
import tty

import pytest
from monitor_streams import encode_flight
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from typer.testing import CliRunner

from skydrift.cli import app
from skydrift.telemetry.budget import message_wire_bytes, serial_budget_bytes_s

pytestmark = pytest.mark.slow

SPEED = 8.0
PX4_STREAMS = ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS"]


class SerialVehicle(threading.Thread):
    """Writes the packets into the pty's master side (SPEED x real time) and decodes what comes back."""

    def __init__(self, packets, master_fd, start_delay_s=1.0):
        super().__init__(daemon=True)
        self.packets, self.fd, self.start_delay_s = packets, master_fd, start_delay_s
        self.parser = mavlink2.MAVLink(None)
        self.received: list = []

    def _drain(self):
        while select.select([self.fd], [], [], 0)[0]:
            try:
                data = os.read(self.fd, 4096)
            except OSError:
                return
            if not data:
                return
            self.received += self.parser.parse_buffer(data) or []

    def run(self):
        time.sleep(self.start_delay_s)
        t0_wall, t0 = time.monotonic(), self.packets[0][0]
        for t, pk in self.packets:
            delay = t0_wall + (t - t0) / SPEED - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            os.write(self.fd, pk)
            self._drain()
        for _ in range(20):
            time.sleep(0.05)
            self._drain()


@pytest.mark.parametrize("budget", [None, 20000.0])
def test_monitor_on_a_serial_pty_requests_rates_that_fit_the_link(tmp_path, profile, short_drift_flight, budget):
    master, slave = os.openpty()
    tty.setraw(slave)  # no echo, no line discipline: a serial line carries bytes
    device = os.ttyname(slave)
    prof_path = profile.save(tmp_path / "profile.json")
    vehicle = SerialVehicle(encode_flight(short_drift_flight), master)
    vehicle.start()
    args = ["monitor", f"{device},57600", "--profile", str(prof_path), "--exit-on-idle", "1.5", "--heartbeat-timeout", "20",
            "--no-live", "--stats-json", str(tmp_path / "stats.json"), "--all-samples"]
    if budget is not None:
        args += ["--link-budget", str(budget)]
    try:
        result = CliRunner().invoke(app, args)
        vehicle.join(timeout=30)
    finally:
        os.close(master)
        os.close(slave)
    assert result.exit_code == 0, result.output
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["monitor"]["samples"] == len(short_drift_flight)  # every sample came through the serial line
    requests = [m for m in vehicle.received if m.get_type() == "COMMAND_LONG"]
    assert {int(m.param1) for m in requests} == {getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in PX4_STREAMS}
    per_round = sum(message_wire_bytes(n) for n in PX4_STREAMS)
    output = " ".join(result.output.split())
    if budget is None:
        rate = serial_budget_bytes_s(57600) / per_round  # 4608 B/s over 301 B per round: about 15 Hz
        assert 10 < rate < 20
        assert "NOT be scored" in output  # said loudly: the profile scores 37.5..62.5 Hz
    else:
        rate = profile.sample_rate_hz  # 50 Hz x 301 B = 15 kB/s fits 20 kB/s
        assert "NOT be scored" not in output
    assert {m.param2 for m in requests} == {float(round(1e6 / rate))}  # the interval requested (us)
    assert rate * per_round <= (budget or serial_budget_bytes_s(57600)) + 1e-6
