"""What the live monitor hands to its sinks: warnings and immutable status snapshots.

Sinks never receive the ``Monitor``: a ``StatusSnapshot`` is a frozen copy of
what a status display needs, so a sink can neither change the monitor nor see
it half-updated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class MonitorWarning:
    """One early warning of one vehicle.

    Attributes
    ----------
    sysid : MAVLink system id of the vehicle.
    event : the detector's ``WarningEvent`` (``t_s`` on the monitor clock: s since the
        first message received; ``t_boot_s`` on the vehicle clock).
    t_arrival_unix_s : arrival time of the message that completed the warning sample (s, UNIX).
    latency_s : from that arrival to the warning being raised (s).
    """

    sysid: int
    event: Any
    t_arrival_unix_s: float
    latency_s: float

    def to_dict(self) -> dict:
        """JSON-ready dict: ``sysid`` plus the event's fields (``t_s``, ``sd``, ``threshold``, ...)."""
        d = {"sysid": self.sysid}
        d.update(self.event.to_dict())
        d["t_unix_s"] = self.t_arrival_unix_s
        d["latency_ms"] = round(1e3 * self.latency_s, 3)
        return d


@dataclass(frozen=True)
class StatusSnapshot:
    """The monitor's status at one instant (immutable; see ``Monitor.snapshot``).

    Attributes
    ----------
    t_unix_s : when it was taken (s, UNIX).
    latency_p99_ms : p99 arrival-to-result latency of the recent samples (ms), NaN before any.
    vehicles : one dict per vehicle: ``sysid, state, sd, threshold, samples, warnings, link,
        notes, last_warning`` (the last warning's ``to_dict()`` or None) and
        ``not_scored_reason`` (str or None).
    also_heard : system ids that sent an autopilot heartbeat but are not followed.
    """

    t_unix_s: float
    latency_p99_ms: float
    vehicles: tuple[dict, ...]
    also_heard: tuple[int, ...] = ()
