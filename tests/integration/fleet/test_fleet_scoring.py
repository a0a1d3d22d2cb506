"""Fleet mode end to end on a real broker: the worker scores like `skydrift analyze`, and a restarted
durable consumer gets every warning (none lost, none twice), even the one it was handling when it
crashed.

Two vehicles fly the same attacked flight (re-addressed to system ids 1 and 2) at 4x real time into
one ingest; one worker scores them.  Every time that decides a warning is on the vehicle clock, so
each vehicle's warnings must equal what `analyze` gives on the flight's tlog: same vehicle clock,
same SD, same group.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest
from typer.testing import CliRunner

from skydrift.cli import app

from .conftest import InThread, Sender, load_packets, read_all, vehicle_cycles

pytestmark = pytest.mark.slow
SPEED = 4.0


def test_worker_warns_like_analyze_and_a_restarted_consumer_misses_nothing(nats_server, fleet_flights, tmp_path):
    from skydrift.fleet.consumer import read_warnings
    from skydrift.fleet.ingest import Ingest, open_link
    from skydrift.fleet.profiles import ProfileSet
    from skydrift.fleet.worker import Worker

    profiles, tlog = fleet_flights
    r = CliRunner().invoke(app, ["analyze", str(tlog), "--profile", str(profiles / "default.json"), "--out",
                                 str(tmp_path / "an"), "--no-progress", "--no-figure"])
    assert r.exit_code == 0, r.output
    ref = [json.loads(x) for x in (tmp_path / "an" / "warnings.jsonl").read_text().splitlines() if x.strip()]
    assert ref, "analyze found no warning on the attacked flight"

    link = open_link("udpin:127.0.0.1:0", rcvbuf_bytes=8 << 20)
    port = link.local_address[1]
    ingest = Ingest([link], nats_server.url, n_shards=4)
    journal = tmp_path / "journal.jsonl"
    worker = Worker(nats_server.url, ProfileSet(profiles), name="w1", journal=journal)
    ti, tw = InThread(ingest, exit_on_idle_s=30.0), InThread(worker)
    ti.start()
    tw.start()
    while not worker.n_shards or len(worker._shards) < 4:  # it holds every shard
        assert tw.is_alive() and ti.is_alive(), (tw.error, ti.error)
        time.sleep(0.1)

    # a durable consumer that crashes while handling its second warning, and starts again under the same name
    got: list[dict] = []

    class Crash(Exception):
        pass

    def crash_on_second(d: dict) -> None:
        if len(got) == 1:
            raise Crash
        got.append(d)

    def first_reader() -> None:
        with pytest.raises(Crash):
            asyncio.run(read_warnings(nats_server.url, crash_on_second, durable="test-reader", follow=True))

    sender = Sender(vehicle_cycles(load_packets(tlog), [1, 2]), port, SPEED)
    sender.start()
    reader = threading.Thread(target=first_reader, daemon=True)
    reader.start()
    sender.join()
    reader.join(30)
    assert not reader.is_alive() and len(got) == 1, "the first reader did not get two warnings"

    time.sleep(2.0)
    worker.stop()
    ingest.stop()
    tw.join(60)
    ti.join(60)
    assert tw.error is None and ti.error is None, (tw.error, ti.error)
    # restarted under the same name: what it had not acknowledged (the warning it crashed on), then the end
    asyncio.run(read_warnings(nats_server.url, got.append, durable="test-reader", follow=False))

    stored = asyncio.run(read_all(nats_server.url, "skydrift.warnings"))
    journaled = [json.loads(x) for x in journal.read_text().splitlines()]
    assert stored, "the fleet stored no warning"
    assert sorted(w["id"] for w in got) == sorted(w["id"] for w in stored)  # every stored warning read, once
    assert sorted(w["id"] for w in journaled) == sorted(w["id"] for w in stored)  # every acknowledged warning stored
    assert worker.stats["fenced_batches"] == 0
    for sid in (1, 2):
        mine = [w for w in stored if w["sysid"] == sid]
        assert [w["t_boot_s"] for w in mine] == pytest.approx([w["t_boot_s"] for w in ref], abs=1e-9), sid
        assert [w["sd"] for w in mine] == pytest.approx([w["sd"] for w in ref], rel=1e-9), sid
        assert [w["group"] for w in mine] == [w["group"] for w in ref]
        assert all(w["worker"] == "w1" and w["shard"] == sid % 4 for w in mine)
