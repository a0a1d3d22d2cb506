"""Warning sinks: JSON lines, rate-limited STATUSTEXT, a non-blocking command hook, the console table."""

from __future__ import annotations

import io
import json
import sys
import time

import pytest
from monitor_streams import T0_UNIX_S, decode, encode_flight
from rich.console import Console

from skydrift.drift import WarningEvent
from skydrift.live.monitor import Monitor, MonitorWarning
from skydrift.live.sinks import CommandSink, ConsoleSink, JsonlSink, StatustextSink


def make_warning(t_s=12.5, sysid=1, sd=0.8, threshold=0.5):
    ev = WarningEvent(t_s=t_s, t_boot_s=float("nan"), t_cross_s=t_s - 0.5, sd=sd, threshold=threshold,
                      dominant="rate", domain="rotational", contributions={"rate": 0.9, "attitude": 0.1})
    return MonitorWarning(sysid, ev, T0_UNIX_S + t_s, 0.002)


def test_jsonl_one_strict_object_per_warning(tmp_path):
    path = tmp_path / "w" / "warnings.jsonl"
    sink = JsonlSink(path)
    sink.on_warning(make_warning(1.0))
    sink.on_warning(make_warning(7.25, sysid=3))
    sink.close()
    lines = path.read_text().splitlines()
    assert len(lines) == 2
    objs = [json.loads(line, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}")) for line in lines]
    assert [o["t_s"] for o in objs] == [1.0, 7.25]
    assert [o["sysid"] for o in objs] == [1, 3]
    assert objs[0]["sd"] == 0.8 and objs[0]["threshold"] == 0.5
    assert objs[0]["t_boot_s"] is None  # NaN becomes null


def test_jsonl_to_stream():
    buf = io.StringIO()
    JsonlSink(buf).on_warning(make_warning())
    assert json.loads(buf.getvalue())["dominant"] == "rate"


class FakeLink:
    def __init__(self, read_only=False):
        self.sent = []
        self.read_only = read_only

    def send_statustext(self, text, severity, sysid, compid):
        if self.read_only:
            return False
        self.sent.append((text, severity, sysid, compid))
        return True


def test_statustext_rate_limited_per_vehicle():
    now = [0.0]
    link = FakeLink()
    sink = StatustextSink(link, min_interval_s=5.0, clock=lambda: now[0])
    for t in (0.0, 1.0, 2.0):
        now[0] = t
        sink.on_warning(make_warning(t, sysid=1))
    now[0] = 2.5
    sink.on_warning(make_warning(2.5, sysid=2))  # another vehicle is not limited by the first
    now[0] = 6.0
    sink.on_warning(make_warning(6.0, sysid=1))
    assert [(s[2]) for s in link.sent] == [1, 2, 1]
    assert all(s[1] == 4 for s in link.sent)  # MAV_SEVERITY_WARNING
    assert all(len(s[0]) <= 50 for s in link.sent)
    assert link.sent[0][0].startswith("skydrift: drift SD 0.8>T 0.5")
    assert link.sent[2][0].endswith("+2")  # the two suppressed ones are counted in the next text
    assert sink.n_sent == 3 and sink.n_suppressed == 2


def test_statustext_read_only_sends_nothing():
    link = FakeLink(read_only=True)
    sink = StatustextSink(link, min_interval_s=0.0)
    sink.on_warning(make_warning())
    assert link.sent == [] and sink.n_sent == 0


def test_command_hook_gets_json_and_does_not_block(tmp_path):
    out = tmp_path / "hook.txt"
    # the hook is slow (0.3 s) and writes stdin + env to a file
    cmd = f'{sys.executable} -c "import os,sys,time; time.sleep(0.3); d=sys.stdin.read(); open(r\'{out}\',\'a\').write(d.strip()+\'|\'+os.environ[\'SKYDRIFT_SYSID\']+\'|\'+os.environ[\'SKYDRIFT_T_S\']+chr(10))"'
    sink = CommandSink(cmd)
    t = time.perf_counter()
    sink.on_warning(make_warning(3.0, sysid=4))
    sink.on_warning(make_warning(4.0, sysid=5))
    assert time.perf_counter() - t < 0.1  # the monitor loop is not held up
    sink.close(wait_s=10.0)
    lines = out.read_text().splitlines()
    assert len(lines) == 2 and sink.n_run == 2 and sink.n_failed == 0
    payload, sysid, t_s = lines[0].split("|")
    assert json.loads(payload)["t_s"] == 3.0 and sysid == "4" and float(t_s) == 3.0


def test_command_hook_failures_and_overflow_are_counted():
    sink = CommandSink("exit 3", max_queue=1)
    sink.on_warning(make_warning())
    sink.close(wait_s=10.0)
    assert sink.n_failed == 1
    slow = CommandSink(f'{sys.executable} -c "import time; time.sleep(0.5)"', max_queue=1)
    for i in range(5):
        slow.on_warning(make_warning(float(i)))
    assert slow.n_dropped >= 3
    slow.close(wait_s=10.0)


def test_console_table_and_lines(profile, drift_flight):
    console = Console(file=io.StringIO(), width=140, force_terminal=False)
    sink = ConsoleSink(console, live=False)
    mon = Monitor(profile, sinks=[sink], airborne_only=False, clock=lambda: T0_UNIX_S)
    for m, t in decode(encode_flight(drift_flight)):
        mon.update(m, t)
    console.print(ConsoleSink.table(mon.snapshot()))
    text = console.file.getvalue()
    assert "WARNING" in text and "sysid 1" in text
    rows = mon.vehicle_status()
    assert rows[0]["sysid"] == 1 and rows[0]["samples"] == len(drift_flight)
    assert rows[0]["threshold"] == pytest.approx(profile.threshold)
