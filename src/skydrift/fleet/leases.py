"""Shard leases: each shard is held by at most one worker at a time.

A lease is the key ``shard<N>`` of the ``skydrift_leases`` bucket, whose entries
expire ``ttl_s`` after their last write.  A worker takes a free shard with an atomic
*create* (fails when the key exists) and renews it with a compare-and-set *update*
on the revision it holds; a renewal that fails means the lease was lost.  A worker
that dies stops renewing, the key expires and another worker creates it.

Fencing: the holder treats its lease as valid only until ``sent + ttl_s * valid_fraction``
(0.9), where ``sent`` is when it *sent* its last successful write (before the server stored
it, so before the server's expiry clock started; the margin covers the time to finish the
batch being scored).  A worker cut off from the broker, or
paused (SIGSTOP, a stalled machine), therefore stops scoring the shard before anybody
else can take it, and drops what it receives afterwards.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from nats.js.errors import KeyWrongLastSequenceError, NotFoundError

from . import subjects as S

log = logging.getLogger(__name__)


@dataclass
class Lease:
    shard: int
    revision: int
    valid_until_mono: float


class Leases:
    """Take, renew, release shard leases in a key-value bucket (see the module docstring)."""

    def __init__(self, kv, worker: str, ttl_s: float, valid_fraction: float = 0.9) -> None:
        self.kv = kv
        self.worker = worker
        self.ttl_s = float(ttl_s)
        self.valid_s = self.ttl_s * float(valid_fraction)

    async def take(self, shard: int) -> Lease | None:
        """The lease of a free shard, None when another worker holds it."""
        sent = time.monotonic()
        try:
            rev = await self.kv.create(S.lease_key(shard), self.worker.encode())
        except (KeyWrongLastSequenceError, NotFoundError):
            return None
        except Exception as exc:  # noqa: BLE001 - the broker is unreachable: not taken
            log.debug("lease %d: take failed: %s", shard, exc)
            return None
        return Lease(shard, rev, sent + self.valid_s)

    async def renew(self, lease: Lease) -> bool:
        """Extend a held lease; False when it was lost (expired and taken, or deleted)."""
        sent = time.monotonic()
        try:
            lease.revision = await self.kv.update(S.lease_key(lease.shard), self.worker.encode(), last=lease.revision)
        except (KeyWrongLastSequenceError, NotFoundError):
            return False
        except Exception as exc:  # noqa: BLE001 - unreachable: keep it until its validity ends
            log.debug("lease %d: renewal failed: %s", lease.shard, exc)
            return time.monotonic() < lease.valid_until_mono
        lease.valid_until_mono = sent + self.valid_s
        return True

    async def release(self, lease: Lease) -> None:
        """Give a lease back now (so that another worker can take the shard at once)."""
        try:
            await self.kv.delete(S.lease_key(lease.shard), last=lease.revision)
        except Exception as exc:  # noqa: BLE001 - it then expires on its own
            log.debug("lease %d: release failed: %s", lease.shard, exc)
        lease.valid_until_mono = 0.0
