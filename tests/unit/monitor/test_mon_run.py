"""The live run loop: 2- and 3-tuple link batches, status snapshots to the sinks, SIGHUP like SIGTERM."""

from __future__ import annotations

import os
import signal
import threading

import pytest
from monitor_streams import T0_UNIX_S, decode, encode_flight

from skydrift.live.monitor import Monitor
from skydrift.live.run import run
from skydrift.live.sinks import BaseSink


class FakeLink:
    """Hands out the messages in batches, then nothing."""

    def __init__(self, msgs, with_source: bool):
        self.batches = [msgs[i:i + 50] for i in range(0, len(msgs), 50)]
        self.with_source = with_source
        self.drained = threading.Event()  # set once the loop asked for more after the last batch

    def recv(self, timeout_s: float = 0.1):
        if not self.batches:
            self.drained.set()
            threading.Event().wait(timeout_s)
            return []
        b = self.batches.pop(0)
        return [(m, t, ("127.0.0.1", 14550)) for m, t in b] if self.with_source else list(b)


class Status(BaseSink):
    def __init__(self):
        self.snapshots = []

    def on_status(self, snapshot):
        self.snapshots.append(snapshot)


@pytest.mark.parametrize("with_source", [False, True])
def test_run_loop_feeds_both_batch_shapes_and_publishes_snapshots(profile, nominal_flight, with_source):
    msgs = decode(encode_flight(nominal_flight.slice(0, 300)))
    status = Status()
    mon = Monitor(profile, sinks=[status], airborne_only=False, clock=lambda: T0_UNIX_S)
    res = run(FakeLink(msgs, with_source), mon, exit_on_idle_s=0.3, status_period_s=0.0)
    assert res.reason == "idle"
    assert mon.stats.samples == 300
    assert status.snapshots and status.snapshots[-1].vehicles[0]["samples"] == 300
    assert {"sysid", "state", "sd", "threshold", "samples", "warnings", "link", "notes", "last_warning",
            "not_scored_reason"} <= set(status.snapshots[-1].vehicles[0])


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM])
def test_sighup_and_sigterm_stop_the_loop_cleanly(profile, nominal_flight, sig):
    msgs = decode(encode_flight(nominal_flight.slice(0, 100)))
    mon = Monitor(profile, airborne_only=False, clock=lambda: T0_UNIX_S)
    before = signal.getsignal(sig)
    link = FakeLink(msgs, True)

    def send_when_drained():  # every message handled, then the signal (no race with a loaded machine)
        if link.drained.wait(60.0):
            os.kill(os.getpid(), sig)

    sender = threading.Thread(target=send_when_drained, daemon=True)
    sender.start()
    res = run(link, mon)  # no duration, no idle limit: only the signal ends it
    sender.join(timeout=5.0)
    assert res.reason == "signal" and res.signal_name == signal.Signals(sig).name
    assert mon.stats.samples == 100
    assert signal.getsignal(sig) == before  # the previous handler is back
