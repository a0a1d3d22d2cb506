"""What a worker's monitors hand over for the broker: a ``live`` sink that only queues.

``ResultQueue`` is an ordinary monitor sink (it never reaches back into the monitor);
the worker's publishing task drains it: warnings go to JetStream with an
acknowledgement and stay queued until the broker acknowledged them; events and the
latest status rows are published as they come.
"""

from __future__ import annotations

from collections import deque

from ..live.sinks import BaseSink
from ..live.snapshot import MonitorWarning, StatusSnapshot


def warning_id(d: dict) -> str:
    """The broker de-duplication id of a warning (``Nats-Msg-Id``): the vehicle, the arrival time of
    the frame that completed the warning sample and its vehicle clock — the same whichever worker
    scored it, so a re-scored or re-sent warning is stored once."""
    tb = d.get("t_boot_s")
    tb_us = int(round(tb * 1e6)) if isinstance(tb, (int, float)) and tb == tb else -1
    return f"w-{d['sysid']}-{int(round(float(d.get('t_unix_s') or 0.0) * 1e6))}-{tb_us}"


class ResultQueue(BaseSink):
    """Queue warnings, events and status rows of one worker's monitors (see the module docstring)."""

    def __init__(self, worker: str, shard_of) -> None:
        self.worker = worker
        self._shard_of = shard_of
        self.warnings: deque[dict] = deque()
        self.events: deque[dict] = deque()
        self.status: dict[int, dict] = {}

    def on_warning(self, warning: MonitorWarning) -> None:
        d = warning.to_dict()
        d["worker"] = self.worker
        d["shard"] = self._shard_of(warning.sysid)
        d["id"] = warning_id(d)
        self.warnings.append(d)

    def on_event(self, kind: str, sysid: int | None, text: str) -> None:
        self.events.append({"kind": kind, "sysid": sysid, "text": text, "worker": self.worker})

    def on_status(self, snapshot: StatusSnapshot) -> None:
        for row in snapshot.vehicles:
            r = dict(row)
            r["worker"] = self.worker
            r["t_unix_s"] = snapshot.t_unix_s
            self.status[int(r["sysid"])] = r
