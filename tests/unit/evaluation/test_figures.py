"""Evaluation figures read without the docs: checked on the matplotlib Figure objects themselves
(axis scale, x origin, legend texts, artist types, labels)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.lines import Line2D

from skydrift.evaluation import figures
from skydrift.evaluation.runner import DETECTORS, DetectorScore, RunScore

T = 0.9
PRIMARY = "track_0.5m"


def run(run_id="square/imu_bias_accel/L1/00", attack="imu_bias", variant="accel", intensity=1, onset=20.0, sd=None,
        t_alarm=30.0, t_instab=36.0, leads=None):
    t = np.arange(0.0, 60.0, 0.5)
    if sd is None:
        sd = np.full(t.size, 0.5)
    det = {}
    for k, name in enumerate(DETECTORS):
        lead = (leads or {}).get(name, 6.0 - k)
        det[name] = DetectorScore(warnings_s=[t_alarm], pre_onset_warnings=0, t_alarm_s=t_alarm if attack else np.nan,
                                  delay_s=t_alarm - onset, lead_time_s={PRIMARY: lead}, pos_error_at_alarm_m=0.1)
    return RunScore(run_id=run_id, scenario=run_id.split("/")[0], role="test", attack=attack, variant=variant,
                    intensity=intensity, seed=0, flight_time_s=60.0, onset_s=onset if attack else np.nan,
                    instability_s={PRIMARY: t_instab} if attack else {}, detectors=det, sd_mean=0.5, sd_std=0.1,
                    sd_max=float(np.max(sd)), sd_values=sd, max_tracking_error_m=1.0,
                    trace={"t_s": t, "sd": np.asarray(sd, dtype=float)})


def _attack_fig(runs):
    label = figures.instability_label(PRIMARY)
    return figures.attack_figure(runs, runs, T, "title", PRIMARY, label)


def _sd_line(ax) -> Line2D:
    return next(ln for ln in ax.get_lines() if ln.get_label() == "stability drift SD")


def test_attack_figure_x_axis_is_time_since_onset():
    r = run(onset=20.0)
    fig = _attack_fig([r])
    ax = fig.axes[0]
    assert "since the attack's onset" in ax.get_xlabel()
    np.testing.assert_allclose(_sd_line(ax).get_xdata(), r.trace["t_s"] - 20.0)
    onset_line = next(ln for ln in ax.get_lines() if ln.get_label() == "attack onset")
    assert list(onset_line.get_xdata()) == [0.0, 0.0]
    warn = next(ln for ln in ax.get_lines() if ln.get_label().startswith("skydrift warning"))
    assert warn.get_xdata()[0] == pytest.approx(10.0) and "+10.0 s" in warn.get_label()


def test_nominal_figure_starts_at_the_first_scored_sample():
    r = run(run_id="hover/nominal/00", attack=None, variant="")
    r.trace["t_s"] = r.trace["t_s"] + 123.0
    fig = figures.nominal_figure([r], T)
    ax = fig.axes[0]
    assert "first scored sample" in ax.get_xlabel()
    line = [ln for ln in ax.get_lines() if not ln.get_label().startswith("threshold")][0]
    assert line.get_xdata()[0] == 0.0


def test_sd_axis_is_log_when_it_spans_decades_else_linear_with_t_inside():
    t = np.arange(0.0, 60.0, 0.5)
    growing = np.where(t < 20.0, 0.3, 0.3 * 10 ** ((t - 20.0) / 15.0))  # 0.3 .. ~150: loss of control
    fig = _attack_fig([run(sd=growing, t_instab=58.0)])
    assert fig.axes[0].get_yscale() == "log"
    lo, hi = fig.axes[0].get_ylim()
    assert lo < T < hi
    fig = _attack_fig([run(sd=np.linspace(0.4, 1.2, t.size))])
    ax = fig.axes[0]
    assert ax.get_yscale() == "linear"
    lo, hi = ax.get_ylim()
    assert lo == 0.0 and T < 0.6 * hi  # T well inside, not squashed at the bottom or the top
    nom = figures.nominal_figure([run(run_id="hover/nominal/00", attack=None, variant="", sd=growing)], T)
    assert nom.axes[0].get_yscale() == "log"


def test_threshold_value_is_in_every_legend():
    for fig in (_attack_fig([run()]), figures.nominal_figure([run(run_id="hover/nominal/00", attack=None, variant="")], T)):
        for ax in (a for a in fig.axes if a.get_legend() is not None):
            texts = [t.get_text() for t in ax.get_legend().get_texts()]
            assert f"threshold T = {T:.3g}" in texts


def _boxes(fig):
    return [a for ax in fig.axes for a in ax.get_children() if getattr(a, "get_gid", lambda: None)() == "box"]


def _points(fig):
    return [ln for ax in fig.axes for ln in ax.get_lines() if ln.get_marker() == "o" and len(ln.get_xdata())]  # not empty fliers


@pytest.mark.parametrize("n_runs,boxes", [(1, 0), (2, 0), (4, 0), (5, len(DETECTORS)), (8, len(DETECTORS))])
def test_no_box_plot_under_five_values(n_runs, boxes):
    runs = [run(run_id=f"square/imu_bias_accel/L1/{k:02d}") for k in range(n_runs)]
    fig = figures.lead_time_figure(runs, PRIMARY, figures.instability_label(PRIMARY))
    assert len(_boxes(fig)) == boxes
    pts = _points(fig)
    assert len(pts) == len(DETECTORS) and all(len(p.get_xdata()) == n_runs for p in pts)  # every value is drawn


def test_labels_are_for_people():
    runs = [run(run_id="square/imu_bias_accel/L1/00", intensity=1)]
    fig = _attack_fig(runs)
    title = fig.axes[0].get_title()
    assert "medium intensity" in title and "accelerometer bias" in title and "level" not in title
    legend = " ".join(t.get_text() for t in fig.axes[0].get_legend().get_texts())
    assert "tracking error > 0.5 m" in legend and "track_0.5m" not in legend
    lead = figures.lead_time_figure(runs, PRIMARY, figures.instability_label(PRIMARY))
    ax = lead.axes[0]
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert any("stability drift" in t for t in ticks) and not any("_" in t for t in ticks)
    assert "tracking error > 0.5 m" in ax.get_title() and "IMU bias drift" in ax.get_title()
    assert figures.intensity_label(0, 3) == "weak intensity" and figures.intensity_label(2, 2) == "intensity 3 of 2"
