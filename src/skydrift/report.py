"""The analysis report of one flight log: a PNG figure and an optional self-contained HTML page.

The figure shows, over the log's time (s since its first message): SD_t against
the threshold T with the warnings marked; the share of each residual group
(position, velocity, attitude, rate) in the windowed divergence; the position
and attitude tracks (ground phases greyed out); and the horizontal track seen
from above.  The HTML page embeds the same figure (base64) plus the warnings,
the reader's counters and the profile used, so it can be mailed as one file.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .drift import GROUP_NAMES
from .frames import euler_from_quat

GROUP_COLORS = {"position": "tab:blue", "velocity": "tab:orange", "attitude": "tab:green", "rate": "tab:red"}


def group_shares(group_sd: np.ndarray) -> np.ndarray:
    """Per-sample share of each residual group in the windowed divergence (rows sum to 1; NaN where undefined)."""
    g = np.asarray(group_sd, dtype=float)
    total = g.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, g / total, np.nan)


def _nan_breaks(t: np.ndarray, segment: np.ndarray, *ys: np.ndarray):
    """Insert NaN rows at segment changes so plotted lines never bridge a gap."""
    if len(t) < 2:
        return (t, *ys)
    cut = np.flatnonzero(segment[1:] != segment[:-1]) + 1
    t2 = np.insert(t.astype(float), cut, np.nan)
    out = [t2]
    for y in ys:
        y = np.asarray(y, dtype=float)
        out.append(np.insert(y, cut, np.nan, axis=0))
    return tuple(out)


def plot_report(data: Any, result: Any, path: str | Path, *, title: str | None = None) -> Path:
    """Draw the report figure to ``path`` (PNG).

    Parameters
    ----------
    data : LogData
        The log (``all_samples`` for the tracks, ``samples`` scored).
    result : DriftResult
        The detector's output on ``data.samples``.
    path : path
        Output PNG.
    title : str, optional
        Figure title (default: the log's file name).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    s = data.samples
    a = data.all_samples
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(12, 11), constrained_layout=True)
    gs = fig.add_gridspec(4, 3)
    ax_sd = fig.add_subplot(gs[0, :])
    ax_c = fig.add_subplot(gs[1, :], sharex=ax_sd)
    ax_p = fig.add_subplot(gs[2, :2], sharex=ax_sd)
    ax_a = fig.add_subplot(gs[3, :2], sharex=ax_sd)
    ax_xy = fig.add_subplot(gs[2:, 2])

    seg = result.segment if result.segment is not None else s.segment
    t, sd, div = _nan_breaks(s.t_s, seg, result.sd, result.divergence)
    ax_sd.plot(t, div, color="0.75", lw=0.6, label="divergence $D_t$")
    ax_sd.plot(t, sd, color="k", lw=1.2, label="stability drift $SD_t$")
    ax_sd.axhline(result.threshold, color="tab:red", ls="--", lw=1.0, label=f"threshold T = {result.threshold:.3g}")
    for i, w in enumerate(result.warnings):
        ax_sd.axvline(w.t_s, color="tab:red", alpha=0.6, lw=1.0, label="warning" if i == 0 else None)
    finite = np.isfinite(result.sd)
    top = max(result.threshold * 2.0, float(np.nanpercentile(result.sd, 99.5)) * 1.2 if finite.any() else 1.0)
    ax_sd.set_ylim(0, top)
    ax_sd.set_ylabel("divergence units")
    ax_sd.legend(loc="upper left", fontsize=8, ncol=4)
    ax_sd.set_title(title or Path(data.source).name)

    shares = group_shares(result.group_sd)
    tt, *sh = _nan_breaks(s.t_s, seg, *[shares[:, k] for k in range(shares.shape[1])])
    ax_c.stackplot(tt, np.nan_to_num(np.vstack(sh)), labels=list(GROUP_NAMES),
                   colors=[GROUP_COLORS[g] for g in GROUP_NAMES], alpha=0.8)
    ax_c.set_ylim(0, 1)
    ax_c.set_ylabel("share of $SD_t$")
    ax_c.legend(loc="upper left", fontsize=8, ncol=4)

    ta, pn, pe, pd = _nan_breaks(a.t_s, a.segment, a.pos_ned_m[:, 0], a.pos_ned_m[:, 1], a.pos_ned_m[:, 2])
    ax_p.plot(ta, pn, label="north")
    ax_p.plot(ta, pe, label="east")
    ax_p.plot(ta, -pd, label="up (-down)")
    ax_p.set_ylabel("position (m)")
    ax_p.legend(loc="upper left", fontsize=8, ncol=3)
    eul = np.degrees(euler_from_quat(a.q_nb)) if len(a) else np.zeros((0, 3))
    ta, r, p, y = _nan_breaks(a.t_s, a.segment, eul[:, 0], eul[:, 1], eul[:, 2])
    ax_a.plot(ta, r, label="roll")
    ax_a.plot(ta, p, label="pitch")
    ax_a2 = ax_a.twinx()
    ax_a2.plot(ta, y, color="0.5", lw=0.8, label="yaw")
    ax_a2.set_ylabel("yaw (deg)")
    ax_a.set_ylabel("roll, pitch (deg)")
    ax_a.set_xlabel("time since the log's first message (s)")
    ax_a.legend(loc="upper left", fontsize=8, ncol=2)
    for ax in (ax_p, ax_a):
        _shade_ground(ax, a.t_s, data.airborne)
        for w in result.warnings:
            ax.axvline(w.t_s, color="tab:red", alpha=0.4, lw=0.8)

    ax_xy.plot(a.pos_ned_m[:, 1], a.pos_ned_m[:, 0], color="0.7", lw=0.6, label="all")
    ax_xy.plot(s.pos_ned_m[:, 1], s.pos_ned_m[:, 0], color="tab:blue", lw=0.8, label="scored")
    for w in result.warnings:
        i = int(np.searchsorted(s.t_s, w.t_s))
        if i < len(s):
            ax_xy.plot(s.pos_ned_m[i, 1], s.pos_ned_m[i, 0], "v", color="tab:red")
    ax_xy.set_xlabel("east (m)")
    ax_xy.set_ylabel("north (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(fontsize=8)
    ax_xy.set_title("track from above")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _shade_ground(ax: Any, t: np.ndarray, airborne: np.ndarray) -> None:
    """Grey out the stretches that were not scored (ground, take-off / landing transients)."""
    if not len(t):
        return
    off = ~np.asarray(airborne, dtype=bool)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], off.astype(np.int8), [0]))))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[b - 1], color="0.9", zorder=0)


def write_html(path: str | Path, *, png: Path, summary: dict[str, Any], warnings: list[dict[str, Any]]) -> Path:
    """A self-contained HTML report: the figure inline, the warnings and the counters as tables."""
    path = Path(path)
    img = base64.b64encode(Path(png).read_bytes()).decode("ascii")

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "" if not math.isfinite(v) else f"{v:.4g}"
        if isinstance(v, (dict, list)):
            return html.escape(json.dumps(v, default=str))
        return html.escape(str(v))

    rows = "".join(
        "<tr>" + "".join(f"<td>{cell(w.get(k))}</td>" for k in ("t_s", "t_boot_s", "sd", "threshold", "dominant", "contributions")) + "</tr>"
        for w in warnings
    ) or '<tr><td colspan="6">no warning</td></tr>'
    info = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{cell(v)}</td></tr>" for k, v in summary.items())
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>skydrift analysis: {html.escape(str(summary.get('log', '')))}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:1em auto}}table{{border-collapse:collapse;margin:1em 0}}
td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px}}img{{max-width:100%}}</style></head>
<body><h1>skydrift analysis</h1>
<h2>Warnings</h2><table><tr><th>t_s</th><th>t_boot_s</th><th>SD</th><th>T</th><th>dominant</th><th>contributions</th></tr>{rows}</table>
<img alt="report figure" src="data:image/png;base64,{img}">
<h2>Details</h2><table>{info}</table>
</body></html>
"""
    path.write_text(page)
    return path
