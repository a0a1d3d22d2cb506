"""The batch result of the detector as written to disk (``DriftResult.to_csv``) and read back."""

from __future__ import annotations

import csv
import math

import numpy as np

from skydrift.detector import DriftResult
from skydrift.drift import GROUP_NAMES, WarningEvent


def _result() -> DriftResult:
    n = 4
    group_sd = np.array([[1.0, 1.0, 2.0, 4.0], [0.0, 0.0, 0.0, 0.0], [np.nan] * 4, [3.0, 0.0, 1.0, 0.0]])
    return DriftResult(
        t_s=np.array([0.0, 0.02, 0.04, 1.0 / 3.0]), t_boot_s=np.array([100.0, np.nan, 100.04, 100.333]),
        divergence=np.array([np.nan, 1.5, 2.25, 1e-7]), sd=np.array([np.nan, np.nan, 1.875, 123456.789]),
        residuals=np.zeros((n, 12)), group_sd=group_sd, above=np.array([False, False, True, True]), threshold=1.23456789,
    )


def test_the_csv_has_one_row_per_sample_with_the_shares_of_the_groups(tmp_path):
    path = _result().to_csv(tmp_path / "sub" / "drift.csv", segment=np.array([0, 0, 1, 1]))  # the directory is created
    assert path == tmp_path / "sub" / "drift.csv"
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == (["t_s", "t_boot_s", "segment", "divergence", "sd", "threshold", "above"]
                       + [f"contrib_{g}" for g in GROUP_NAMES] + ["statistic", "statistic_limit", "alarm"])
    assert len(rows) == 5
    # t_s with 6 decimals; other numbers with 6 significant digits; NaN is an empty field
    assert rows[1][:7] == ["0.000000", "100", "0", "", "", "1.23457", "0"]
    assert rows[2][:7] == ["0.020000", "", "0", "1.5", "", "1.23457", "0"]
    assert rows[3][:7] == ["0.040000", "100.04", "1", "2.25", "1.875", "1.23457", "1"]
    assert rows[4][:7] == ["0.333333", "100.333", "1", "1e-07", "123457", "1.23457", "1"]
    # shares of the windowed group squares: 1/8, 1/8, 2/8, 4/8; a zero or NaN total has no shares
    assert rows[1][7:11] == ["0.125", "0.125", "0.25", "0.5"]
    assert rows[2][7:11] == ["", "", "", ""]
    assert rows[3][7:11] == ["", "", "", ""]
    assert rows[4][7:11] == ["0.75", "0", "0.25", "0"]
    # the paper rule's statistic is SD against T
    assert [r[11:] for r in rows[1:]] == [["", "1.23457", "0"], ["", "1.23457", "0"], ["1.875", "1.23457", "1"],
                                         ["123457", "1.23457", "1"]]
    # without segments given or known, the column is empty
    with _result().to_csv(tmp_path / "n.csv").open(newline="") as fh:
        assert [r[2] for r in list(csv.reader(fh))[1:]] == ["", "", "", ""]


def test_the_default_rules_csv_carries_its_statistic_excess_and_group_scores(tmp_path):
    r = _result()
    r.rule, r.groups = "default", ("velocity", "timing")
    r.statistic, r.statistic_limit = np.array([0.0, 0.5, 17.25, np.nan]), 16.5
    r.alarm = np.array([False, False, True, False])
    r.raw_excess, r.excess_limit = np.array([np.nan, 0.25, 9.5, -1.0]), 15.0
    r.group_excess = np.array([[np.nan, np.nan], [0.25, -0.5], [9.5, 3.0], [-1.0, -2.0]])
    with r.to_csv(tmp_path / "d.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0][11:] == ["statistic", "statistic_limit", "alarm", "excess", "excess_limit", "z_velocity", "z_timing"]
    assert [x[11:] for x in rows[1:]] == [["0", "16.5", "0", "", "15", "", ""], ["0.5", "16.5", "0", "0.25", "15", "0.25", "-0.5"],
                                         ["17.25", "16.5", "1", "9.5", "15", "9.5", "3"], ["", "16.5", "0", "-1", "15", "-1", "-2"]]


def test_first_warning_time_is_nan_without_warnings():
    r = _result()
    assert math.isnan(r.first_warning_t_s)
    ev = [WarningEvent(t_s=t, t_boot_s=math.nan, t_cross_s=t, sd=2.0, threshold=1.0, dominant="rate", domain="rotational")
          for t in (3.5, 7.0)]
    r.warnings = ev
    assert r.first_warning_t_s == 3.5
    assert r.rule == "paper" and r.groups == GROUP_NAMES and r.statistic is None
    assert math.isnan(r.statistic_limit) and r.absent_groups == ()


def test_zero_and_nan_totals_raise_no_numpy_warning(tmp_path, recwarn):
    _result().to_csv(tmp_path / "z.csv")  # rows 2 and 3: 0/0 and NaN/NaN
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_the_csv_numbers_segments_as_the_warnings_do_when_given_them(tmp_path):
    """``analyze`` passes the samples' segments (0, 1, ... over the scored stretches, the numbering of
    warnings.jsonl); they win over the result's own window restarts (which start at 1)."""
    from dataclasses import replace

    r = replace(_result(), segment=np.array([1, 1, 2, 3]))
    with r.to_csv(tmp_path / "own.csv").open(newline="") as fh:
        assert [row[2] for row in list(csv.reader(fh))[1:]] == ["1", "1", "2", "3"]
    with r.to_csv(tmp_path / "given.csv", segment=np.array([0, 0, 1, 1])).open(newline="") as fh:
        assert [row[2] for row in list(csv.reader(fh))[1:]] == ["0", "0", "1", "1"]
