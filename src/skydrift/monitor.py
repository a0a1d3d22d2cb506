"""The live monitor: MAVLink messages in, early warnings out, one pipeline per vehicle.

``Monitor.update(msg, t_arrival_s)`` is fed every message of a link with its
arrival time.  Messages are routed by MAVLink system id to one
``MavlinkAligner`` + ``StabilityDriftDetector`` pair per vehicle (paper,
"Early warning architecture": timestamp on reception, align x_t, u_t, x_t+1,
predict, divergence, windowed SD, threshold).  Each warning is fanned out to the
sinks (``skydrift.sinks``).

Same numbers as ``skydrift analyze`` on the recording: a warning's ``t_s`` is
seconds since the first message the monitor received (from any system), the
clock of the recorded tlog; the aligner is fed the messages the log reader
feeds it; and only airborne samples are scored, with the causal part of the log
reader's airborne rule (``AirborneGate``).  What the log rule does with
hindsight a live monitor cannot: a warning raised within the last few seconds
before a touch-down (or before the recording ends) is reported live but trimmed
by ``analyze``.

Robustness: nothing a vehicle sends can stop the monitor.  Errors inside one
vehicle's pipeline are counted and logged once per kind; link loss (no message
from a vehicle for ``link_timeout_s``) is reported, and the resumption reports
the gap (the aligner starts a new segment, so the SD window restarts rather than
bridging it); a vehicle reboot (its ``time_boot_ms`` clock going back) is
reported and counted.  The monitor never commands a vehicle.
"""

from __future__ import annotations

import logging
import math
import time
from array import array
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from .errors import ProfileMismatchError
from .sinks import Sink

log = logging.getLogger(__name__)

#: MAV_LANDED_STATE_IN_AIR
_IN_AIR = 2
_MAX_LATENCIES = 2_000_000
_EPOCH_STRIDE = 1 << 32
# What the log reader (telemetry.tlog) never feeds the aligner, and the fallback streams it
# leaves out when their primary stream is present; the monitor does the same, so that a live
# run and `analyze` on its recording see the same messages.
_SKIP_TYPES = frozenset({"HIGHRES_IMU", "SCALED_IMU"})
_FALLBACK_TYPES = {"ATTITUDE": "ATTITUDE_QUATERNION", "VFR_HUD": "ATTITUDE_TARGET"}
_PRIMARY_TYPES = frozenset(_FALLBACK_TYPES.values())
_SPECIAL_TYPES = {**{t: 1 for t in _SKIP_TYPES}, **{t: 2 for t in _FALLBACK_TYPES}, **{t: 3 for t in _PRIMARY_TYPES}, "HEARTBEAT": 4}
_MAX_ALIGNER_ROWS = 0


@dataclass(frozen=True)
class MonitorWarning:
    """One early warning of one vehicle.

    Attributes
    ----------
    sysid : MAVLink system id of the vehicle.
    event : the detector's ``WarningEvent`` (``t_s`` on the monitor clock: s since the
        first message received).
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
    gaps_s: list = field(default_factory=list)


class _Vehicle:
    """One vehicle's pipeline and state (internal)."""

    __slots__ = (
        "sysid", "aligner", "detector", "stats", "first_arrival_s", "last_arrival_s",
        "lost", "mav_type", "autopilot", "heartbeat_seen", "streams_checked", "missing",
        "error_kinds", "notes", "disabled", "gate", "seen_primary",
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
        self.heartbeat_seen = False
        self.streams_checked = False
        self.missing: list[str] = []
        self.error_kinds: set[str] = set()
        self.notes = ""
        self.disabled = False
        self.gate: AirborneGate | None = None
        self.seen_primary: set[str] = set()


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


class AirborneGate:
    """Causal twin of ``telemetry.logs.airborne_mask``: which live samples are scored.

    A sample is airborne when the autopilot reports IN_AIR (EXTENDED_SYS_STATE
    landed_state, once known), else when the vehicle is armed (or that is
    unknown) and collective thrust exceeds ``thrust_min``.  The first
    ``settle_s`` of every airborne stretch (lift-off transient) are not scored.
    Every stretch of skipped samples ends the current segment, as
    ``SampleArrays.select`` does for a log, so the drift window restarts there.
    What a log reader can do and a live monitor cannot (dropping stretches
    shorter than a minimum, trimming ``settle_s`` before touch-down) needs the
    future and is not done.

    Parameters
    ----------
    settle_s : float
        Time skipped after lift-off (s).
    thrust_min : float
        Thrust (0..1) above which an armed vehicle without landed-state reports is airborne.
    """

    def __init__(self, settle_s: float | None = None, thrust_min: float | None = None) -> None:
        from .telemetry.logs import AIRBORNE_THRUST_MIN, SETTLE_S

        self.settle_s = SETTLE_S if settle_s is None else float(settle_s)
        self.thrust_min = AIRBORNE_THRUST_MIN if thrust_min is None else float(thrust_min)
        self.reset()

    def reset(self) -> None:
        """Back to 'on the ground'."""
        self._air_since: float | None = None
        self._epoch = 0
        self._skipping = True
        self.n_skipped = 0

    def update(self, t_s: float, thrust: float, segment: int, landed_state: int | None, armed: bool | None) -> int | None:
        """The segment id to score the sample under, or None to skip it."""
        if landed_state is not None and landed_state >= 0:
            air = landed_state == _IN_AIR
        else:
            air = thrust > self.thrust_min and armed is not False
        if air and self._air_since is None:
            self._air_since = t_s
        elif not air:
            self._air_since = None
        if not air or t_s < self._air_since + self.settle_s:
            self._skipping = True
            self.n_skipped += 1
            return None
        if self._skipping:
            self._skipping = False
            self._epoch += 1
        # Changes whenever the aligner's segment or the airborne stretch changes (all the
        # detector looks at); equal to the aligner's id in the first stretch, so that the
        # common case needs no new Sample.
        return segment + _EPOCH_STRIDE * (self._epoch - 1)


def _default_aligner_factory(sysid: int, t0_s: float):
    from .alignment import MavlinkAligner

    return MavlinkAligner(sysid=sysid, t0_s=t0_s)


def _default_detector_factory(profile):
    from .detector import StabilityDriftDetector

    return StabilityDriftDetector(profile)


class Monitor:
    """Route a MAVLink stream to one aligner + detector per vehicle and fan out warnings.

    Parameters
    ----------
    profile : VehicleProfile
        Calibrated profile applied to every monitored vehicle.
    vehicles : iterable of int, optional
        System ids to monitor; None monitors every system that is not a ground
        station (several vehicles on one link, one detector each).
    sinks : sequence of Sink
        Where warnings and events go.
    link_timeout_s : float
        No message from a vehicle for this long is a link loss (s).
    startup_grace_s : float
        After a vehicle's first message, its missing required streams are reported
        once this much time has passed (s).
    aligner_factory, detector_factory : callable, optional
        ``aligner_factory(sysid, t0_s)`` (``t0_s``: arrival time of the monitor's first
        message, the origin of ``Sample.t_s``) and ``detector_factory(profile)``; default
        ``MavlinkAligner(sysid=sysid, t0_s=t0_s)`` and ``StabilityDriftDetector(profile)``.
    airborne_only : bool
        Score only airborne samples, with the rule ``skydrift analyze`` applies to
        logs (see ``AirborneGate``); False scores every aligned sample.
    clock : callable
        Wall clock (s, UNIX) used for latency; the arrival times must be on it.
    """

    def __init__(
        self,
        profile,
        vehicles: Iterable[int] | None = None,
        sinks: Sequence[Sink] = (),
        *,
        link_timeout_s: float = 2.0,
        startup_grace_s: float = 3.0,
        aligner_factory: Callable[[int, float], Any] | None = None,
        detector_factory: Callable[[Any], Any] | None = None,
        airborne_only: bool = True,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.profile = profile
        self.selected: frozenset[int] | None = None if vehicles is None else frozenset(int(v) for v in vehicles)
        self.sinks = list(sinks)
        self.link_timeout_s = float(link_timeout_s)
        self.startup_grace_s = float(startup_grace_s)
        self._aligner_factory = aligner_factory or _default_aligner_factory
        self._detector_factory = detector_factory or _default_detector_factory
        self._clock = clock
        self.airborne_only = bool(airborne_only)
        #: appended to the missing-streams report (e.g. what was requested)
        self.missing_hint = ""
        self.reset()

    def reset(self) -> None:
        """Forget every vehicle, counter and the clock origin."""
        self._vehicles: dict[int, _Vehicle] = {}
        self._ignored: set[int] = set()
        self._t0: float | None = None
        self._t_last: float | None = None
        self._messages = 0
        self._ignored_messages = 0
        self._errors = 0
        self._latencies = array("d")
        self._lat_next = 0  # ring position once the latency record is full

    # -- properties ---------------------------------------------------------------------------------
    @property
    def t0_unix_s(self) -> float | None:
        """Arrival time of the first message (s, UNIX): the origin of ``t_s``."""
        return self._t0

    @property
    def vehicle_ids(self) -> list[int]:
        """System ids with a pipeline, in order of appearance."""
        return list(self._vehicles)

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
        """One row per vehicle for a status display: sysid, state, sd, threshold, counts, link, notes."""
        rows = []
        for sid, v in self._vehicles.items():
            det = v.detector
            sd = _float_attr(det, "sd")
            thr = _float_attr(det, "threshold")
            if v.disabled:
                state = "disabled"
            elif bool(getattr(det, "in_warning", False)):
                state = "WARNING"
            elif v.gate is not None and v.gate._skipping:
                state = "on ground"
            elif not math.isfinite(sd):
                state = "warming up"
            else:
                state = "ok"
            notes = v.notes
            if v.missing:
                notes = (notes + " " if notes else "") + "missing: " + ",".join(v.missing)
            rows.append(
                {
                    "sysid": sid,
                    "state": state,
                    "sd": sd,
                    "threshold": thr,
                    "samples": v.stats.samples,
                    "warnings": v.stats.warnings,
                    "link": "LOST" if v.lost else "ok",
                    "notes": notes,
                }
            )
        return rows

    # -- streaming ---------------------------------------------------------------------------------
    def update(self, msg, t_arrival_s: float) -> list[MonitorWarning]:
        """Feed one message received at ``t_arrival_s`` (s, UNIX); return the warnings it caused."""
        if self._t0 is None:
            self._t0 = t_arrival_s
        self._t_last = t_arrival_s
        self._messages += 1
        sysid = msg.get_srcSystem()
        v = self._vehicles.get(sysid)
        if v is None:
            v = self._new_vehicle(sysid, msg, t_arrival_s)
            if v is None:
                self._ignored_messages += 1
                return []
        v.stats.messages += 1
        if v.lost:
            self._resumed(v, t_arrival_s)
        v.last_arrival_s = t_arrival_s
        if v.disabled:
            return []
        try:
            mtype = msg._type  # what pymavlink's get_type() returns, without the call
        except AttributeError:
            mtype = msg.get_type()
        special = _SPECIAL_TYPES.get(mtype)
        if special is not None:
            if special == 1:  # never fed to the aligner
                return []
            if special == 2:  # a fallback stream: not used once its primary is there, as the log reader does
                if _FALLBACK_TYPES[mtype] in v.seen_primary:
                    return []
            elif special == 3:
                v.seen_primary.add(mtype)
            elif not self._heartbeat(v, msg) or v.disabled:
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
        if gate is not None:
            landed = getattr(v.aligner, "landed_state", None)
            armed = getattr(v.aligner, "armed", None)
        for s in samples:
            if gate is not None:
                seg = gate.update(s.t_s, s.thrust, s.segment, landed, armed)
                if seg is None:
                    v.stats.skipped_ground += 1
                    continue
                if seg != s.segment:
                    s = replace(s, segment=seg)
            try:
                ev = det.update(s)
            except ProfileMismatchError as exc:
                # e.g. the stream's rate does not fit the profile: SD would be meaningless.
                v.disabled = True
                v.notes = "profile mismatch"
                self._errors += 1
                self._event("profile_mismatch", v.sysid, f"{exc}; this vehicle is no longer monitored")
                break
            except Exception as exc:  # noqa: BLE001
                self._error(v, "detector", exc)
                continue
            v.stats.samples += 1
            now = clock()
            if len(lat) < _MAX_LATENCIES:
                lat.append(now - t_arrival_s)
            else:  # keep the most recent ones
                lat[self._lat_next] = now - t_arrival_s
                self._lat_next = (self._lat_next + 1) % _MAX_LATENCIES
            if ev is not None:
                w = MonitorWarning(v.sysid, ev, t_arrival_s, now - t_arrival_s)
                v.stats.warnings += 1
                out.append(w)
                for sink in self.sinks:
                    try:
                        sink.on_warning(w)
                    except Exception as exc:  # noqa: BLE001 - a failing sink must not stop the others
                        self._error(v, f"sink {type(sink).__name__}", exc)
        return out

    def flush(self) -> list[MonitorWarning]:
        """End of stream: let each aligner emit what it still holds; return the warnings."""
        out: list[MonitorWarning] = []
        now = self._clock()
        for v in self._vehicles.values():
            if v.disabled or not hasattr(v.aligner, "flush"):
                continue
            try:
                samples = v.aligner.flush() or []
            except Exception as exc:  # noqa: BLE001
                self._error(v, "aligner", exc)
                continue
            out.extend(self._process(v, samples, now))
        return out

    def check(self, now_s: float | None = None) -> None:
        """Periodic housekeeping (call a few times per second): link loss, missing streams, sink refresh.

        Parameters
        ----------
        now_s : float, optional
            Current time on the arrival clock (s, UNIX); default the monitor's clock.
        """
        now = self._clock() if now_s is None else float(now_s)
        for v in self._vehicles.values():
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
            if not v.lost and now - v.last_arrival_s > self.link_timeout_s:
                v.lost = True
                v.stats.link_losses += 1
                self._event("link_lost", v.sysid, f"no message for {now - v.last_arrival_s:.1f} s; waiting")
            self._check_reboot(v)
            if not v.streams_checked and not v.disabled and now - v.first_arrival_s >= self.startup_grace_s:
                v.streams_checked = True
                self._check_streams(v)
        for sink in self.sinks:
            try:
                sink.refresh(self)
            except Exception as exc:  # noqa: BLE001
                self._errors += 1
                log.warning("status sink %s failed: %s", type(sink).__name__, exc)

    def close(self) -> None:
        """Close every sink."""
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as exc:  # noqa: BLE001
                log.warning("closing sink %s failed: %s", type(sink).__name__, exc)

    # -- internals -----------------------------------------------------------------------------
    def _new_vehicle(self, sysid: int, msg, t_arrival_s: float) -> _Vehicle | None:
        if sysid in self._ignored:
            return None
        if self.selected is not None and sysid not in self.selected:
            self._ignored.add(sysid)
            return None
        if msg.get_type() == "HEARTBEAT" and _is_ground_station(msg):
            self._ignored.add(sysid)
            return None
        assert self._t0 is not None
        try:
            aligner = self._aligner_factory(sysid, self._t0)
            detector = self._detector_factory(self.profile)
        except Exception as exc:  # noqa: BLE001 - e.g. a profile the detector refuses
            self._errors += 1
            self._ignored.add(sysid)
            self._event("error", sysid, f"cannot start a detector: {exc}")
            return None
        v = _Vehicle(sysid, aligner, detector, t_arrival_s)
        if self.airborne_only:
            v.gate = AirborneGate()
        self._vehicles[sysid] = v
        self._event("vehicle", sysid, "new vehicle on the link")
        return v

    def _heartbeat(self, v: _Vehicle, msg) -> bool:
        """Handle a HEARTBEAT; False when the sysid turned out to be a ground station."""
        if _is_ground_station(msg) and not v.heartbeat_seen:
            # Not a vehicle after all (a GCS that spoke first with another message).
            del self._vehicles[v.sysid]
            self._ignored.add(v.sysid)
            return False
        from .telemetry.link import is_vehicle_heartbeat

        if is_vehicle_heartbeat(msg) and not v.heartbeat_seen:
            v.heartbeat_seen = True
            v.mav_type = int(msg.type)
            v.autopilot = int(msg.autopilot)
            check = getattr(self.profile, "check_stream", None)
            if check is not None:
                try:
                    check(vehicle_type=v.mav_type)
                except Exception as exc:  # noqa: BLE001 - ProfileMismatchError
                    v.disabled = True
                    v.notes = "profile mismatch"
                    self._errors += 1
                    self._event("profile_mismatch", v.sysid, str(exc))
        return True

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
            hint = f" {self.missing_hint}" if self.missing_hint else ""
            self._event(
                "missing_streams", v.sysid,
                f"required streams missing after {self.startup_grace_s:g} s: {', '.join(v.missing)}{found}{hint}",
            )

    def _error(self, v: _Vehicle, where: str, exc: Exception) -> None:
        self._errors += 1
        v.stats.errors += 1
        kind = f"{where}:{type(exc).__name__}"
        if kind not in v.error_kinds:
            v.error_kinds.add(kind)
            log.warning("sysid %d: %s error (%s: %s); skipped and counted from now on", v.sysid, where, type(exc).__name__, exc)

    def _event(self, kind: str, sysid: int | None, text: str) -> None:
        log.info("%s sysid %s: %s", kind, sysid, text)
        for sink in self.sinks:
            try:
                sink.on_event(kind, sysid, text)
            except Exception as exc:  # noqa: BLE001
                log.warning("sink %s failed on event: %s", type(sink).__name__, exc)


def _is_ground_station(msg) -> bool:
    # MAV_TYPE_GCS = 6, MAV_AUTOPILOT_INVALID = 8
    return int(getattr(msg, "type", -1)) == 6 and int(getattr(msg, "autopilot", -1)) == 8


def _float_attr(obj, name: str) -> float:
    try:
        x = getattr(obj, name)
        return float(x) if x is not None else float("nan")
    except Exception:  # noqa: BLE001 - a property that cannot be read yet
        return float("nan")
