"""Flight logs in: one entry point, ``read_log(path) -> LogData``, whatever the file type.

The file type is chosen by name (``.tlog``, ``.ulg``, ``.bin``, each optionally
``.xz``-compressed) or, for other names, by the first bytes (ULog magic,
DataFlash header).  Every reader returns the same ``LogData``: aligned samples
of the airborne part of the flight (see ``airborne_mask`` for the rule), the
estimator's own innovation test ratios, and counters of what was skipped and
why.  A file that cannot be used raises ``TelemetryError`` with the reason.
See docs/telemetry.md for the exact messages / topics behind each field.
"""

from __future__ import annotations

import logging
import lzma
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
from numpy.typing import NDArray

from ..errors import TelemetryError
from ..samples import SampleArrays

log = logging.getLogger(__name__)

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_MAGIC = b"\xa3\x95"

AIRBORNE_THRUST_MIN = 0.1
"""Fallback airborne rule: armed (when known) and collective thrust above this (0..1)."""
MIN_AIRBORNE_S = 2.0
"""Airborne stretches shorter than this (s) are not scored (hops, land-detector flicker)."""
SETTLE_S = 3.0
"""Trimmed from both ends of every airborne stretch (s): lift-off and touch-down transients
(ground contact) and the latency of a 1 Hz landed-state report are not flight dynamics."""

ProgressFn = Callable[[float], None]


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
            "airborne_s": float(np.nansum(np.where(s.transition_mask(), np.roll(s.dt_s, -1), 0.0))) if len(s) else 0.0,
            "sample_rate_hz": self.sample_rate_hz,
            "airborne_rule": self.airborne_rule,
            "n_estimator_ratios": int(len(self.estimator_t_s)),
            "stats": self.stats,
            "notes": list(self.notes),
        }


def detect_kind(path: Path) -> str:
    """"tlog", "ulog" or "dataflash" from the file name, else from the first bytes."""
    name = path.name.lower()
    if name.endswith(".xz"):
        name = name[:-3]
    if name.endswith(".tlog"):
        return "tlog"
    if name.endswith(".ulg"):
        return "ulog"
    if name.endswith(".bin"):
        return "dataflash"
    with _opened(path) as f:
        head = f.read(16)
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if head.startswith(DATAFLASH_MAGIC):
        return "dataflash"
    if len(head) >= 10 and head[8] in (0xFD, 0xFE):
        return "tlog"
    raise TelemetryError(f"{path}: unknown log type (expected .tlog, .ulg, .bin or .xz of one of them)")


def read_log(path: str | os.PathLike, *, progress: ProgressFn | None = None, **kwargs: Any) -> LogData:
    """Read a flight log (.tlog, .ulg, .bin; optionally .xz) into aligned airborne samples.

    Parameters
    ----------
    path : str or path-like
        The log file.
    progress : callable, optional
        Called with the fraction read (0..1) now and then.
    **kwargs
        Passed to the reader (e.g. ``sysid`` for tlogs).

    Raises
    ------
    TelemetryError
        Missing or unreadable file, unknown type, no usable state/control data,
        no airborne samples.
    """
    p = Path(path)
    if not p.exists():
        raise TelemetryError(f"{p}: no such file")
    if p.is_dir():
        raise TelemetryError(f"{p}: is a directory, not a log file")
    if p.stat().st_size == 0:
        raise TelemetryError(f"{p}: empty file")
    kind = detect_kind(p)
    if kind == "tlog":
        from .tlog import read_tlog as reader
    elif kind == "ulog":
        from .ulog import read_ulog as reader
    else:
        from .dataflash import read_dataflash as reader
    return reader(p, progress=progress, **kwargs)


# -- helpers shared by the readers ------------------------------------------------------
@contextmanager
def _opened(path: Path) -> Iterator[Any]:
    if path.name.lower().endswith(".xz"):
        with lzma.open(path, "rb") as f:
            yield f
    else:
        with open(path, "rb") as f:
            yield f


def decompress_xz(path: Path, stats: dict[str, Any]) -> bytes:
    """Decompress an .xz file; a damaged or truncated stream keeps what came before (counted)."""
    dec = lzma.LZMADecompressor()
    out = []
    raw = path.read_bytes()
    try:
        out.append(dec.decompress(raw))
        if not dec.eof:
            stats["xz_truncated"] = 1
            log.warning("%s: compressed stream is truncated; using the %d bytes recovered", path, sum(map(len, out)))
    except lzma.LZMAError as exc:
        # Decompress in small pieces to recover everything before the damage.
        dec = lzma.LZMADecompressor()
        out = []
        step = 1 << 16
        try:
            for i in range(0, len(raw), step):
                out.append(dec.decompress(raw[i:i + step]))
        except lzma.LZMAError:
            pass
        n = sum(map(len, out))
        if n == 0:
            raise TelemetryError(f"{path}: not a readable .xz file ({exc})") from exc
        stats["xz_corrupt"] = 1
        log.warning("%s: compressed stream is damaged (%s); using the %d bytes before the damage", path, exc, n)
    return b"".join(out)


@contextmanager
def plain_file(path: Path, stats: dict[str, Any]) -> Iterator[Path]:
    """The log as an uncompressed file on disk (a temporary copy for .xz)."""
    if not path.name.lower().endswith(".xz"):
        yield path
        return
    data = decompress_xz(path, stats)
    suffix = Path(path.name[:-3]).suffix
    fd, tmp = tempfile.mkstemp(suffix=suffix, prefix="skydrift-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield Path(tmp)
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def airborne_mask(
    t_s: NDArray[np.float64],
    thrust: NDArray[np.float64],
    in_air: NDArray[np.int64] | None,
    armed: NDArray[np.int64] | None,
    *,
    min_airborne_s: float = MIN_AIRBORNE_S,
    thrust_min: float = AIRBORNE_THRUST_MIN,
    settle_s: float = SETTLE_S,
) -> tuple[NDArray[np.bool_], str]:
    """Which samples are airborne, and the rule used.

    Rule: where the autopilot reports it (``in_air`` >= 0: MAVLink
    EXTENDED_SYS_STATE.landed_state == IN_AIR, ULog vehicle_land_detected.landed
    false), that decides.  Otherwise: armed (where known) and collective
    thrust > ``thrust_min``.  Airborne stretches shorter than
    ``min_airborne_s`` are then dropped, and ``settle_s`` is trimmed from both
    ends of the others (lift-off and touch-down transients, landed-state latency).

    Parameters
    ----------
    t_s : ndarray
        Sample times (s).
    thrust : ndarray
        Collective thrust 0..1.
    in_air : ndarray of int, optional
        1 airborne, 0 on the ground, -1 unknown, per sample.
    armed : ndarray of int, optional
        1 armed, 0 disarmed, -1 unknown, per sample.
    """
    n = len(t_s)
    if in_air is not None and n and np.any(in_air >= 0):
        known = in_air >= 0
        fallback = _thrust_rule(thrust, armed, thrust_min)
        mask = np.where(known, in_air == 1, fallback)
        rule = "landed state reported by the autopilot" + ("" if known.all() else " (thrust fallback before the first report)")
    else:
        mask = _thrust_rule(thrust, armed, thrust_min)
        rule = f"armed and thrust > {thrust_min:g} (no landed state in the log)"
    # Drop short stretches, trim the ends of the others.
    if n:
        edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
        for a, b in zip(edges[::2], edges[1::2]):
            if t_s[b - 1] - t_s[a] < min_airborne_s + 2 * settle_s:
                mask[a:b] = False
            elif settle_s > 0:
                mask[a:b] &= (t_s[a:b] >= t_s[a] + settle_s) & (t_s[a:b] <= t_s[b - 1] - settle_s)
        if settle_s > 0:
            rule += f", minus {settle_s:g} s at each end of every airborne stretch"
    return mask, rule


MAX_ABS_POS_M = 1e5
MAX_ABS_VEL_M_S = 300.0
MAX_ABS_RATE_RAD_S = 100.0


def plausible_mask(s: SampleArrays) -> NDArray[np.bool_]:
    """Samples whose values a multicopter can have (|pos| < 100 km, |vel| < 300 m/s,
    |rate| < 100 rad/s, thrust in [-0.5, 1.5], unit quaternion); false for damaged data."""
    with np.errstate(invalid="ignore"):
        ok = np.all(np.abs(s.pos_ned_m) < MAX_ABS_POS_M, axis=1)
        ok &= np.all(np.abs(s.vel_ned_m_s) < MAX_ABS_VEL_M_S, axis=1)
        ok &= np.all(np.abs(s.omega_frd_rad_s) < MAX_ABS_RATE_RAD_S, axis=1)
        ok &= (s.thrust > -0.5) & (s.thrust < 1.5)
        ok &= np.abs(np.linalg.norm(s.q_nb, axis=1) - 1.0) < 1e-3
    return ok


def monotonic_keep(t: NDArray) -> NDArray[np.bool_]:
    """Which time stamps to keep so that time strictly increases.

    An isolated damaged stamp (one far ahead or behind both neighbours, which
    agree with each other) is dropped on its own, so it cannot hide the rest
    of the log; then duplicates and out-of-order stamps are dropped.
    """
    t = np.asarray(t)
    n = len(t)
    keep = np.ones(n, dtype=bool)
    if n > 2:
        prev, cur, nxt = t[:-2], t[1:-1], t[2:]
        spike = (cur > nxt) & (prev < nxt)
        dip = (cur < prev) & (nxt > prev)
        keep[1:-1] &= ~(spike | dip)
        if t[0] > t[1] and t[1] < t[2]:
            keep[0] = False
    idx = np.flatnonzero(keep)
    tk = t[idx]
    ok = np.ones(len(tk), dtype=bool)
    if len(tk) > 1:
        ok[1:] = tk[1:] > np.maximum.accumulate(tk)[:-1]
    keep[idx[~ok]] = False
    return keep


def _thrust_rule(thrust: NDArray[np.float64], armed: NDArray[np.int64] | None, thrust_min: float) -> NDArray[np.bool_]:
    m = np.asarray(thrust) > thrust_min
    if armed is not None:
        m &= np.asarray(armed) != 0
    return m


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
) -> LogData:
    """Assemble ``LogData`` from aligned arrays; raise ``TelemetryError`` when nothing is usable."""
    fields_ = ("t_s", "t_boot_s", "dt_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust",
               "motors", "rate_sp_frd_rad_s", "segment", "att_t_boot_s")
    n = len(arrays["t_s"])
    if n < 2:
        what = f"; missing streams: {', '.join(missing)}" if missing else ""
        raise TelemetryError(f"{source}: no usable aligned state/control samples ({n} found){what}")
    all_s = SampleArrays(**{k: arrays[k] for k in fields_ if k in arrays})
    stats = dict(stats)
    plausible = plausible_mask(all_s)
    if not plausible.all():
        # Logs without checksums (ULog, DataFlash) can carry damaged values: drop, count, split segments.
        stats["implausible_samples"] = int((~plausible).sum())
        notes = notes + [f"{stats['implausible_samples']} samples with physically impossible values dropped"]
        keep = plausible
        all_s = all_s.select(keep)
        in_air = None if in_air is None else np.asarray(in_air)[keep]
        armed = None if armed is None else np.asarray(armed)[keep]
    mask, rule = airborne_mask(all_s.t_s, all_s.thrust, in_air, armed)
    air = all_s.select(mask)
    stats["samples_aligned"] = n
    stats["samples_airborne"] = len(air)
    if len(air) < 2:
        raise TelemetryError(
            f"{source}: no airborne flight found ({n} aligned samples, airborne rule: {rule})")
    est_t = np.asarray(estimator_t_s, dtype=float).reshape(-1)
    est_r = np.asarray(estimator_test_ratios, dtype=float).reshape(len(est_t), -1) if len(est_t) else np.zeros((0, 6))
    return LogData(
        samples=air, all_samples=all_s, airborne=mask, airborne_rule=rule,
        estimator_t_s=est_t, estimator_test_ratios=est_r, stats=stats, t0_unix_s=float(t0_unix_s),
        source=str(source), kind=kind, autopilot=autopilot, notes=notes,
    )
