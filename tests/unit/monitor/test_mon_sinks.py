"""Warning sinks: JSON lines, escalating STATUSTEXT alerts, a non-blocking command hook, the console table."""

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
from skydrift.live.snapshot import StatusSnapshot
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

    def send_statustext(self, text, severity, sysid=None, compid=None, *, as_system=None):
        if self.read_only:
            return False
        self.sent.append((text, severity, as_system))
        return True


def status(t, sd, threshold=0.5, state="ok", sysid=1, group="attitude"):
    """A snapshot with one vehicle row as Monitor.vehicle_status makes them."""
    last = {"group": group, "dominant": group} if state == "WARNING" else None
    row = {"sysid": sysid, "state": state, "sd": sd, "threshold": threshold, "samples": 100, "warnings": 0,
           "link": "ok", "notes": "", "last_warning": last, "not_scored_reason": None}
    return StatusSnapshot(t_unix_s=T0_UNIX_S + t, latency_p99_ms=1.0, vehicles=(row,))


def attitude_warning(t_s, sd, threshold=0.5, sysid=1):
    ev = WarningEvent(t_s=t_s, t_boot_s=float("nan"), t_cross_s=t_s - 0.5, sd=sd, threshold=threshold,
                      dominant="attitude", domain="rotational", group="attitude")
    return MonitorWarning(sysid, ev, T0_UNIX_S + t_s, 0.002)


def test_statustext_escalates_with_the_evidence_and_speaks_to_the_pilot():
    now = [0.0]
    link, gcs = FakeLink(), FakeLink()
    alerts = []
    sink = StatustextSink(link, min_interval_s=5.0, clock=lambda: now[0], outputs=[("gcs", gcs)], on_alert=[alerts.append])
    for t, sd in ((0.0, 0.1), (1.0, 0.3)):  # SD/T 0.2, 0.6: quiet
        now[0] = t
        sink.on_status(status(t, sd))
    assert link.sent == []
    now[0] = 2.0
    sink.on_status(status(2.0, 0.42))  # SD/T 0.84 >= 0.8: drift rising
    sink.on_status(status(2.2, 0.45))  # same stage: nothing new
    now[0] = 3.0
    sink.on_warning(attitude_warning(3.0, 0.6))  # the detector warns: louder, so not held back by the interval
    sink.on_status(status(3.1, 0.6, state="WARNING"))  # the same warning seen in the status: nothing new
    now[0] = 4.0
    sink.on_status(status(4.0, 1.1, state="WARNING"))  # SD/T 2.2 >= 2 after the warning: still growing
    sevs = [s[1] for s in link.sent]
    assert sevs == [5, 4, 2]  # NOTICE, WARNING, CRITICAL
    assert [s[0] for s in link.sent] == [
        "skydrift: flight state drift rising - monitor",
        "skydrift: IMU/attitude inconsistency - land soon",
        "skydrift: IMU/attitude inconsistency - land now",
    ]
    assert all(len(s[0]) <= 50 and s[0].isascii() for s in link.sent)
    assert gcs.sent == link.sent  # the explicit alert output gets every alert too
    assert all(s[2] is None for s in link.sent)  # the link's own identity, never the vehicle's
    # the numbers are in the JSON event, not in the text
    assert [a["severity_name"] for a in alerts] == ["NOTICE", "WARNING", "CRITICAL"]
    assert alerts[1]["sd"] == 0.6 and alerts[1]["threshold"] == 0.5 and alerts[1]["ratio"] == pytest.approx(1.2)
    assert alerts[2]["ratio"] == pytest.approx(2.2) and alerts[2]["group"] == "attitude"
    assert all(a["sent_to"] == ["vehicle link", "gcs"] and a["sysid"] == 1 for a in alerts)
    json.dumps(alerts)  # JSON-ready


def test_alerts_carry_both_clocks_of_the_sample_they_are_about():
    """An alert's JSON has ``t_s`` (arrival clock) and ``t_boot_s`` (vehicle clock) of the sample it was
    decided on, as warnings and drift.csv do, beside the wall clock ``t_unix_s``."""
    alerts = []
    sink = StatustextSink(FakeLink(), min_interval_s=0.0, on_alert=[alerts.append])
    snap = status(2.0, 0.42)
    row = dict(snap.vehicles[0], t_s=2.0, t_boot_s=3302.5)
    sink.on_status(StatusSnapshot(t_unix_s=snap.t_unix_s, latency_p99_ms=1.0, vehicles=(row,)))
    w = attitude_warning(3.0, 0.6)
    w = MonitorWarning(w.sysid, WarningEvent(**{**w.event.__dict__, "t_boot_s": 3303.5}), w.t_arrival_unix_s, 0.002)
    sink.on_warning(w)
    assert [(a["t_s"], a["t_boot_s"], a["t_unix_s"]) for a in alerts] == [
        (2.0, 3302.5, T0_UNIX_S + 2.0), (3.0, 3303.5, T0_UNIX_S + 3.0)]
    sink.on_status(status(4.0, 1.1, state="WARNING"))  # a row without the clocks (an older producer): null
    assert alerts[-1]["t_s"] is None and alerts[-1]["t_boot_s"] is None
    json.dumps(alerts, allow_nan=False)


def test_statustext_rearms_after_the_episode_and_rate_limits_same_severity():
    now = [0.0]
    link = FakeLink()
    sink = StatustextSink(link, min_interval_s=5.0, clock=lambda: now[0])
    sink.on_status(status(0.0, 0.45))  # NOTICE
    now[0] = 1.0
    sink.on_status(status(1.0, 0.1))  # SD/T 0.2 < rearm 0.6: episode over
    now[0] = 2.0
    sink.on_status(status(2.0, 0.45))  # a new rise within 5 s of the last NOTICE: held back, counted
    assert [s[1] for s in link.sent] == [5] and sink.n_suppressed == 1
    now[0] = 3.0
    sink.on_status(status(3.0, 0.1))
    now[0] = 8.0
    alerts = []
    sink._on_alert.append(alerts.append)
    sink.on_status(status(8.0, 0.45))  # later than 5 s: sent, with the held-back count in its JSON
    assert [s[1] for s in link.sent] == [5, 5]
    assert alerts[0]["suppressed_before"] == 1
    # another vehicle is not limited by the first
    sink.on_status(status(8.1, 0.45, sysid=2))
    assert len(link.sent) == 3


def test_statustext_policy_is_configurable_and_can_send_as_the_vehicle():
    from skydrift.alerts import parse_policy

    link = FakeLink()
    policy = parse_policy(["warning=error", "critical=emergency"], notice_ratio=2.0, critical_ratio=3.0)
    sink = StatustextSink(link, min_interval_s=0.0, policy=policy, as_vehicle=True)
    sink.on_status(status(0.0, 0.45, sysid=7))  # no early notice (ratio above 1 disables it)
    sink.on_warning(attitude_warning(1.0, 0.6, sysid=7))
    sink.on_status(status(2.0, 1.1, state="WARNING", sysid=7))  # SD/T 2.2 < 3: not yet critical
    sink.on_status(status(3.0, 1.6, state="WARNING", sysid=7))
    assert [(s[1], s[2]) for s in link.sent] == [(3, 7), (0, 7)]  # ERROR then EMERGENCY, under sysid 7


@pytest.mark.parametrize("bad", ["warning", "loud=error", "warning=shout", "notice=critical"])
def test_alert_policy_errors_are_clear(bad):
    from skydrift.alerts import parse_policy

    with pytest.raises(ValueError):
        parse_policy([bad])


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


def default_rule_warning(t_s, *, trigger="limit", sysid=1):
    """A default-rule warning as the detector makes it: SD is *below* T (the paper rule's numbers say
    nothing here); the limit on the excess fired (excess 25.0 > 23.7) with the CUSUM at 0.4 h."""
    ev = WarningEvent(t_s=t_s, t_boot_s=t_s + 100.0, t_cross_s=t_s - 0.1, sd=0.99, threshold=1.268, dominant="specific_force",
                      domain="translational", group="specific_force", rule="default", statistic=6.4, limit=16.0,
                      trigger=trigger, excess=25.0, excess_limit=23.7)
    return MonitorWarning(sysid, ev, T0_UNIX_S + t_s, 0.002)


def test_default_rule_alerts_and_console_follow_the_test_that_decides_not_sd_over_t():
    ev = default_rule_warning(47.0).event
    assert ev.alarm_ratio == pytest.approx(25.0 / 23.7)
    assert ev.decision_text() == "excess 25 > limit 23.7 σ"
    cusum = default_rule_warning(47.0, trigger="cusum").event
    assert cusum.decision_text() == "CUSUM 6.4 > h 16 σ·s"  # (a made-up pair: the text shows the numbers as given)
    just = WarningEvent(t_s=1.0, t_boot_s=1.0, t_cross_s=1.0, sd=1.0, threshold=1.0, dominant="timing", domain="timing",
                        rule="default", statistic=2421.93, limit=2421.8, trigger="cusum")
    assert just.decision_text() == "CUSUM reached h 2422 σ·s"  # not "2.42e+03 > h 2.42e+03"
    paper = make_warning(1.0).event
    assert paper.alarm_ratio == pytest.approx(0.8 / 0.5) and paper.decision_text() == "SD 0.8 > T 0.5"
    d = ev.to_dict()
    assert d["decision"] == "excess 25 > limit 23.7 σ" and d["alarm_ratio"] == pytest.approx(25.0 / 23.7)

    # status rows of a default-rule vehicle: SD/T of 0.9 is no evidence; the alarm ratio is
    def row(t, alarm_ratio, state="ok"):
        snap = status(t, 0.9 * 0.5, state=state, group="specific_force")
        r = dict(snap.vehicles[0], rule="default", statistic=alarm_ratio * 16.0, limit=16.0, alarm_ratio=alarm_ratio)
        return StatusSnapshot(t_unix_s=snap.t_unix_s, latency_p99_ms=1.0, vehicles=(r,))

    link, alerts = FakeLink(), []
    sink = StatustextSink(link, min_interval_s=0.0, on_alert=[alerts.append])
    sink.on_status(row(0.0, 0.3))  # SD/T 0.9 would be "drift rising"; the rule's own evidence is at 0.3
    assert link.sent == []
    sink.on_status(row(1.0, 0.85))
    sink.on_warning(default_rule_warning(2.0))
    sink.on_status(row(3.0, 2.5, state="WARNING"))
    assert [s[1] for s in link.sent] == [5, 4, 2]
    assert [round(a["ratio"], 3) for a in alerts] == [0.85, round(25.0 / 23.7, 3), 2.5]
    assert link.sent[1][0] == "skydrift: accelerometer inconsistency - land soon"

    buf = io.StringIO()
    ConsoleSink(Console(file=buf, width=200, color_system=None), live=False).on_warning(default_rule_warning(47.04))
    line = buf.getvalue()
    assert "excess 25 > limit 23.7 σ" in line and "group=specific_force" in line and "SD" not in line


def test_an_early_notice_names_the_group_that_carries_the_evidence_now_not_the_last_warnings():
    snap = status(0.0, 0.1, group="rate")  # (a quiet row; its last_warning is None unless in WARNING)
    earlier = {"group": "rate", "dominant": "rate"}  # the previous episode's warning
    row = dict(snap.vehicles[0], rule="default", test="cusum", statistic=0.85, limit=1.0, alarm_ratio=0.85, group="timing",
               last_warning=earlier)
    link = FakeLink()
    StatustextSink(link, min_interval_s=0.0).on_status(StatusSnapshot(t_unix_s=snap.t_unix_s, latency_p99_ms=1.0, vehicles=(row,)))
    assert link.sent == [("skydrift: control timing drift rising - monitor", 5, None)]


def test_an_alert_held_back_by_the_interval_goes_out_after_it_while_its_episode_runs():
    """With a policy that gives the notice the warning's severity, the detector's warning comes
    within the interval of the notice and is not louder: it is held back, then sent with the
    first status after the interval (was: dropped for good, the pilot never told to land soon)."""
    from skydrift.alerts import parse_policy

    now = [1.0]
    link = FakeLink()
    alerts = []
    sink = StatustextSink(link, min_interval_s=5.0, clock=lambda: now[0], on_alert=[alerts.append],
                          policy=parse_policy(["notice=warning"]))
    sink.on_status(status(1.0, 0.42))  # drift rising: sent
    now[0] = 3.0
    sink.on_warning(attitude_warning(3.0, 0.6))  # the warning, same severity, within 5 s: held
    assert len(link.sent) == 1 and sink.n_suppressed == 1
    for t in (4.0, 5.0):
        now[0] = t
        sink.on_status(status(t, 0.6, state="WARNING"))
    assert len(link.sent) == 1  # still within the interval
    now[0] = 6.5
    sink.on_status(status(6.5, 0.6, state="WARNING"))
    assert [s[0] for s in link.sent][-1] == "skydrift: IMU/attitude inconsistency - land soon"
    assert alerts[-1]["held_s"] == pytest.approx(3.5) and alerts[-1]["suppressed_before"] == 1
    # a held alert whose episode ended before the interval did is not sent late
    now[0] = 20.0
    sink.on_status(status(20.0, 0.1))  # episode over
    sink.on_status(status(20.5, 0.42))  # a new rise: sent
    now[0] = 21.0
    sink.on_warning(attitude_warning(21.0, 0.6))  # held
    sink.on_status(status(21.5, 0.1))  # over again
    now[0] = 30.0
    sink.on_status(status(30.0, 0.1))
    assert [s[0] for s in link.sent][-1] == "skydrift: flight state drift rising - monitor"


def test_a_command_hook_past_its_timeout_is_ended_with_everything_it_started(tmp_path):
    """The timeout ends the shell's whole process group (was: only the shell; the commands it
    started ran on, orphaned, one more with each slow warning)."""
    import os

    mark = tmp_path / "pid"
    sink = CommandSink(f"sleep 30 & echo $! > {mark}; wait", timeout_s=1.0)
    sink.on_warning(make_warning())
    sink.close(wait_s=10.0)
    assert sink.n_failed == 1 and sink.n_run == 1
    pid = int(mark.read_text())
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        # a zombie already ended: its parent (the shell) is gone, init reaps it
        with open(f"/proc/{pid}/stat") as f:
            if f.read().split(")")[-1].split()[0] == "Z":
                break
        time.sleep(0.05)
    else:
        os.kill(pid, 9)
        pytest.fail(f"the hook's child {pid} still runs after the timeout")


def test_a_command_hook_still_running_when_the_monitor_stops_is_ended_with_it(tmp_path):
    """In a session of its own (so that a timeout ends its whole group) a terminal's Ctrl-C no
    longer reaches the hook: closing the sink ends what still runs instead of leaving it behind."""
    import os

    mark = tmp_path / "pid"
    sink = CommandSink(f"echo $$ > {mark}; sleep 300", timeout_s=600.0)
    sink.on_warning(make_warning())
    deadline = time.monotonic() + 10.0
    while not (mark.exists() and mark.read_text().strip()) and time.monotonic() < deadline:
        time.sleep(0.02)
    pid = int(mark.read_text())
    sink.close(wait_s=0.2)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    os.killpg(pid, 9)
    pytest.fail("the hook runs on after the sink was closed")
