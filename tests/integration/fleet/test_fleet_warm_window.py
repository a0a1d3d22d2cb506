"""The warm window of a takeover: a worker that takes a shard over from a checkpoint replays the
last ``warm_s`` before it (nothing reported) and then warns exactly as a worker that scored the
vehicle all along; started cold at the checkpoint it would not.

No broker: the batches an ingest would publish are fed to ``Worker._on_batch`` in stream order.
"""

from __future__ import annotations

import math

import pytest

from .conftest import load_packets, vehicle_cycles

pytest.importorskip("msgpack")
pytest.importorskip("nats")

SYSID = 3


def _batches(tlog, origin_unix_s: float = 1.7e9) -> list[bytes]:
    from skydrift.fleet.envelope import encode_batch, split_datagram
    from skydrift.fleet.ingest import _FORWARDED_IDS

    out = []
    for t, (dgram,) in vehicle_cycles(load_packets(tlog), [SYSID]):
        for sid, frames, tv in split_datagram(dgram, _FORWARDED_IDS):
            out.append(encode_batch(origin_unix_s, [(sid, int(round((origin_unix_s + t) * 1e6)), tv, "127.0.0.1:14550", frames)]))
    return out


from skydrift.fleet.worker import MAX_WARM_S  # noqa: E402


def _worker(profiles):
    from skydrift.fleet.leases import Lease
    from skydrift.fleet.profiles import ProfileSet
    from skydrift.fleet.worker import Worker, _Shard

    w = Worker("nats://127.0.0.1:1", ProfileSet(profiles), name="w")
    w.n_shards = 1
    return w, _Shard(0, Lease(0, 1, math.inf))


def _run(profiles, batches, first_seq: int, warm_until_seq: int = 0):
    """Feed batches first_seq.. (sequences from 1); returns (worker, shard, warnings by id)."""
    w, sh = _worker(profiles)
    sh.warm_until_seq = warm_until_seq
    for seq in range(first_seq, len(batches) + 1):
        w._on_batch(sh, batches[seq - 1], seq)
    for m in w.monitors.values():
        m.flush()
    return w, sh, {d["id"]: d for d in w.results.warnings}


def decode_batch(data):
    from skydrift.fleet.envelope import decode_batch as dec

    return dec(data)


def test_a_takeover_with_the_warm_window_warns_as_the_worker_that_scored_all_along(fleet_flights):
    profiles, tlog = fleet_flights
    batches = _batches(tlog)
    ref_w, _, ref = _run(profiles, batches, 1)
    assert ref, "the attacked flight raises no warning: nothing to compare"
    first = min(ref.values(), key=lambda d: d["t_unix_s"])
    # the checkpoint: the last batch scored 1 s (arrival clock) before the first warning
    t_of = {k + 1: decode_batch(b)[1][0].t_arrival_us * 1e-6 for k, b in enumerate(batches)}
    ck_seq = max(s for s, t in t_of.items() if t <= first["t_unix_s"] - 1.0)
    # what the previous owner's checkpoint names as the start of the warm window
    w_prev, sh_prev = _worker(profiles)
    for seq in range(1, ck_seq + 1):
        w_prev._on_batch(sh_prev, batches[seq - 1], seq)
    warm_seq = w_prev._warm_start(sh_prev)
    assert 0 < warm_seq < ck_seq
    # at least warm_s before the checkpoint, at most MAX_WARM_S (+ one 0.1 s step of the record)
    assert t_of[ck_seq] - MAX_WARM_S - 0.15 <= t_of[warm_seq] <= t_of[ck_seq] - w_prev.warm_s, (t_of[warm_seq], t_of[ck_seq])

    new_w, new_sh, got = _run(profiles, batches, warm_seq, warm_until_seq=ck_seq)
    after = {k: d for k, d in ref.items() if d["t_unix_s"] > t_of[ck_seq]}
    # the same warnings (vehicle, arrival, vehicle clock: their broker ids) at the same times; the
    # values agree to rounding (the windows' running sums) and to what the CUSUM carried from
    # before the replay's start while it was not at zero
    assert set(got) == set(after)
    for k, d in after.items():
        g = got[k]
        assert (g["t_s"], g["t_boot_s"], g.get("rule"), g.get("group")) == (d["t_s"], d["t_boot_s"], d.get("rule"), d.get("group"))
        assert g["sd"] == pytest.approx(d["sd"], rel=1e-9)
        assert g["statistic"] == pytest.approx(d["statistic"], rel=1e-3)
    assert new_w.stats["replayed_batches"] == ck_seq - warm_seq + 1
    st = next(iter(new_w.monitors.values())).stats.vehicles[SYSID]
    assert st["replayed"] > 0
    assert new_sh.last_seq == len(batches)

    # cold at the checkpoint (the drift window restarts) the first warning comes later or not at all
    _, _, cold = _run(profiles, batches, ck_seq + 1)
    assert first["id"] not in cold




def test_a_takeover_reports_no_event_of_its_warm_replay(fleet_flights):
    """The previous owner reported what the replayed messages said (a new vehicle on the link, ...);
    the new owner says it once more only if it happens after the checkpoint."""
    profiles, tlog = fleet_flights
    batches = _batches(tlog)
    ref_w, _, _ = _run(profiles, batches, 1)
    ref_kinds = [e["kind"] for e in ref_w.results.events if e["sysid"] == SYSID]
    assert ref_kinds.count("vehicle") == 1, ref_kinds
    ck_seq = len(batches) // 2
    new_w, _, _ = _run(profiles, batches, 1, warm_until_seq=ck_seq)
    new_kinds = [e["kind"] for e in new_w.results.events if e["sysid"] == SYSID]
    assert "vehicle" not in new_kinds, new_kinds
    # the pipeline did start in the replay (its samples were replayed, then scored)
    st = next(iter(new_w.monitors.values())).stats.vehicles[SYSID]
    assert st["replayed"] > 0 and st["samples"] > 0
