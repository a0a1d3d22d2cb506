"""The interactive HTML report: one self-contained page (bokeh, scripts inline, no network).

In the manner of PX4 Flight Review: a headline that says whether, when and why the
detector warned; then stacked plots on ONE linked time axis (pan or zoom one, all
follow): SD_t against T, the groups (the default rule's per-group z-score against its level kappa,
or the 0.1 shares),
the decision state, position, attitude and the flight modes; warnings as red lines
on every plot, not-scored stretches shaded with their reason; then tables of the
warnings, the not-scored stretches, the notes and the run's details.  bokeh is used
because it writes one file with its JavaScript inline (``resources.INLINE``) and links
axes by sharing one range object; Flight Review itself is built on it.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from matplotlib.colors import to_hex

from ..drift import group_shares
from .png import group_color
from .timeline import Timeline, build_timeline, headline, nan_breaks, segment_slices


def _load_bokeh() -> None:
    """Import bokeh's names into this module on first use.

    bokeh takes about 1.5 s of CPU to import and only ``write_html`` needs it; importing it at
    module top made every command (``skydrift demo`` included) pay that at start-up.
    """
    global file_html, column, BoxAnnotation, ColumnDataSource, Div, HoverTool, Label, Range1d, Span, figure, INLINE
    from bokeh.embed import file_html
    from bokeh.layouts import column
    from bokeh.models import BoxAnnotation, ColumnDataSource, Div, HoverTool, Label, Range1d, Span
    from bokeh.plotting import figure
    from bokeh.resources import INLINE

TOOLS = "xpan,xwheel_zoom,box_zoom,reset,save"
STYLE = """<style>
body{font-family:system-ui,sans-serif;max-width:1400px;margin:1em auto;padding:0 1em;color:#222}
.headline{font-size:17px;padding:.6em .9em;border-left:6px solid #c0392b;background:#fdf2f0;margin:.5em 0}
.headline.ok{border-color:#27ae60;background:#eefaf1}.headline.none{border-color:#999;background:#f4f4f4}
table{border-collapse:collapse;margin:.5em 0 1.2em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:13px}
th{background:#f6f6f6}.muted{color:#666;font-size:13px}
</style>"""


def _is_seconds(name: Any) -> bool:
    """Whether a column header (``t (s)``) or a summary key (``t0_unix_s``) names a time or clock in s."""
    name = str(name)
    return name.endswith("(s)") or name.endswith("_s")


def _number(v: Any, seconds: bool = False) -> str:
    """A number as the JSON outputs give it: a time or clock in s to the ms (``t_boot_s`` 2633.952, never
    2634), an integer as an integer, any other float to 4 significant digits; '' when not finite."""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not math.isfinite(v):
        return ""
    return f"{v:.3f}" if seconds else f"{v:.4g}"


def _cell(v: Any, seconds: bool = False) -> str:
    """One table cell; ``seconds``: the value is a time or clock in s (a dict's entries say so by their keys)."""
    if isinstance(v, (int, float, np.integer, np.floating)):
        return _number(v, seconds)
    if isinstance(v, (dict, list, tuple)):
        if isinstance(v, dict) and all(isinstance(x, (int, float, np.integer, np.floating)) for x in v.values()):
            return html.escape(", ".join(f"{k} {_number(x, _is_seconds(k))}" for k, x in v.items()))
        return html.escape(json.dumps(v, default=str))
    return html.escape("" if v is None else str(v))


def _table(header: Iterable[str], rows: Iterable[Iterable[Any]], empty: str, *, keyed: bool = False) -> str:
    """An HTML table; a column whose header ends in "(s)" holds times in s.  ``keyed``: rows of (key, value),
    the value a time when its key names one (``t0_unix_s``)."""
    header = list(header)
    secs = [_is_seconds(h) for h in header]
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = ""
    for r in rows:
        r = list(r)
        flags = [False, _is_seconds(r[0])] if keyed else secs
        body += "<tr>" + "".join(f"<td>{_cell(c, k < len(flags) and flags[k])}</td>" for k, c in enumerate(r)) + "</tr>"
    return f"<table><tr>{head}</tr>{body or f'<tr><td colspan={len(header)}>{html.escape(empty)}</td></tr>'}</table>"


def _fig(title: str, x_range: Range1d, y_label: str, height: int = 230, **kw: Any) -> Any:
    f = figure(title=title, x_range=x_range, height=height, sizing_mode="stretch_width", tools=TOOLS,
               active_scroll="xwheel_zoom", x_axis_label="time since the log's first message (s)", y_axis_label=y_label, **kw)
    f.add_tools(HoverTool(tooltips=[("t (s)", "$x{0.00}"), ("value", "$y{0.000}")], mode="vline"))
    return f


def _line(f: Any, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    f.line(x=np.asarray(t, dtype=float), y=np.asarray(y, dtype=float), **kw)


def _figures(tl: Timeline, seg: np.ndarray | None, track_seg: np.ndarray | None) -> list[Any]:
    x = Range1d(*tl.t_range_s, bounds=tl.t_range_s)
    figs = []
    f = _fig("Stability drift SD against its threshold T", x, "SD (divergence units)")
    t, sd, div = nan_breaks(tl.t_s, seg, tl.sd, tl.divergence)
    if len(t):
        _line(f, t, div, color="#bbbbbb", line_width=1, legend_label="divergence D")
        _line(f, t, sd, color="black", line_width=2, legend_label="stability drift SD")
    f.add_layout(Span(location=tl.threshold, dimension="width", line_color="#c0392b", line_dash="dashed", line_width=2))
    _line(f, tl.t_range_s, [tl.threshold] * 2, color="#c0392b", line_dash="dashed", line_width=2,
          legend_label=f"threshold T = {tl.threshold:.3g}")
    if not tl.scored:
        f.add_layout(Label(x=10, y=60, x_units="screen", y_units="screen", text=tl.not_scored_message,
                           text_color="#c0392b", text_font_size="14px"))
    figs.append(f)

    if tl.groups and tl.group_sd.ndim == 2 and tl.group_sd.shape[1]:
        if tl.group_threshold is not None:
            sym, unit, lvl = tl.group_symbol, tl.group_unit, tl.group_level_symbol
            for k, g in enumerate(tl.groups):
                what = "z-score" if sym == "z" else "stability drift"
                f = _fig(f"{g}: its {what} {sym}_{g} against its level {lvl} ({unit})", x, f"{sym}_{g} ({unit})", height=170)
                tt, y = nan_breaks(tl.t_s, seg, tl.group_sd[:, k])
                _line(f, tt, y, color=to_hex(group_color(g, k)), line_width=2, legend_label=f"{sym}_{g}")
                _line(f, tl.t_range_s, [tl.group_threshold[k]] * 2, color="#c0392b", line_dash="dashed",
                      legend_label=f"{lvl} = {tl.group_threshold[k]:.3g} {unit}")
                figs.append(f)
        else:
            f = _fig("What diverged: each group's share of SD", x, "share of SD", height=200, y_range=(0, 1))
            shares = np.nan_to_num(group_shares(tl.group_sd))
            colors = [to_hex(group_color(g, k)) for k, g in enumerate(tl.groups)]
            # one stack per segment: a filled area cannot break at NaN, it would be drawn across the gap
            for part in segment_slices(seg, len(tl.t_s)):
                src = ColumnDataSource({"t": tl.t_s[part], **{g: shares[part, k] for k, g in enumerate(tl.groups)}})
                f.varea_stack(stackers=list(tl.groups), x="t", source=src, legend_label=list(tl.groups),
                              color=colors, alpha=0.8)
            figs.append(f)

    name = "persistence needed" if tl.decision_kind == "time_above" else "decision limit"
    f = _fig("Decision state: " + ("how long SD has been above T (a warning needs the persistence)"
                                   if tl.decision_kind == "time_above" else "the decision statistic against its limit"),
             x, "s above T" if tl.decision_kind == "time_above" else "statistic", height=170)
    tt, y = nan_breaks(tl.t_s, seg, tl.decision)
    _line(f, tt, y, color="purple", line_width=2, legend_label=tl.decision_label)
    if math.isfinite(tl.decision_limit):
        _line(f, tl.t_range_s, [tl.decision_limit] * 2, color="#c0392b", line_dash="dashed",
              legend_label=f"{name} = {tl.decision_limit:.3g}")
    figs.append(f)

    f = _fig("Position (NED origin)", x, "m")
    ta, pn, pe, pd = nan_breaks(tl.track_t_s, track_seg, tl.pos_ned_m[:, 0], tl.pos_ned_m[:, 1], tl.pos_ned_m[:, 2])
    for y, c, lab in ((pn, "#1f77b4", "north"), (pe, "#ff7f0e", "east"), (-pd, "#2ca02c", "up (-down)")):
        _line(f, ta, y, color=c, legend_label=lab)
    figs.append(f)
    f = _fig("Attitude", x, "deg")
    ta, r, p, yw = nan_breaks(tl.track_t_s, track_seg, tl.euler_deg[:, 0], tl.euler_deg[:, 1], tl.euler_deg[:, 2])
    for y, c, lab in ((r, "#1f77b4", "roll"), (p, "#ff7f0e", "pitch"), (yw, "#999999", "yaw")):
        _line(f, ta, y, color=c, legend_label=lab)
    figs.append(f)
    if tl.modes:
        f = _fig("Flight modes", x, "", height=110)
        names = sorted({m.label for m in tl.modes})
        palette = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
        src = ColumnDataSource({"left": [m.t_start_s for m in tl.modes], "right": [m.t_end_s for m in tl.modes],
                                "mode": [m.label for m in tl.modes],
                                "color": [palette[names.index(m.label) % len(palette)] for m in tl.modes]})
        f.quad(left="left", right="right", bottom=0, top=1, color="color", alpha=0.5, source=src)
        f.text(x="left", y=0.5, text="mode", source=src, text_font_size="11px", text_baseline="middle")
        f.yaxis.visible = False
        figs.append(f)

    for k, f in enumerate(figs):
        for span in tl.not_scored:
            f.add_layout(BoxAnnotation(left=span.t_start_s, right=span.t_end_s, fill_color="#888888", fill_alpha=0.15, level="underlay"))
        for w in tl.warnings:
            f.add_layout(Span(location=w["t_s"], dimension="height", line_color="#c0392b", line_width=2))
        if f.legend:
            f.legend.location = "top_left"
            f.legend.click_policy = "hide"
            f.legend.label_text_font_size = "11px"
            f.legend.background_fill_alpha = 0.6
    if tl.warnings:
        w = tl.warnings[0]
        figs[0].add_layout(Label(x=w["t_s"], y=5, y_units="screen", text=f" warning: {w['group']}", text_color="#c0392b",
                                 text_font_size="12px"))
    seen = set()
    for span in tl.not_scored:
        if span.label not in seen:
            seen.add(span.label)
            figs[0].add_layout(Label(x=span.t_start_s, y=figs[0].height - 60 - 14 * len(seen), y_units="screen",
                                     text=f" not scored: {span.label}", text_color="#555555", text_font_size="11px"))
    return figs


def write_html(path: str | Path, *, png: Path | None = None, summary: dict[str, Any] | None = None,
               warnings: list[dict[str, Any]] | None = None, data: Any = None, result: Any = None,
               persistence_s: float | None = None, title: str | None = None) -> Path:
    """Write the report page to ``path``.

    Parameters
    ----------
    path : output .html (one file: scripts and data inline, nothing fetched).
    png : the report figure; used only when ``data``/``result`` are not given (a static page).
    summary : the analysis summary (shown as the details table).
    warnings : JSON warning records (``warning_records``); default: from ``result``.
    data, result : the ``LogData`` and its ``DriftResult``: with them the page is interactive.
    persistence_s : the profile's ``min_duration_s`` (s), drawn in the decision plot.
    title : heading (default: the log's file name).
    """
    _load_bokeh()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = dict(summary or {})
    if data is None or result is None:
        if png is None:
            raise ValueError("write_html needs data and result (interactive page) or png (static page)")
        return _static_page(path, png, summary, warnings or [])
    tl = build_timeline(data, result, title=title, persistence_s=persistence_s)
    kind = "none" if not tl.scored else ("" if tl.warnings else "ok")
    head = f'<h1>skydrift analysis: {html.escape(tl.title)}</h1><div class="headline {kind}">{html.escape(headline(tl))}</div>'
    sub = (f'<p class="muted">{html.escape(tl.start_text)} &middot; {len(data.samples)} of {len(data.all_samples)} samples scored'
           f' &middot; drag or scroll on any plot: every plot follows (one time axis); click a legend entry to hide it.</p>')
    warn_rows = [(w["t_s"], w["t_boot_s"], w["decision"], w["sd"], w["threshold"], w["group"], w["text"], w["contributions"])
                 for w in tl.warnings]
    tables = ("<h2>Warnings</h2>" + _table(["t (s)", "vehicle clock (s)", "decided by", "SD", "T", "group", "pilot alert",
                                            "contributions"],
                                           warn_rows, "no warning")
              + "<h2>Not scored</h2>" + _table(["from (s)", "to (s)", "reason"],
                                               [(s.t_start_s, s.t_end_s, s.label) for s in tl.not_scored], "every sample was scored")
              + "<h2>Notes</h2>" + _table(["note"], [(n,) for n in (getattr(data, "notes", None) or [])], "none")
              + "<h2>Details</h2>" + _table(["", ""], [(k, v) for k, v in summary.items() if not str(k).startswith("_")], "-",
                                             keyed=True))
    seg = getattr(result, "segment", None)
    layout = column(Div(text=STYLE + head + sub, sizing_mode="stretch_width"),
                    *_figures(tl, data.samples.segment if seg is None else seg, data.all_samples.segment),
                    Div(text=tables, sizing_mode="stretch_width"), sizing_mode="stretch_width")
    path.write_text(file_html(layout, resources=INLINE, title=f"skydrift analysis: {tl.title}"), encoding="utf-8")
    return path


def _static_page(path: Path, png: Path, summary: dict[str, Any], warnings: list[dict[str, Any]]) -> Path:
    """The page without the log: the PNG inline and the tables (for callers that only have the figure)."""
    img = base64.b64encode(Path(png).read_bytes()).decode("ascii")
    rows = [(w.get("t_s"), w.get("t_boot_s"), w.get("decision", ""), w.get("sd"), w.get("threshold"), w.get("group", w.get("dominant")),
             w.get("contributions")) for w in warnings]
    page = (f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>skydrift analysis: "
            f"{html.escape(str(summary.get('log', '')))}</title>{STYLE}</head><body><h1>skydrift analysis</h1><h2>Warnings</h2>"
            + _table(["t (s)", "vehicle clock (s)", "decided by", "SD", "T", "group", "contributions"], rows, "no warning")
            + f'<img alt="report figure" style="max-width:100%" src="data:image/png;base64,{img}"><h2>Details</h2>'
            + _table(["", ""], list(summary.items()), "-", keyed=True) + "</body></html>\n")
    path.write_text(page, encoding="utf-8")
    return path
