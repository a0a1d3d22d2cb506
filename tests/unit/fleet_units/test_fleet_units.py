"""Fleet mode pieces that need no broker: the frame batch format, the datagram splitter, the vehicle
clock read from raw frames, profile selection, shards."""

from __future__ import annotations

import os
import shutil
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

if os.environ.get("CI", "").lower() != "true":
    pytest.importorskip("msgpack", reason="the fleet extra is not installed")
    pytest.importorskip("nats", reason="the fleet extra is not installed")

import msgpack  # noqa: E402

from skydrift.errors import SkydriftError  # noqa: E402
from skydrift.fleet import subjects as S  # noqa: E402
from skydrift.fleet.envelope import decode_batch, encode_batch, split_datagram, vehicle_clock_us  # noqa: E402
from skydrift.fleet.ingest import _FORWARDED_IDS  # noqa: E402
from skydrift.fleet.profiles import ProfileSet  # noqa: E402
from skydrift.telemetry.link import FastParser  # noqa: E402


def _enc(sysid: int) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)


def _att(sysid: int, t_ms: int) -> bytes:
    return mavlink2.MAVLink_attitude_message(t_ms, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(_enc(sysid))


def _hb(sysid: int) -> bytes:
    return mavlink2.MAVLink_heartbeat_message(2, 12, 0x81, 0, 4, 3).pack(_enc(sysid))


def test_batch_round_trip_keeps_vehicles_times_sources_and_bytes():
    recs = [(7, 1_700_000_000_000_001, 12_000_000, "127.0.0.1:5000", _att(7, 12_000)),
            (23, 1_700_000_000_000_050, 12_000_000, "127.0.0.1:5002", _att(23, 12_000)),
            (7, 1_700_000_000_020_001, -1, "127.0.0.1:5001", _hb(7))]
    origin, out = decode_batch(encode_batch(1_700_000_000.5, recs))
    assert origin == 1_700_000_000.5
    assert [tuple(r) for r in out] == recs
    assert [(r.sysid, r.source) for r in out] == [(7, "127.0.0.1:5000"), (23, "127.0.0.1:5002"), (7, "127.0.0.1:5001")]


@pytest.mark.parametrize("data", [b"", b"\x93\x01", b"not msgpack at all", encode_batch(0.0, [])[:-1],
                                  msgpack.packb((1, 0.0, 7, [], [])),  # the one-vehicle batch of version 1
                                  msgpack.packb((2, 0.0, ["a"], [(300, 1, 1, 0, b"")])),  # no such system id
                                  msgpack.packb((2, 0.0, ["a"], [(7, 1, 1, 3, b"")])),  # no such source
                                  msgpack.packb((2, 0.0, ["a"], [(7, 1, 1)]))])  # a short record
def test_a_bad_batch_is_a_value_error(data):
    with pytest.raises(ValueError):
        decode_batch(data)


def test_vehicle_clock_of_raw_frames():
    assert vehicle_clock_us(_att(1, 12_345), 30) == 12_345_000  # ATTITUDE.time_boot_ms
    assert vehicle_clock_us(_hb(1), 0) == -1  # HEARTBEAT carries no clock
    # MAVLink 2 truncates trailing zero bytes: a zero time_boot_ms in a short payload reads as 0
    servo = mavlink2.MAVLink_servo_output_raw_message(0, 0, *([0] * 8)).pack(_enc(1))
    assert vehicle_clock_us(servo, 36) == 0


def test_split_datagram_groups_by_vehicle_and_keeps_only_wanted_frames():
    one = _hb(3) + _att(3, 1000) + _att(3, 1020)
    groups = split_datagram(one, _FORWARDED_IDS)
    assert len(groups) == 1 and groups[0][0] == 3 and groups[0][1] is one and groups[0][2] == 1_020_000
    unwanted = mavlink2.MAVLink_system_time_message(5, 6).pack(_enc(3))
    mixed = _att(3, 1000) + b"\x00junk" + _att(4, 2000) + unwanted + _hb(3)
    groups = split_datagram(mixed, _FORWARDED_IDS)
    assert [g[0] for g in groups] == [3, 4]
    for sysid, frames, _ in groups:  # what the worker's parser sees: exactly the wanted frames of that vehicle
        msgs = FastParser().parse(frames, final=True)
        assert msgs and all(m.get_srcSystem() == sysid and m.get_type() in ("ATTITUDE", "HEARTBEAT") for m in msgs)
    assert [m.get_type() for m in FastParser().parse(groups[0][1], final=True)] == ["ATTITUDE", "HEARTBEAT"]
    assert split_datagram(b"\xfd\x09", _FORWARDED_IDS) == []  # a cut header: nothing
    assert split_datagram(_att(3, 1)[:-4], _FORWARDED_IDS) == []  # a frame running past the end: nothing


def test_profile_selection(tmp_path, profile):
    with pytest.raises(SkydriftError):
        ProfileSet(tmp_path / "absent")
    with pytest.raises(SkydriftError):
        ProfileSet(tmp_path)  # empty
    a = tmp_path / "a"
    a.mkdir()
    profile.save(a / "12.json")
    ps = ProfileSet(a)
    assert ps.path_for(12) == a / "12.json" and ps.path_for(5) == a / "12.json"  # the only profile serves all
    shutil.copy(a / "12.json", a / "13.json")
    ps = ProfileSet(a)
    assert ps.path_for(12) == a / "12.json" and ps.path_for(5) is None  # two, no default: vehicle 5 has none
    shutil.copy(a / "12.json", a / "default.json")
    assert ProfileSet(a).path_for(5) == a / "default.json"
    (a / "broken.json").write_text("{")
    with pytest.raises(SkydriftError):
        ProfileSet(a)


def test_shards_and_subjects():
    assert [S.shard_of(s, 4) for s in (1, 2, 3, 4, 5)] == [1, 2, 3, 0, 1]
    assert S.frame_subject(3) == "skydrift.frames.3.batch" and S.shard_filter(3) == "skydrift.frames.3.>"


def test_lease_renewals_go_on_while_a_warning_waits_for_its_acknowledgement(tmp_path, profile):
    """The renewals run in their own task: a broker slow to acknowledge a warning (the main loop
    awaits it) no longer delays them past the ttl (the leases of the 2-worker bench expired so)."""
    import asyncio
    import math

    from skydrift.fleet.leases import Lease
    from skydrift.fleet.worker import Worker, _Shard

    profile.save(tmp_path / "default.json")
    w = Worker("nats://127.0.0.1:1", ProfileSet(tmp_path), name="w", lease_ttl_s=0.5)
    renewals = []

    class _Leases:
        async def renew(self, lease):
            renewals.append(time.monotonic())
            return True

    class _KV:
        async def put(self, key, value):
            return 1

    class _HangingAck:
        async def publish(self, *a, **kw):
            await asyncio.sleep(3600)  # never acknowledged

    w.leases, w.kv_workers, w.js_ctl = _Leases(), _KV(), _HangingAck()
    w._shards[0] = _Shard(0, Lease(0, 1, math.inf))
    w.results.warnings.append({"sysid": 1, "id": "x"})

    async def _go():
        keeper = asyncio.create_task(w._keep_leases())
        try:
            await asyncio.wait_for(w._publish_warnings(), 1.0)  # what the main loop awaits
        except asyncio.TimeoutError:
            pass
        keeper.cancel()

    asyncio.run(_go())
    assert w.results.warnings  # still queued: never dropped
    assert len(renewals) >= 5  # every ttl/5 = 0.1 s during the 1 s wait
    assert max(b - a for a, b in zip(renewals, renewals[1:])) < 0.5


@pytest.mark.parametrize("broker_up", [True, False])
def test_stopping_a_shard_talks_to_the_broker_only_while_it_is_reachable(tmp_path, profile, broker_up):
    """Released shards are checkpointed, unsubscribed and given back when the broker is up; with
    the broker down each call would wait out its timeout (87 s to stop a 16-shard worker), so the
    leases are left to expire and the stop is said (the next owner reads on from the checkpoint)."""
    import asyncio
    import math

    from skydrift.fleet.leases import Lease
    from skydrift.fleet.worker import Worker, _Shard

    profile.save(tmp_path / "default.json")
    w = Worker("nats://127.0.0.1:1", ProfileSet(tmp_path), name="w")
    calls = []

    class _Conn:
        is_connected = broker_up

    class _Leases:
        async def release(self, lease):
            calls.append(("release", lease.shard))

    class _KV:
        async def put(self, key, value):
            calls.append(("checkpoint", key))
            return 1

    class _Sub:
        async def unsubscribe(self):
            calls.append(("unsubscribe",))

    w.nc, w.nc_ctl, w.leases, w.kv_ck = _Conn(), _Conn(), _Leases(), _KV()
    for k in range(3):
        w._shards[k] = _Shard(k, Lease(k, 1, math.inf), sub=_Sub(), last_seq=10)

    async def _go():
        for sh in list(w._shards.values()):
            await w._stop_shard(sh, release=True, why="worker stopped")

    asyncio.run(_go())
    assert not w._shards
    if broker_up:
        assert sorted(c[0] for c in calls) == ["checkpoint"] * 3 + ["release"] * 3 + ["unsubscribe"] * 3
    else:
        assert calls == []
        assert all(e["end"].endswith("broker unreachable: lease left to expire") for e in w.stats["leases"])


def test_a_taken_over_shard_names_its_new_owner_in_its_checkpoint_at_once(tmp_path, profile):
    """An idle shard writes no checkpoint later, so without this the next takeover named the owner
    before the last one."""
    import asyncio
    import json
    import math

    from skydrift.fleet.leases import Lease
    from skydrift.fleet.worker import Worker

    profile.save(tmp_path / "default.json")
    w = Worker("nats://127.0.0.1:1", ProfileSet(tmp_path), name="wB")
    puts = []

    class _Entry:
        value = json.dumps({"seq": 40, "warm_seq": 10, "worker": "wA", "t_unix_s": 1.0}).encode()

    class _KV:
        async def get(self, key):
            return _Entry()

        async def put(self, key, value):
            puts.append((key, json.loads(value)))
            return 1

    async def _no_subscription(sh, start_seq):
        sh.sub = None

    w.kv_ck = _KV()
    w._subscribe = _no_subscription
    asyncio.run(w._start_shard(Lease(3, 1, math.inf)))
    assert [e["text"] for e in w.results.events if e["kind"] == "takeover"][0].startswith("shard 3 taken over from wA")
    ((key, ck),) = puts
    assert (ck["worker"], ck["seq"], ck["warm_seq"]) == ("wB", 40, 10)
