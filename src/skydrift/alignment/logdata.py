"""``LogData``: a flight log as aligned samples, with what was scored, skipped and why.

``build_logdata`` is the last step of every log kind: drop physically
impossible samples (logs without checksums carry damaged values), apply the
airborne rule, measure the state rate over every state interval, and list the
stretches not scored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import NoAirborneError, TelemetryError
from ..samples import SampleArrays
from .airborne import GROUND, REASONS, SCORED, airborne_codes, airborne_rule
from .plausible import plausible_mask
from .zoh import DROPPED_STAMPS
from .rate import state_rate_hz
from .streams import STATE_STREAM


# MAVLink MAV_AUTOPILOT -> the autopilot families the readers name (``LogData.autopilot``)
MAV_AUTOPILOT_NAMES = {12: "px4", 3: "ardupilot"}
AUTOPILOTS = tuple(MAV_AUTOPILOT_NAMES.values())


def autopilot_name(autopilot: int | str | None) -> str | None:
    """``"px4"`` or ``"ardupilot"`` from a MAV_AUTOPILOT number or a name; None when unknown."""
    if autopilot is None:
        return None
    if isinstance(autopilot, str):
        return autopilot if autopilot in AUTOPILOTS else None
    return MAV_AUTOPILOT_NAMES.get(int(autopilot))


@dataclass
class LogData:
    """A flight log turned into aligned samples (see module docstring).

    Attributes
    ----------
    samples : SampleArrays
        Airborne samples only; leaving and re-entering the air splits segments.
    all_samples : SampleArrays
        Every aligned sample, on the ground too (for the report's tracks).
    airborne : ndarray of bool
        Per sample of ``all_samples``: true where it is in ``samples``.
    airborne_rule : str
        Which rule decided airborne (landed state / land detector / thrust fallback).
    estimator_t_s : ndarray
        Times (s since the log's first message) of the estimator test ratios.
    estimator_test_ratios : ndarray, shape (M, 6)
        vel, pos_horiz, pos_vert, mag, hagl, tas innovation test ratios (may be empty).
    stats : dict
        Counters of what was read, skipped and why.
    t0_unix_s : float
        tlog: first packet's timestamp (UNIX s); ULog: ``start_timestamp`` as
        logged (boot or UNIX µs depending on the autopilot, / 1e6); DataFlash: NaN.
    source : str
        The path read.
    kind : str
        "tlog", "ulog" or "dataflash".
    autopilot : str
        "px4", "ardupilot" or "unknown".
    notes : list[str]
        Human-readable remarks (fallbacks used, skipped data).
    vehicle_type : int or None
        MAV_TYPE of the vehicle (tlog HEARTBEAT, ULog MAV_TYPE parameter, DataFlash
        firmware / FRAME_CLASS), None if the log does not say.
    state_stream : str
        The message / topic the samples are timed on (for messages).
    state_rate_hz : float
        Rate of that stream measured over all its intervals (``rate.state_rate_hz``).
    not_scored : list of dict
        Stretches of ``all_samples`` that are not scored: ``{"from", "to"}`` (``t_s``) and ``reason``.
    flight_modes : list of (t_s, name)
        The autopilot's flight mode from each change on (``t_s`` as the samples'); empty when
        the log does not say (the report draws them).
    """

    samples: SampleArrays
    all_samples: SampleArrays
    airborne: NDArray[np.bool_]
    airborne_rule: str
    estimator_t_s: NDArray[np.float64]
    estimator_test_ratios: NDArray[np.float64]
    stats: dict[str, Any]
    t0_unix_s: float
    source: str
    kind: str
    autopilot: str = "unknown"
    notes: list[str] = field(default_factory=list)
    vehicle_type: int | None = None
    state_stream: str = STATE_STREAM
    state_rate_hz: float = float("nan")
    not_scored: list[dict[str, Any]] = field(default_factory=list)
    flight_modes: list[tuple[float, str]] = field(default_factory=list)

    @property
    def sample_rate_hz(self) -> float:
        """State rate of the airborne samples (Hz): 1 / mean interval within segments, NaN if unknown.

        The mean, not the median: PX4 SITL stamps LOCAL_POSITION_NED on a 4 ms
        grid, so a 50 Hz stream has intervals alternating 16 / 24 ms and its
        median is either.
        """
        dt = self.samples.dt_s
        dt = dt[np.isfinite(dt) & (dt > 0)]
        return float(len(dt) / dt.sum()) if dt.size else float("nan")

    def summary(self) -> dict[str, Any]:
        """Small JSON-ready description (counts, durations, rule, stats)."""
        s = self.samples
        return {
            "source": self.source,
            "kind": self.kind,
            "autopilot": self.autopilot,
            "n_samples_all": len(self.all_samples),
            "n_samples_airborne": len(s),
            "n_segments_airborne": int(len(np.unique(s.segment))) if len(s) else 0,
            "airborne_s": s.covered_s,
            "sample_rate_hz": self.sample_rate_hz,
            "airborne_rule": self.airborne_rule,
            "vehicle_type": self.vehicle_type,
            "state_stream": self.state_stream,
            "state_rate_hz": self.state_rate_hz,
            "not_scored": list(self.not_scored),
            "n_estimator_ratios": int(len(self.estimator_t_s)),
            "stats": self.stats,
            "notes": list(self.notes),
        }


WALL_CLOCK_MIN_S = 1.0e9
"""A log start (``LogData.t0_unix_s``) below this (2001-09-09 as UNIX s) is on the vehicle's boot
clock (a ULog's), never a wall-clock time."""


def build_logdata(
    arrays: dict[str, NDArray],
    *,
    in_air: NDArray[np.int64] | None,
    armed: NDArray[np.int64] | None,
    estimator_t_s: Any,
    estimator_test_ratios: Any,
    stats: dict[str, Any],
    t0_unix_s: float,
    source: Path,
    kind: str,
    autopilot: str,
    notes: list[str],
    missing: list[str] | None = None,
    vehicle_type: int | None = None,
    state_stream: str = STATE_STREAM,
) -> LogData:
    """Assemble ``LogData`` from aligned arrays; raise ``TelemetryError`` when nothing is usable."""
    fields_ = ("t_s", "t_boot_s", "dt_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust",
               "motors", "rate_sp_frd_rad_s", "segment", "att_t_boot_s", "accel_frd_m_s2", "gyro_frd_rad_s",
               "imu_t_boot_s", "est_reset_count", "est_flags")
    n = len(arrays["t_s"])
    if n < 2:
        what = f"; missing streams: {', '.join(missing)}" if missing else ""
        raise TelemetryError(f"{source}: no usable aligned state/control samples ({n} found){what}")
    all_s = SampleArrays(**{k: arrays[k] for k in fields_ if k in arrays})
    stats = dict(stats)
    dropped = {k[: -len(DROPPED_STAMPS)]: int(v) for k, v in stats.items() if k.endswith(DROPPED_STAMPS) and v}
    if dropped:  # ``zoh.monotonic_keep``: said, not only counted
        notes = notes + [f"{sum(dropped.values())} damaged, repeated or out-of-order time stamps dropped ("
                         + ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())) + "); the records after them are kept"]
    notes = notes + segment_notes(stats)
    plausible = plausible_mask(all_s)
    # dropped here (ULog, DataFlash) or already by the MAVLink aligner (tlogs: stats["implausible"])
    implausible = int((~plausible).sum()) + int(stats.get("implausible", 0))
    if implausible:
        stats["implausible_samples"] = implausible
        notes = notes + [f"{implausible} samples with physically impossible values dropped"]
    if not plausible.all():
        # drop, count, split segments (``plausible``)
        keep = plausible
        all_s = all_s.select(keep)
        in_air = None if in_air is None else np.asarray(in_air)[keep]
        armed = None if armed is None else np.asarray(armed)[keep]
    clock = all_s.t_boot_clock()
    codes = airborne_codes(clock, all_s.thrust, in_air, armed)
    mask, rule = codes == SCORED, airborne_rule(in_air)
    air = all_s.select(mask)
    stats["samples_aligned"] = n
    stats["samples_airborne"] = len(air)
    est_t = np.asarray(estimator_t_s, dtype=float).reshape(-1)
    est_r = np.asarray(estimator_test_ratios, dtype=float).reshape(len(est_t), -1) if len(est_t) else np.zeros((0, 6))
    data = LogData(
        samples=air, all_samples=all_s, airborne=mask, airborne_rule=rule,
        estimator_t_s=est_t, estimator_test_ratios=est_r, stats=stats, t0_unix_s=float(t0_unix_s),
        source=str(source), kind=kind, autopilot=autopilot, notes=notes, vehicle_type=vehicle_type,
        state_stream=state_stream, state_rate_hz=state_rate_hz(clock), not_scored=not_scored_stretches(all_s.t_s, codes),
    )
    if len(air) < 2:  # what was read still goes with the error: `skydrift info` shows it
        raise NoAirborneError(f"{source}: no airborne flight found ({n} aligned samples, airborne rule: {rule})", data)
    return data


def segment_notes(stats: dict[str, Any]) -> list[str]:
    """What broke the state stream into segments, said once for every log kind (counted in ``stats``)."""
    notes = []
    restart = "each starts a new segment (the SD window restarts)"
    if stats.get("gaps"):
        notes.append(f"{stats['gaps']} gap(s) in the vehicle's state stream: {restart}")
    if stats.get("clock_resets"):
        notes.append(f"{stats['clock_resets']} vehicle clock reset(s) (the autopilot rebooted?): {restart}")
    if stats.get("logger_dropouts"):
        notes.append(f"{stats['logger_dropouts']} logger dropout(s) (data the logger could not write): {restart}")
    return notes


def not_scored_stretches(t_s: NDArray[np.float64], codes: NDArray[np.int8]) -> list[dict[str, Any]]:
    """Runs of samples that are not scored: ``[{"from": t_s, "to": t_s, "reason": text}]``."""
    out: list[dict[str, Any]] = []
    n = len(codes)
    if not n:
        return out
    change = np.flatnonzero(np.diff(codes)) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [n]))
    for a, b in zip(starts.tolist(), ends.tolist()):
        c = int(codes[a])
        if c != SCORED:
            out.append({"from": float(t_s[a]), "to": float(t_s[b - 1]), "reason": REASONS.get(c, REASONS[GROUND])})
    return out
