"""Connecting to NATS and declaring the fleet's JetStream streams and buckets (idempotent).

Every part (ingest, worker, warnings reader) declares what it uses on start and again after
each reconnection, so a broker that restarted with an empty store (memory storage, a new
server) is set up again without an operator.  nats-py is imported here: the fleet extra.
"""

from __future__ import annotations

import asyncio
import logging
from dataclasses import dataclass
from typing import Awaitable, Callable

import nats
from nats.js import api
from nats.js.errors import BadRequestError, NoStreamResponseError, ServiceUnavailableError

from ..errors import SkydriftError
from . import subjects as S

log = logging.getLogger(__name__)


class BrokerError(SkydriftError):
    """The broker cannot be used (not reachable, JetStream disabled, incompatible setup)."""


@dataclass(frozen=True)
class StreamSettings:
    """Retention of the fleet streams.

    frames_max_age_s : how long frame batches are kept (s): the longest a worker can be
        behind (takeover catch-up) and the longest replay a new owner could do.
    frames_storage : "file" or "memory" (memory: less broker CPU, lost on broker restart).
    warnings_max_age_s : how long warnings and events are kept (s).
    """

    frames_max_age_s: float = 120.0
    frames_max_bytes: int = 1 << 30
    frames_storage: str = "file"
    warnings_max_age_s: float = 30 * 86400.0


def _storage(name: str) -> api.StorageType:
    return api.StorageType.MEMORY if name == "memory" else api.StorageType.FILE


async def connect(url: str, *, name: str, on_reconnect: Callable[[], Awaitable[None]] | None = None,
                  connect_timeout_s: float = 5.0):
    """A NATS connection that reconnects for ever (every 0.25 s) and calls ``on_reconnect``."""
    async def _disconnected():
        log.info("%s: disconnected from %s", name, url)  # also on a normal close: not a warning

    async def _reconnected():
        log.warning("%s: reconnected to %s", name, url)
        if on_reconnect is not None:
            try:
                await on_reconnect()
            except Exception as exc:  # noqa: BLE001 - retried at the next reconnection / pass
                log.warning("%s: set-up after reconnection failed: %s", name, exc)

    async def _error(exc):
        log.info("%s: nats: %s", name, exc)

    try:
        # reconnect for ever once connected, but a broker that is not there at start is an error:
        # nats-py would retry the first connection for ever too, hence the time limit
        return await asyncio.wait_for(
            nats.connect(url, name=name, connect_timeout=connect_timeout_s, max_reconnect_attempts=-1,
                         reconnect_time_wait=0.25, allow_reconnect=True, disconnected_cb=_disconnected,
                         reconnected_cb=_reconnected, error_cb=_error, pending_size=64 << 20,
                         ping_interval=5, max_outstanding_pings=2),
            2 * connect_timeout_s)
    except (OSError, asyncio.TimeoutError, nats.errors.Error) as exc:
        why = str(exc) or (f"no answer within {2 * connect_timeout_s:g} s" if isinstance(exc, asyncio.TimeoutError)
                           else type(exc).__name__)
        raise BrokerError(f"cannot connect to NATS at {url}: {why} (is nats-server -js running?)") from exc


async def _ensure_stream(js, cfg: api.StreamConfig) -> None:
    try:
        await js.add_stream(cfg)
    except BadRequestError as exc:
        if "already in use" not in str(exc) and exc.err_code != 10058:
            raise
        await js.update_stream(cfg)


NO_JETSTREAM = (ServiceUnavailableError, NoStreamResponseError, nats.errors.NoRespondersError)
"""What nats-py raises when the broker answers but has no JetStream (``nats-server`` without ``-js``)."""


def _no_jetstream(exc: Exception) -> BrokerError:
    return BrokerError(f"the NATS broker has no JetStream ({type(exc).__name__}): start it with "
                       "`nats-server -js` (the fleet keeps its frames, warnings and leases in JetStream)")


async def ensure_streams(js, settings: StreamSettings = StreamSettings()) -> None:
    """Declare the frames, warnings and status streams and the buckets (no-op when present).

    Raises ``BrokerError`` when the broker has no JetStream."""
    try:
        await _declare_streams(js, settings)
    except NO_JETSTREAM as exc:
        raise _no_jetstream(exc) from exc


async def _declare_streams(js, settings: StreamSettings) -> None:
    await _ensure_stream(js, api.StreamConfig(
        name=S.FRAMES_STREAM, subjects=[f"{S.FRAMES_PREFIX}.>"], storage=_storage(settings.frames_storage),
        retention=api.RetentionPolicy.LIMITS, max_age=settings.frames_max_age_s, max_bytes=settings.frames_max_bytes,
        discard=api.DiscardPolicy.OLD, duplicate_window=1.0))
    await _ensure_stream(js, api.StreamConfig(
        name=S.WARNINGS_STREAM, subjects=[f"{S.WARNINGS_PREFIX}.>", f"{S.EVENTS_PREFIX}.>"],
        storage=api.StorageType.FILE, retention=api.RetentionPolicy.LIMITS, max_age=settings.warnings_max_age_s,
        duplicate_window=120.0))
    await _ensure_stream(js, api.StreamConfig(
        name=S.STATUS_STREAM, subjects=[f"{S.STATUS_PREFIX}.>"], storage=api.StorageType.FILE,
        retention=api.RetentionPolicy.LIMITS, max_msgs_per_subject=1, max_age=86400.0, duplicate_window=1.0))


async def bucket(js, name: str, *, ttl_s: float | None = None):
    """The key-value bucket ``name`` (created with ``ttl_s`` expiry when absent); ``BrokerError``
    when the broker has no JetStream."""
    try:
        try:
            return await js.key_value(name)
        except NO_JETSTREAM:
            raise
        except Exception:  # noqa: BLE001 - nats-py raises BucketNotFoundError / NotFoundError by version
            return await js.create_key_value(api.KeyValueConfig(bucket=name, history=1, ttl=ttl_s,
                                                                storage=api.StorageType.FILE))
    except NO_JETSTREAM as exc:
        raise _no_jetstream(exc) from exc
