"""Figures like the paper's: Fig. 3 (nominal SD vs threshold), Fig. 4 (IMU bias drift), Fig. 5 (jitter).

Drawn with matplotlib's Agg backend from the thinned traces kept in each ``RunScore``.
Plus one figure the paper does not have: lead time of every detector per attack.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .runner import DETECTORS, EvaluationResult, RunScore


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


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


def _attack_figure(plt, runs: Sequence[RunScore], threshold: float, title: str, path: Path, primary: str) -> None:
    n = len(runs)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.4 * n + 0.6), squeeze=False, sharex=False)
    for ax, s in zip(axes[:, 0], runs):
        t0 = s.trace["t_s"][0] if s.trace["t_s"].size else 0.0
        ax.plot(s.trace["t_s"] - t0, s.trace["sd"], color="C0", lw=1.2, label="stability drift SD")
        ax.axhline(threshold, color="C3", ls="--", lw=1, label="threshold T")
        if np.isfinite(s.onset_s):
            ax.axvline(s.onset_s - t0, color="k", ls=":", lw=1, label="attack onset")
        d = s.detectors.get("stability_drift")
        if d is not None and np.isfinite(d.t_alarm_s):
            ax.axvline(d.t_alarm_s - t0, color="C2", lw=1.5, label="warning")
        ti = s.instability_s.get(primary, float("nan"))
        if np.isfinite(ti):
            ax.axvline(ti - t0, color="C1", lw=1.5, label=f"visible instability ({primary})")
        r = s.detectors.get("residual")
        if r is not None and np.isfinite(r.t_alarm_s):
            ax.axvline(r.t_alarm_s - t0, color="C4", lw=1, ls="-.", label="residual alarm")
        # Runs that end in loss of control would squash the interesting part: show the flight up
        # to 10 s after visible instability, SD scaled to its pre-instability range, error to 3 m.
        if np.isfinite(ti):
            ax.set_xlim(-2.0, ti - t0 + 10.0)
            pre = s.trace["sd"][(s.trace["t_s"] <= ti) & np.isfinite(s.trace["sd"])]
            if pre.size and np.isfinite(threshold):
                ax.set_ylim(0.0, max(3.0 * threshold, 1.3 * float(pre.max())))
        ax2 = ax.twinx()
        et = s.trace.get("err_t_s")
        if et is not None and et.size:
            ax2.plot(et - t0, s.trace["tracking_error_m"], color="0.6", lw=0.8)
            ax2.set_ylabel("true error (m)", color="0.5")
            ax2.set_ylim(0.0, 3.0)
        ax.set_title(f"{s.scenario} {s.variant} (level {s.intensity}) — {s.run_id}", fontsize=9)
        ax.set_ylabel("SD")
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_figures(result: EvaluationResult, out_dir: Path) -> list[str]:
    """Write the figures as PNG into ``out_dir``; return their paths."""
    plt = _plt()
    out = Path(out_dir)
    paths: list[str] = []
    thr = float(getattr(result.context.profile, "threshold", float("nan")))
    primary = result.instability[0] if result.instability else ""

    # Fig. 3: held-out nominal SD against the threshold, one panel per scenario.
    nominal = [s for s in result.scores if s.attack is None]
    scen = sorted({s.scenario for s in nominal})
    if scen:
        fig, axes = plt.subplots(len(scen), 1, figsize=(8, 2.2 * len(scen) + 0.6), squeeze=False)
        for ax, sc in zip(axes[:, 0], scen):
            for s in [x for x in nominal if x.scenario == sc][:6]:
                t0 = s.trace["t_s"][0] if s.trace["t_s"].size else 0.0
                ax.plot(s.trace["t_s"] - t0, s.trace["sd"], lw=0.8, alpha=0.8)
            ax.axhline(thr, color="C3", ls="--", lw=1, label="threshold T")
            ax.set_title(f"{sc}: held-out nominal flights", fontsize=9)
            ax.set_ylabel("SD")
        axes[-1, 0].set_xlabel("time (s)")
        axes[0, 0].legend(fontsize=7)
        fig.suptitle("Stability drift under nominal flight (cf. paper Fig. 3)")
        fig.tight_layout()
        p = out / "fig3_nominal_sd.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(str(p))

    for attack, name, title in (
        ("imu_bias", "fig4_imu_bias_sd.png", "Stability drift under IMU bias drift (cf. paper Fig. 4)"),
        ("timing_jitter", "fig5_timing_jitter_sd.png", "Stability drift under timing jitter (cf. paper Fig. 5)"),
    ):
        runs = _pick_attack_runs(result.scores, attack)
        if runs:
            p = out / name
            _attack_figure(plt, runs, thr, title, p, primary)
            paths.append(str(p))

    # Lead time of each detector per attack (box plot; runs without a lead time left out).
    attack_runs = [s for s in result.scores if s.attack is not None]
    if attack_runs:
        attacks = sorted({s.attack for s in attack_runs})
        fig, axes = plt.subplots(1, len(attacks), figsize=(5 * len(attacks), 3.6), squeeze=False)
        for ax, att in zip(axes[0], attacks):
            data, labels = [], []
            for det in DETECTORS:
                v = [s.detectors[det].lead_time_s.get(primary, np.nan) for s in attack_runs if s.attack == att and det in s.detectors]
                v = [x for x in v if np.isfinite(x)]
                data.append(v if v else [np.nan])
                labels.append(f"{det}\n(n={len(v)})")
            ax.boxplot(data)
            ax.set_xticks(range(1, len(labels) + 1), labels)
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_title(f"{att}: lead time to {primary}", fontsize=9)
            ax.set_ylabel("lead time (s)")
            ax.tick_params(axis="x", labelsize=7)
        fig.tight_layout()
        p = out / "lead_times.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(str(p))
    return paths
