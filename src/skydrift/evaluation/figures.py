"""Figures like the paper's: Fig. 3 (nominal SD vs threshold), Fig. 4 (IMU bias drift), Fig. 5 (jitter).

Drawn with matplotlib's Agg backend from the thinned traces kept in each ``RunScore``,
plus one figure the paper does not have: the lead time of every detector per attack.
Made to be read without the docs: attack runs on *time since the attack's onset*,
nominal runs on time since their first scored sample; SD on a log scale when it spans
decades (a run that ends in loss of control would otherwise squash T to the axis);
T's value in every legend; plain names ("tracking error > 0.5 m", "medium intensity",
"accelerometer bias") instead of identifiers; single lead times drawn as points, a
box only from ``MIN_BOX_VALUES`` values on.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg", force=True)  # figures go to files; never open a window in a worker
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .protocol import IMU_BIAS_LEVELS, JITTER_LEVELS  # noqa: E402
from .runner import DETECTORS, EvaluationResult, RunScore  # noqa: E402

MIN_BOX_VALUES = 5
"""Fewer values than this are drawn as points: a box plot of one or two values misleads."""
LOG_DECADES = 1.0
"""SD is drawn on a log axis when its positive values span at least this many decades (on a linear axis
T would sit in the bottom tenth)."""

DETECTOR_LABELS = {"stability_drift": "stability drift\n(skydrift)", "residual": "one-step\nresidual",
                   "tracking": "tracking\nerror", "cusum": "CUSUM", "ewma": "EWMA"}
VARIANT_LABELS = {"accel": "accelerometer bias", "gyro": "gyroscope bias", "jitter": "timing jitter", "": "nominal"}
ATTACK_LABELS = {"imu_bias": "IMU bias drift", "timing_jitter": "control-loop timing jitter"}
SIGNAL_LABELS = {"tracking_error_m": ("tracking error", 1.0, "m"), "tilt_osc_rad": ("attitude oscillation", 180.0 / np.pi, "deg")}


def detector_label(name: str) -> str:
    """A reader's name for a detector id (may hold a line break, for tick labels)."""
    return DETECTOR_LABELS.get(name, name.replace("_", " "))


def intensity_label(level: int, n_levels: int) -> str:
    """``weak``/``medium``/``strong`` intensity for level index ``level`` of ``n_levels`` (else 'intensity k of n')."""
    names = {1: ("",), 2: ("weak", "strong"), 3: ("weak", "medium", "strong")}.get(n_levels)
    if names is None or not 0 <= level < n_levels:
        return f"intensity {level + 1} of {n_levels}"
    return f"{names[level]} intensity".strip() if names[level] else "single intensity"


def instability_label(name: str, definitions: Sequence[Any] = ()) -> str:
    """'tracking error > 0.5 m' for ``track_0.5m``: from the definition when known, else from the name."""
    for d in definitions:
        if getattr(d, "name", None) == name and getattr(d, "signal", None) in SIGNAL_LABELS:
            what, scale, unit = SIGNAL_LABELS[d.signal]
            sustain = float(getattr(d, "sustain_s", 0.0) or 0.0)
            return f"{what} > {d.level * scale:.3g} {unit}" + (f" for {sustain:g} s" if sustain > 0 else "")
    m = re.fullmatch(r"track_([0-9.]+)m", name or "")
    if m:
        return f"tracking error > {m.group(1)} m"
    m = re.fullmatch(r"tilt_osc_([0-9.]+)deg", name or "")
    if m:
        return f"attitude oscillation > {m.group(1)} deg"
    return (name or "visible instability").replace("_", " ")


def spans_decades(values: np.ndarray, decades: float = LOG_DECADES) -> bool:
    """True when the positive finite values span at least ``decades`` decades (1st to 99.5th percentile)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size < 2:
        return False
    lo, hi = np.percentile(v, [1.0, 99.5])
    return bool(lo > 0 and np.log10(hi / lo) >= decades)


def _sd_axis(ax: Any, sd_values: Sequence[np.ndarray], threshold: float) -> None:
    """Log axis when SD spans decades, else linear from 0 with T well inside."""
    allv = np.concatenate([np.asarray(v, dtype=float).ravel() for v in sd_values]) if sd_values else np.zeros(0)
    finite = allv[np.isfinite(allv)]
    if spans_decades(finite):
        ax.set_yscale("log")
        pos = finite[finite > 0]
        ax.set_ylim(max(float(np.percentile(pos, 0.5)) * 0.7, 1e-6), float(pos.max()) * 1.5)
        ax.set_ylabel("SD (log scale)")
    else:
        top = max(2.0 * threshold if np.isfinite(threshold) else 0.0, float(np.percentile(finite, 99.5)) * 1.15 if finite.size else 1.0)
        ax.set_ylim(0.0, top if top > 0 else 1.0)
        ax.set_ylabel("SD")


def _pick_attack_runs(scores: Sequence[RunScore], attack: str) -> list[RunScore]:
    """One representative run per scenario (and variant): median intensity, first seed."""
    runs = [s for s in scores if s.attack == attack]
    picked: list[RunScore] = []
    for key in sorted({(s.scenario, s.variant) for s in runs}):
        group = sorted([s for s in runs if (s.scenario, s.variant) == key], key=lambda s: (s.intensity, s.run_id))
        levels = sorted({s.intensity for s in group})
        mid = levels[len(levels) // 2]
        picked.append([s for s in group if s.intensity == mid][0])
    return picked


def _n_levels(scores: Sequence[RunScore], attack: str | None, variant: str) -> int:
    """How many intensity levels the protocol defines for this attack (a quick run scores only some)."""
    defined = {"imu_bias": len(IMU_BIAS_LEVELS.get(variant, ())), "timing_jitter": len(JITTER_LEVELS)}.get(attack or "", 0)
    seen = {s.intensity for s in scores if s.attack == attack and s.variant == variant}
    return max(defined, max(seen, default=-1) + 1, 1)


def attack_figure(runs: Sequence[RunScore], all_scores: Sequence[RunScore], threshold: float, title: str,
                  primary: str, primary_label: str) -> Figure:
    """SD of each run against time since the attack's onset, with T, the warnings and visible instability."""
    n = len(runs)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.7 * n + 0.8), squeeze=False)
    for ax, s in zip(axes[:, 0], runs):
        onset = s.onset_s if np.isfinite(s.onset_s) else (s.trace["t_s"][0] if s.trace["t_s"].size else 0.0)
        t = s.trace["t_s"] - onset
        ax.plot(t, s.trace["sd"], color="C0", lw=1.2, label="stability drift SD")
        ax.axhline(threshold, color="C3", ls="--", lw=1, label=f"threshold T = {threshold:.3g}")
        ax.axvline(0.0, color="k", ls=":", lw=1, label="attack onset")
        d = s.detectors.get("stability_drift")
        if d is not None and np.isfinite(d.t_alarm_s):
            ax.axvline(d.t_alarm_s - onset, color="C2", lw=1.5, label=f"skydrift warning (+{d.t_alarm_s - onset:.1f} s)")
        ti = s.instability_s.get(primary, float("nan"))
        if np.isfinite(ti):
            ax.axvline(ti - onset, color="C1", lw=1.5, label=f"{primary_label} (+{ti - onset:.1f} s)")
        r = s.detectors.get("residual")
        if r is not None and np.isfinite(r.t_alarm_s):
            ax.axvline(r.t_alarm_s - onset, color="C4", lw=1, ls="-.", label=f"{detector_label('residual')} alarm".replace("\n", " "))
        # a run that ends in loss of control: show it up to 10 s after visible instability
        x0 = float(t[0]) if t.size else -2.0
        x1 = (ti - onset + 10.0) if np.isfinite(ti) else (float(t[-1]) if t.size else 10.0)
        ax.set_xlim(x0, max(x1, x0 + 1.0))
        shown = s.trace["sd"][(t >= x0) & (t <= x1)] if t.size else s.trace["sd"]
        _sd_axis(ax, [shown], threshold)
        et = s.trace.get("err_t_s")
        if et is not None and et.size:
            ax2 = ax.twinx()
            ax2.plot(et - onset, s.trace["tracking_error_m"], color="0.6", lw=0.8)
            ax2.set_ylabel("true tracking error (m)", color="0.45", fontsize=8)
            ax2.set_ylim(0.0, 3.0)
        lvl = intensity_label(s.intensity, _n_levels(all_scores, s.attack, s.variant))
        ax.set_title(f"{s.scenario}, {VARIANT_LABELS.get(s.variant, s.variant)}, {lvl} (run {s.run_id})", fontsize=9)
        ax.set_xlabel("time since the attack's onset (s)")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def nominal_figure(nominal: Sequence[RunScore], threshold: float) -> Figure:
    """SD of held-out nominal flights per scenario against time since their first scored sample, with T."""
    scen = sorted({s.scenario for s in nominal})
    fig, axes = plt.subplots(len(scen), 1, figsize=(9, 2.4 * len(scen) + 0.8), squeeze=False)
    for ax, sc in zip(axes[:, 0], scen):
        runs = [x for x in nominal if x.scenario == sc][:6]
        for s in runs:
            t0 = s.trace["t_s"][0] if s.trace["t_s"].size else 0.0
            ax.plot(s.trace["t_s"] - t0, s.trace["sd"], lw=0.8, alpha=0.8)
        ax.axhline(threshold, color="C3", ls="--", lw=1, label=f"threshold T = {threshold:.3g}")
        _sd_axis(ax, [s.trace["sd"] for s in runs], threshold)
        ax.set_title(f"{sc}: {len(runs)} held-out nominal flight{'s' if len(runs) != 1 else ''} (one line each)", fontsize=9)
        ax.set_xlabel("time since the flight's first scored sample (s)")
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Stability drift under nominal flight (cf. paper Fig. 3)")
    fig.tight_layout()
    return fig


def lead_time_figure(attack_runs: Sequence[RunScore], primary: str, primary_label: str) -> Figure:
    """Lead time of every detector per attack: points per run, a box from ``MIN_BOX_VALUES`` values on."""
    attacks = sorted({s.attack for s in attack_runs})
    fig, axes = plt.subplots(1, len(attacks), figsize=(5.5 * len(attacks), 4.0), squeeze=False)
    for ax, att in zip(axes[0], attacks):
        labels = []
        for k, det in enumerate(DETECTORS, start=1):
            v = np.array([s.detectors[det].lead_time_s.get(primary, np.nan) for s in attack_runs
                          if s.attack == att and det in s.detectors], dtype=float)
            total = v.size
            v = v[np.isfinite(v)]
            if v.size >= MIN_BOX_VALUES:
                for box in ax.boxplot([v], positions=[k], widths=0.5)["boxes"]:
                    box.set_gid("box")  # found again by the tests
            if v.size:
                jitter = np.linspace(-0.12, 0.12, v.size) if v.size > 1 else np.zeros(1)
                ax.plot(k + jitter, v, "o", ms=4, color=f"C{k - 1}", alpha=0.75)
            labels.append(f"{detector_label(det)}\n{v.size} of {total} runs")
        ax.set_xticks(range(1, len(labels) + 1), labels)
        ax.set_xlim(0.4, len(labels) + 0.6)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"{ATTACK_LABELS.get(att, att)}: warning ahead of {primary_label}", fontsize=9)
        ax.set_ylabel("lead time (s), > 0: warned before")
        ax.tick_params(axis="x", labelsize=7)
    fig.text(0.01, 0.01, f"one point per run with a lead time; boxes from {MIN_BOX_VALUES} runs on", fontsize=7, color="0.4")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return fig


def _save(fig: Figure, path: Path) -> None:
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _adaptive_figure(scores: Sequence[Any], path: Path) -> None:
    """Per attacker (aware of the default / the paper rule): per scenario and detector, the largest true tracking
    error reached before that detector's first warning; hatched = the detector never warned in some run."""
    rules = [r for r in ("default", "paper") if any(s.aware_of == r for s in scores)]
    scenarios = [sc for sc in ("hover", "slow", "square", "aggressive") if any(s.scenario == sc for s in scores)]
    scenarios += sorted({s.scenario for s in scores} - set(scenarios))
    dets = [d for d in DETECTORS if any(d in s.hidden_error_m for s in scores)]
    fig, axes = plt.subplots(1, len(rules), figsize=(6.0 * len(rules), 4.2), squeeze=False, sharey=True)
    width = 0.8 / max(len(dets), 1)
    for ax, rule in zip(axes[0], rules):
        for k, det in enumerate(dets):
            for i, sc in enumerate(scenarios):
                runs = [s for s in scores if s.aware_of == rule and s.scenario == sc]
                h = np.array([s.hidden_error_m.get(det, np.nan) for s in runs], dtype=float)
                x = i + (k - (len(dets) - 1) / 2) * width
                if not np.isfinite(h).any():
                    if runs and all(s.warned.get(det, False) for s in runs):  # no error sample before the warning
                        ax.text(x, 0.01, "in alarm at onset", rotation=90, fontsize=6, ha="center", va="bottom",
                                color=f"C{k}", transform=ax.get_xaxis_transform())
                    continue
                silent = any(not s.warned.get(det, False) for s in runs)
                ax.bar(x, float(np.nanmax(h)), width * 0.95, color=f"C{k}",
                       hatch="//" if silent else None, edgecolor="0.2" if silent else None, lw=0.5,
                       label=detector_label(det).replace("\n", " "))
        ax.set_xticks(range(len(scenarios)), scenarios)
        ax.set_title(f"attacker aware of the {rule} rule", fontsize=9)
        ax.set_ylabel("largest tracking error before the warning (m)")
        ax.grid(axis="y", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    seen: dict[str, Any] = {}
    for h, lab in zip(handles, labels):
        seen.setdefault(lab, h)
    axes[0][-1].legend(seen.values(), seen.keys(), fontsize=7, loc="upper left")
    fig.suptitle("Damage that stays hidden: threshold-aware attacker, each detector", fontsize=10)
    fig.text(0.01, 0.01, "bar = largest over the seeds; hatched: the detector did not warn in at least one run "
             "(the bar is then the error over the whole flight after onset)", fontsize=7, color="0.4")
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_figures(result: EvaluationResult, out_dir: Path) -> list[str]:
    """Write the figures as PNG into ``out_dir``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[str] = []
    thr = float(getattr(result.context.profile, "threshold", float("nan")))
    primary = result.instability[0] if result.instability else ""
    primary_label = instability_label(primary, getattr(result.context, "instability", ()))

    nominal = [s for s in result.scores if s.attack is None]
    if nominal:
        p = out / "fig3_nominal_sd.png"
        _save(nominal_figure(nominal, thr), p)
        paths.append(str(p))

    for attack, name, title in (
        ("imu_bias", "fig4_imu_bias_sd.png", "Stability drift under IMU bias drift (cf. paper Fig. 4)"),
        ("timing_jitter", "fig5_timing_jitter_sd.png", "Stability drift under timing jitter (cf. paper Fig. 5)"),
    ):
        runs = _pick_attack_runs(result.scores, attack)
        if runs:
            p = out / name
            _save(attack_figure(runs, result.scores, thr, title, primary, primary_label), p)
            paths.append(str(p))

    attack_runs = [s for s in result.scores if s.attack is not None]
    if attack_runs:
        p = out / "lead_times.png"
        _save(lead_time_figure(attack_runs, primary, primary_label), p)
        paths.append(str(p))
    if getattr(result, "adaptive", None):
        p = out / "adaptive_hidden_error.png"
        _adaptive_figure(result.adaptive, p)
        paths.append(str(p))
    return paths
