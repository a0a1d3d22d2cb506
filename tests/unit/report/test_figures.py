from types import SimpleNamespace

import matplotlib.axes
import matplotlib.figure
import numpy as np
import pytest

from skydrift.evaluation import figures
from skydrift.evaluation.figures import draw_figures, instability_label, intensity_label, spans_decades
from skydrift.evaluation.metrics import DEFAULT_INSTABILITY
from skydrift.evaluation.runner import DetectorScore, RunScore

T = 1.234


def _det(t_alarm, lead=np.nan):
    return DetectorScore(warnings_s=[] if np.isnan(t_alarm) else [t_alarm], pre_onset_warnings=0, t_alarm_s=t_alarm,
                         delay_s=np.nan, lead_time_s={"track_0.5m": lead}, pos_error_at_alarm_m=np.nan)


def _run(k, attack, variant, intensity, blow_up=False, lead=5.0):
    t = np.arange(0.0, 120.0, 0.5) + 3.0  # the trace starts 3 s into the log
    onset = 30.0 + 3.0
    sd = 0.9 + 0.05 * np.sin(t)
    if attack:
        sd = sd + np.clip(t - onset, 0, None) * 0.02
        if blow_up:
            sd = sd * np.exp(np.clip(t - onset - 40, 0, None) * 0.3)  # loss of control: SD up to thousands
    ti = onset + 40.0 if attack else np.nan
    dets = {d: _det(onset + 20.0 if attack else np.nan, lead + k if attack else np.nan) for d in figures.DETECTORS}
    return RunScore(run_id=f"{variant or 'nominal'}/{k:02d}", scenario="hover", role="attack" if attack else "heldout",
                    attack=attack, variant=variant, intensity=intensity, seed=k, flight_time_s=120.0,
                    onset_s=onset if attack else np.nan, instability_s={"track_0.5m": ti}, detectors=dets, sd_mean=1.0,
                    sd_std=0.1, sd_max=float(np.nanmax(sd)), sd_values=sd, max_tracking_error_m=1.0,
                    trace={"t_s": t, "sd": sd, "err_t_s": t, "tracking_error_m": np.clip(t - onset, 0, None) * 0.02})


def _result(scores):
    ctx = SimpleNamespace(profile=SimpleNamespace(threshold=T), instability=DEFAULT_INSTABILITY)
    return SimpleNamespace(context=ctx, scores=scores, instability=("track_0.5m",))


def test_labels_are_words():
    assert instability_label("track_0.5m", DEFAULT_INSTABILITY) == "tracking error > 0.5 m"
    assert instability_label("tilt_osc_3deg", DEFAULT_INSTABILITY) == "attitude oscillation > 3 deg for 0.5 s"
    assert instability_label("track_2m") == "tracking error > 2 m"
    assert intensity_label(1, 3) == "medium intensity" and intensity_label(0, 2) == "weak intensity"
    assert intensity_label(4, 7) == "intensity 5 of 7"


def test_spans_decades():
    assert spans_decades(np.r_[np.full(100, 1.0), np.full(5, 500.0)])
    assert not spans_decades(np.linspace(0.5, 3.0, 100))
    assert not spans_decades(np.array([np.nan, 0.0, 1.0]))


@pytest.fixture
def drawn(monkeypatch, tmp_path):
    figs, boxes = {}, []
    orig_save, orig_box = matplotlib.figure.Figure.savefig, matplotlib.axes.Axes.boxplot

    def save(self, path, *a, **k):
        figs[str(path).rsplit("/", 1)[-1]] = self
        return orig_save(self, path, *a, **k)

    def box(self, data, *a, **k):
        boxes.append([len(x) for x in data])
        return orig_box(self, data, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", save)
    monkeypatch.setattr(matplotlib.axes.Axes, "boxplot", box)

    def draw(scores):
        figs.clear()
        boxes.clear()
        paths = draw_figures(_result(scores), tmp_path)
        assert all(p.endswith(".png") for p in paths)
        return figs, boxes

    return draw


def test_attack_figure_reads_on_time_since_onset(drawn):
    scores = [_run(0, None, "", -1)] + [_run(k, "imu_bias", "accel", k % 3, blow_up=(k == 1)) for k in range(3)]
    figs, _ = drawn(scores)
    ax = [a for a in figs["fig4_imu_bias_sd.png"].axes if a.get_xlabel()][0]
    assert ax.get_xlabel() == "time since the attack's onset (s)"
    labels = ax.get_legend_handles_labels()[1]
    assert f"threshold T = {T:.3g}" in labels
    assert "attack onset" in labels and "tracking error > 0.5 m (+40.0 s)" in labels
    onset = [ln for ln in ax.get_lines() if ln.get_label() == "attack onset"][0]
    assert onset.get_xdata()[0] == 0.0
    assert ax.get_xlim()[0] == pytest.approx(-30.0)  # the trace's first sample, 30 s before onset
    # the representative run is the median intensity one, which blows up: log scale with T visible
    assert "medium intensity" in ax.get_title() and "level" not in ax.get_title()
    assert ax.get_yscale() == "log"
    lo, hi = ax.get_ylim()
    assert lo < T < hi
    nominal_ax = [a for a in figs["fig3_nominal_sd.png"].axes if a.get_xlabel()][0]
    assert nominal_ax.get_yscale() == "linear" and nominal_ax.get_ylim()[1] >= 2 * T
    assert f"threshold T = {T:.3g}" in nominal_ax.get_legend_handles_labels()[1]


def test_linear_when_no_decades(drawn):
    figs, _ = drawn([_run(k, "timing_jitter", "jitter", 0) for k in range(2)])
    ax = [a for a in figs["fig5_timing_jitter_sd.png"].axes if a.get_xlabel()][0]
    assert ax.get_yscale() == "linear" and ax.get_ylim()[0] == 0.0 and ax.get_ylim()[1] > T


def test_no_box_plot_under_five_values(drawn):
    _, boxes = drawn([_run(k, "imu_bias", "accel", 0) for k in range(3)])
    assert boxes == []
    figs, boxes = drawn([_run(k, "imu_bias", "accel", 0) for k in range(6)])
    assert boxes and all(n == [6] for n in boxes)
    ax = figs["lead_times.png"].axes[0]
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert "stability drift\n(skydrift)\n6 of 6 runs" in ticks
    assert "tracking error > 0.5 m" in ax.get_title()
