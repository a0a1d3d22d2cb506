"""The detector's public surface: settings it refuses, what it reads out, and the stream checks.

Small profiles (two 300-sample flights, a 10-sample window) so that mutation testing
(bench/mutants.py) can run these against every detector.py mutant.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from skydrift.calibration import calibrate
from skydrift.detector import RATE_CHECK_INTERVALS, StabilityDriftDetector
from skydrift.drift import GROUP_NAMES, contributions_from_group_means
from skydrift.errors import NotCalibratedError, ProfileMismatchError, SampleError
from skydrift.evidence import GroupStatistics
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight

K = 10


@pytest.fixture(scope="module")
def profile():
    return calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=K)


def test_settings_that_cannot_work_are_refused_with_the_reason(profile):
    with pytest.raises(ValueError) as err:
        StabilityDriftDetector(profile, rule="cusum")
    assert str(err.value) == "rule must be one of ('default', 'paper'), got 'cusum'"
    paper_only = replace(profile, rule="paper", evidence=None)
    with pytest.raises(NotCalibratedError, match=r"^the default rule needs a profile calibrated with it \(recalibrate with "
                                                 r"`skydrift calibrate`\), or use --rule paper$"):
        StabilityDriftDetector(paper_only, rule="default")
    assert StabilityDriftDetector(paper_only).rule == "paper"       # None = the profile's rule
    assert StabilityDriftDetector(profile).rule == "default"
    assert StabilityDriftDetector(profile, rule="paper").rule == "paper"
    with pytest.raises(TypeError, match="^StabilityDriftDetector needs a VehicleProfile, got dict$"):
        StabilityDriftDetector({})


def test_a_group_the_stream_cannot_compute_is_refused(profile):
    ev = profile.evidence
    g = ev.groups[0]
    for bad in (GroupStatistics("position_typo", g.scales, g.mu, g.sigma),        # no residual source
                GroupStatistics(g.name, g.scales[:2], g.mu, g.sigma)):            # scales of the wrong dimension
        prof = replace(profile, evidence=replace(ev, groups=(bad,) + ev.groups[1:]))
        with pytest.raises(NotCalibratedError, match=f"^the streaming detector has no residual source for group '{bad.name}'$"):
            StabilityDriftDetector(prof)
    timing = next(x for x in ev.groups if x.name == "timing")
    with pytest.raises(NotCalibratedError, match="group 'timing'"):
        StabilityDriftDetector(replace(profile, evidence=replace(ev, interval_model=None)))
    assert timing.dim == 1
    mb = GroupStatistics("motor_balance", g.scales, g.mu, g.sigma)
    with pytest.raises(NotCalibratedError, match="group 'motor_balance'"):
        StabilityDriftDetector(replace(profile, evidence=replace(ev, groups=ev.groups + (mb,), motor_offset=None)))


def test_read_outs_while_the_window_fills_and_after(profile):
    f = model_flight(40, seed=5, noise_scale=0.003)
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None))
    assert det.window_fill == 0.0 and math.isnan(det.sd) and math.isnan(det.statistic)
    assert math.isnan(det.alarm_ratio) and not det.in_warning
    assert det.contributions() == dict.fromkeys(GROUP_NAMES, 0.0)  # an empty window: no shares
    for i, s in enumerate(f):
        det.update(s)
        assert det.window_fill == min(i, K) / K  # one transition per sample after the first
        assert det.n_samples == i + 1 and det.n_transitions == i
    assert det.limit == det.threshold == pytest.approx(profile.threshold)
    assert det.statistic == det.sd
    assert det.alarm_ratio == pytest.approx(det.sd / profile.threshold)
    res = det.run(f)
    assert det.sd == pytest.approx(res.sd[-1], rel=1e-9)
    shares = det.contributions()
    assert shares == pytest.approx(contributions_from_group_means(res.group_sd[-1]), rel=1e-9)
    det.reset()
    assert det.window_fill == 0.0 and det.n_samples == 0 and det.warnings == [] and det.residual is None


def test_alarm_ratio_with_a_non_positive_limit_is_nan(profile):
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None, mu_sd=0.0, sigma_sd=0.0))
    for s in model_flight(20, seed=1, noise_scale=0.003):
        det.update(s)
    assert det.limit == 0.0 and math.isnan(det.alarm_ratio) and det.sd > 0


def test_default_rule_read_outs(profile):
    det = StabilityDriftDetector(profile)
    f = model_flight(40, seed=5, noise_scale=0.003)
    assert det.statistic == 0.0 and det.limit == profile.evidence.alarm.h
    for s in f:
        det.update(s)
    # the larger of S/h and the excess over its limit
    assert det.alarm_ratio == pytest.approx(max(det.statistic / profile.evidence.alarm.h,
                                                det.raw_excess / profile.evidence.z_limit))
    assert len(det.group_excess) == len(profile.evidence.groups) and math.isfinite(det.excess)
    # the excess is the largest z-score of the deciding groups
    decide = [z for g, z in zip(profile.evidence.group_names, det.group_excess) if g not in ("kinematics", "velocity")]
    assert det.excess == pytest.approx(min(max(decide), profile.evidence.z_cap) if max(decide) <= profile.evidence.z_abrupt
                                       else max(decide))


def test_bad_samples_are_refused_with_the_reason(profile):
    f = model_flight(5, seed=2)
    det = StabilityDriftDetector(profile)
    s = f.sample(0)
    with pytest.raises(SampleError, match=r"^Sample\.q_nb must have shape \(4,\), got \(3,\)$"):
        det.update(replace(s, q_nb=s.q_nb[:3]))
    for name in ("pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s"):
        v = getattr(s, name).copy()
        v[-1] = math.inf
        with pytest.raises(SampleError, match=r"^sample at t_s=0\.0 has non-finite state, thrust or time$"):
            det.update(replace(s, **{name: v}))
    with pytest.raises(SampleError, match="non-finite"):
        det.update(replace(s, t_s=math.nan))
    assert det.n_samples == 0  # a refused sample is not counted
    det.update(f.sample(1))
    with pytest.raises(SampleError, match=r"^time does not increase: 100\.02\d* -> 100\.02\d* s within segment 0$"):
        det.update(f.sample(1))
    det.update(replace(f.sample(0), segment=1))  # a new segment may start at any time
    assert det.n_gaps == 0


def test_a_long_interval_is_a_gap_and_the_vehicle_clock_decides(profile):
    f = model_flight(30, seed=3, noise_scale=0.003)
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None))
    gap = profile.max_gap_s
    for i, s in enumerate(f):
        if i == 15:
            # the source clock jumps, the vehicle clock does not: no gap
            s = replace(s, t_s=s.t_s + 10.0)
        det.update(s)
    assert det.n_gaps == 0
    det.reset()
    t_b = f.t_boot_s.copy()
    t_b[15:] += gap  # an interval of 1 dt + max_gap_s > max_gap_s
    for i, s in enumerate(replace(f, t_boot_s=t_b, dt_s=None)):
        det.update(s)
        if i == 15:
            assert math.isnan(det.divergence) and det.window_fill == 0.0
    assert det.n_gaps == 1
    # exactly max_gap_s is not a gap, in both paths (0.125 s: exact in binary, so are its multiples)
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None, max_gap_s=0.125))
    t = np.arange(3) * 0.125
    three = SampleArrays.from_samples([replace(f.sample(i), t_s=float(ti), t_boot_s=float(ti)) for i, ti in enumerate(t)])
    for s in three:
        det.update(s)
    assert det.n_gaps == 0 and det.n_transitions == 2
    assert np.isfinite(det.run(replace(three, dt_s=None)).divergence[1:]).all()
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None))
    # no vehicle clock: the source clock is used
    det.reset()
    for i, s in enumerate(f):
        det.update(replace(s, t_boot_s=math.nan, t_s=s.t_s + (10.0 if i >= 15 else 0.0)))
    assert det.n_gaps == 1


def test_the_stream_rate_is_checked_after_enough_intervals(profile):
    slow = model_flight(RATE_CHECK_INTERVALS + 2, dt_s=0.03, seed=1)  # 33 Hz against a 50 Hz profile
    det = StabilityDriftDetector(profile)
    for s in slow.slice(0, RATE_CHECK_INTERVALS):  # RATE_CHECK_INTERVALS - 1 intervals: not checked yet
        det.update(s)
    with pytest.raises(ProfileMismatchError, match=r"^stream state rate 33\.3 Hz differs from the profile's 50\.0 Hz"):
        det.update(slow.sample(RATE_CHECK_INTERVALS))
    unchecked = StabilityDriftDetector(profile, check_rate=False)
    for s in slow:
        unchecked.update(s)
    assert unchecked.n_transitions == len(slow) - 1
    with pytest.raises(ProfileMismatchError, match="33.3 Hz"):
        StabilityDriftDetector(profile).run(slow)
    assert StabilityDriftDetector(profile, check_rate=False).run(slow).rule == "default"
    # fewer valid intervals than the check needs: not checked; exactly as many: checked
    StabilityDriftDetector(profile).run(slow.slice(0, RATE_CHECK_INTERVALS))
    with pytest.raises(ProfileMismatchError):
        StabilityDriftDetector(profile).run(slow.slice(0, RATE_CHECK_INTERVALS + 1))
    # once checked, not again: a later rate change is the gap logic's business
    det = StabilityDriftDetector(profile)
    ok = model_flight(RATE_CHECK_INTERVALS + 5, seed=2)
    for s in ok:
        det.update(s)
    last = ok.sample(len(ok) - 1)
    for j in range(1, RATE_CHECK_INTERVALS + 2):
        det.update(replace(last, t_s=last.t_s + 0.03 * j, t_boot_s=last.t_boot_s + 0.03 * j))
    assert det.n_gaps == 0


def test_the_vehicle_type_is_checked_at_start(profile):
    with pytest.raises(ProfileMismatchError, match="^profile is for a quadrotor"):
        StabilityDriftDetector(profile, vehicle_type="hexarotor")
    StabilityDriftDetector(profile, vehicle_type="quadrotor")


def test_an_attitude_stamp_going_back_propagates_the_rotation_over_the_state_interval(profile):
    # att_t_boot_s decreasing between two samples (a stale attitude message): the rotation is
    # propagated over dt_s, as the batch path's rotation_dt_s does
    f = model_flight(30, seed=4, noise_scale=0.003, att_offset_s=0.004)
    att = f.att_t_boot_s.copy()
    att[10] = att[9] - 0.001
    g = replace(f, att_t_boot_s=att)
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None))
    res = det.run(g)
    got = []
    for s in g:
        det.update(s)
        got.append(det.divergence)
    np.testing.assert_allclose(got, res.divergence, rtol=1e-9, equal_nan=True)
    assert res.divergence[10] > 0


def test_the_nearest_test_names_the_larger_ratio_and_a_known_level_over_an_unknown_one():
    from skydrift.drift import nearest_test

    assert nearest_test("cusum", 8.0, 16.0, 20.0, 10.0) == ("limit", 20.0, 10.0, 2.0)
    assert nearest_test("cusum", 32.0, 16.0, 10.0, 10.0) == ("cusum", 32.0, 16.0, 2.0)
    # h unknown: the limit's ratio is the one to show, not NaN
    assert nearest_test("cusum", 8.0, math.nan, 5.0, 10.0) == ("limit", 5.0, 10.0, 0.5)
    assert nearest_test("cusum", 8.0, 0.0, 5.0, 10.0) == ("limit", 5.0, 10.0, 0.5)
    # no limit on the excess (the paper rule, or inf): the main test alone
    assert nearest_test("threshold", 0.6, 0.5) == ("threshold", 0.6, 0.5, pytest.approx(1.2))
    test, value, level, ratio = nearest_test("threshold", 0.6, 0.0)
    assert (test, value, level) == ("threshold", 0.6, 0.0) and math.isnan(ratio)
    assert nearest_test("cusum", 1.0, 2.0, math.nan, 10.0)[0] == "cusum"


def test_the_leading_group_skips_unknown_scores_and_report_only_groups():
    from skydrift.drift import leading_index

    assert leading_index([math.nan, 3.0, 9.0, 1.0], [0, 1, 3]) == 1      # group 2 may not decide
    assert leading_index([math.nan, math.nan], [0, 1]) is None
    assert leading_index([-2.0, -1.0], [0, 1]) == 1
    assert leading_index(np.array([1.0, 4.0]), [0, 1]) == 1

