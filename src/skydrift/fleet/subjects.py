"""Names on the broker: streams, subjects, key-value buckets, and the shard of a vehicle.

Frames: stream ``SKYDRIFT_FRAMES`` captures ``skydrift.frames.<shard>.batch``: the vehicles
are grouped in ``N`` shards (``shard = sysid mod N``; N is fixed per fleet and kept in the
``skydrift_config`` bucket, key ``shards``), and each flush of an ingest publishes one batch
per shard holding every vehicle of it (``envelope``).  A worker consumes a shard with one
filter ``skydrift.frames.<shard>.>``, so a vehicle is scored where its shard is held, and a
shard is held by one worker at a time (``leases``).

Results: stream ``SKYDRIFT_WARNINGS`` (file storage, durable) captures
``skydrift.warnings.<sysid>`` (one message per warning, JSON) and
``skydrift.events.<sysid>`` (link lost, takeover, ...).  Stream ``SKYDRIFT_STATUS``
keeps the latest ``skydrift.status.<sysid>`` of each vehicle (one message per subject).

Buckets: ``skydrift_leases`` (shard -> worker, expiring), ``skydrift_checkpoints``
(shard -> last frame sequence scored), ``skydrift_workers`` (live workers, expiring),
``skydrift_config``.
"""

from __future__ import annotations

FRAMES_STREAM = "SKYDRIFT_FRAMES"
WARNINGS_STREAM = "SKYDRIFT_WARNINGS"
STATUS_STREAM = "SKYDRIFT_STATUS"
FRAMES_PREFIX = "skydrift.frames"
WARNINGS_PREFIX = "skydrift.warnings"
EVENTS_PREFIX = "skydrift.events"
STATUS_PREFIX = "skydrift.status"
LEASES_BUCKET = "skydrift_leases"
CHECKPOINTS_BUCKET = "skydrift_checkpoints"
WORKERS_BUCKET = "skydrift_workers"
CONFIG_BUCKET = "skydrift_config"
DEFAULT_SHARDS = 16
MAX_SHARDS = 256


def shard_of(sysid: int, n_shards: int) -> int:
    """The shard (0..n_shards-1) of a MAVLink system id."""
    return int(sysid) % int(n_shards)


def frame_subject(shard: int) -> str:
    """Subject of one shard's frame batches (every vehicle of the shard in each)."""
    return f"{FRAMES_PREFIX}.{shard}.batch"


def shard_filter(shard: int) -> str:
    """Filter subject of every vehicle of one shard."""
    return f"{FRAMES_PREFIX}.{shard}.>"


def warning_subject(sysid: int) -> str:
    return f"{WARNINGS_PREFIX}.{sysid}"


def event_subject(sysid: int | None) -> str:
    return f"{EVENTS_PREFIX}.{'fleet' if sysid is None else sysid}"


def status_subject(sysid: int) -> str:
    return f"{STATUS_PREFIX}.{sysid}"


def lease_key(shard: int) -> str:
    return f"shard{shard}"
