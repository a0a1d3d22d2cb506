"""Fleet mode across a broker restart: the ingest and the worker reconnect on their own, frames
flow and are scored again, and the warning stored before the restart is still there.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from .conftest import InThread, Sender, load_packets, read_all, vehicle_cycles

pytestmark = pytest.mark.slow
SPEED = 3.0


async def _frames_last_seq(url: str) -> int:
    import nats

    nc = await nats.connect(url)
    try:
        return (await nc.jetstream().stream_info("SKYDRIFT_FRAMES")).state.last_seq
    finally:
        await nc.close()


def test_ingest_and_worker_ride_out_a_broker_restart(nats_server, fleet_flights, tmp_path):
    from skydrift.fleet.ingest import Ingest, open_link
    from skydrift.fleet.profiles import ProfileSet
    from skydrift.fleet.worker import Worker

    profiles, tlog = fleet_flights
    link = open_link("udpin:127.0.0.1:0", rcvbuf_bytes=8 << 20)
    ingest = Ingest([link], nats_server.url, n_shards=2)
    worker = Worker(nats_server.url, ProfileSet(profiles), name="w1")
    ti, tw = InThread(ingest, exit_on_idle_s=30.0), InThread(worker)
    ti.start()
    tw.start()
    while len(worker._shards) < 2:
        assert tw.is_alive() and ti.is_alive(), (tw.error, ti.error)
        time.sleep(0.1)
    sender = Sender(vehicle_cycles(load_packets(tlog), [7]), link.local_address[1], SPEED)
    sender.start()
    deadline = time.monotonic() + 60
    while not asyncio.run(read_all(nats_server.url, "skydrift.warnings")):
        assert time.monotonic() < deadline, "no warning before the restart"
        time.sleep(0.3)
    before = asyncio.run(read_all(nats_server.url, "skydrift.warnings"))
    samples_before = sum(v["samples"] for v in next(iter(worker.monitors.values())).stats.vehicles.values())

    nats_server.stop()
    time.sleep(2.0)
    nats_server.start()  # same port, same store
    seq_restart = asyncio.run(_frames_last_seq(nats_server.url))
    t_restart = time.monotonic()
    while asyncio.run(_frames_last_seq(nats_server.url)) <= seq_restart + 20:
        assert time.monotonic() - t_restart < 20, "the ingest did not publish again after the broker restart"
        time.sleep(0.2)
    mon = next(iter(worker.monitors.values()))
    while sum(v["samples"] for v in mon.stats.vehicles.values()) <= samples_before + 50:
        assert time.monotonic() - t_restart < 20, "the worker did not score again after the broker restart"
        time.sleep(0.2)
    sender.join()
    worker.stop()
    ingest.stop()
    tw.join(60)
    ti.join(60)
    assert tw.error is None and ti.error is None, (tw.error, ti.error)
    after = asyncio.run(read_all(nats_server.url, "skydrift.warnings"))
    assert {w["id"] for w in before} <= {w["id"] for w in after}  # the stored warning survived the restart
