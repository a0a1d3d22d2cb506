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
    path = _result().to_csv(tmp_path / "sub" / "drift.csv")  # the directory is created
    assert path == tmp_path / "sub" / "drift.csv"
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t_s", "t_boot_s", "divergence", "sd", "threshold", "above"] + [f"share_{g}" for g in GROUP_NAMES]
    assert len(rows) == 5
    # t_s with 6 decimals; other numbers with 6 significant digits; NaN is an empty field
    assert rows[1][:6] == ["0.000000", "100", "", "", "1.23457", "0"]
    assert rows[2][:6] == ["0.020000", "", "1.5", "", "1.23457", "0"]
    assert rows[3][:6] == ["0.040000", "100.04", "2.25", "1.875", "1.23457", "1"]
    assert rows[4][:6] == ["0.333333", "100.333", "1e-07", "123457", "1.23457", "1"]
    # shares of the windowed group squares: 1/8, 1/8, 2/8, 4/8; a zero or NaN total has no shares
    assert rows[1][6:] == ["0.125", "0.125", "0.25", "0.5"]
    assert rows[2][6:] == ["", "", "", ""]
    assert rows[3][6:] == ["", "", "", ""]
    assert rows[4][6:] == ["0.75", "0", "0.25", "0"]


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
