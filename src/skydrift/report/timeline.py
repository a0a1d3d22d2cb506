"""What the report shows, on one time axis: the pure extraction shared by the PNG and the HTML page.

``build_timeline(data, result)`` turns a ``LogData`` (``skydrift.alignment.logdata``) and a
detector's ``DriftResult`` into a ``Timeline``: every series on the log's time (s since
its first message), the stretches that were not scored and why, the decision state,
the warnings in a pilot's words, the flight modes when the log has them, and the log's
start as a date only when it is a wall-clock time.  Both results are understood: the
0.1 one (one SD against one T, group shares) and the grouped one (``groups``,
``group_sd`` per group against ``group_threshold``, a decision ``statistic`` against
``statistic_limit``); attributes are read with ``getattr`` so either
draws what it has.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..alerts import Stage, pilot_text
from ..alignment.logdata import WALL_CLOCK_MIN_S
from ..frames import euler_from_quat

GAP_FACTOR = 5.0
"""An interval longer than this many median intervals between scored samples is a gap."""
OLD_GROUPS = ("position", "velocity", "attitude", "rate")
"""Group order of the 0.1 result's ``group_sd`` (shares, not per-group thresholds)."""


@dataclass(frozen=True)
class Span:
    """A time stretch (s, log time) with a label: a not-scored reason or a flight mode."""

    t_start_s: float
    t_end_s: float
    label: str


@dataclass
class Timeline:
    """Everything the report draws (see module docstring); arrays are on ``t_s`` unless named."""

    title: str
    t_range_s: tuple[float, float]
    t_s: NDArray[np.float64]
    sd: NDArray[np.float64]
    divergence: NDArray[np.float64]
    threshold: float
    scored: bool
    not_scored_message: str
    groups: tuple[str, ...]
    group_sd: NDArray[np.float64]
    group_threshold: NDArray[np.float64] | None
    decision_kind: str
    decision: NDArray[np.float64]
    decision_limit: float
    decision_label: str
    track_t_s: NDArray[np.float64]
    pos_ned_m: NDArray[np.float64]
    euler_deg: NDArray[np.float64]
    warnings: list[dict[str, Any]] = field(default_factory=list)
    not_scored: list[Span] = field(default_factory=list)
    modes: list[Span] = field(default_factory=list)
    start_text: str = ""
    rule: str = ""
    paper_warnings: int = 0
    group_symbol: str = "SD"
    """What ``group_sd`` holds, per group: ``z`` (the default rule's z-score) or ``SD`` (SD_g)."""
    group_unit: str = "divergence units"
    """Its unit: ``σ`` (sigma-equivalents) for the z-score."""
    group_level_symbol: str = "T"
    """The name of its level ``group_threshold``: ``κ`` (the CUSUM allowance) for the z-score, else ``T``."""
    peaks: tuple[float, float, float, float] = (math.nan, math.nan, math.nan, math.nan)
    """Default rule: (largest CUSUM S, h, largest excess, its limit) over the log (``_peak_ratios``)."""


def start_text(data: Any) -> str:
    """The log's start for a reader: a UTC date for a wall-clock start, else what the clock is."""
    t0 = float(getattr(data, "t0_unix_s", float("nan")))
    if math.isfinite(t0) and t0 >= WALL_CLOCK_MIN_S:
        return "log start " + datetime.fromtimestamp(t0, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    if math.isfinite(t0):
        return f"log start at {t0:.1f} s on the vehicle's boot clock (no wall-clock time in the log)"
    return "log start: no wall-clock time in the log"


def nan_breaks(t: NDArray, segment: NDArray | None, *ys: NDArray) -> tuple[NDArray, ...]:
    """Insert NaN rows at segment changes so plotted lines never bridge a gap."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2 or segment is None:
        return (t, *(np.asarray(y, dtype=float) for y in ys))
    seg = np.asarray(segment)
    cut = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    out = [np.insert(t, cut, np.nan)]
    for y in ys:
        out.append(np.insert(np.asarray(y, dtype=float), cut, np.nan, axis=0))
    return tuple(out)


def segment_slices(segment: NDArray | None, n: int) -> list[slice]:
    """One slice of ``range(n)`` per run of equal ``segment`` ids (one slice when ``segment`` is None),
    for drawings that cannot take NaN breaks (filled areas)."""
    if segment is None or n < 2:
        return [slice(0, n)] if n else []
    seg = np.asarray(segment)
    cut = (np.flatnonzero(seg[1:] != seg[:-1]) + 1).tolist()
    return [slice(a, b) for a, b in zip([0] + cut, cut + [n])]


def runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(first, last) index of each run of True in ``mask``."""
    m = np.asarray(mask, dtype=np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], m, [0]))))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def time_above(clock_s: NDArray, above: NDArray[np.bool_], segment: NDArray | None) -> NDArray[np.float64]:
    """How long SD has been above T without a break (s on ``clock_s``; 0 below T).

    The 0.1 warning rule fires when this reaches the profile's persistence
    (``min_duration_s``), so drawing it explains SD above T without a warning.
    """
    clock = np.asarray(clock_s, dtype=float)
    above = np.asarray(above, dtype=bool)
    seg = np.zeros(len(clock), dtype=np.int64) if segment is None else np.asarray(segment)
    out = np.zeros(len(clock))
    start = float("nan")
    for i in range(len(clock)):
        if above[i] and (i == 0 or not above[i - 1] or seg[i] != seg[i - 1]):
            start = clock[i]
        out[i] = clock[i] - start if above[i] else 0.0
    return out


def _modes(data: Any, t_end_s: float) -> list[Span]:
    """Flight-mode stretches from ``data.flight_modes`` (sequence of (t_s, name) or dicts), if the log has them."""
    raw = getattr(data, "flight_modes", None)
    if raw is None:
        raw = getattr(data, "modes", None)
    if not raw:
        return []
    pts: list[tuple[float, str]] = []
    for m in raw:
        if isinstance(m, dict):
            t, name = m.get("t_s"), m.get("mode", m.get("name"))
        elif isinstance(m, (tuple, list)) and len(m) >= 2:
            t, name = m[0], m[1]
        else:
            t, name = getattr(m, "t_s", None), getattr(m, "mode", getattr(m, "name", None))
        if t is not None and name is not None and math.isfinite(float(t)):
            pts.append((float(t), str(name)))
    pts.sort()
    return [Span(t, pts[i + 1][0] if i + 1 < len(pts) else t_end_s, name) for i, (t, name) in enumerate(pts)]


def _not_scored(data: Any, t_s: NDArray, sd: NDArray, segment: NDArray | None) -> list[Span]:
    """The not-scored stretches (s, log time): the log's own (``LogData.not_scored``, as summary.json and
    ``info`` give them: on the ground, lift-off settling), then where the SD window was filling and where
    the telemetry stopped (an interval of the log's samples longer than ``GAP_FACTOR`` median ones) outside
    the log's own stretches (one of those keeps the name summary.json gives it)."""
    own = [Span(float(d["from"]), float(d["to"]), str(d.get("reason") or "not scored"))
           for d in (getattr(data, "not_scored", None) or [])]
    spans = list(own)
    seg = np.zeros(len(t_s), dtype=np.int64) if segment is None else np.asarray(segment)
    for i, j in runs(~np.isfinite(sd)) if len(t_s) else []:
        # to the first sample with an SD, unless the segment ended first (then it never filled)
        end = j + 1 if j + 1 < len(t_s) and seg[j + 1] == seg[j] else j
        spans.append(Span(float(t_s[i]), float(t_s[end]), "SD window filling"))
    ta = np.asarray(data.all_samples.t_s, dtype=float)
    dt = np.diff(ta)
    if (dt > 0).any():
        med = float(np.median(dt[dt > 0]))
        for k in np.flatnonzero(dt > GAP_FACTOR * med):
            if not any(o.t_start_s <= ta[k] and ta[k + 1] <= o.t_end_s for o in own):
                spans.append(Span(float(ta[k]), float(ta[k + 1]), "telemetry gap"))
    return sorted(spans, key=lambda s: s.t_start_s)


def never_scored_reason(data: Any, result: Any) -> str:
    """Why a log has no SD at all ('' when it was scored)."""
    n = len(data.samples)
    sd = np.asarray(getattr(result, "sd", np.zeros(0)), dtype=float)
    if n and np.isfinite(sd).any():
        return ""
    notes = [str(x) for x in (getattr(data, "notes", None) or [])]
    if not n:
        why = "no airborne sample" if len(data.all_samples) else "no aligned sample in the log"
    else:
        why = f"only {n} airborne samples: the SD window never filled"
    return "This log was never scored: " + why + (". " + "; ".join(notes) if notes else ".")


def _warning_records(result: Any, decision_kind: str) -> list[dict[str, Any]]:
    out = []
    for w in getattr(result, "warnings", []) or []:
        group = getattr(w, "group", None) or getattr(w, "dominant", "") or ""
        sd, thr = float(getattr(w, "sd", float("nan"))), float(getattr(w, "threshold", float("nan")))
        # what decided it, in the rule's own numbers (``WarningEvent.decision_text``): the default rule
        # decides on the CUSUM or the limit on the excess, not on SD against T
        said = getattr(w, "decision_text", None)
        decision = said() if callable(said) else f"SD {sd:.3g} > T {thr:.3g}"
        out.append({
            "t_s": float(w.t_s), "t_boot_s": float(getattr(w, "t_boot_s", float("nan"))),
            "t_cross_s": float(getattr(w, "t_cross_s", float("nan"))), "sd": sd, "threshold": thr, "group": str(group),
            "contributions": dict(getattr(w, "contributions", {}) or {}), "text": pilot_text(group, Stage.WARNING),
            "decision": decision,
        })
    return out


@dataclass(frozen=True)
class RuleTrace:
    """One test of a warning rule over the log: a series (on the result's ``t_s``) against its level."""

    name: str
    """What the series is, e.g. ``CUSUM of the drift excess``."""
    symbol: str
    """Its symbol: ``S_t``, ``Z_t`` or ``SD_t``."""
    values: NDArray[np.float64]
    level: float
    level_name: str
    """The level's symbol as ``WarningEvent.decision_text`` writes it: ``h``, ``limit`` or ``T``."""
    unit: str
    """The unit of both (``σ·s``, ``σ``; '' for SD, in divergence units)."""


def is_default_rule(result: Any) -> bool:
    """Whether the result was decided by the default rule (a CUSUM statistic, not the paper's SD > T)."""
    return getattr(result, "rule", "default") != "paper" and getattr(result, "statistic", None) is not None


def rule_traces(result: Any) -> list[RuleTrace]:
    """The tests the result's rule warns on, each against its level: the default rule's CUSUM S_t against
    h (σ·s) and, when the profile has one, its uncapped drift excess against the limit (σ); the paper
    rule's SD_t against T.  The same names and units as the warnings' ``decision_text``."""
    if not is_default_rule(result):
        return [RuleTrace("stability drift", "SD_t", np.asarray(result.sd, dtype=float), float(result.threshold), "T", "")]
    out = [RuleTrace("CUSUM of the drift excess", "S_t", np.asarray(result.statistic, dtype=float),
                     float(result.statistic_limit), "h", "σ·s")]
    raw, limit = getattr(result, "raw_excess", None), float(getattr(result, "excess_limit", math.inf))
    if raw is not None and math.isfinite(limit):
        out.append(RuleTrace("drift excess", "Z_t", np.asarray(raw, dtype=float), limit, "limit", "σ"))
    return out


def rule_text(result: Any) -> str:
    """The result's rule with its levels, e.g. ``default (CUSUM level h = 16.3 σ·s, limit on the excess
    23.8 σ)`` or ``paper (SD against T = 1.27)``."""
    if not is_default_rule(result):
        return f"paper (SD against T = {float(result.threshold):.3g})"
    limit = float(getattr(result, "excess_limit", math.inf))
    return (f"default (CUSUM level h = {float(result.statistic_limit):.3g} σ·s"
            + (f", limit on the excess {limit:.3g} σ)" if math.isfinite(limit) else ")"))


def _peak_ratios(result: Any) -> tuple[float, float, float, float]:
    """The default rule's largest CUSUM and excess over the log with their levels (S max, h, Z max,
    its limit); NaN where the result has none."""
    nan = float("nan")
    if getattr(result, "rule", "") != "default":
        return nan, nan, nan, nan

    def peak(x: Any) -> float:
        a = np.asarray(x if x is not None else [], dtype=float)
        return float(np.nanmax(a)) if np.isfinite(a).any() else nan

    return (peak(getattr(result, "statistic", None)), float(getattr(result, "statistic_limit", nan)),
            peak(getattr(result, "raw_excess", None)), float(getattr(result, "excess_limit", nan)))


def build_timeline(data: Any, result: Any, *, title: str | None = None, persistence_s: float | None = None) -> Timeline:
    """The report's content for ``data`` scored into ``result`` (see module docstring).

    Parameters
    ----------
    data : LogData
    result : DriftResult (0.1 or grouped)
    title : heading (default: the log's file name).
    persistence_s : the profile's ``min_duration_s`` (s), drawn as the limit of the time
        above T for a 0.1 result; None when not known.
    """
    s, a = data.samples, data.all_samples
    t_s = np.asarray(s.t_s, dtype=float)
    segment = getattr(result, "segment", None)
    if segment is None:
        segment = s.segment
    sd = np.asarray(result.sd, dtype=float)
    thr = float(result.threshold)
    ta = np.asarray(a.t_s, dtype=float)
    ends = [x for x in (ta[:1], ta[-1:], t_s[:1], t_s[-1:]) if x.size]
    t_range = (float(min(e[0] for e in ends)), float(max(e[0] for e in ends))) if ends else (0.0, 1.0)
    if t_range[1] <= t_range[0]:
        t_range = (t_range[0], t_range[0] + 1.0)
    groups = tuple(getattr(result, "groups", ()) or ())
    excess = getattr(result, "group_excess", None)  # the detector's default rule: per-group z (sigma-equivalents)
    gsd = np.asarray(excess if excess is not None else getattr(result, "group_sd", np.zeros((len(t_s), 0))), dtype=float)
    gthr = getattr(result, "group_threshold", None)
    if gsd.ndim == 2 and gthr is not None and gsd.shape[1] != len(np.atleast_1d(gthr)):
        gthr = None
    if groups and gthr is not None and gsd.ndim == 2 and gsd.shape[1] == len(groups):
        group_threshold = np.asarray(gthr, dtype=float)
    else:
        groups = OLD_GROUPS[: gsd.shape[1]] if gsd.ndim == 2 else ()
        group_threshold = None
    stat = getattr(result, "statistic", None)
    if stat is not None and getattr(result, "statistic_limit", None) is not None and getattr(result, "rule", "default") != "paper":
        decision_kind = "statistic"
        cusum = rule_traces(result)[0]
        decision, limit, label = cusum.values, cusum.level, f"{cusum.name} {cusum.symbol} ({cusum.unit})"
    else:
        decision_kind = "time_above"
        tb = np.asarray(getattr(result, "t_boot_s", np.full(len(t_s), np.nan)), dtype=float)
        clock = np.where(np.isfinite(tb), tb, t_s) if np.isfinite(tb).all() else t_s
        decision = time_above(clock, np.asarray(result.above, dtype=bool), segment)
        limit = float(persistence_s) if persistence_s is not None else float("nan")
        label = "time SD has been above T (s)"
    # the default rule's groups are z-scores (sigma-equivalents) against kappa, not SD_g against T_g
    zs = excess is not None and group_threshold is not None
    eul = np.degrees(euler_from_quat(a.q_nb)) if len(a) else np.zeros((0, 3))
    reason = never_scored_reason(data, result)
    return Timeline(
        title=title or Path(str(getattr(data, "source", "log"))).name,
        t_range_s=t_range, t_s=t_s, sd=sd, divergence=np.asarray(result.divergence, dtype=float), threshold=thr,
        scored=not reason, not_scored_message=reason, groups=groups, group_sd=gsd, group_threshold=group_threshold,
        decision_kind=decision_kind, decision=decision, decision_limit=limit, decision_label=label,
        track_t_s=ta, pos_ned_m=np.asarray(a.pos_ned_m, dtype=float), euler_deg=eul,
        warnings=_warning_records(result, decision_kind), not_scored=_not_scored(data, t_s, sd, segment),
        modes=_modes(data, t_range[1]), start_text=start_text(data), rule=str(getattr(result, "rule", "") or ""),
        paper_warnings=len(getattr(result, "paper_warnings", None) or []), peaks=_peak_ratios(result),
        group_symbol="z" if zs else "SD", group_unit="σ" if zs else "divergence units",
        group_level_symbol="κ" if zs else "T",
    )


def headline(tl: Timeline) -> str:
    """One sentence: did it warn, when and why (plain text)."""
    if not tl.scored:
        return tl.not_scored_message
    if not tl.warnings:
        s_max, h, z_max, z_lim = tl.peaks
        if tl.rule == "default" and math.isfinite(h):
            said = f"No warning: the CUSUM of the drift excess peaked at {s_max:.3g} of h = {h:.3g} σ·s"
            if math.isfinite(z_lim) and math.isfinite(z_max):
                said += f", the excess at {z_max:.3g} of its limit {z_lim:.3g} σ"
            if tl.paper_warnings:
                said += (f". The paper rule, scored beside it (SD against T = {tl.threshold:.3g}), warned "
                         f"{tl.paper_warnings} time(s); the default rule decides")
            return said + "."
        peak = float(np.nanmax(tl.sd)) if np.isfinite(tl.sd).any() else float("nan")
        return f"No warning: the stability drift peaked at {peak:.3g}, threshold T = {tl.threshold:.3g}."
    w = tl.warnings[0]
    more = f" ({len(tl.warnings) - 1} more later)" if len(tl.warnings) > 1 else ""
    boot = f" (vehicle clock {w['t_boot_s']:.1f} s)" if math.isfinite(w["t_boot_s"]) else ""
    return (f"Warned at t = {w['t_s']:.1f} s{boot}{more}: {w['decision']}, mostly from the "
            f"{w['group'] or 'unknown'} group - pilot alert \"{w['text']}\".")
