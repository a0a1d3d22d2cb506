"""One frame batch per shard: a worker scores every vehicle of its shard from a batch holding several
vehicles exactly as from one batch per vehicle, and never scores a vehicle of another shard that a
batch carries.

No broker: the batches an ingest would publish are fed to ``Worker._on_batch`` in stream order.
"""

from __future__ import annotations

import math

import pytest

from skydrift.telemetry.mavlink_frames import FastParser

from .conftest import load_packets, vehicle_cycles

pytest.importorskip("msgpack")
pytest.importorskip("nats")

OWN = (3, 5)  # shard 1 of 2
FOREIGN = 4  # shard 0
ORIGIN = 1.7e9


def _records(tlog, sysids):
    from skydrift.fleet.envelope import split_datagram
    from skydrift.fleet.ingest import _FORWARDED_IDS

    out = []  # per 20 ms cycle: the records of every vehicle
    for t, dgrams in vehicle_cycles(load_packets(tlog), list(sysids)):
        t_us = int(round((ORIGIN + t) * 1e6))
        out.append([(sid, t_us + k, tv, f"127.0.0.1:{14550 + k}", frames)
                    for k, dgram in enumerate(dgrams) for sid, frames, tv in split_datagram(dgram, _FORWARDED_IDS)])
    return out


def _score(profiles, batches):
    from skydrift.fleet.leases import Lease
    from skydrift.fleet.profiles import ProfileSet
    from skydrift.fleet.worker import Worker, _Shard

    w = Worker("nats://127.0.0.1:1", ProfileSet(profiles), name="w")
    w.n_shards = 2
    sh = _Shard(1, Lease(1, 1, math.inf))
    for seq, b in enumerate(batches, 1):
        w._on_batch(sh, b, seq)
    for m in w.monitors.values():
        m.flush()
    return w, sh


def test_a_shard_batch_of_several_vehicles_scores_as_one_batch_per_vehicle(fleet_flights):
    from skydrift.fleet.envelope import encode_batch

    profiles, tlog = fleet_flights
    cycles = _records(tlog, (*OWN, FOREIGN))
    # what the ingest publishes now: one batch per shard and flush, here with a vehicle of the other shard in it
    together, _ = _score(profiles, [encode_batch(ORIGIN, recs) for recs in cycles])
    # one batch per vehicle and flush (the foreign vehicle left out)
    apart, _ = _score(profiles, [encode_batch(ORIGIN, [r]) for recs in cycles for r in recs if r[0] != FOREIGN])

    got = {d["id"]: d for d in together.results.warnings}
    ref = {d["id"]: d for d in apart.results.warnings}
    assert ref, "the attacked flight raises no warning: nothing to compare"
    assert {d["sysid"] for d in ref.values()} == set(OWN)
    assert got.keys() == ref.keys()
    for k, d in ref.items():
        assert (got[k]["t_s"], got[k]["t_boot_s"], got[k]["sd"]) == (d["t_s"], d["t_boot_s"], d["sd"])
    s_together, s_apart = together.summary(), apart.summary()
    assert s_together["samples"] == s_apart["samples"] and set(s_together["samples"]) == {str(s) for s in OWN}
    assert s_together["foreign_records"] == len(cycles)  # one record of vehicle 4 per cycle, none scored
    assert s_together["frames"] == s_apart["frames"] > 0
    assert s_together["foreign_frames"] == 0


def test_frames_of_another_vehicle_inside_a_record_are_counted_never_scored(fleet_flights):
    from skydrift.fleet.envelope import encode_batch

    profiles, tlog = fleet_flights
    cycles = _records(tlog, (3, 5))[:100]
    # every record of vehicle 3 also carries vehicle 5's frames (a forged or broken batch)
    forged = [encode_batch(ORIGIN, [(3, t, tv, src, frames + recs[1][4]) for sid, t, tv, src, frames in recs[:1]])
              for recs in cycles]
    w, _ = _score(profiles, forged)
    s = w.summary()
    assert set(s["samples"]) <= {"3"}  # vehicle 5 (also of shard 1) is never scored from vehicle 3's records
    n5 = sum(len(FastParser().parse(recs[1][4], final=True)) for recs in cycles)
    assert s["foreign_frames"] == n5 > 0 and s["frames"] > 0


def test_a_warnings_arrival_clock_is_the_forwarding_ingests_whichever_worker_scores_it(fleet_flights):
    """A worker that scored a vehicle before an ingest restart (a new clock origin) and one started
    after it give the same t_s for the same warning (before: 1385.41 s against 58.96 s), and the
    first worker's count of warnings keeps those of the pipeline it replaced."""
    from skydrift.fleet.envelope import encode_batch

    profiles, tlog = fleet_flights
    cycles = _records(tlog, (3,))
    n_before = 50
    down_us = 5_000_000  # the ingest is down 5 s: longer than the link timeout
    shifted = [[(sid, t + down_us, tv, src, fr) for sid, t, tv, src, fr in recs] for recs in cycles[n_before:]]
    restarted = shifted[0][0][1] * 1e-6  # the restarted ingest's first frame, on the UNIX clock
    later = [encode_batch(restarted, recs) for recs in shifted]
    old_worker, _ = _score(profiles, [encode_batch(ORIGIN, recs) for recs in cycles[:n_before]] + later)
    new_worker, _ = _score(profiles, later)
    got = {d["id"]: d for d in old_worker.results.warnings}
    ref = {d["id"]: d for d in new_worker.results.warnings}
    assert ref, "the attacked flight raises no warning after the restart: nothing to compare"
    assert got.keys() == ref.keys()
    for k, d in ref.items():
        assert (got[k]["t_s"], got[k]["t_boot_s"]) == (d["t_s"], d["t_boot_s"])
        # seconds since the restarted ingest's first frame (the sample completes with a message of its cycle)
        assert d["t_s"] == pytest.approx(d["t_unix_s"] - restarted, abs=0.1)
    assert old_worker.summary()["warnings_total"] == len(got)


def test_batches_delivered_again_after_a_resubscription_are_scored_once(fleet_flights):
    """After a reconnection the worker reads on from the last batch scored while later ones are still
    queued, so some arrive twice: each is scored once (before: the vehicle clock went back, a false
    'reboot' event and a new segment)."""
    from skydrift.fleet.envelope import encode_batch
    from skydrift.fleet.leases import Lease
    from skydrift.fleet.profiles import ProfileSet
    from skydrift.fleet.worker import Worker, _Shard

    profiles, tlog = fleet_flights
    batches = [encode_batch(ORIGIN, recs) for recs in _records(tlog, (3,))]
    once, _ = _score(profiles, batches)
    w = Worker("nats://127.0.0.1:1", ProfileSet(profiles), name="w")
    w.n_shards = 2
    sh = _Shard(1, Lease(1, 1, math.inf))
    seqs = list(range(1, len(batches) + 1))
    cut = len(seqs) // 2
    order = seqs[:cut] + seqs[cut - 250:]  # 5 s of batches delivered again (a broker restart)
    for seq in order:
        w._on_batch(sh, batches[seq - 1], seq)
    for m in w.monitors.values():
        m.flush()
    (mon,) = w.monitors.values()
    assert mon.aligner(3).stats.clock_resets == 0  # what the run loop's check reports as a reboot
    assert [(d["t_s"], d["t_boot_s"]) for d in w.results.warnings] == [(d["t_s"], d["t_boot_s"]) for d in once.results.warnings]
    assert once.results.warnings
    assert w.stats["duplicate_batches"] == 250


def test_a_vehicle_forwarded_by_two_ingests_at_once_is_scored_as_through_one(fleet_flights):
    """Two ground links, each with its ingest (another clock origin and sender): the vehicle stays
    in the monitor that scores it and the second sender is its conflict (a first version of the
    per-origin monitors restarted the pipeline at every batch: 130 of 3251 samples, no warning)."""
    from skydrift.fleet.envelope import encode_batch

    profiles, tlog = fleet_flights
    cycles = _records(tlog, (3,))
    alone, _ = _score(profiles, [encode_batch(ORIGIN, recs) for recs in cycles])
    both = []
    for recs in cycles:
        both.append(encode_batch(ORIGIN, recs))
        both.append(encode_batch(ORIGIN + 7.0, [(sid, t + 500, tv, "10.0.0.9:14550", fr) for sid, t, tv, src, fr in recs]))
    w, _ = _score(profiles, both)
    assert alone.results.warnings
    assert [d["t_boot_s"] for d in w.results.warnings] == [d["t_boot_s"] for d in alone.results.warnings]
    assert w.summary()["samples"] == alone.summary()["samples"]
    assert "conflict" in [e["kind"] for e in w.results.events] and len(w.monitors) == 1


def test_link_loss_is_judged_on_the_clock_of_the_data_being_scored(fleet_flights, monkeypatch):
    """A worker scoring batches received long ago (a catch-up: here years, ORIGIN is 2023) does not
    call every vehicle lost by the wall clock; once no batch comes, the data clock runs on with
    the wall clock and a silent vehicle is found."""
    import time as real_time

    from skydrift.fleet import worker as worker_module
    from skydrift.fleet.envelope import encode_batch

    profiles, tlog = fleet_flights
    cycles = _records(tlog, (3,))[:500]
    w, _ = _score(profiles, [encode_batch(ORIGIN, recs) for recs in cycles])
    w._check_monitors()
    assert "link_lost" not in [e["kind"] for e in w.results.events]

    class _Later:
        monotonic = staticmethod(real_time.monotonic)

        @staticmethod
        def time():
            return real_time.time() + 5.0  # 5 s without a batch

    monkeypatch.setattr(worker_module, "time", _Later)
    w._check_monitors()
    assert [e["sysid"] for e in w.results.events if e["kind"] == "link_lost"] == [3]
