"""``skydrift ingest``: MAVLink links in, each vehicle's frames out on its broker subject.

One reader thread per link groups the frames by vehicle: a UDP link without signing
hands over whole datagrams, split by vehicle from the frame headers only
(``envelope.split_datagram``; the worker's parser checks every CRC), a stream or a signed
link hands over frames its parser checked (``MavlinkLink(raw=True)``; never decoded here); every
``batch_s`` (default 20 ms, one 50 Hz cycle) the pending frames of the vehicles of each
shard go out as one batch (``envelope``) on ``skydrift.frames.<shard>.batch``, published with
core NATS into the JetStream stream that captures it (no per-batch round trip: the
broker stores it; a broker restart is ridden out by the client's reconnection and
its outbound buffer, and the streams are declared again after each reconnection).

Only the message types the monitor decodes are forwarded (the rest of the link is of
no use to the scoring and would cost broker bytes).  Arrival times are the links'
(kernel receive time for UDP), taken before any queueing here, so the worker's latency
covers the whole path.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

from ..alignment.streams import MESSAGE_TYPES
from ..errors import TelemetryError
from ..telemetry.link import MavlinkLink, message_id, source_label
from . import subjects as S
from .broker import BrokerError, StreamSettings, bucket, connect, ensure_streams
from .envelope import encode_batch, split_datagram, vehicle_clock_us

log = logging.getLogger(__name__)

#: what the monitor decodes (``skydrift monitor``'s ``decode_only``), so what is worth forwarding
FORWARDED_TYPES = tuple(t for t in MESSAGE_TYPES if t != "BAD_DATA")
_FORWARDED_IDS = frozenset(message_id(t) for t in FORWARDED_TYPES)
MAX_BATCH_BYTES = 256 << 10
"""A shard's frames of one flush beyond this many bytes go out in several batches."""


def open_link(endpoint: str, **kw) -> MavlinkLink:
    """A raw link for the ingest (``TelemetryError`` when it cannot be opened)."""
    return MavlinkLink(endpoint, read_only=True, raw=True, decode_only=FORWARDED_TYPES, **kw)


@dataclass
class IngestStats:
    """Counters of an ingest run."""

    frames: int = 0
    datagrams: int = 0
    #: broker messages published (one per shard with data per flush, more if very large)
    batches: int = 0
    #: (vehicle, flush) pairs published: the batches there would be with one per vehicle
    vehicle_batches: int = 0
    bytes_published: int = 0
    publish_errors: int = 0
    dropped_batches: int = 0
    link_errors: int = 0
    vehicles: set = field(default_factory=set)
    origin_unix_s: float | None = None

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["vehicles"] = sorted(self.vehicles)
        return d


def _vehicle_clock(frames: list) -> int:
    """The vehicle clock (µs) of the last frame of a record that carries one, -1 if none does."""
    for f in reversed(frames):
        tv = vehicle_clock_us(f.msgbuf, f.msgid)
        if tv >= 0:
            return tv
    return -1


class Ingest:
    """Read links, batch per vehicle, publish (see the module docstring).

    Parameters
    ----------
    links : the open links (``open_link``).
    url : NATS server URL.
    n_shards : shards of the fleet (must equal the fleet's ``shards`` in the config bucket).
    batch_s : flush period (s); the added latency is at most this.
    settings : stream retention.
    """

    def __init__(self, links: Sequence[MavlinkLink], url: str, *, n_shards: int = S.DEFAULT_SHARDS,
                 batch_s: float = 0.02, settings: StreamSettings = StreamSettings(), name: str = "skydrift-ingest") -> None:
        if not 1 <= int(n_shards) <= S.MAX_SHARDS:
            raise BrokerError(f"--shards must be 1..{S.MAX_SHARDS}, got {n_shards}")
        self.links = list(links)
        self.url = url
        self.n_shards = int(n_shards)
        self.batch_s = float(batch_s)
        self.settings = settings
        self.name = name
        self.stats = IngestStats()
        self._lock = threading.Lock()
        self._pending: dict[int, list] = {}
        self._stop = threading.Event()
        self._last_frame_mono = time.monotonic()
        self.on_link_error: Callable[[str, Exception], None] | None = None

    def stop(self) -> None:
        """Ask the run to end (thread-safe; signal handlers call it)."""
        self._stop.set()

    # -- reading (threads) ---------------------------------------------------------------------
    def _read(self, link: MavlinkLink) -> None:
        lock = self._lock
        failing = False
        labels: dict = {}
        fast = link.datagrams_available
        while not self._stop.is_set():
            try:
                items = link.recv_datagrams(timeout_s=0.05) if fast else link.recv(timeout_s=0.05)
                failing = False
            except (TelemetryError, OSError) as exc:
                self.stats.link_errors += 1
                if not failing and self.on_link_error is not None:
                    self.on_link_error(link.endpoint, exc)
                failing = True
                time.sleep(0.5)
                continue
            if not items:
                continue
            self._last_frame_mono = time.monotonic()
            if self.stats.origin_unix_s is None:
                self.stats.origin_unix_s = items[0][1]
            with lock:
                pending = self._pending  # swapped by the flusher under the lock
                if fast:
                    self._add_datagrams(items, pending, labels)
                else:
                    self._add_frames(items, pending, labels, link.endpoint)

    def _add_datagrams(self, items, pending: dict, labels: dict) -> None:
        """UDP: whole datagrams, split by vehicle from the frame headers (``split_datagram``)."""
        wanted = _FORWARDED_IDS
        st = self.stats
        for data, t_s, src in items:
            lab = labels.get(src)
            if lab is None:
                lab = labels[src] = source_label(src)
            t_us = int(round(t_s * 1e6))
            st.datagrams += 1
            for sysid, frames, tv in split_datagram(data, wanted):
                recs = pending.get(sysid)
                if recs is None:
                    recs = pending[sysid] = []
                recs.append((t_us, lab, frames, tv))

    def _add_frames(self, items, pending: dict, labels: dict, endpoint: str) -> None:
        """Streams (TCP, serial) and signed links: frames checked by the link's parser."""
        key = None
        frames = None
        for fr, t_s, src in items:
            # the frames of one read share (vehicle, arrival, sender): one record, one lookup
            k = (fr.sysid, t_s, src)
            if k != key:
                key = k
                lab = labels.get(src)
                if lab is None:
                    lab = labels[src] = source_label(src) if src is not None else endpoint
                recs = pending.get(fr.sysid)
                if recs is None:
                    recs = pending[fr.sysid] = []
                frames = []
                recs.append((int(round(t_s * 1e6)), lab, frames, None))
            frames.append(fr)
        self.stats.frames += len(items)

    # -- publishing (asyncio) ------------------------------------------------------------------
    async def _setup(self, js) -> None:
        await ensure_streams(js, self.settings)
        cfg = await bucket(js, S.CONFIG_BUCKET)
        try:
            await cfg.create("shards", str(self.n_shards).encode())
        except Exception:  # noqa: BLE001 - it exists: it must agree
            have = int((await cfg.get("shards")).value)
            if have != self.n_shards:
                raise BrokerError(f"the fleet on {self.url} has {have} shards; this ingest was given --shards "
                                  f"{self.n_shards} (every ingest of a fleet must use the same)") from None

    async def _flush(self, nc) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
        if not pending:
            return
        origin = self.stats.origin_unix_s or 0.0
        n = self.n_shards
        shards: dict[int, list] = {}
        sizes: dict[int, int] = {}
        vehicles: dict[int, int] = {}
        for sysid, recs in pending.items():
            shard = sysid % n
            rows = shards.get(shard)
            if rows is None:
                rows = shards[shard] = []
                sizes[shard] = vehicles[shard] = 0
            vehicles[shard] += 1
            for t_us, lab, frames, tv in recs:
                if tv is None:
                    tv, frames = _vehicle_clock(frames), b"".join([f.msgbuf for f in frames])
                rows.append((sysid, t_us, tv, lab, frames))
                sizes[shard] += len(frames)
                if sizes[shard] >= MAX_BATCH_BYTES:  # far below the broker's message size limit (1 MB)
                    await self._publish(nc, shard, origin, rows, vehicles[shard])
                    rows = shards[shard] = []
                    sizes[shard] = vehicles[shard] = 0
        for shard, rows in shards.items():
            if rows:
                await self._publish(nc, shard, origin, rows, vehicles[shard])

    async def _publish(self, nc, shard: int, origin: float, rows: list, n_vehicles: int) -> None:
        st = self.stats
        data = encode_batch(origin, rows)
        try:
            await nc.publish(S.frame_subject(shard), data)
        except Exception as exc:  # noqa: BLE001 - e.g. the outbound buffer is full during an outage
            st.dropped_batches += 1
            if st.dropped_batches == 1:
                log.warning("ingest: a batch could not be published (%s); such batches are counted", exc)
            return
        st.batches += 1
        st.vehicle_batches += n_vehicles
        st.bytes_published += len(data)
        st.vehicles.update(r[0] for r in rows)

    async def run(self, *, duration_s: float = 0.0, exit_on_idle_s: float = 0.0) -> IngestStats:
        """Publish until ``stop()``, ``duration_s`` (s, 0 = no limit) or ``exit_on_idle_s`` (s) without a
        frame once frames came (0 = keep waiting; before the first frame it waits for ever)."""
        nc = None
        js_holder: dict = {}

        async def _again():
            await self._setup(js_holder["js"])

        nc = await connect(self.url, name=self.name, on_reconnect=_again)
        js = js_holder["js"] = nc.jetstream()
        try:
            await self._setup(js)
            threads = [threading.Thread(target=self._read, args=(lk,), daemon=True, name=f"ingest {lk.endpoint}")
                       for lk in self.links]
            for t in threads:
                t.start()
            t0 = time.monotonic()
            self._last_frame_mono = t0
            next_flush = t0 + self.batch_s
            while not self._stop.is_set():
                await asyncio.sleep(max(0.0, next_flush - time.monotonic()))
                next_flush = max(next_flush + self.batch_s, time.monotonic())
                await self._flush(nc)
                now = time.monotonic()
                if duration_s > 0 and now - t0 >= duration_s:
                    break
                if exit_on_idle_s > 0 and (self.stats.frames or self.stats.datagrams) and now - self._last_frame_mono >= exit_on_idle_s:
                    break
            self._stop.set()
            for t in threads:
                t.join(timeout=2.0)
            await self._flush(nc)
            try:
                await nc.flush(timeout=5)
            except Exception as exc:  # noqa: BLE001 - broker gone at the end: say so
                log.warning("ingest: final flush failed: %s", exc)
        finally:
            try:
                await asyncio.wait_for(nc.close(), 5.0)
            except (Exception, asyncio.CancelledError) as exc:  # noqa: BLE001 - a broker too slow to say goodbye
                log.warning("ingest: closing the broker connection failed: %s", type(exc).__name__)
            for lk in self.links:
                lk.close()
        return self.stats
