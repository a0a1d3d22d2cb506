"""Fleet mode under worker failure: a paused worker's shards are taken over and scoring resumes
within 5 s, the paused worker does not score them once it runs again (fencing: never two
workers on one vehicle at a time), and a killed worker's vehicles are scored again within 5 s.

Four vehicles (system ids 1..4, 4 shards) fly an attacked flight at 2x real time; two worker
processes share them; the test follows the per-vehicle status the workers publish.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import threading
import time

import pytest

from .conftest import InThread, Sender, load_packets, skydrift_cmd, vehicle_cycles

pytestmark = pytest.mark.slow
SPEED = 2.0
RESUME_LIMIT_S = 5.0


class StatusLog(threading.Thread):
    """Every status row published on the broker, with the time it was received (s, UNIX)."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.rows, self.stop = url, [], threading.Event()
        self.ready = threading.Event()

    def run(self) -> None:
        import nats

        async def main():
            nc = await nats.connect(self.url, max_reconnect_attempts=-1)

            async def cb(msg):
                self.rows.append((time.time(), json.loads(msg.data)))

            await nc.subscribe("skydrift.status.>", cb=cb)
            await nc.flush()
            self.ready.set()
            while not self.stop.is_set():
                await asyncio.sleep(0.05)
            await nc.close()

        asyncio.run(main())

    def scored_by(self, worker: str, sysids, after: float) -> set[int]:
        return {r["sysid"] for t, r in list(self.rows) if t > after and r["worker"] == worker and r["samples"] > 0
                and r["sysid"] in sysids}


def _wait(cond, timeout_s: float, what: str) -> float:
    t0 = time.time()
    while not cond():
        if time.time() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(0.05)
    return time.time() - t0


def test_paused_and_killed_workers_are_taken_over_within_5_s_and_never_overlap(nats_server, fleet_flights, tmp_path):
    from skydrift.fleet.ingest import Ingest, open_link

    profiles, tlog = fleet_flights
    link = open_link("udpin:127.0.0.1:0", rcvbuf_bytes=8 << 20)
    ingest = Ingest([link], nats_server.url, n_shards=4)
    ti = InThread(ingest, exit_on_idle_s=60.0)
    ti.start()
    status = StatusLog(nats_server.url)
    status.start()
    status.ready.wait(20)
    procs = {}
    for name in ("wa", "wb"):
        procs[name] = subprocess.Popen(
            skydrift_cmd("worker", "--nats", nats_server.url, "--profiles", str(profiles), "--name", name,
                         "--status-period", "0.25", "--lease-ttl", "2", "--stats-json", str(tmp_path / f"{name}.json")),
            stderr=open(tmp_path / f"{name}.log", "w"))
    try:
        cycles = vehicle_cycles(load_packets(tlog), [1, 2, 3, 4])
        # the flight begins once both workers are up (the flight lasts ~33 s at 2x)
        sender = Sender(cycles, link.local_address[1], SPEED)
        _wait(lambda: (tmp_path / "wa.log").read_text().count("scoring fleet") + (tmp_path / "wb.log").read_text().count("scoring fleet") == 2,
              120, "both workers to start")
        time.sleep(3.0)  # both registered, shares settled
        sender.start()
        t0 = time.time()
        _wait(lambda: status.scored_by("wa", {1, 2, 3, 4}, t0) | status.scored_by("wb", {1, 2, 3, 4}, t0) == {1, 2, 3, 4},
              20, "every vehicle to be scored")
        mine_a = status.scored_by("wa", {1, 2, 3, 4}, time.time() - 0.6)
        assert mine_a and len(mine_a) < 4, f"the two workers do not share the vehicles: wa has {mine_a}"

        # pause wa (a stalled machine): wb takes its vehicles over
        procs["wa"].send_signal(signal.SIGSTOP)
        t_stop = time.time()
        resumed = _wait(lambda: status.scored_by("wb", mine_a, t_stop) == mine_a, 15, "wb to score wa's vehicles")
        assert resumed < RESUME_LIMIT_S, f"scoring of {mine_a} resumed {resumed:.1f} s after the worker stopped"
        procs["wa"].send_signal(signal.SIGCONT)
        time.sleep(3.0)  # wa runs again: it must see its leases lost, and may take shards back when wb hands them over

        # kill wb: wa scores everything again
        mine_b = status.scored_by("wb", {1, 2, 3, 4}, time.time() - 0.6)
        assert mine_b
        procs["wb"].send_signal(signal.SIGKILL)
        t_kill = time.time()
        resumed = _wait(lambda: status.scored_by("wa", mine_b, t_kill) == mine_b, 15, "wa to score wb's vehicles")
        assert resumed < RESUME_LIMIT_S, f"scoring of {mine_b} resumed {resumed:.1f} s after the worker was killed"
        sender.join()
        procs["wa"].send_signal(signal.SIGTERM)
        assert procs["wa"].wait(60) == 0, (tmp_path / "wa.log").read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
        ingest.stop()
        ti.join(30)
        status.stop.set()
        status.join(10)  # close its connection while the broker is still up (the fixture stops it next)
    st = json.loads((tmp_path / "wa.json").read_text())
    assert any(le["end"] == "lease lost" for le in st["leases"]), st["leases"]
    assert st["takeovers"] >= 1
    # never two at a time: while wa's lease of a shard was valid, wb published no status of its vehicles
    for le in st["leases"]:
        lo, hi = le["from_unix_s"], le["scored_until_unix_s"]
        overlap = [(t, r["sysid"]) for t, r in status.rows if r["worker"] == "wb" and r["shard"] == le["shard"]
                   and lo + 0.05 < r["t_unix_s"] < hi - 0.05]
        assert not overlap, f"shard {le['shard']}: wb scored {overlap[:3]} while wa held it ({lo:.2f}..{hi:.2f})"
    # and wa published nothing of a vehicle outside its own leases
    for t, r in status.rows:
        if r["worker"] != "wa":
            continue
        assert any(le["shard"] == r["shard"] and le["from_unix_s"] - 0.05 <= r["t_unix_s"] <= le["scored_until_unix_s"] + 0.05
                   for le in st["leases"]), f"wa published status of sysid {r['sysid']} at {r['t_unix_s']:.2f} without a valid lease"
