import re

import numpy as np
import pytest
from matplotlib.image import imread

from skydrift.report import build_timeline, plot_report, write_html
from skydrift.report.timeline import headline, runs, start_text, time_above

from browser.flights import PERSISTENCE_S, make_log
from figure_spy import saved_figure  # tests/ is on sys.path (tests/conftest.py)



def test_time_above_counts_the_persistence_on_the_given_clock():
    clock = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    above = np.array([0, 1, 1, 1, 0, 1, 1], bool)
    seg = np.array([0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_allclose(time_above(clock, above, seg), [0, 0, 1, 2, 0, 0, 0])


def test_runs():
    assert runs(np.array([1, 1, 0, 1, 0, 0, 1], bool)) == [(0, 1), (3, 3), (6, 6)]
    assert runs(np.zeros(3, bool)) == []


def test_start_text_never_shows_a_boot_time_as_a_date():
    from types import SimpleNamespace as NS

    assert start_text(NS(t0_unix_s=1_765_000_000.0)).startswith("log start 2025-12-06")
    boot = start_text(NS(t0_unix_s=123.4, kind="ulog"))
    assert "boot clock" in boot and "19" not in boot.split("at")[0]
    assert "no wall-clock" in start_text(NS(t0_unix_s=float("nan")))


def test_timeline_of_an_old_result(analysed, profile):
    data, result = analysed
    tl = build_timeline(data, result, persistence_s=PERSISTENCE_S)
    assert tl.scored and tl.warnings
    # one time axis spanning the whole log (ground included), not just the scored samples
    assert tl.t_range_s == (pytest.approx(data.all_samples.t_s[0]), pytest.approx(data.all_samples.t_s[-1]))
    w = tl.warnings[0]
    assert w["group"] == result.warnings[0].dominant and w["text"].startswith("skydrift: ")
    # the decision state explains the warning: it fires when the time above T reaches the persistence
    i = int(np.searchsorted(tl.t_s, w["t_s"]))
    assert tl.decision[i] == pytest.approx(PERSISTENCE_S, abs=0.05)
    assert (tl.decision[:i] < PERSISTENCE_S).all()
    reasons = {s.label for s in tl.not_scored}
    assert {"on the ground", "lift-off settling (3 s)", "SD window filling"} <= reasons
    ground = [s for s in tl.not_scored if s.label.startswith("on the ground")]
    assert ground[0].t_start_s == pytest.approx(data.all_samples.t_s[0])
    assert ground[-1].t_end_s == pytest.approx(data.all_samples.t_s[-1])
    assert "Warned at t = " in headline(tl)


def test_timeline_of_a_grouped_result(grouped):
    data, result = grouped
    tl = build_timeline(data, result)
    assert tl.groups == result.groups and tl.group_threshold is not None
    assert tl.decision_kind == "statistic" and tl.decision_limit == 1.0
    assert [s.label for s in tl.not_scored if s.label != "SD window filling"] == [
        d["reason"] for d in data.not_scored]
    assert tl.warnings[0]["group"] == "velocity"
    assert tl.warnings[0]["text"] == "skydrift: velocity/accel inconsistency - land soon"


def test_never_scored_log_says_so(profile, tmp_path):
    from skydrift.detector import StabilityDriftDetector

    data = make_log(airborne_from=0, airborne_to=0)
    result = StabilityDriftDetector(profile).run(data.samples)
    tl = build_timeline(data, result)
    assert not tl.scored and "never scored" in tl.not_scored_message and "no airborne sample" in tl.not_scored_message
    assert "a test note" in tl.not_scored_message
    png = plot_report(data, result, tmp_path / "r.png")
    assert imread(png).shape[0] > 500
    page = write_html(tmp_path / "r.html", data=data, result=result).read_text()
    assert "This log was never scored" in page


@pytest.mark.parametrize("which", ["analysed", "grouped"])
def test_png_has_one_shared_time_axis(which, request, tmp_path, monkeypatch):
    data, result = request.getfixturevalue(which)
    saved = saved_figure(monkeypatch)
    p = plot_report(data, result, tmp_path / "report.png", persistence_s=6.0)
    assert p.stat().st_size > 10_000
    axes = [ax for ax in saved["fig"].axes if ax.get_xlabel().startswith("time since")]
    assert len(axes) >= 5
    lims = {tuple(np.round(ax.get_xlim(), 6)) for ax in axes}
    assert len(lims) == 1, f"time panels disagree on the x range: {lims}"
    assert lims.pop() == pytest.approx((data.all_samples.t_s[0], data.all_samples.t_s[-1]))
    # every time panel carries the warning line
    for ax in axes:
        xs = [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_color() == "tab:red" and len(ln.get_xdata()) == 2
              and ln.get_xdata()[0] == ln.get_xdata()[1]]
        assert pytest.approx(result.warnings[0].t_s) in xs


@pytest.mark.parametrize("which", ["analysed", "grouped"])
def test_html_is_self_contained_and_carries_the_story(which, request, tmp_path):
    data, result = request.getfixturevalue(which)
    page = write_html(tmp_path / "report.html", data=data, result=result, summary={"log": "x.tlog", "_result": object()}).read_text()
    # no network: no script, stylesheet or image fetched from elsewhere
    assert not re.search(r"""<(script|link|img)[^>]+(src|href)=["']?(https?:)?//""", page, re.I)
    assert "Bokeh" in page and "Warned at t = " in page
    assert "skydrift: velocity/accel inconsistency - land soon" in page or result.warnings[0].dominant != "velocity"
    assert "Not scored" in page and "<td>_result" not in page


def test_static_page_without_data_still_works(tmp_path):
    png = tmp_path / "r.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n fake")
    page = write_html(tmp_path / "r.html", png=png, summary={"log": "a"}, warnings=[{"t_s": 1.0, "dominant": "rate"}]).read_text()
    assert "data:image/png;base64," in page and "rate" in page
    with pytest.raises(ValueError, match="needs data and result"):
        write_html(tmp_path / "x.html")


def _default_rule_run(profile, h=None, attack=True):
    from dataclasses import replace

    from skydrift.detector import StabilityDriftDetector

    if h is not None:
        ev = profile.evidence
        profile = replace(profile, evidence=replace(ev, alarm=replace(ev.alarm, h=h), limit_alarm=None))
    data = make_log(attack=attack)
    return data, StabilityDriftDetector(profile, rule="default").run(data.samples)


def test_a_default_rule_warning_is_explained_by_the_test_that_fired_not_by_sd_over_t(profile, tmp_path):
    data, result = _default_rule_run(profile, h=1.0)
    assert result.warnings
    w = result.warnings[0]
    tl = build_timeline(data, result)
    assert tl.warnings[0]["decision"] == w.decision_text() and w.decision_text().startswith("CUSUM ")
    said = headline(tl)
    assert f": {w.decision_text()}, mostly from the {w.group} group" in said
    assert "above its threshold" not in said and "SD " not in said
    page = write_html(tmp_path / "r.html", data=data, result=result).read_text()
    # the page's text sits HTML-escaped inside the embedded document
    assert "decided by" in page and f"CUSUM {w.statistic:.3g} &amp;gt; h {w.limit:.3g}" in page


def test_no_warning_under_the_default_rule_says_how_near_its_tests_came(profile):
    data, result = _default_rule_run(profile)
    assert not result.warnings and result.paper_warnings
    said = headline(build_timeline(data, result))
    s_max, h = float(np.nanmax(result.statistic)), result.statistic_limit
    assert said.startswith(f"No warning: the CUSUM of the drift excess peaked at {s_max:.3g} of h = {h:.3g} σ·s")
    assert f"the excess at {float(np.nanmax(result.raw_excess)):.3g} of its limit {result.excess_limit:.3g} σ" in said
    assert f"The paper rule, scored beside it (SD against T = {result.threshold:.3g}), warned {len(result.paper_warnings)} time(s)" in said


def test_html_share_areas_stay_within_each_flight(two_flights):
    """The stacked shares are drawn per segment: an area filled across the landing (or to t = 0) is a wedge
    nobody flew."""
    from bokeh.models import ColumnDataSource

    from skydrift.report import html as page

    data, result = two_flights
    tl = build_timeline(data, result)
    page._load_bokeh()
    figs = page._figures(tl, result.segment, data.all_samples.segment)
    shares = [f for f in figs if f.title.text.startswith("What diverged")]
    assert len(shares) == 1
    stretches = [(tl.t_s[result.segment == k][0], tl.t_s[result.segment == k][-1]) for k in np.unique(result.segment)]
    assert len(stretches) == 2
    sources = {id(r.data_source): r.data_source for r in shares[0].renderers if isinstance(r.data_source, ColumnDataSource)}
    assert sources
    for src in sources.values():
        t = np.asarray(src.data["t"], dtype=float)
        assert np.isfinite(t).all()
        assert any(a <= t.min() and t.max() <= b for a, b in stretches), (t.min(), t.max(), stretches)
    covered = sorted((float(np.min(s.data["t"])), float(np.max(s.data["t"]))) for s in sources.values())
    assert covered == [pytest.approx(x) for x in stretches]


def test_html_tables_give_times_to_the_ms_and_counts_as_integers(analysed, tmp_path):
    """Times and clocks read as in warnings.jsonl (to the ms), not rounded to 4 significant digits (a vehicle
    clock of 2633.952 s read 2634, a UNIX start 1.797e+09), and counts as integers (3, not 3.00)."""
    import html

    data, result = analysed
    summary = {"t0_unix_s": 1797165324.1943169, "t0_boot_s": 2633.952, "samples_scored": 7250, "max_sd": 1.4386012678795705,
               "reader_stats": {"clock_resets": 3, "stale_state": 133},
               "paper_rule": {"threshold": 1.2681531798876233, "n_warnings": 2, "first_warning_t_s": 65.23637008666992}}
    page = html.unescape(write_html(tmp_path / "r.html", data=data, result=result, summary=summary).read_text())
    for said in ("<td>t0_unix_s</td><td>1797165324.194</td>", "<td>t0_boot_s</td><td>2633.952</td>",
                 "<td>samples_scored</td><td>7250</td>", "<td>max_sd</td><td>1.439</td>",
                 "<td>clock_resets 3, stale_state 133</td>",
                 "<td>threshold 1.268, n_warnings 2, first_warning_t_s 65.236</td>"):
        assert said in page, said
    # the warnings table: log time and vehicle clock to the ms, SD and T to 4 digits
    w = result.warnings[0]
    assert f"<td>{w.t_s:.3f}</td><td>{w.t_boot_s:.3f}</td><td>{html.escape(w.decision_text())}</td><td>{w.sd:.4g}</td>" in page
    s0 = build_timeline(data, result).not_scored[0]
    assert f"<td>{s0.t_start_s:.3f}</td><td>{s0.t_end_s:.3f}</td>" in page


def test_not_scored_stretches_are_the_logs_own_then_the_window_and_the_gaps(two_flights, tmp_path):
    """PNG, HTML and summary.json name every stretch alike: the log's own list (``LogData.not_scored``, what
    summary.json gives), not one re-derived from ``airborne`` that called the lift-off settling 'on the
    ground' and the landing between two flights a 'telemetry gap'."""
    import html
    from dataclasses import replace

    from browser.flights import SETTLING_SAMPLES

    data, result = two_flights
    tl = build_timeline(data, result)
    own = [(s.t_start_s, s.t_end_s, s.label) for s in tl.not_scored if s.label in {d["reason"] for d in data.not_scored}]
    assert own == [(d["from"], d["to"], d["reason"]) for d in data.not_scored]
    assert [d["reason"] for d in data.summary()["not_scored"]] == ["on the ground", "lift-off settling (3 s)"] * 2 + ["on the ground"]
    labels = [s.label for s in tl.not_scored]
    assert "telemetry gap" not in labels and labels.count("SD window filling") == 2  # once in each flight
    settling = [s for s in tl.not_scored if s.label.startswith("lift-off")]
    assert settling[0].t_end_s - settling[0].t_start_s == pytest.approx((SETTLING_SAMPLES - 1) * 0.02)
    page = html.unescape(write_html(tmp_path / "r.html", data=data, result=result).read_text())
    for d in data.not_scored:
        assert f"<td>{d['from']:.3f}</td><td>{d['to']:.3f}</td><td>{d['reason']}</td>" in page
    # a hole in the log's own samples while airborne is a telemetry gap; one on the ground stays the ground
    keep = np.ones(len(data.all_samples), bool)
    keep[1200:1300] = False
    keep[750:800] = False
    holed = replace(data, all_samples=data.all_samples.select(keep), airborne=data.airborne[keep])
    gaps = [s for s in build_timeline(holed, result).not_scored if s.label == "telemetry gap"]
    assert [(g.t_start_s, g.t_end_s) for g in gaps] == [(pytest.approx(data.all_samples.t_s[1199]),
                                                         pytest.approx(data.all_samples.t_s[1300]))]


def test_default_rule_groups_are_labelled_as_z_scores_against_kappa(profile, tmp_path, monkeypatch):
    """The default rule's group panels draw each group's z-score (σ) against kappa: they say so, not
    'SD_g against T_g' or 'T_velocity = 2.5'."""
    from skydrift.report import html as page

    data, result = _default_rule_run(profile, h=1.0)
    kappa = float(result.group_threshold[0])
    tl = build_timeline(data, result)
    assert (tl.group_symbol, tl.group_unit, tl.group_level_symbol) == ("z", "σ", "κ")
    page._load_bokeh()
    figs = [f for f in page._figures(tl, result.segment, data.all_samples.segment) if f.title.text.startswith(tuple(result.groups))]
    assert len(figs) == len(result.groups)
    for f, g in zip(figs, result.groups):
        assert f.title.text == f"{g}: its z-score z_{g} against its level κ (σ)"
        assert f.yaxis.axis_label == f"z_{g} (σ)"
        labels = [item.label.value for item in f.legend[0].items]
        assert labels == [f"z_{g}", f"κ = {kappa:.3g} σ"]
    saved = saved_figure(monkeypatch)
    plot_report(data, result, tmp_path / "r.png")
    ax = [a for a in saved["fig"].axes if "κ" in a.get_ylabel()]
    assert len(ax) == 1 and ax[0].get_ylabel() == "$z_g$ / κ (ratio)"
    labels = ax[0].get_legend_handles_labels()[1]
    assert labels == [f"{g} (κ = {kappa:.3g} σ)" for g in result.groups] + ["each group's level κ"]
    assert not [a for a in saved["fig"].axes if "T_g" in a.get_ylabel()]


def test_png_track_from_above_is_not_joined_across_flights(two_flights, tmp_path, monkeypatch):
    """The second flight is 40 m further north: no line of the track from above bridges the two."""
    from browser.flights import SECOND_FLIGHT_NORTH_M

    data, result = two_flights
    saved = saved_figure(monkeypatch)
    plot_report(data, result, tmp_path / "r.png")
    ax = [a for a in saved["fig"].axes if a.get_xlabel() == "east (m)"][0]
    tracks = {ln.get_label(): ln for ln in ax.get_lines() if ln.get_label() in ("all", "scored")}
    assert set(tracks) == {"all", "scored"}
    for ln in tracks.values():
        east, north = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
        step = np.hypot(np.diff(east), np.diff(north))
        assert np.nanmax(step) < SECOND_FLIGHT_NORTH_M / 4  # NaN where a step crosses a segment break
        assert np.isnan(north).sum() == 1


def test_png_text_box_counts_the_warnings_it_does_not_list(analysed, tmp_path, monkeypatch):
    """The text box lists the first 6 warnings and says how many it left out."""
    from dataclasses import replace

    data, result = analysed
    w = result.warnings[0]
    many = replace(result, warnings=[replace(w, t_s=w.t_s + 0.5 * k) for k in range(9)])
    saved = saved_figure(monkeypatch)
    plot_report(data, many, tmp_path / "r.png")
    text = " ".join(t.get_text() for a in saved["fig"].axes for t in a.texts)
    assert text.count("warning at t = ") == 6
    assert "… 3 more warnings (warnings.jsonl)" in " ".join(text.split())


def test_rule_traces_are_the_tests_the_warnings_name(profile, analysed):
    """The default rule's tests are its CUSUM against h and its excess against the limit, in the units and
    level names of ``decision_text``; the paper rule's is SD against T."""
    from skydrift.report.timeline import rule_text, rule_traces

    data, result = _default_rule_run(profile, h=1.0)
    cusum, *excess = rule_traces(result)
    assert (cusum.symbol, cusum.level_name, cusum.unit, cusum.level) == ("S_t", "h", "σ·s", result.statistic_limit)
    np.testing.assert_array_equal(cusum.values, result.statistic)
    assert excess == [] and rule_text(result) == "default (CUSUM level h = 1 σ·s)"  # this profile has no limit
    _, limited = _default_rule_run(profile)
    assert np.isfinite(limited.excess_limit)
    assert [(x.symbol, x.level_name, x.unit, x.level) for x in rule_traces(limited)[1:]] == [("Z_t", "limit", "σ", limited.excess_limit)]
    np.testing.assert_array_equal(rule_traces(limited)[1].values, limited.raw_excess)
    assert rule_text(limited) == (f"default (CUSUM level h = {limited.statistic_limit:.3g} σ·s, "
                                  f"limit on the excess {limited.excess_limit:.3g} σ)")
    w = result.warnings[0]
    assert f" {cusum.level_name} " in w.decision_text() and w.decision_text().endswith(cusum.unit)
    assert build_timeline(data, result).decision_label == "CUSUM of the drift excess S_t (σ·s)"
    _, paper = analysed
    [sd] = rule_traces(paper)
    assert (sd.symbol, sd.level_name, sd.level) == ("SD_t", "T", paper.threshold)
    assert rule_text(paper) == f"paper (SD against T = {paper.threshold:.3g})"


def test_png_draws_each_test_of_the_default_rule_against_its_level_and_no_log_axis_under_it(profile, tmp_path, monkeypatch):
    """The default rule's warnings quote the CUSUM against h or the excess against its limit: the
    page draws both, each with its unit (it drew the CUSUM alone as 'decision limit = 114', no unit,
    beside a warning fired by the excess).  An axis that runs far past its level is linear up to it
    and logarithmic above (the group panel's log axis spread values near 0 down to 1e-14)."""
    data, result = _default_rule_run(profile)  # the profile's own levels: h and the limit on the excess
    assert np.isfinite(result.excess_limit)
    saved = saved_figure(monkeypatch)
    plot_report(data, result, tmp_path / "r.png")
    by_label = {a.get_ylabel(): a for a in saved["fig"].axes}
    assert "$S_t$ (σ·s)" in by_label and "$Z_t$ (σ)" in by_label
    legends = {lab for a in by_label.values() for lab in a.get_legend_handles_labels()[1]}
    assert f"h = {result.statistic_limit:.3g} σ·s" in legends and f"limit = {result.excess_limit:.3g} σ" in legends
    assert all(a.get_yscale() != "log" for a in saved["fig"].axes)
