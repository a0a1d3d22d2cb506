"""``skydrift worker``: score the vehicles of the shards this worker holds, publish the results.

Scoring is ``live.monitor.Monitor`` — the very pipeline of ``skydrift monitor`` (aligner,
airborne gate, rate check, detector), fed the frames the ingest received with their
arrival times and senders, on the ingest's clock origin.  One ``Monitor`` per profile
of ``--profiles DIR`` (``profiles.ProfileSet``); a vehicle goes to the monitor of its
profile.

Shards.  Every ``lease_ttl_s / 5`` the worker renews its leases (``leases``), writes a
checkpoint per held shard (the stream sequence of the last frame batch it scored, in the
``skydrift_checkpoints`` bucket, written only when every warning raised so far was
acknowledged by the broker), and balances: with W live workers (``skydrift_workers``
bucket, expiring entries) its share is ceil(N / W) shards; it takes free shards up to
its share and releases those above it.  A shard it takes is read with an ordered
JetStream consumer from the checkpoint on, so nothing between the previous owner's
last checkpoint and now is skipped.  Warm window: the checkpoint also names an earlier
batch, ``warm_s`` (the profile's SD window + persistence + re-arm time + 1 s, arrival clock)
before the last point where each vehicle's detector carried nothing beyond its window
(``_warm_start``), at most ``MAX_WARM_S`` back; the new owner reads from there, feeds those batches to
new pipelines as a replay (``Monitor.replaying``: the detectors' state advances, nothing is
reported, their samples count as ``replayed``), then scores on from the checkpoint with
warm drift windows — the warnings the previous owner would have raised come out the same
(and a warning both raised is stored once: ``results.warning_id``).  The worker publishes
a ``takeover`` event.  A worker that dies stops renewing: its leases expire after
``lease_ttl_s`` and the others take the shards on their next pass (scoring resumes within
about ttl + 1 s + one vehicle heartbeat).  A batch that arrives when the lease is no longer
surely valid is held back until the renewal answers: scored if the compare-and-set renewal
succeeded (nobody else can have held the shard), dropped if it failed (fencing, see
``leases``): at most one worker scores a vehicle at any time.

Load.  The subscriptions' callbacks only queue the batches; one task scores them in slices
of at most ``slice_s`` (10 ms, wall clock) and hands the event loop back between slices, and
the renewals run in a task of their own (never behind a warning's acknowledgement or a
checkpoint write of the main loop), so they are sent on time however far behind the scoring
is: a worker that is behind keeps its leases (and its latency shows the backlog) instead of
fencing itself off its own shards.  A lease that expired anyway (the process starved of CPU
past the ttl) and that nobody took is taken again at once, pipelines kept.

Results.  Warnings go to ``skydrift.warnings.<sysid>`` with a JetStream acknowledgement
(retried until acknowledged; ``Nats-Msg-Id`` de-duplicates a warning scored or sent
twice), events to ``skydrift.events.<sysid>``, the status rows of every held vehicle to
``skydrift.status.<sysid>`` every ``status_period_s``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import socket
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from nats.js import api

from ..alignment.streams import MESSAGE_TYPES
from ..detector import StabilityDriftDetector
from ..jsonsafe import json_ready
from ..live.monitor import Monitor
from ..live.run import few_gc_passes, usual_gc_passes
from ..telemetry.link import message_id
from ..telemetry.mavlink_frames import FastParser, RawFrame
from . import subjects as S
from .broker import BrokerError, StreamSettings, bucket, connect, ensure_streams
from .envelope import decode_batch
from .leases import Lease, Leases
from .profiles import ProfileSet
from .results import ResultQueue

log = logging.getLogger(__name__)

_DECODE_IDS = {message_id(t) for t in MESSAGE_TYPES if t != "BAD_DATA"}


@dataclass
class _Shard:
    shard: int
    lease: Lease
    sub: object = None
    last_seq: int = 0
    checkpointed_seq: int = 0
    vehicles: set = field(default_factory=set)
    since_unix_s: float = 0.0
    held_back: list = field(default_factory=list)
    #: batches up to this stream sequence are the warm-window replay of a takeover
    warm_until_seq: int = 0
    #: the last batch of the warm window replayed so far (``warm_until_seq`` once the replay is over)
    replayed_seq: int = 0
    #: (arrival time of a scored batch (s, UNIX), its sequence), one per 0.1 s, the last ``MAX_WARM_S``
    recent: deque = field(default_factory=deque)
    #: sysid -> arrival time (s, UNIX) of the last batch after which its detector carried no memory
    #: beyond its window (decision statistic 0, or restarted)
    resync_t: dict = field(default_factory=dict)


def _json(d: dict) -> bytes:
    return json.dumps(json_ready(d), default=str, allow_nan=False).encode()


MAX_WARM_S = 30.0
"""The longest warm window a takeover replays (s): bounds the cost of a takeover."""


def _warm_s(profile) -> float:
    """The stretch of a vehicle's stream (s) that brings a new pipeline to the state of one that
    scored all along: the SD window, the warning persistence and re-arm times, 1 s more for the
    alignment and the rate check."""
    return float(profile.window_s) + float(profile.min_duration_s) + float(profile.rearm_s) + 1.0


class Worker:
    """One scoring worker of a fleet (see the module docstring).

    Parameters
    ----------
    url : NATS server URL.
    profiles : the profiles (``ProfileSet``).
    name : worker id (default host-pid).
    lease_ttl_s : shard lease expiry (s); a dead worker's shards are taken after about this.
    airborne_only, link_timeout_s : as ``skydrift monitor``.
    status_period_s : per-vehicle status period (s).
    journal : append every acknowledged warning here (JSON lines, flushed at once).
    """

    def __init__(self, url: str, profiles: ProfileSet, *, name: str | None = None, lease_ttl_s: float = 2.0,
                 airborne_only: bool = True, link_timeout_s: float = 2.0, status_period_s: float = 1.0,
                 journal: Path | None = None, settings: StreamSettings = StreamSettings()) -> None:
        self.url = url
        self.profiles = profiles
        self.name = name or f"{socket.gethostname()}-{os.getpid()}"
        if not all(c.isalnum() or c in "-_" for c in self.name):
            raise BrokerError(f"worker name must be letters, digits, '-' or '_', got {self.name!r}")
        self.lease_ttl_s = float(lease_ttl_s)
        self.airborne_only = bool(airborne_only)
        self.link_timeout_s = float(link_timeout_s)
        self.status_period_s = float(status_period_s)
        self.settings = settings
        self.journal_path = journal
        self.n_shards = 0
        self.results = ResultQueue(self.name, lambda sid: int(sid) % max(1, self.n_shards))
        # one Monitor per (profile, ingest clock origin): a warning's t_s counts from the first frame of
        # the ingest that forwarded it, whichever worker scores it and whenever that worker started
        self.monitors: dict[tuple[Path, float], Monitor] = {}
        self._vehicle_monitor: dict[int, Monitor] = {}
        self._no_profile: set[int] = set()
        self._shards: dict[int, _Shard] = {}
        self._parser = FastParser(_DECODE_IDS)
        self._stop = asyncio.Event()
        self.stats = {"batches": 0, "replayed_batches": 0, "records": 0, "frames": 0, "fenced_batches": 0,
                      "bad_batches": 0, "duplicate_batches": 0, "foreign_records": 0, "foreign_frames": 0, "undecoded_frames": 0, "errors": 0, "leases_taken_again": 0, "warnings_published": 0, "publish_retries": 0, "takeovers": 0, "leases": []}
        self._samples_done: dict[int, int] = {}
        self._warnings_done = 0  # warnings of the vehicles whose pipelines this worker dropped (``_retire``)
        # per monitor: (arrival time of the latest record it scored (s, UNIX), wall time then)
        self._data_clock: dict[Monitor, tuple[float, float]] = {}
        self._inbox: deque = deque()  # (shard, batch, stream sequence) queued by the subscriptions
        self._wake = asyncio.Event()
        self.slice_s = 0.01
        self.warm_s = max((_warm_s(self.profiles.load(p)) for p in self.profiles.files), default=0.0)
        self._journal = None

    def stop(self) -> None:
        """End the run (from a signal handler on the loop)."""
        self._stop.set()

    # -- scoring --------------------------------------------------------------------------------
    def _monitor_for(self, sysid: int, origin: float, t_arrival_s: float) -> Monitor | None:
        """The monitor that scores ``sysid``'s record forwarded by the ingest of clock ``origin``
        (s, UNIX) and received at ``t_arrival_s``; None without a profile."""
        m = self._vehicle_monitor.get(sysid)
        if m is not None:
            if m.t0_unix_s == origin or not m.is_silent(sysid, t_arrival_s):
                # the same ingest, or another one while the vehicle is still heard through the first
                # (two ground links): the vehicle stays where it is scored (a second sender is its conflict)
                return m
            # the vehicle is back through an ingest of another clock origin (restarted, or another
            # one) after its link was lost: it goes on in the monitor of that origin (its link gap
            # restarts the drift window there as it would here)
            self._retire(sysid, m)
            if not m.vehicle_ids and not m.also_heard:  # a monitor of an ingest no vehicle comes through any more
                self.monitors = {k: v for k, v in self.monitors.items() if v is not m}
                self._data_clock.pop(m, None)
        path = self.profiles.path_for(sysid)
        if path is None:
            if sysid not in self._no_profile:
                self._no_profile.add(sysid)
                self.results.on_event("not_scored", sysid, f"no profile for sysid {sysid} in {self.profiles.directory} "
                                      f"(add {sysid}.json or default.json)")
            return None
        m = self.monitors.get((path, origin))
        if m is None:
            m = self.monitors[(path, origin)] = Monitor(self.profiles.load(path), None, [self.results],
                                              link_timeout_s=self.link_timeout_s, airborne_only=self.airborne_only,
                                              origin_unix_s=origin)
        self._vehicle_monitor[sysid] = m
        return m

    def _on_batch(self, sh: _Shard, data: bytes, seq: int) -> None:
        if time.monotonic() > sh.lease.valid_until_mono:
            # The lease may be someone else's now: never score on it.  Hold the batch until the
            # renewal answers: a successful compare-and-set on the same revision proves nobody
            # else held the shard meanwhile (then it is scored); a failed one drops it (fenced).
            sh.held_back.append((data, seq))
            return
        try:
            origin, records = decode_batch(data)
        except ValueError as exc:
            self.stats["bad_batches"] += 1
            if self.stats["bad_batches"] == 1:
                log.warning("worker %s: %s; such batches are counted and skipped", self.name, exc)
            sh.last_seq = seq
            return
        warm = seq <= sh.warm_until_seq
        if not warm and seq <= sh.last_seq:
            # delivered again (a resubscription after a reconnection reads on from the last batch
            # scored while later ones were still queued): scoring it twice would send the vehicle
            # clock back (a false reboot, a new segment)
            self.stats["duplicate_batches"] += 1
            return
        if warm:
            self.stats["replayed_batches"] += 1
        else:
            sh.last_seq = seq
            self.stats["batches"] += 1
        t_batch = records[0].t_arrival_us * 1e-6 if records else None
        if t_batch is not None:
            rec = sh.recent
            if not rec or t_batch - rec[-1][0] >= 0.1:
                rec.append((t_batch, seq))
                while len(rec) > 1 and rec[1][0] <= t_batch - MAX_WARM_S:
                    rec.popleft()
        parse = self._parser.parse
        n_shards = self.n_shards
        n = foreign = undecoded = 0
        seen: dict[int, Monitor] = {}  # the vehicles of this batch and their monitors
        sysid = mon = update = skip = None
        try:
            for r in records:
                if r.sysid != sysid:
                    sysid = r.sysid
                    if sysid % n_shards != sh.shard:
                        # a vehicle of another shard is never scored here (its owner scores it)
                        self.stats["foreign_records"] += 1
                        sysid = None
                        continue
                    mon = seen.get(sysid)
                    if mon is None:
                        mon = self._monitor_for(sysid, origin, r.t_arrival_us * 1e-6)
                        if mon is None:
                            sysid = None  # no profile (reported once); the next record looks again
                            continue
                        seen[sysid] = mon
                        sh.vehicles.add(sysid)
                        mon.replaying = warm
                    update = mon.update_record
                # the fallback streams this vehicle's feed no longer takes: checked and counted, not decoded
                skip = mon.refused_ids(sysid)
                msgs = []
                keep = msgs.append
                for m in parse(r.frames, final=True, skip_ids=skip):
                    if type(m) is RawFrame:
                        if m.sysid != sysid:
                            foreign += 1
                        elif m.msgid in skip:
                            keep(m)
                        else:
                            undecoded += 1  # a type the monitor does not read (the ingest forwards none)
                        continue
                    if m._header.srcSystem != sysid:
                        foreign += 1  # a frame the record's vehicle does not own is never scored
                        continue
                    keep(m)
                n += len(msgs)
                update(sysid, msgs, r.t_arrival_us * 1e-6, r.source)
        finally:
            for m in seen.values():
                m.replaying = False
        if warm:
            sh.replayed_seq = seq
        elif sh.replayed_seq < sh.warm_until_seq:
            sh.replayed_seq = sh.warm_until_seq  # the replay is over (what it lacked had expired)
        if records:
            t_last = records[-1].t_arrival_us * 1e-6
            wall = time.time()
            for m in set(seen.values()):
                clock = self._data_clock.get(m)
                if clock is None or t_last >= clock[0]:
                    self._data_clock[m] = (t_last, wall)
        if t_batch is not None:
            for sid, m in seen.items():
                if not m.decision_statistic(sid) > 0.0:
                    sh.resync_t[sid] = t_batch
        self.stats["records"] += len(records)
        self.stats["frames"] += n
        self.stats["foreign_frames"] += foreign
        self.stats["undecoded_frames"] += undecoded

    async def _score_queued(self) -> None:
        """Score the queued batches in slices of at most ``slice_s``, handing the loop back between them."""
        while True:
            if not self._inbox:
                self._wake.clear()
                await self._wake.wait()
                continue
            inbox = self._inbox
            # wall time, not CPU time: what the other tasks wait (a process starved of CPU by other
            # jobs would otherwise hold the loop for many times the slice)
            t_end = time.perf_counter() + self.slice_s
            while inbox:
                sh, data, seq = inbox.popleft()
                if self._shards.get(sh.shard) is sh:
                    try:
                        self._on_batch(sh, data, seq)
                    except Exception as exc:  # noqa: BLE001 - one batch must never stop the scoring task
                        self.stats["errors"] += 1
                        if self.stats["errors"] == 1:
                            log.exception("worker %s: scoring a batch failed (%s); such batches are counted and skipped", self.name, exc)
                if time.perf_counter() > t_end:
                    break
                inbox = self._inbox  # _stop_shard may have replaced it
            await asyncio.sleep(0)

    def _forget(self, sh: _Shard) -> None:
        for sid in sh.vehicles:
            m = self._vehicle_monitor.get(sid)
            if m is not None:
                self._retire(sid, m)
        sh.vehicles.clear()

    def _check_monitors(self) -> None:
        """Each monitor's housekeeping (``Monitor.check``) on the clock of the data it scores: the
        arrival time of its latest record plus the wall time since it was scored, never beyond the
        wall clock.  A worker catching up on queued batches is behind the wall clock, and judged
        on it every vehicle still flying would be 'lost' (before: link_lost / link_resumed pairs);
        a silent vehicle is still found, as the data clock runs on with the wall clock.  No link
        is judged while a takeover's warm replay runs: its vehicles' arrivals are older still."""
        wall = time.time()
        replaying = any(sh.replayed_seq < sh.warm_until_seq for sh in self._shards.values())
        for m in self.monitors.values():
            clock = self._data_clock.get(m)
            now_s = wall if clock is None else min(wall, clock[0] + (wall - clock[1]))
            m.check(now_s, judge_links=not replaying)

    def _retire(self, sid: int, m: Monitor) -> None:
        """Drop a vehicle's pipeline from ``m``, keeping its samples and warnings in this worker's counts."""
        self._vehicle_monitor.pop(sid, None)
        v = m.stats.vehicles.get(sid)
        if v is not None:
            self._samples_done[sid] = self._samples_done.get(sid, 0) + int(v["samples"]) + int(v["skipped_ground"])
            self._warnings_done += int(v["warnings"])
        m.forget(sid)

    # -- shards ---------------------------------------------------------------------------------
    async def _subscribe(self, sh: _Shard, start_seq: int | None) -> None:
        async def _cb(msg, sh=sh):
            # queue only: the scoring task works in slices (see the module docstring, Load)
            self._inbox.append((sh, msg.data, msg.metadata.sequence.stream))
            self._wake.set()

        if start_seq:
            cfg = api.ConsumerConfig(deliver_policy=api.DeliverPolicy.BY_START_SEQUENCE, opt_start_seq=start_seq)
        else:
            cfg = api.ConsumerConfig(deliver_policy=api.DeliverPolicy.NEW)
        sh.sub = await self.js.subscribe(S.shard_filter(sh.shard), cb=_cb, stream=S.FRAMES_STREAM, ordered_consumer=True,
                                         config=cfg, idle_heartbeat=1.0, pending_msgs_limit=1 << 20,
                                         pending_bytes_limit=256 << 20)

    async def _start_shard(self, lease: Lease) -> None:
        ck = None
        try:
            ck = json.loads((await self.kv_ck.get(S.lease_key(lease.shard))).value)
        except Exception:  # noqa: BLE001 - no checkpoint yet: a shard nobody scored
            ck = None
        sh = _Shard(lease.shard, lease, since_unix_s=time.time())
        start = int(ck["seq"]) + 1 if ck and int(ck.get("seq", 0)) > 0 else None
        sh.last_seq = sh.checkpointed_seq = (start - 1) if start else 0
        warm_seq = int(ck.get("warm_seq", 0) or 0) if start else 0
        read_from = start
        if start and 0 < warm_seq < start:
            sh.warm_until_seq = start - 1  # the warm window: replayed, not reported
            read_from = warm_seq
        await self._subscribe(sh, read_from)
        self._shards[lease.shard] = sh
        if ck and ck.get("worker") != self.name:
            self.stats["takeovers"] += 1
            warm = (f"its vehicles' pipelines are warmed on the {start - read_from} frame sequence(s) before it"
                    if read_from != start else "its vehicles' drift windows restart")
            self.results.on_event("takeover", None, f"shard {lease.shard} taken over from {ck.get('worker')} at frame "
                                  f"sequence {start}; {warm}")
            # the checkpoint names its owner at once: an idle shard writes none later, and the next
            # takeover would name an owner from before this one
            try:
                await self.kv_ck.put(S.lease_key(lease.shard), _json({**ck, "worker": self.name, "t_unix_s": time.time()}))
            except Exception as exc:  # noqa: BLE001 - only the next takeover's message depends on it
                log.debug("checkpoint owner %d failed: %s", lease.shard, exc)
        log.info("worker %s: holds shard %d (from sequence %s)", self.name, lease.shard, start or "new")

    async def _stop_shard(self, sh: _Shard, *, release: bool, why: str) -> None:
        self._shards.pop(sh.shard, None)
        self.stats["fenced_batches"] += len(sh.held_back)
        sh.held_back.clear()
        # batches still queued for it are never scored here: the next owner reads on from the checkpoint
        if any(item[0] is sh for item in self._inbox):
            self._inbox = deque(item for item in self._inbox if item[0] is not sh)
        up = self._broker_up()
        if release and not up:
            # each broker call would wait out its timeout (about 13 s a shard: past a service
            # manager's stop timeout with a few shards); the lease expires on its own and the next
            # owner reads on from the last checkpoint, so the warnings not published yet are raised there
            why += "; broker unreachable: lease left to expire"
        try:
            if sh.sub is not None and up:
                await sh.sub.unsubscribe()
        except Exception as exc:  # noqa: BLE001
            log.debug("unsubscribe failed: %s", exc)
        self._forget(sh)
        now_unix, now_mono = time.time(), time.monotonic()
        # the end of the lease as far as scoring goes: batches after its validity were dropped (fenced)
        scored_until = now_unix - max(0.0, now_mono - sh.lease.valid_until_mono)
        self.stats["leases"].append({"shard": sh.shard, "from_unix_s": sh.since_unix_s, "to_unix_s": now_unix,
                                     "scored_until_unix_s": scored_until, "end": why})
        if release and up:
            await self._publish_warnings()
            if not self.results.warnings:
                await self._checkpoint(sh)
            await self.leases.release(sh.lease)
        log.info("worker %s: shard %d %s", self.name, sh.shard, why)

    def _broker_up(self) -> bool:
        """Both connections to the broker are up now (nats-py: not reconnecting, not closed)."""
        return all(nc is not None and nc.is_connected for nc in (self.nc, self.nc_ctl))

    def _warm_start(self, sh: _Shard) -> int:
        """The first batch of the warm window before the last one scored (0: none).

        A pipeline started on the same batches reaches the same state once its SD window and
        persistence are full and its decision statistic (the CUSUM of the default rule, whose
        memory is longer than the window) was at zero in both: started ``warm_s`` before the
        last time every vehicle of the shard was at such a point, the replay is exact from there
        on.  At most ``MAX_WARM_S`` back (beyond, the replay is only approximately warm).
        """
        rec = sh.recent
        if not rec:
            return 0
        t_last = rec[-1][0]
        t_from = t_last - self.warm_s
        for sid in sh.vehicles:
            t_from = min(t_from, sh.resync_t.get(sid, -math.inf) - self.warm_s)
        t_from = max(t_from, t_last - MAX_WARM_S)
        seq = rec[0][1]
        for t, s in rec:
            if t > t_from:
                break
            seq = s
        return seq

    async def _checkpoint(self, sh: _Shard) -> None:
        if sh.last_seq <= sh.checkpointed_seq:
            return
        seq = sh.last_seq
        warm_seq = self._warm_start(sh)
        try:
            await self.kv_ck.put(S.lease_key(sh.shard), _json({"seq": seq, "warm_seq": warm_seq, "worker": self.name,
                                                               "t_unix_s": time.time()}))
            sh.checkpointed_seq = seq
        except Exception as exc:  # noqa: BLE001 - retried next pass
            log.debug("checkpoint %d failed: %s", sh.shard, exc)

    async def _live_workers(self) -> int:
        try:
            info = await self.js_ctl.stream_info(f"KV_{S.WORKERS_BUCKET}", subjects_filter=f"$KV.{S.WORKERS_BUCKET}.>")
            return max(1, len(info.state.subjects or {}))
        except Exception as exc:  # noqa: BLE001
            log.debug("worker list failed: %s", exc)
            return max(1, self._last_live)

    async def _heartbeat(self) -> bool:
        try:
            await self.kv_workers.put(self.name, _json({"shards": sorted(self._shards), "t_unix_s": time.time()}))
        except Exception as exc:  # noqa: BLE001
            log.debug("worker heartbeat failed: %s", exc)
        return True

    async def _take_again(self, sh: _Shard) -> bool:
        """A renewal failed: take the lease again if nobody holds it (it expired unclaimed, e.g. this
        process was starved of CPU past the ttl).  The pipelines and the batches held back stay: they
        were never scored meanwhile, and nobody holds the shard now (an atomic create).  The lease
        period before is recorded as ended at its validity."""
        lease = await self.leases.take(sh.shard)
        if lease is None:
            return False
        now_unix, now_mono = time.time(), time.monotonic()
        self.stats["leases"].append({"shard": sh.shard, "from_unix_s": sh.since_unix_s, "to_unix_s": now_unix,
                                     "scored_until_unix_s": now_unix - max(0.0, now_mono - sh.lease.valid_until_mono),
                                     "end": "expired, taken again"})
        self.stats["leases_taken_again"] += 1
        sh.lease = lease
        sh.since_unix_s = now_unix
        log.info("worker %s: shard %d lease expired unclaimed; taken again", self.name, sh.shard)
        return True

    async def _renew(self) -> None:
        """Renew every held lease and the worker heartbeat (one round trip, not one per shard)."""
        held = list(self._shards.values())
        *renewed, _ = await asyncio.gather(*(self.leases.renew(sh.lease) for sh in held), self._heartbeat())
        for sh, ok in zip(held, renewed):
            if self._shards.get(sh.shard) is not sh:
                continue  # released or lost meanwhile (the balance runs beside the renewals)
            if not ok:
                ok = await self._take_again(sh)
                if self._shards.get(sh.shard) is not sh:
                    continue
            if not ok:
                self.stats["fenced_batches"] += len(sh.held_back)
                sh.held_back.clear()
                await self._stop_shard(sh, release=False, why="lease lost")
            elif sh.held_back:
                # back to the front of the queue, in order, for the scoring task: scored here at
                # once they would hold the loop for as long as the backlog (and the next renewal
                # would come late again)
                back, sh.held_back = sh.held_back, []
                self._inbox.extendleft((sh, data, seq) for data, seq in reversed(back))
                self._wake.set()

    async def _keep_leases(self) -> None:
        """Renew every ``lease_ttl_s / 5``, in a task of its own: never behind the main loop's other
        round trips (a warning's acknowledgement, checkpoints, the worker list), which on a loaded
        broker can each take a good part of the ttl and made leases expire."""
        period = self.lease_ttl_s / 5
        while True:
            t = time.monotonic()
            try:
                await self._renew()
            except Exception as exc:  # noqa: BLE001 - the next pass tries again (leases fence themselves)
                log.debug("lease renewal pass failed: %s", exc)
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t)))

    async def _balance(self) -> None:
        """Checkpoints, then take free shards up to this worker's share or release those above it."""
        if not self.results.warnings:  # a checkpoint never passes an unacknowledged warning
            await asyncio.gather(*(self._checkpoint(sh) for sh in list(self._shards.values())))
        live = self._last_live = await self._live_workers()
        share = math.ceil(self.n_shards / live)
        held = sorted(self._shards)
        if len(held) > share:
            for shard in held[share - len(held):]:
                await self._stop_shard(self._shards[shard], release=True, why=f"released (share {share} of {live} workers)")
        elif len(held) < share:
            off = sum(map(ord, self.name)) % self.n_shards  # workers start looking at different shards
            free = [(off + k) % self.n_shards for k in range(self.n_shards)]
            free = [s for s in free if s not in self._shards]
            for shard in free:
                if len(self._shards) >= share:
                    break
                lease = await self.leases.take(shard)
                if lease is not None:
                    await self._start_shard(lease)

    async def _resubscribe_all(self) -> None:
        """After a reconnection: the broker may have lost the consumers; read on from the last batch scored."""
        for sh in list(self._shards.values()):
            try:
                if sh.sub is not None:
                    await sh.sub.unsubscribe()
            except Exception:  # noqa: BLE001
                pass
            await self._subscribe(sh, sh.last_seq + 1 if sh.last_seq else None)

    # -- publishing -----------------------------------------------------------------------------
    async def _publish_warnings(self) -> None:
        q = self.results.warnings
        while q:
            d = q[0]
            try:
                await self.js_ctl.publish(S.warning_subject(d["sysid"]), _json(d), headers={"Nats-Msg-Id": d["id"]}, timeout=2.0)
            except Exception as exc:  # noqa: BLE001 - kept and retried: a warning is never dropped here
                self.stats["publish_retries"] += 1
                log.debug("warning publish failed (%s); retrying", exc)
                return
            q.popleft()
            self.stats["warnings_published"] += 1
            if self._journal is not None:
                self._journal.write(json.dumps(json_ready(d)) + "\n")
                self._journal.flush()

    async def _publish_events(self) -> None:
        q = self.results.events
        while q:
            e = q.popleft()
            try:
                await self.nc.publish(S.event_subject(e["sysid"]), _json(e | {"t_unix_s": time.time()}))
            except Exception as exc:  # noqa: BLE001 - events are informative; warnings are the durable part
                log.debug("event publish failed: %s", exc)

    async def _publish_status(self) -> None:
        for m in self.monitors.values():
            m.publish_status()
        rows, self.results.status = self.results.status, {}
        now = time.monotonic()
        for sid, r in rows.items():
            sh = self._shards.get(sid % self.n_shards)
            if sh is None or now > sh.lease.valid_until_mono:
                continue  # not (or no longer surely) this worker's vehicle
            r["shard"] = sid % self.n_shards
            try:
                await self.nc.publish(S.status_subject(sid), _json(r))
            except Exception as exc:  # noqa: BLE001
                log.debug("status publish failed: %s", exc)

    # -- run ------------------------------------------------------------------------------------
    async def _setup(self) -> None:
        js = self.js_ctl
        await ensure_streams(js, self.settings)
        self.kv_leases = await bucket(js, S.LEASES_BUCKET, ttl_s=self.lease_ttl_s)
        self.kv_ck = await bucket(js, S.CHECKPOINTS_BUCKET)
        self.kv_workers = await bucket(js, S.WORKERS_BUCKET, ttl_s=self.lease_ttl_s)
        self.kv_cfg = await bucket(js, S.CONFIG_BUCKET)
        self.leases = Leases(self.kv_leases, self.name, self.lease_ttl_s)

    async def run(self, *, duration_s: float = 0.0, wait_config_s: float = 30.0) -> dict:
        """Score until ``stop()`` or ``duration_s`` (s; 0 = no limit); returns the statistics."""
        self._last_live = 1
        # the detector's streaming step is compiled before any lease is taken: on an empty compile cache
        # the first sample would otherwise block this event loop, lease renewals included, for the compile
        # (10-15 s of CPU on a 2-core machine); one profile suffices, every profile runs the same step
        for path in self.profiles.files[:1]:
            StabilityDriftDetector(self.profiles.load(path), check_rate=False).prepare()

        # Two connections: frames arrive on the data one; leases, checkpoints and warnings use the
        # control one, so that a lease renewal's reply never waits behind megabytes of frames.
        self.nc_ctl = await connect(self.url, name=f"skydrift-worker-{self.name}-control", on_reconnect=self._setup)
        self.js_ctl = self.nc_ctl.jetstream()
        self.nc = await connect(self.url, name=f"skydrift-worker-{self.name}", on_reconnect=self._resubscribe_all)
        self.js = self.nc.jetstream()
        if self.journal_path is not None:
            self._journal = open(self.journal_path, "a")
        try:
            await self._setup()
            t_wait = time.monotonic()
            while not self.n_shards and not self._stop.is_set():
                try:
                    self.n_shards = int((await self.kv_cfg.get("shards")).value)
                except Exception:  # noqa: BLE001 - no ingest has declared the fleet yet
                    if time.monotonic() - t_wait > wait_config_s:
                        raise BrokerError(f"no fleet on {self.url}: no ingest declared the shards within {wait_config_s:g} s") from None
                    await asyncio.sleep(0.25)
            scorer = asyncio.create_task(self._score_queued())
            keeper = asyncio.create_task(self._keep_leases())
            gc_threshold = few_gc_passes()  # the monitor's run loop does the same (latency)
            t0 = time.monotonic()
            period = self.lease_ttl_s / 5
            next_balance = next_check = next_status = 0.0
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_balance:
                    next_balance = now + period
                    await self._balance()
                if now >= next_check:
                    next_check = now + 0.1
                    self._check_monitors()
                if now >= next_status:
                    next_status = now + self.status_period_s
                    await self._publish_status()
                await self._publish_warnings()
                await self._publish_events()
                if duration_s > 0 and now - t0 >= duration_s:
                    break
                try:
                    await asyncio.wait_for(self._stop.wait(), 0.05)
                except asyncio.TimeoutError:
                    pass
            scorer.cancel()
            keeper.cancel()
            try:
                await keeper  # no renewal runs while the shards are released below
            except asyncio.CancelledError:
                pass
            usual_gc_passes(gc_threshold)
            for m in self.monitors.values():
                m.flush()
            await self._publish_warnings()
            await self._publish_events()
            for sh in list(self._shards.values()):
                await self._stop_shard(sh, release=True, why="worker stopped")
        finally:
            if self._journal is not None:
                self._journal.close()
            for nc in (self.nc, self.nc_ctl):
                try:
                    await nc.close()
                except Exception:  # noqa: BLE001
                    pass
        return self.summary()

    def summary(self) -> dict:
        """Counters, samples per vehicle and latency percentiles of this worker's scoring."""
        samples = dict(self._samples_done)
        lats = []
        for m in self.monitors.values():
            for sid, v in m.stats.vehicles.items():
                samples[sid] = samples.get(sid, 0) + int(v["samples"]) + int(v["skipped_ground"])
            lats.append(m.latencies_s())
        lat = np.concatenate(lats) if lats else np.zeros(0)
        pct = (np.percentile(lat, [50, 99]) * 1e3).tolist() if lat.size else [float("nan")] * 2
        return json_ready({**self.stats, "worker": self.name, "samples": {str(k): v for k, v in sorted(samples.items())},
                       "latency_p50_ms": pct[0], "latency_p99_ms": pct[1],
                       "latency_max_ms": float(lat.max() * 1e3) if lat.size else None,
                       "warnings_total": self._warnings_done + sum(m.stats.warnings for m in self.monitors.values())})
