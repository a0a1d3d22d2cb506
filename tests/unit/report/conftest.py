"""Fixtures: the synthetic analysed flight (``browser.flights``), with the 0.1 result and a grouped one."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from browser.flights import PERSISTENCE_S, make_log, synthetic_profile  # tests/ is on sys.path (tests/conftest.py): one flight for unit and browser tests
from skydrift.detector import StabilityDriftDetector

LANDED = (700, 900)
"""The landing of the two-flight log (sample indices of ``make_log``)."""


@pytest.fixture(scope="session")
def profile():
    return synthetic_profile()


@pytest.fixture(scope="session")
def analysed(profile):
    data = make_log()
    # the 0.1-shaped result: the paper rule, with a persistence so the decision panel has something to show
    return data, StabilityDriftDetector(replace(profile, min_duration_s=PERSISTENCE_S), rule="paper").run(data.samples)


@pytest.fixture(scope="session")
def two_flights(profile):
    """Two flights in one log (a landing between, the second elsewhere), scored by the paper rule."""
    data = make_log(landed=LANDED)
    return data, StabilityDriftDetector(replace(profile, min_duration_s=PERSISTENCE_S), rule="paper").run(data.samples)


@pytest.fixture(scope="session")
def grouped(analysed):
    """The grouped result of the new detector, faked from the 0.1 one (fields as its interface names them)."""
    data, r = analysed
    g = np.sqrt(np.clip(r.group_sd, 0, None))
    thr = np.nanpercentile(g[: len(g) // 3], 95, axis=0)
    with np.errstate(invalid="ignore"):
        ratio = g / thr
    stat = np.where(np.isfinite(ratio).any(axis=1), np.nanmax(np.where(np.isfinite(ratio), ratio, -np.inf), axis=1), 0.0)
    warnings = [SimpleNamespace(**{**vars(w), "group": "velocity"}) for w in r.warnings]
    return data, SimpleNamespace(t_s=r.t_s, t_boot_s=r.t_boot_s, divergence=r.divergence, sd=r.sd, residuals=r.residuals,
                                 above=r.above, threshold=r.threshold, segment=r.segment, warnings=warnings,
                                 groups=("position", "velocity", "attitude", "rate"), group_sd=g, group_threshold=thr,
                                 statistic=stat, statistic_limit=1.0, rule="default")
