"""The live monitor: MAVLink messages in, early warnings out, one pipeline per vehicle.

``Monitor.update(msg, t_arrival_s, source)`` is fed every message of a link
with its arrival time and its sender (``source``: the link address).  A
vehicle pipeline — ``MavlinkAligner`` + airborne gate + rate check +
``StabilityDriftDetector`` (paper, "Early warning architecture") — is created
only for a system that sent a valid autopilot HEARTBEAT.  With
``follow_one`` (the CLI's default without ``--sysid``) only the autopilot that
actually sends the state stream is followed; other autopilots are reported as
"also heard" and never scored or commanded.  A second sender using a followed
vehicle's system id from another address is reported once as a conflict, its
messages counted and dropped; scoring of the real vehicle goes on.  Once the
vehicle's own sender has been silent for ``link_timeout_s`` (its link lost), a
new sender of that system id is the vehicle back on another address: scoring
follows it (``source_changed``).

Same semantics as ``skydrift analyze`` on the recording: the aligner is fed
the messages the log reader feeds it (``alignment.streams``), the airborne
rule is the same (``alignment.airborne``, vehicle clock), the detector's
window and persistence run on the vehicle clock, and a stream the profile
cannot score (rate, vehicle type: ``alignment.rate``) is reported loudly and
repeatedly instead of scoring nothing quietly.  Arrival time is used only for
latency and link loss; a warning's ``t_s`` is seconds since the first message
the monitor received (the recorded tlog's clock).

Robustness: nothing a vehicle sends can stop the monitor.  Errors inside one
vehicle's pipeline are counted and logged once per kind; link loss (no message
from a vehicle for ``link_timeout_s``) is reported, and the resumption reports
the gap (the aligner starts a new segment, so the SD window restarts rather
than bridging it); a vehicle reboot (its ``time_boot_ms`` clock going back) is
reported and counted.  Sinks get warnings, events and ``StatusSnapshot``s.
"""

from __future__ import annotations

import logging
import math
import time
from array import array
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Hashable, Iterable, Sequence

import numpy as np

from ..alignment.airborne import AirborneGate, in_air_flag
from ..alignment.mavlink import MavlinkAligner
from ..alignment.rate import RateMeter, not_scored_reason
from ..alignment.streams import IMU_TYPES, POSITION_TYPES, STATE_STREAM, FeedFilter
from ..detector import StabilityDriftDetector
from ..errors import ProfileMismatchError
from ..telemetry.link import is_vehicle_heartbeat
from ..telemetry.mavlink_frames import RawFrame
from .sinks import Sink
from .snapshot import MonitorWarning, StatusSnapshot

__all__ = ["Monitor", "MonitorWarning", "MonitorStats", "VehicleStats", "StatusSnapshot", "AirborneGate"]

log = logging.getLogger(__name__)

_MAX_LATENCIES = 2_000_000
_EPOCH_STRIDE = 1 << 32
_MAX_ALIGNER_ROWS = 0
_MAX_PENDING_SYSTEMS = 255  # every MAVLink system id: memory is bounded by the id space
_MAX_PENDING_MESSAGES = 256  # > 1 s of a 50 Hz vehicle before its 1 Hz heartbeat
_GROUP_STREAMS = {
    "specific_force": "accelerometer: " + " or ".join(IMU_TYPES),
    "angular_rate": "gyroscope: " + " or ".join(IMU_TYPES),
    "motor_balance": "motor outputs: SERVO_OUTPUT_RAW or ACTUATOR_OUTPUT_STATUS",
    "timing": "the vehicle clock",
}
"""What each sensor group reads from a MAVLink link (for the absent-group report)."""
NOT_SCORED_REPEAT_S = 5.0
"""A vehicle that cannot be scored is reported again this often (s)."""


@dataclass
class VehicleStats:
    """Counters of one vehicle's pipeline."""

    messages: int = 0
    samples: int = 0
    skipped_ground: int = 0
    warnings: int = 0
    errors: int = 0
    link_losses: int = 0
    reboots: int = 0
    conflicts: int = 0
    replayed: int = 0
    gaps_s: list = field(default_factory=list)


class _Vehicle:
    """One vehicle's pipeline and state (internal)."""

    __slots__ = (
        "sysid", "aligner", "detector", "stats", "first_arrival_s", "last_arrival_s",
        "lost", "mav_type", "autopilot", "compid", "source", "streams_checked", "waiting_said", "missing",
        "error_kinds", "notes", "not_scored", "not_scored_reported_s", "gate", "feed", "rate", "last_warning",
        "followed", "rate_judged", "absent_groups", "segment_key", "segment_ordinal", "last_t_s", "last_t_boot_s",
    )

    def __init__(self, sysid: int, aligner, detector, t_arrival_s: float) -> None:
        self.sysid = sysid
        self.aligner = aligner
        self.detector = detector
        self.stats = VehicleStats()
        self.first_arrival_s = t_arrival_s
        self.last_arrival_s = t_arrival_s
        self.lost = False
        self.mav_type: int | None = None
        self.autopilot: int | None = None
        self.compid: int | None = None
        self.source: Hashable | None = None
        self.streams_checked = False
        self.waiting_said = False  # a candidate's wait for its state stream was reported
        self.missing: list[str] = []
        self.error_kinds: set[str] = set()
        self.notes = ""
        self.not_scored: str | None = None
        self.not_scored_reported_s = -math.inf
        self.gate: AirborneGate | None = None
        self.feed = FeedFilter()
        self.rate = RateMeter()
        self.last_warning: dict | None = None
        self.followed = True
        self.rate_judged = False
        self.absent_groups: tuple[str, ...] = ()  # as last reported (``_check_groups``)
        # the scored samples' segment id (aligner segment and airborne stretch) and its ordinal: 0 for
        # the first gap-free scored stretch, +1 at each break, as ``SampleArrays.select`` numbers a log's
        self.segment_key: int | None = None
        self.segment_ordinal = -1
        # the last scored sample's clocks (s: arrival since the first message; vehicle since boot)
        self.last_t_s = math.nan
        self.last_t_boot_s = math.nan


@dataclass(frozen=True)
class MonitorStats:
    """A snapshot of the monitor's counters and latency (see ``Monitor.stats``).

    ``latency_*_ms``: time from a message's arrival to the detector result for the
    sample it completed (ms), over all samples so far; NaN before the first sample.
    """

    messages: int
    samples: int
    warnings: int
    errors: int
    ignored_messages: int
    vehicles: dict[int, dict]
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    duration_s: float

    def to_dict(self) -> dict:
        """Plain dict (for JSON)."""
        return {
            "messages": self.messages,
            "samples": self.samples,
            "warnings": self.warnings,
            "errors": self.errors,
            "ignored_messages": self.ignored_messages,
            "vehicles": {str(k): v for k, v in self.vehicles.items()},
            "latency_p50_ms": self.latency_p50_ms,
            "latency_p99_ms": self.latency_p99_ms,
            "latency_max_ms": self.latency_max_ms,
            "duration_s": self.duration_s,
        }


def _default_aligner_factory(sysid: int, t0_s: float, compid: int):
    return MavlinkAligner(sysid=sysid, t0_s=t0_s, compid=compid)


def _default_detector_factory(profile):
    return StabilityDriftDetector(profile)


class Monitor:
    """Route a MAVLink stream to one aligner + detector per vehicle and fan out warnings.

    Parameters
    ----------
    profile : VehicleProfile
        Calibrated profile applied to every monitored vehicle.
    vehicles : iterable of int, optional
        System ids to monitor; None monitors every system that sends a valid
        autopilot HEARTBEAT (several vehicles on one link, one detector each).
    sinks : sequence of Sink
        Where warnings, events and status snapshots go.
    follow_one : bool
        With ``vehicles=None``: follow only the first autopilot that sends the state
        stream (``LOCAL_POSITION_NED``); other autopilots are reported as also heard.
    link_timeout_s : float
        No message from a vehicle for this long is a link loss (s).
    startup_grace_s : float
        After a vehicle's first message, its missing required streams are reported
        once this much time has passed (s).
    aligner_factory, detector_factory : callable, optional
        ``aligner_factory(sysid, t0_s, compid)`` (``t0_s``: arrival time of the monitor's first
        message, the origin of ``Sample.t_s``; ``compid``: the component of the autopilot
        heartbeat that made the vehicle) and ``detector_factory(profile)``; default
        ``MavlinkAligner(sysid=sysid, t0_s=t0_s, compid=compid)`` and ``StabilityDriftDetector(profile)``.
    airborne_only : bool
        Score only airborne samples, with the rule ``skydrift analyze`` applies to
        logs (``alignment.airborne``); False scores every aligned sample.
    clock : callable
        Wall clock (s, UNIX) used for latency; the arrival times must be on it.
    origin_unix_s : float, optional
        The origin of ``t_s`` (s, UNIX) when it is known beforehand (a fleet worker: the
        arrival time of the ingest's first message, so that every worker that scores a
        vehicle reports ``t_s`` on the same clock); default the first message's arrival.
    """

    def __init__(
        self,
        profile,
        vehicles: Iterable[int] | None = None,
        sinks: Sequence[Sink] = (),
        *,
        follow_one: bool = False,
        link_timeout_s: float = 2.0,
        startup_grace_s: float = 3.0,
        aligner_factory: Callable[[int, float], Any] | None = None,
        detector_factory: Callable[[Any], Any] | None = None,
        airborne_only: bool = True,
        clock: Callable[[], float] = time.time,
        origin_unix_s: float | None = None,
    ) -> None:
        self.profile = profile
        self._origin = None if origin_unix_s is None else float(origin_unix_s)
        self.selected: frozenset[int] | None = None if vehicles is None else frozenset(int(v) for v in vehicles)
        self.follow_one = bool(follow_one) and self.selected is None
        self.sinks = list(sinks)
        self.link_timeout_s = float(link_timeout_s)
        self.startup_grace_s = float(startup_grace_s)
        self._aligner_factory = aligner_factory or _default_aligner_factory
        self._detector_factory = detector_factory or _default_detector_factory
        self._clock = clock
        self.airborne_only = bool(airborne_only)
        #: appended to the missing-streams report (e.g. what was requested)
        self.missing_hint = ""
        #: True while feeding a replay of what was already scored elsewhere (a fleet worker warming
        #: up a vehicle it took over): the pipelines advance, but their samples are counted as
        #: ``replayed`` only (no latency), and neither their warnings nor their events (a new vehicle,
        #: a stream absent, ...: the previous owner reported them when it scored those messages) go
        #: to a sink, but for errors (this monitor's own); the events are logged
        self.replaying = False
        self.reset()

    def reset(self) -> None:
        """Forget every vehicle, counter and the clock origin."""
        self._vehicles: dict[int, _Vehicle] = {}
        self._ignored: set[int] = set()
        self._pending: dict[int, deque] = {}  # sysid -> messages received before its heartbeat
        self._also_heard: dict[int, int] = {}  # sysid -> MAV_TYPE of autopilots not followed
        self._followed: int | None = None
        self._t0: float | None = self._origin
        self._t_last: float | None = None
        self._messages = 0
        self._ignored_messages = 0
        self._conflict_messages = 0
        self._errors = 0
        self._latencies = array("d")
        self._lat_next = 0  # ring position once the latency record is full
        # sysid -> message ids its pipeline no longer takes (followed vehicles only); the same dict
        # for the monitor's whole life, since a link reads it at every frame (``refused_by_sysid``)
        refused = getattr(self, "_refused_by_sysid", None)
        if refused is None:
            self._refused_by_sysid: dict[int, frozenset[int]] = {}
        else:
            refused.clear()

    # -- properties ---------------------------------------------------------------------------------
    @property
    def t0_unix_s(self) -> float | None:
        """Arrival time of the first message (s, UNIX): the origin of ``t_s``."""
        return self._t0

    @property
    def vehicle_ids(self) -> list[int]:
        """System ids being scored (valid autopilot heartbeat; followed), in order of appearance."""
        return [sid for sid, v in self._vehicles.items() if v.followed]

    def is_silent(self, sysid: int, t_s: float) -> bool:
        """Whether a known vehicle has sent nothing for more than ``link_timeout_s`` at ``t_s`` (s,
        UNIX, the arrival clock): its link is lost or would be judged so; False for an unknown one."""
        v = self._vehicles.get(sysid)
        return v is not None and self._silent(v, t_s)

    def _silent(self, v: _Vehicle, t_s: float) -> bool:
        """The one link-loss rule: no message from ``v`` for more than ``link_timeout_s`` at ``t_s``."""
        return t_s - v.last_arrival_s > self.link_timeout_s

    @property
    def also_heard(self) -> dict[int, int]:
        """Autopilots heard but not followed: sysid -> MAV_TYPE."""
        return dict(self._also_heard)

    def detector(self, sysid: int):
        """The detector of one vehicle (KeyError if unknown)."""
        return self._vehicles[sysid].detector

    def aligner(self, sysid: int):
        """The aligner of one vehicle (KeyError if unknown)."""
        return self._vehicles[sysid].aligner

    def autopilot_of(self, sysid: int) -> int | None:
        """MAV_AUTOPILOT of a vehicle from its HEARTBEAT (None if not heard yet)."""
        v = self._vehicles.get(sysid)
        return None if v is None else v.autopilot

    def compid_of(self, sysid: int) -> int | None:
        """Component id of a vehicle's autopilot (from its HEARTBEAT; None if not heard yet)."""
        v = self._vehicles.get(sysid)
        return None if v is None else v.compid

    def not_scored_reason(self, sysid: int) -> str | None:
        """Why a vehicle is not scored (None when it is)."""
        return self._vehicles[sysid].not_scored

    def recent_latency_p99_ms(self, n: int = 5000) -> float:
        """p99 arrival-to-result latency of the last ``n`` samples (ms), NaN before any (cheap: for status displays)."""
        lat = np.frombuffer(self._latencies, dtype=np.float64)
        if not lat.size:
            return float("nan")
        if lat.size < _MAX_LATENCIES:
            recent = lat[-n:]
        else:
            j = self._lat_next
            recent = np.concatenate((lat[max(0, j - n) : j], lat[lat.size - max(0, n - j) :])) if j < n else lat[j - n : j]
        return float(np.percentile(recent, 99) * 1e3)

    def latencies_s(self) -> np.ndarray:
        """Arrival-to-result latency of each sample so far, the most recent 2 million at most (s)."""
        return np.frombuffer(self._latencies, dtype=np.float64).copy()

    @property
    def stats(self) -> MonitorStats:
        """Counters, per-vehicle counters and the latency percentiles so far."""
        lat = np.frombuffer(self._latencies, dtype=np.float64)
        if lat.size:
            p50, p99 = np.percentile(lat, [50, 99]) * 1e3
            pmax = float(lat.max()) * 1e3
        else:
            p50 = p99 = pmax = float("nan")
        per = {}
        for sid, v in self._vehicles.items():
            d = dict(v.stats.__dict__)
            d["gaps_s"] = list(v.stats.gaps_s)
            d["missing_streams"] = list(v.missing)
            d["absent_groups"] = list(v.absent_groups)
            d["not_scored_reason"] = v.not_scored
            per[sid] = d
        dur = (self._t_last - self._t0) if self._t0 is not None and self._t_last is not None else 0.0
        return MonitorStats(
            messages=self._messages,
            samples=sum(v.stats.samples for v in self._vehicles.values()),
            warnings=sum(v.stats.warnings for v in self._vehicles.values()),
            errors=self._errors,
            ignored_messages=self._ignored_messages,
            vehicles=per,
            latency_p50_ms=float(p50),
            latency_p99_ms=float(p99),
            latency_max_ms=float(pmax),
            duration_s=float(dur),
        )

    def vehicle_status(self) -> list[dict]:
        """One row per followed vehicle: sysid, t_s and t_boot_s (the last scored sample's clocks), state, sd, threshold (the paper rule's SD and T), rule,
        test, statistic, limit, alarm_ratio (the test nearest to firing, its value and level, their
        ratio: ``Detector.deciding``), group (``Detector.leading_group``), samples, warnings, link, notes,
        last_warning, not_scored_reason."""
        rows = []
        for sid, v in self._vehicles.items():
            if not v.followed:
                continue
            det = v.detector
            sd = _float_attr(det, "sd")
            thr = _float_attr(det, "threshold")
            if v.not_scored:
                state = "NOT SCORED"
            elif bool(getattr(det, "in_warning", False)):
                state = "WARNING"
            elif v.gate is not None and v.gate.skipping:
                state = "on ground"
            elif not math.isfinite(sd):
                state = "warming up"
            else:
                state = "ok"
            notes = v.notes
            if v.missing:
                notes = (notes + " " if notes else "") + "missing: " + ",".join(v.missing)
            if v.absent_groups:
                notes = (notes + " " if notes else "") + "not scored: " + ",".join(v.absent_groups)
            rows.append(
                {
                    "sysid": sid,
                    "t_s": v.last_t_s,
                    "t_boot_s": v.last_t_boot_s,
                    "state": state,
                    "sd": sd,
                    "threshold": thr,
                    "rule": str(getattr(det, "rule", "")),
                    **_deciding(det),
                    "samples": v.stats.samples,
                    "warnings": v.stats.warnings,
                    "link": "LOST" if v.lost else "ok",
                    "notes": notes,
                    "last_warning": None if v.last_warning is None else dict(v.last_warning),
                    "not_scored_reason": v.not_scored,
                }
            )
        return rows

    def snapshot(self, now_s: float | None = None) -> StatusSnapshot:
        """An immutable status snapshot for the sinks (see ``StatusSnapshot``)."""
        return StatusSnapshot(
            t_unix_s=self._clock() if now_s is None else float(now_s),
            latency_p99_ms=self.recent_latency_p99_ms(),
            vehicles=tuple(self.vehicle_status()),
            also_heard=tuple(self._also_heard),
        )

    def publish_status(self, now_s: float | None = None) -> StatusSnapshot:
        """Take a snapshot and hand it to every sink's ``on_status``; returns it."""
        snap = self.snapshot(now_s)
        for sink in self.sinks:
            try:
                sink.on_status(snap)
            except Exception as exc:  # noqa: BLE001 - a failing sink must not stop the monitor
                self._errors += 1
                log.warning("status sink %s failed: %s", type(sink).__name__, exc)
        return snap

    def forget(self, sysid: int) -> None:
        """Drop one vehicle's pipeline and held messages (its counters leave ``stats``); a later
        HEARTBEAT starts a new pipeline.  For a fleet worker that hands the vehicle to another."""
        self._vehicles.pop(sysid, None)
        self._refused_by_sysid.pop(sysid, None)
        self._pending.pop(sysid, None)
        self._ignored.discard(sysid)
        self._also_heard.pop(sysid, None)
        if self._followed == sysid:
            self._followed = None

    # -- streaming ---------------------------------------------------------------------------------
    def update(self, msg, t_arrival_s: float, source: Hashable | None = None) -> list[MonitorWarning]:
        """Feed one message received at ``t_arrival_s`` (s, UNIX) from ``source`` (the sender's
        link address, None if unknown); return the warnings it caused."""
        if type(msg) is RawFrame:  # left undecoded on ``refused_by_sysid`` (its vehicle is known): counted there
            self.refused(msg, t_arrival_s, source)
            return []
        if self._t0 is None:
            self._t0 = t_arrival_s
        self._t_last = t_arrival_s
        self._messages += 1
        try:
            mtype = msg._type  # what pymavlink's get_type() and get_srcSystem() return, without the calls
            sysid = msg._header.srcSystem
        except AttributeError:
            mtype = msg.get_type()
            sysid = msg.get_srcSystem()
        v = self._vehicles.get(sysid)
        if v is None:
            v = self._new_vehicle(sysid, msg, mtype, t_arrival_s, source)
            if v is None:
                if mtype != "HEARTBEAT" and sysid not in self._ignored:
                    self._hold(sysid, msg, mtype, t_arrival_s, source)
                else:
                    self._ignored_messages += 1
                return []
            held = self._pending.pop(sysid, None)
            if held:
                # what this system sent just before its heartbeat, so that no cycle is lost
                out: list[MonitorWarning] = []
                for hm, ht, hs, htype in held:
                    out += self._route(v, hm, htype, ht, hs)
                return out + self._route(v, msg, mtype, t_arrival_s, source)
        return self._route(v, msg, mtype, t_arrival_s, source)

    def update_record(self, sysid: int, msgs: list, t_arrival_s: float, source: Hashable | None = None) -> list[MonitorWarning]:
        """Feed what one read brought from one vehicle: ``msgs`` (decoded messages, or ``RawFrame``
        of ``refused_ids(sysid)``), every one with system id ``sysid``, all received at
        ``t_arrival_s`` (s, UNIX) from ``source``; return the warnings they caused.

        The same as ``update`` on each message in turn (a test holds the two equal); for a
        followed vehicle on its own sender the per-read bookkeeping (link activity, sender check,
        the refused frames' counts) is done once instead of once per message.
        """
        v = self._vehicles.get(sysid)
        if (v is None or not v.followed or self._t0 is None
                or (source is not None and v.source is not None and source != v.source)):
            out: list[MonitorWarning] = []
            for m in msgs:
                out += self.update(m, t_arrival_s, source)
            return out
        if not msgs:
            return []
        n = len(msgs)
        self._t_last = t_arrival_s
        self._messages += n
        self._heard(v, t_arrival_s, n)
        out = []
        feed = self._feed
        for m in msgs:
            if type(m) is RawFrame:
                continue  # a refused stream: counted above, as ``refused`` counts it
            try:
                mtype = m._type
            except AttributeError:
                mtype = m.get_type()
            out += feed(v, m, mtype, t_arrival_s)
        return out

    def decision_statistic(self, sysid: int) -> float:
        """The decision statistic of a vehicle's detector (``statistic``: the default rule's CUSUM),
        NaN when unknown or not yet defined."""
        v = self._vehicles.get(sysid)
        return math.nan if v is None else _float_attr(v.detector, "statistic")

    def refused_ids(self, sysid: int) -> frozenset[int]:
        """MAVLink message ids that a vehicle's pipeline no longer takes (the fallback streams whose
        primary it receives: ``alignment.streams.FeedFilter``): a decoder may hand them over
        undecoded to ``refused``, which counts them as ``update`` would.  Empty for a vehicle
        that is not followed yet."""
        v = self._vehicles.get(sysid)
        if v is None or not v.followed:
            return frozenset()
        return v.feed.refused_ids

    @property
    def refused_by_sysid(self) -> dict[int, frozenset[int]]:
        """``refused_ids`` of every followed vehicle that refuses any, as one live dict (kept up to
        date by the monitor, never replaced): hand it to a decoder once (``MavlinkLink.skip_undecoded``)
        and feed the ``RawFrame`` objects it then returns to ``update`` like any message."""
        return self._refused_by_sysid

    def refused(self, frame, t_arrival_s: float, source: Hashable | None = None) -> None:
        """Count an undecoded frame (``RawFrame``) of one of ``refused_ids(frame.sysid)`` exactly as
        ``update`` counts the decoded message (link activity, conflicts), without decoding it."""
        self._t_last = t_arrival_s
        self._messages += 1
        v = self._vehicles.get(frame.sysid)
        if v is None or not v.followed:
            self._ignored_messages += 1  # cannot happen for ids from ``refused_ids``; counted, never fatal
            return
        if not self._own_source(v, source, t_arrival_s, FeedFilter.type_of(frame.msgid)):
            return
        self._heard(v, t_arrival_s)

    def _hold(self, sysid: int, msg, mtype: str, t_arrival_s: float, source: Hashable | None) -> None:
        """Keep a few messages of a system not known yet (bounded: bytes alone never grow memory)."""
        q = self._pending.get(sysid)
        if q is None:
            if len(self._pending) >= _MAX_PENDING_SYSTEMS:
                self._ignored_messages += len(self._pending.pop(next(iter(self._pending))))
            q = self._pending[sysid] = deque(maxlen=_MAX_PENDING_MESSAGES)
        if len(q) == q.maxlen:
            self._ignored_messages += 1
        q.append((msg, t_arrival_s, source, mtype))

    def _route(self, v: _Vehicle, msg, mtype: str, t_arrival_s: float, source: Hashable | None) -> list[MonitorWarning]:
        if not self._own_source(v, source, t_arrival_s, mtype):
            return []
        if not v.followed:
            # its sender's link activity, which ``_own_source`` judges the next sender by: a
            # candidate that sends heartbeats is not silent, and another sender of its system id
            # is a conflict, not the vehicle back on another address
            v.last_arrival_s = t_arrival_s
            if not (self.follow_one and self._followed is None):
                self._ignored_messages += 1
                return []
            if mtype in POSITION_TYPES:
                self._follow(v)  # the first autopilot that sends the state stream
            else:
                # A candidate: its aligner keeps the attitude / control that precede its first
                # state message (no sample can come out of them), so that nothing is lost.
                if mtype == "HEARTBEAT" or v.feed.accept(mtype):
                    try:
                        v.aligner.update(msg, t_arrival_s)
                    except Exception as exc:  # noqa: BLE001
                        self._error(v, "aligner", exc)
                return []
        self._heard(v, t_arrival_s)
        return self._feed(v, msg, mtype, t_arrival_s)

    def _heard(self, v: _Vehicle, t_arrival_s: float, n: int = 1) -> None:
        """Link activity of a followed vehicle: ``n`` messages from its own sender at ``t_arrival_s``."""
        v.stats.messages += n
        if v.lost:
            self._resumed(v, t_arrival_s)
        v.last_arrival_s = t_arrival_s

    def _feed(self, v: _Vehicle, msg, mtype: str, t_arrival_s: float) -> list[MonitorWarning]:
        """One decoded message of a followed vehicle, its link activity counted: heartbeat, the feed
        filter, the aligner, and the samples it completes through the detector."""
        if mtype == "HEARTBEAT":
            self._heartbeat(v, msg)
        if not v.feed.accept(mtype):
            return []
        try:
            samples = v.aligner.update(msg, t_arrival_s)
        except Exception as exc:  # noqa: BLE001 - one bad message must not stop the monitor
            self._error(v, "aligner", exc)
            return []
        if not samples:
            return []
        return self._process(v, samples, t_arrival_s)

    def _process(self, v: _Vehicle, samples, t_arrival_s: float) -> list[MonitorWarning]:
        out: list[MonitorWarning] = []
        det = v.detector
        lat = self._latencies
        clock = self._clock
        gate = v.gate
        rows = getattr(v.aligner, "rows", None)
        rows = rows[len(rows) - len(samples):] if isinstance(rows, list) and len(rows) >= len(samples) else None
        for k, s in enumerate(samples):
            tb = s.t_boot_s if s.t_boot_s == s.t_boot_s else s.t_s
            v.rate.update(tb)
            if not v.rate_judged and v.rate.rate_hz == v.rate.rate_hz:
                v.rate_judged = True
                self._judge_rate(v)
            if v.not_scored is not None:
                continue
            if gate is not None:
                if rows is not None:  # the landed / armed state the sample was aligned with, as a log replay
                    landed, armed = rows[k][25], rows[k][26]
                else:
                    landed = getattr(v.aligner, "landed_state", None)
                    armed = getattr(v.aligner, "armed", None)
                    landed = -1 if landed is None else landed
                    armed = -1 if armed is None else int(armed)
                in_air = in_air_flag(landed)
                stretch = gate.update(tb, s.thrust, in_air, armed)
                if stretch is None:
                    if self.replaying:
                        v.stats.replayed += 1
                    else:
                        v.stats.skipped_ground += 1
                    continue
                # Changes whenever the aligner's segment or the airborne stretch changes (all the
                # detector looks at); the aligner's own id in the first stretch (no new Sample).
                seg = s.segment + _EPOCH_STRIDE * stretch
                if seg != s.segment:
                    s = replace(s, segment=seg)
            if s.segment != v.segment_key:  # the ordinal a warning reports: as a replay numbers its segments
                v.segment_key = s.segment
                v.segment_ordinal += 1
            try:
                ev = det.update(s)
            except ProfileMismatchError as exc:
                # the detector's own check of the stream (e.g. rate within gap-free stretches)
                self._set_not_scored(v, f"not scored: {exc}")
                break
            except Exception as exc:  # noqa: BLE001
                self._error(v, "detector", exc)
                continue
            if self.replaying:
                v.stats.replayed += 1
                continue
            v.stats.samples += 1
            v.last_t_s, v.last_t_boot_s = float(s.t_s), float(s.t_boot_s)
            now = clock()
            if len(lat) < _MAX_LATENCIES:
                lat.append(now - t_arrival_s)
            else:  # keep the most recent ones
                lat[self._lat_next] = now - t_arrival_s
                self._lat_next = (self._lat_next + 1) % _MAX_LATENCIES
            if ev is not None:
                if ev.segment != v.segment_ordinal:
                    ev = replace(ev, segment=v.segment_ordinal)
                w = MonitorWarning(v.sysid, ev, t_arrival_s, now - t_arrival_s)
                v.stats.warnings += 1
                v.last_warning = w.to_dict()
                out.append(w)
                for sink in self.sinks:
                    try:
                        sink.on_warning(w)
                    except Exception as exc:  # noqa: BLE001 - a failing sink must not stop the others
                        self._error(v, f"sink {type(sink).__name__}", exc)
        return out

    def _judge_rate(self, v: _Vehicle) -> None:
        reason = not_scored_reason(self.profile, stream=STATE_STREAM, rate_hz=v.rate.rate_hz)
        if reason is not None:
            self._set_not_scored(v, reason)

    def _set_not_scored(self, v: _Vehicle, reason: str) -> None:
        if v.not_scored is not None:
            return
        v.not_scored = reason  # said loudly (event, status, summary), not counted as an error: nothing failed
        v.notes = "not scored"
        v.not_scored_reported_s = self._t_last if self._t_last is not None else self._clock()
        self._event("not_scored", v.sysid, reason)

    def flush(self) -> list[MonitorWarning]:
        """End of stream: let each aligner emit what it still holds; return the warnings."""
        out: list[MonitorWarning] = []
        now = self._clock()
        for v in self._vehicles.values():
            if v.not_scored or not v.followed or not hasattr(v.aligner, "flush"):
                continue
            try:
                samples = v.aligner.flush() or []
            except Exception as exc:  # noqa: BLE001
                self._error(v, "aligner", exc)
                continue
            out.extend(self._process(v, samples, now))
        return out

    def check(self, now_s: float | None = None, *, judge_links: bool = True) -> None:
        """Periodic housekeeping (call a few times per second): link loss, missing streams, and the
        repeated report of a vehicle that is not scored.  (Status goes to the sinks with ``publish_status``.)

        Parameters
        ----------
        now_s : float, optional
            Current time on the arrival clock (s, UNIX); default the monitor's clock.
        judge_links : bool
            Judge link loss now (False while replayed messages are being fed: their arrivals are old).
        """
        now = self._clock() if now_s is None else float(now_s)
        for v in self._vehicles.values():
            if not v.followed:
                self._check_candidate(v, now)
                continue
            rows = getattr(v.aligner, "rows", None)
            if isinstance(rows, list) and len(rows) > _MAX_ALIGNER_ROWS:
                # The aligner keeps every row for batch readers; a live monitor only needs the
                # samples it already received.  Dropping them keeps the memory of a long session
                # bounded and, above all, keeps the garbage collector's passes short (latency).
                del rows[:]
            est = getattr(v.aligner, "estimator_ratios", None)
            if isinstance(est, tuple) and len(est) == 2 and all(isinstance(x, list) for x in est) and est[0]:
                # likewise the estimator test ratios the aligner collects for log reports
                del est[0][:], est[1][:]
            if judge_links and not v.lost and self._silent(v, now):
                v.lost = True
                v.stats.link_losses += 1
                self._event("link_lost", v.sysid, f"no message for {now - v.last_arrival_s:.1f} s; waiting")
            self._check_reboot(v)
            if v.not_scored and now - v.not_scored_reported_s >= NOT_SCORED_REPEAT_S:
                v.not_scored_reported_s = now
                self._event("not_scored", v.sysid, v.not_scored)
            if not v.streams_checked and not v.not_scored and now - v.first_arrival_s >= self.startup_grace_s:
                v.streams_checked = True
                self._check_streams(v)
            self._check_groups(v)

    def _check_candidate(self, v: _Vehicle, now: float) -> None:
        """Say once that an autopilot heard for ``startup_grace_s`` is still not followed because its
        state stream has not come: nothing is asked of a system before it sends it (a heartbeat
        alone may be anyone's), so an autopilot that streams no position until asked waits here."""
        if (self.follow_one and self._followed is None and not v.waiting_said
                and now - v.first_arrival_s >= self.startup_grace_s):
            v.waiting_said = True
            self._event("waiting", v.sysid, f"autopilot heartbeats for {now - v.first_arrival_s:.0f} s but no {STATE_STREAM}: "
                        "the vehicle followed is the one that sends its state stream, and no stream is requested "
                        "before it does; configure the stream on the autopilot, or name the vehicle (monitor --sysid "
                        f"{v.sysid}) to follow it at once and request its streams (unless the link is read-only)")

    def close(self) -> None:
        """Close every sink."""
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as exc:  # noqa: BLE001
                log.warning("closing sink %s failed: %s", type(sink).__name__, exc)

    # -- internals -----------------------------------------------------------------------------
    def _new_vehicle(self, sysid: int, msg, mtype: str, t_arrival_s: float, source: Hashable | None) -> _Vehicle | None:
        """A pipeline for a system that sent a valid autopilot HEARTBEAT (None otherwise)."""
        if sysid in self._ignored:
            return None
        if self.selected is not None and sysid not in self.selected:
            self._ignored.add(sysid)
            return None
        if mtype != "HEARTBEAT":
            return None  # nothing before a heartbeat: bytes alone never make a vehicle
        if not is_vehicle_heartbeat(msg):
            if _is_ground_station(msg):
                self._ignored.add(sysid)
            return None
        assert self._t0 is not None
        try:
            aligner = self._aligner_factory(sysid, self._t0, msg.get_srcComponent())
            detector = self._detector_factory(self.profile)
        except Exception as exc:  # noqa: BLE001 - e.g. a profile the detector refuses
            self._errors += 1
            self._ignored.add(sysid)
            self._event("error", sysid, f"cannot start a detector: {exc}")
            return None
        v = _Vehicle(sysid, aligner, detector, t_arrival_s)
        v.feed.on_refused = lambda ids, v=v: self._note_refused(v, ids)
        v.source = source
        v.compid = msg.get_srcComponent()
        v.mav_type = int(msg.type)
        v.autopilot = int(msg.autopilot)
        if self.airborne_only:
            v.gate = AirborneGate()
        self._vehicles[sysid] = v
        if self.follow_one and self._followed != sysid:
            v.followed = False
            self._also_heard[sysid] = v.mav_type
            self._event("also_heard", sysid, f"autopilot heartbeat (MAV_TYPE {v.mav_type}); waiting for its {STATE_STREAM}: "
                        "the autopilot that sends the state stream is the one followed" if self._followed is None else
                        f"another autopilot on the link (MAV_TYPE {v.mav_type}); not followed (sysid {self._followed} is)")
        else:
            self._started(v)
        return v

    def _note_refused(self, v: _Vehicle, ids: frozenset[int]) -> None:
        if v.followed and self._vehicles.get(v.sysid) is v:
            self._refused_by_sysid[v.sysid] = ids

    def _follow(self, v: _Vehicle) -> None:
        v.followed = True
        if v.feed.refused_ids:
            self._note_refused(v, v.feed.refused_ids)
        self._followed = v.sysid
        self._also_heard.pop(v.sysid, None)
        self._started(v)
        for sid in self._also_heard:
            self._event("also_heard", sid, f"another autopilot on the link; not followed (sysid {v.sysid} sends the state stream)")

    def _started(self, v: _Vehicle) -> None:
        self._event("vehicle", v.sysid, "new vehicle on the link")
        reason = not_scored_reason(self.profile, stream=STATE_STREAM, vehicle_type=v.mav_type, autopilot=v.autopilot)
        if reason is not None:
            self._set_not_scored(v, reason)

    def _heartbeat(self, v: _Vehicle, msg) -> None:
        if is_vehicle_heartbeat(msg) and msg.get_srcComponent() == v.compid and int(msg.type) != v.mav_type:
            v.mav_type = int(msg.type)
            reason = not_scored_reason(self.profile, stream=STATE_STREAM, vehicle_type=v.mav_type)
            if reason is not None:
                self._set_not_scored(v, reason)

    def _own_source(self, v: _Vehicle, source: Hashable | None, t_arrival_s: float, mtype: str) -> bool:
        """Whether a message from ``source`` is the vehicle's own: its sender's, or, once that sender
        has been silent for ``link_timeout_s`` (the link lost), a new sender's, which scoring then
        follows (a vehicle back on another address or route: a new radio, a restarted router or
        ingest). Otherwise it is a conflict: counted and dropped."""
        if source is None or v.source is None or source == v.source:
            return True
        if v.lost or self._silent(v, t_arrival_s):
            self._event("source_changed", v.sysid,
                        f"heard again from {source!r} after {t_arrival_s - v.last_arrival_s:.1f} s without a message from "
                        f"{v.source!r}: scoring follows the new source")
            v.source = source
            return True
        self._conflict(v, source, mtype)
        return False

    def _conflict(self, v: _Vehicle, source: Hashable, mtype: str) -> None:
        v.stats.conflicts += 1
        self._conflict_messages += 1
        if v.stats.conflicts == 1:
            self._event("conflict", v.sysid, f"a second source {source!r} uses this system id ({mtype}); "
                        f"its messages are counted and dropped, scoring follows {v.source!r}")

    def _check_reboot(self, v: _Vehicle) -> None:
        # The aligner sees every vehicle-clock reset (time_boot_ms going back by more than its
        # reset_s): it starts a new segment, so the drift window restarts; report it here.
        st = getattr(v.aligner, "stats", None)
        resets = int(getattr(st, "clock_resets", 0) or 0)
        if resets > v.stats.reboots:
            v.stats.reboots = resets
            v.notes = f"rebooted x{resets}"
            self._event("reboot", v.sysid, "vehicle clock went back (reboot): new segment, the drift window restarts")

    def _resumed(self, v: _Vehicle, t_arrival_s: float) -> None:
        gap = t_arrival_s - v.last_arrival_s
        v.lost = False
        v.stats.gaps_s.append(gap)
        self._event("link_resumed", v.sysid, f"after a {gap:.1f} s gap (marked; the drift window restarts)")

    def _check_streams(self, v: _Vehicle) -> None:
        fn = getattr(v.aligner, "missing_streams", None)
        if fn is None:
            return
        try:
            missing = list(fn())
        except Exception as exc:  # noqa: BLE001
            self._error(v, "aligner", exc)
            return
        v.missing = [str(m) for m in missing]
        if v.missing:
            found = ""
            stats = getattr(v.aligner, "stats", None)
            counts = getattr(stats, "per_type", None)
            if isinstance(counts, dict) and counts:
                found = "; found: " + ", ".join(sorted(map(str, counts)))
            others = int(getattr(stats, "other_source", 0) or 0)
            if others:  # a type found may be another component's only (a gimbal's ATTITUDE)
                found += f" ({others} of them from another component or before the autopilot's, not used)"
            hint = f" {self.missing_hint}" if self.missing_hint else ""
            self._event(
                "missing_streams", v.sysid,
                f"required streams missing after {self.startup_grace_s:g} s: {', '.join(v.missing)}{found}{hint}",
            )

    def _check_groups(self, v: _Vehicle) -> None:
        """Once the detector has a window of transitions, and whenever it changes after: report the
        calibrated groups whose input streams the vehicle mostly has not sent (``Detector.absent_groups``,
        the rule a log replay applies to the whole flight), and the ones whose streams came since."""
        det = v.detector
        k = getattr(getattr(det, "profile", None), "window_samples", None)
        if not isinstance(k, int) or getattr(det, "n_transitions", 0) < k:
            return
        absent = tuple(getattr(det, "absent_groups", ()))
        if absent == v.absent_groups:
            return
        new, back = [g for g in absent if g not in v.absent_groups], [g for g in v.absent_groups if g not in absent]
        v.absent_groups = absent
        if new:
            self._event(
                "absent_groups", v.sysid,
                "groups not scored, their input streams are missing: "
                + "; ".join(f"{g} ({_GROUP_STREAMS.get(g, 'its stream')})" for g in new)
                + "; the other groups still decide",
            )
        if back:
            self._event("groups_present", v.sysid, f"input streams now present (on most transitions so far): {', '.join(back)}")

    def _error(self, v: _Vehicle, where: str, exc: Exception) -> None:
        self._errors += 1
        v.stats.errors += 1
        kind = f"{where}:{type(exc).__name__}"
        if kind not in v.error_kinds:
            v.error_kinds.add(kind)
            log.warning("sysid %d: %s error (%s: %s); skipped and counted from now on", v.sysid, where, type(exc).__name__, exc)

    def _event(self, kind: str, sysid: int | None, text: str) -> None:
        replayed = self.replaying and kind != "error"  # an error is this monitor's own, not the previous owner's
        log.info("%s sysid %s: %s%s", kind, sysid, text, " (replay: not reported)" if replayed else "")
        if replayed:
            return
        for sink in self.sinks:
            try:
                sink.on_event(kind, sysid, text)
            except Exception as exc:  # noqa: BLE001
                log.warning("sink %s failed on event: %s", type(sink).__name__, exc)


def _is_ground_station(msg) -> bool:
    # MAV_TYPE_GCS = 6, MAV_AUTOPILOT_INVALID = 8
    return int(getattr(msg, "type", -1)) == 6 and int(getattr(msg, "autopilot", -1)) == 8


def _deciding(det) -> dict[str, Any]:
    """The status row's decision fields: the test nearest to firing (``Detector.deciding``), its
    value and level, and their ratio (``alarm_ratio``); NaN where the detector cannot say yet."""
    try:
        test, value, level, ratio = det.deciding
        group = str(det.leading_group)
    except Exception:  # noqa: BLE001 - a detector that cannot say it yet
        return {"test": "", "statistic": math.nan, "limit": math.nan, "alarm_ratio": math.nan, "group": ""}
    return {"test": str(test), "statistic": float(value), "limit": float(level), "alarm_ratio": float(ratio), "group": group}


def _float_attr(obj, name: str) -> float:
    try:
        x = getattr(obj, name)
        return float(x) if x is not None else float("nan")
    except Exception:  # noqa: BLE001 - a property that cannot be read yet
        return float("nan")
