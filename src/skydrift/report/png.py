"""The report figure (PNG) of one analysed flight log, every time panel on one shared axis.

Top to bottom, all on the log's time (s since its first message): SD_t against T; the
groups (default rule: each group's z-score over its level kappa; paper rule: each group's
share of the windowed divergence); the rule's tests against their levels (default rule: the
CUSUM against h and the excess against its limit, one panel each; paper rule: the time above T
against the persistence), position, attitude and, when the log has them, the flight modes.
Warnings are red vertical lines on every panel; the stretches that were not scored are shaded,
their reason written in the top panel.  On the right: the horizontal track seen from above.
A result with no scored sample says so in the top panel instead of leaving it empty
(``skydrift analyze`` draws no figure for a log it cannot score: its summary gives the reason).
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg", force=False)  # a report is drawn to a file, never to a window
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402

from ..drift import group_shares  # noqa: E402
from .timeline import RuleTrace, Timeline, build_timeline, headline, is_default_rule, nan_breaks, rule_traces  # noqa: E402

GROUP_COLORS = {"position": "tab:blue", "velocity": "tab:orange", "attitude": "tab:green", "rate": "tab:red",
                "specific_force": "tab:purple", "angular_rate": "tab:brown", "kinematics": "tab:cyan", "timing": "tab:olive"}
TIME_LABEL = "time since the log's first message (s)"
SUMMARY_WARNINGS = 6
"""Warnings written out in the figure's text box; the rest are counted."""


def group_color(name: str, k: int) -> str:
    """A stable colour per group name (matplotlib's cycle for unknown names)."""
    return GROUP_COLORS.get(name, f"C{k % 10}")


def _segment(data: Any, result: Any) -> np.ndarray:
    seg = getattr(result, "segment", None)
    return data.samples.segment if seg is None else seg


def plot_report(data: Any, result: Any, path: str | Path, *, title: str | None = None,
                persistence_s: float | None = None) -> Path:
    """Draw the report figure to ``path`` (PNG).

    Parameters
    ----------
    data : LogData
        The log (``all_samples`` for the tracks, ``samples`` scored).
    result : DriftResult
        The detector's output on ``data.samples`` (0.1 or grouped, see ``timeline``).
    path : path
        Output PNG.
    title : str, optional
        Figure title (default: the log's file name).
    persistence_s : float, optional
        The profile's ``min_duration_s`` (s), drawn as the limit of the time above T.
    """
    tl = build_timeline(data, result, title=title, persistence_s=persistence_s)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    seg = _segment(data, result)
    # the default rule's tests each against its level (the CUSUM, the excess: what its warnings
    # quote); the paper rule's SD against T is the first panel, its time above T the decision panel
    traces = rule_traces(result) if is_default_rule(result) else []
    decision_rows = [f"rule{k}" for k in range(len(traces))] or ["decision"]
    rows = ["sd", "groups", *decision_rows, "position", "attitude"] + (["modes"] if tl.modes else [])
    heights = {"sd": 3.0, "groups": 2.0, "decision": 1.6, "position": 2.2, "attitude": 2.2, "modes": 0.7,
               **{r: 1.6 for r in decision_rows}}
    fig = plt.figure(figsize=(14, 2.2 * len(rows) + 1.0))
    # fixed margins, not constrained_layout: it costs more than the drawing itself on a long log
    gs = fig.add_gridspec(len(rows), 3, height_ratios=[heights[r] for r in rows], left=0.06, right=0.985,
                          top=0.955, bottom=0.045, hspace=0.5, wspace=0.3)
    axes: dict[str, Any] = {}
    first = None
    for i, r in enumerate(rows):
        axes[r] = fig.add_subplot(gs[i, :2], sharex=first)
        first = first or axes[r]
    split = max(1, len(rows) - 2)
    ax_txt = fig.add_subplot(gs[:split, 2])
    ax_xy = fig.add_subplot(gs[split:, 2])

    _draw_sd(axes["sd"], tl, seg)
    _draw_groups(axes["groups"], tl, seg)
    if traces:
        for k, trace in enumerate(traces):
            draw_rule_trace(axes[f"rule{k}"], tl.t_s, trace, seg, color=("tab:blue", "tab:purple")[k % 2])
            axes[f"rule{k}"].legend(loc="upper left", fontsize=7, ncol=2)
    else:
        _draw_decision(axes["decision"], tl, seg)
    _draw_tracks(axes["position"], axes["attitude"], tl, data)
    if "modes" in axes:
        _draw_modes(axes["modes"], tl)
    for r, ax in axes.items():
        for span in tl.not_scored:
            ax.axvspan(span.t_start_s, span.t_end_s, color="0.88", zorder=0, lw=0)
        for k, w in enumerate(tl.warnings):
            ax.axvline(w["t_s"], color="tab:red", alpha=0.7, lw=1.2, label="warning" if (k == 0 and r == "sd") else None)
        ax.set_xlabel(TIME_LABEL, fontsize=8)
        ax.tick_params(labelbottom=True, labelsize=8)
        ax.grid(alpha=0.3)
    axes["sd"].set_xlim(*tl.t_range_s)
    axes["sd"].legend(loc="upper left", fontsize=8, ncol=5)
    _label_not_scored(axes["sd"], tl)
    fig.suptitle(f"skydrift analysis: {tl.title}", fontsize=12)
    _draw_summary(ax_txt, tl)
    _draw_xy(ax_xy, data, tl)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _draw_summary(ax: Any, tl: Timeline) -> None:
    """The page's words: what happened, the warnings in a pilot's terms, what was not scored."""
    ax.axis("off")
    lines = [headline(tl), "", tl.start_text]
    for w in tl.warnings[:SUMMARY_WARNINGS]:
        lines += ["", f"warning at t = {w['t_s']:.1f} s: {w['decision']}, group {w['group']}",
                  f"  alert: {w['text']}"]
    if len(tl.warnings) > SUMMARY_WARNINGS:
        lines += ["", f"… {len(tl.warnings) - SUMMARY_WARNINGS} more warnings (warnings.jsonl)"]
    reasons = sorted({s.label for s in tl.not_scored})
    if reasons:
        lines += ["", "grey = not scored: " + "; ".join(reasons)]
    text = "\n".join(textwrap.fill(x, 50, subsequent_indent="  ") if x else "" for x in lines)
    ax.text(0.0, 1.0, text, transform=ax.transAxes, va="top", ha="left", fontsize=8.5, family="monospace")


def _draw_sd(ax: Any, tl: Timeline, seg: np.ndarray) -> None:
    t, sd, div = nan_breaks(tl.t_s, seg, tl.sd, tl.divergence)
    if len(t):
        ax.plot(t, div, color="0.7", lw=0.5, label="divergence $D_t$")
        ax.plot(t, sd, color="k", lw=1.2, label="stability drift $SD_t$")
    ax.axhline(tl.threshold, color="tab:red", ls="--", lw=1.0, label=f"threshold T = {tl.threshold:.3g}")
    finite = np.isfinite(tl.sd)
    top = max(tl.threshold * 2.0, float(np.nanpercentile(tl.sd, 99.5)) * 1.2 if finite.any() else 1.0)
    ax.set_ylim(0, top if np.isfinite(top) and top > 0 else 1.0)
    ax.set_ylabel("SD (divergence units)")
    if not tl.scored:
        ax.text(0.5, 0.5, tl.not_scored_message, transform=ax.transAxes, ha="center", va="center", fontsize=11,
                wrap=True, color="tab:red", bbox={"facecolor": "white", "edgecolor": "tab:red"})


def _label_not_scored(ax: Any, tl: Timeline) -> None:
    """Write each not-scored reason once, at the top of its first (widest) stretch."""
    seen: dict[str, Any] = {}
    for span in tl.not_scored:
        if span.label not in seen or (span.t_end_s - span.t_start_s) > (seen[span.label].t_end_s - seen[span.label].t_start_s):
            seen[span.label] = span
    width = tl.t_range_s[1] - tl.t_range_s[0]
    for k, span in enumerate(seen.values()):
        if span.t_end_s - span.t_start_s >= 0.02 * width:
            label = span.label if len(span.label) <= 40 else span.label[:39] + "…"
            ax.text(span.t_start_s, 0.02 + 0.07 * k, " not scored: " + label, transform=ax.get_xaxis_transform(),
                    fontsize=7, va="bottom", color="0.35", clip_on=True)


def _draw_groups(ax: Any, tl: Timeline, seg: np.ndarray) -> None:
    if not tl.groups or tl.group_sd.ndim != 2 or not tl.group_sd.shape[1]:
        ax.text(0.5, 0.5, "no per-group drift in this result", transform=ax.transAxes, ha="center", va="center")
        return
    if tl.group_threshold is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = tl.group_sd / np.where(tl.group_threshold > 0, tl.group_threshold, np.nan)
        t, *cols = nan_breaks(tl.t_s, seg, *[ratio[:, k] for k in range(ratio.shape[1])])
        sym, unit, lvl = tl.group_symbol, tl.group_unit, tl.group_level_symbol
        for k, (g, y) in enumerate(zip(tl.groups, cols)):
            ax.plot(t, y, color=group_color(g, k), lw=1.0, label=f"{g} ({lvl} = {tl.group_threshold[k]:.3g} {unit})")
        ax.axhline(1.0, color="tab:red", ls="--", lw=1.0, label=f"each group's level {lvl}")
        ax.set_ylabel(f"${sym}_g$ / {lvl} (ratio)")
        linear_up_to_level_log_above(ax, 1.0, float(np.nanmax(ratio, initial=0.0)))
    else:
        shares = group_shares(tl.group_sd)
        t, *sh = nan_breaks(tl.t_s, seg, *[shares[:, k] for k in range(shares.shape[1])])
        ax.stackplot(t, np.nan_to_num(np.vstack(sh)) if len(t) else np.zeros((len(sh), 0)), labels=list(tl.groups),
                     colors=[group_color(g, k) for k, g in enumerate(tl.groups)], alpha=0.8)
        ax.set_ylim(0, 1)
        ax.set_ylabel("share of $SD_t$")
    ax.legend(loc="upper left", fontsize=7, ncol=4)


def _draw_decision(ax: Any, tl: Timeline, seg: np.ndarray) -> None:
    t, y = nan_breaks(tl.t_s, seg, tl.decision)
    ax.plot(t, y, color="tab:purple", lw=1.0, label=tl.decision_label)
    if np.isfinite(tl.decision_limit):
        name = "persistence needed" if tl.decision_kind == "time_above" else "decision limit"
        ax.axhline(tl.decision_limit, color="tab:red", ls="--", lw=1.0, label=f"{name} = {tl.decision_limit:.3g}")
    ax.set_ylabel("s above T" if tl.decision_kind == "time_above" else "statistic")
    ax.legend(loc="upper left", fontsize=7, ncol=2)


def draw_rule_trace(ax: Any, t_s: np.ndarray, trace: RuleTrace, segment: np.ndarray | None = None,
                    color: str = "tab:purple") -> None:
    """One test of the warning rule (``timeline.rule_traces``) on ``ax``: the series against time (s),
    broken at segment changes, its level dashed, both labelled with their unit."""
    unit = f" {trace.unit}" if trace.unit else ""
    t, y = nan_breaks(t_s, segment, trace.values)
    ax.plot(t, y, color=color, lw=1.0, label=f"{trace.name} ${trace.symbol}$")
    if np.isfinite(trace.level):
        ax.axhline(trace.level, color="tab:red", ls="--", lw=1.0, label=f"{trace.level_name} = {trace.level:.3g}{unit}")
        low = float(np.nanmin(trace.values, initial=0.0))
        linear_up_to_level_log_above(ax, trace.level, float(np.nanmax(trace.values, initial=0.0)), low=min(0.0, low))
    ax.set_ylabel(f"${trace.symbol}$ ({trace.unit or 'divergence units'})")


def linear_up_to_level_log_above(ax: Any, level: float, top: float, low: float = 0.0) -> None:
    """When a series runs more than 30 times past its ``level`` (an attack drives it thousands of
    times past), the axis is linear from ``low`` up to the level and logarithmic beyond, ticked at
    0, the level and the decades above it (a log axis would spread the values near 0 over ten
    decades; symlog's own ticks put 10^0 on top of 0); otherwise it is left linear."""
    if not (level > 0 and np.isfinite(top) and top > 30 * level):
        return
    ax.set_yscale("symlog", linthresh=level)
    ax.set_ylim(low, top * 1.5)
    decades = [10.0 ** k for k in range(int(np.ceil(np.log10(level))), int(np.log10(top * 1.5)) + 1) if 10.0 ** k > 2 * level]
    ax.set_yticks([0.0, level] + decades, ["0", f"{level:.3g}"] + [f"$10^{{{int(round(np.log10(d)))}}}$" for d in decades])


def _draw_tracks(ax_p: Any, ax_a: Any, tl: Timeline, data: Any) -> None:
    seg = data.all_samples.segment
    ta, pn, pe, pd = nan_breaks(tl.track_t_s, seg, tl.pos_ned_m[:, 0], tl.pos_ned_m[:, 1], tl.pos_ned_m[:, 2])
    ax_p.plot(ta, pn, label="north")
    ax_p.plot(ta, pe, label="east")
    ax_p.plot(ta, -pd, label="up (-down)")
    ax_p.set_ylabel("position (m)")
    ax_p.legend(loc="upper left", fontsize=7, ncol=3)
    ta, r, p, y = nan_breaks(tl.track_t_s, seg, tl.euler_deg[:, 0], tl.euler_deg[:, 1], tl.euler_deg[:, 2])
    ax_a.plot(ta, r, label="roll")
    ax_a.plot(ta, p, label="pitch")
    ax_a2 = ax_a.twinx()
    ax_a2.plot(ta, y, color="0.5", lw=0.8)
    ax_a2.set_ylabel("yaw (deg, grey)", fontsize=8)
    ax_a.set_ylabel("roll, pitch (deg)")
    ax_a.legend(loc="upper left", fontsize=7, ncol=2)


def _draw_modes(ax: Any, tl: Timeline) -> None:
    names = sorted({m.label for m in tl.modes})
    for m in tl.modes:
        k = names.index(m.label)
        ax.axvspan(m.t_start_s, m.t_end_s, color=f"C{k % 10}", alpha=0.35, lw=0)
        ax.text((m.t_start_s + m.t_end_s) / 2, 0.5, m.label, ha="center", va="center", fontsize=7, clip_on=True)
    ax.set_yticks([])
    ax.set_ylabel("mode")


def _draw_xy(ax: Any, data: Any, tl: Timeline) -> None:
    a, s = data.all_samples, data.samples
    # broken at every segment change: two flights (or the stretches of one) are not joined by a line nobody flew
    _, east, north = nan_breaks(a.t_s, a.segment, a.pos_ned_m[:, 1], a.pos_ned_m[:, 0])
    ax.plot(east, north, color="0.7", lw=0.6, label="all")
    _, east, north = nan_breaks(s.t_s, s.segment, s.pos_ned_m[:, 1], s.pos_ned_m[:, 0])
    ax.plot(east, north, color="tab:blue", lw=0.8, label="scored")
    for k, w in enumerate(tl.warnings):
        i = int(np.searchsorted(s.t_s, w["t_s"]))
        if i < len(s):
            ax.plot(s.pos_ned_m[i, 1], s.pos_ned_m[i, 0], "v", color="tab:red", ms=9, label="warning" if k == 0 else None)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title("track from above", fontsize=9)
