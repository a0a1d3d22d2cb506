"""The streaming detector against the batch one, warnings included, on a small default-rule profile.

``StabilityDriftDetector.update`` (one sample at a time) and ``.run`` (a whole flight) share the
compiled per-transition kernel (``kernel.step``) but not the decision around it (warning rule,
limit hold, events), and the kernel itself is checked against the independent numpy functions in
``test_kernel.py``; every number either path reports must agree, on a flight
that has what the fast tests elsewhere lack: an IMU stream (specific-force and angular-rate
groups), motor outputs (motor-balance group), an estimator reset, a segment break, attitude
stamps of their own, and attacks strong enough to fire warnings of both rules.

Small on purpose (three 300-sample calibration flights, a 10-sample window): these tests are
in the selection mutation testing (bench/mutants.py) runs against detector.py.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from skydrift import frames
from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.drift import GROUP_NAMES
from skydrift.model import ModelParams, QuadrotorModel
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight

from .flights import K, default_profile, nominal

SEG = 250


@pytest.fixture(scope="module")
def profile():
    return default_profile()


def _attacked(seed: int = 7) -> SampleArrays:
    """A flight with an accelerometer ramp, a pitch-rate runaway, an estimator reset, a vertical position
    step, single lost IMU axes (neutral in both paths) and a segment break."""
    f = nominal(seed, 500)
    n = len(f)
    t = f.t_s - f.t_s[0]
    acc = f.accel_frd_m_s2.copy()
    acc[:, 0] += np.where((t > 1.0) & (t < 1.6), 2.0 * (t - 1.0), 0.0)  # a 0.6 s accelerometer ramp from 1 s
    acc[120, 1] = np.nan                                                # one accelerometer axis lost
    gyr = f.gyro_frd_rad_s.copy()
    gyr[130, 2] = np.nan                                                # one gyroscope axis lost
    w = f.omega_frd_rad_s.copy()
    w[:, 1] += np.where(t > 7.5, 3.0 * (t - 7.5), 0.0)                  # pitch rate the model does not explain
    resets = np.zeros(n)
    resets[150:] = 1.0                                                  # one estimator reset at sample 150
    pos = f.pos_ned_m.copy()
    pos[100:, 2] += 0.8                                                 # a vertical GNSS step at sample 100
    seg = f.segment.copy()
    seg[SEG:] += 1                                                      # a new telemetry segment
    late = np.where(np.arange(n) >= 65, 0.04, 0.0)                      # one 3-interval step (not a gap) at 1.3 s:
    t_s, t_boot = f.t_s + late, f.t_boot_s + late                       # the CUSUM counts it as 2 intervals
    return replace(f, t_s=t_s, t_boot_s=t_boot, imu_t_boot_s=t_boot, att_t_boot_s=f.att_t_boot_s + late,
                   accel_frd_m_s2=acc, gyro_frd_rad_s=gyr, omega_frd_rad_s=w, est_reset_count=resets, pos_ned_m=pos,
                   segment=seg, dt_s=None)


def _stream(det: StabilityDriftDetector, flight: SampleArrays):
    out = {"divergence": [], "sd": [], "statistic": [], "excess": [], "group_excess": [], "in_warning": []}
    events = []
    for s in flight:
        ev = det.update(s)
        out["divergence"].append(det.divergence)
        out["sd"].append(det.sd)
        out["statistic"].append(det.statistic)
        out["excess"].append(det.excess)
        out["group_excess"].append(list(det.group_excess) if det.group_excess else [math.nan] * len(det.profile.evidence.groups))
        out["in_warning"].append(det.in_warning)
        if ev is not None:
            events.append(ev)
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}, events


def _low_h(profile, h: float = 0.5):
    """The CUSUM alone, at a low alarm level (the limit on the excess is tested on its own below)."""
    ev = profile.evidence
    return replace(profile, evidence=replace(ev, alarm=replace(ev.alarm, h=h), limit_alarm=None))


def _gyro_step(seed: int = 8, at_s: float = 4.0, step_rad_s: float = 0.01) -> SampleArrays:
    """A nominal flight whose gyroscope reads ``step_rad_s`` more about x from ``at_s`` on (abrupt; the
    excess it gives stays below the level where the CUSUM counts it uncapped, so the CUSUM is slow)."""
    f = nominal(seed, 400)
    t = f.t_s - f.t_s[0]
    gyr = f.gyro_frd_rad_s.copy()
    gyr[:, 0] += np.where(t >= at_s, step_rad_s, 0.0)
    return replace(f, gyro_frd_rad_s=gyr)


def _with_limit(profile, hold_s: float):
    return replace(profile, evidence=replace(profile.evidence, limit_hold_s=hold_s))


def _first_held(clock, over, hold_s):
    """Reference: index of the first sample whose run of ``over`` began ``hold_s`` or more before it."""
    since = None
    for i, (c, o) in enumerate(zip(clock.tolist(), over.tolist())):
        if not o:
            since = None
            continue
        since = c if since is None else since
        if c - since >= hold_s:
            return i
    return None


def test_the_limit_fires_an_abrupt_fault_once_held_and_before_the_cusum(profile):
    ev = profile.evidence
    assert ev.limit_alarm is not None and math.isfinite(ev.z_limit) and ev.z_limit > ev.kappa
    flight = _gyro_step()
    res = StabilityDriftDetector(profile).run(flight)
    assert res.excess_limit == ev.z_limit
    fire = _first_held(flight.t_boot_clock(), res.raw_excess > ev.z_limit, ev.limit_hold_s)
    assert fire is not None
    w = res.warnings[0]
    assert (w.t_s, w.trigger, w.group) == (flight.t_s[fire], "limit", "angular_rate")
    assert w.statistic == res.statistic[fire] <= ev.alarm.h
    # without the limit only the CUSUM decides, later
    cusum_only = StabilityDriftDetector(replace(profile, evidence=replace(ev, limit_alarm=None))).run(flight)
    assert not cusum_only.warnings or cusum_only.warnings[0].t_s > w.t_s
    assert all(e.trigger == "cusum" for e in cusum_only.warnings)
    assert cusum_only.excess_limit == math.inf


def test_the_hold_decides_when_the_limit_fires(profile):
    flight = _gyro_step()
    clock = flight.t_boot_clock()
    for hold_s in (0.0, 0.2):
        res = StabilityDriftDetector(_with_limit(profile, hold_s)).run(flight)
        fire = _first_held(clock, res.raw_excess > profile.evidence.z_limit, hold_s)
        assert (res.warnings[0].t_s, res.warnings[0].trigger) == (flight.t_s[fire], "limit")
    never = StabilityDriftDetector(_with_limit(profile, 1e3)).run(flight).warnings
    assert all(e.trigger == "cusum" for e in never)


def test_streaming_equals_batch_with_the_limit(profile):
    flight = _gyro_step()
    det = StabilityDriftDetector(profile)
    res = det.run(flight)
    got, events = _stream(det, flight)
    assert events and len(events) == len(res.warnings)
    for a, b in zip(events, res.warnings):
        da, db = a.to_dict(), b.to_dict()
        np.testing.assert_allclose(list(da.pop("contributions").values()), list(db.pop("contributions").values()), rtol=1e-7, atol=1e-9)
        assert da.pop("statistic") == pytest.approx(db.pop("statistic"), rel=1e-7, abs=1e-12)
        assert da.pop("sd") == pytest.approx(db.pop("sd"), rel=1e-9)
        assert da.pop("excess") == pytest.approx(db.pop("excess"), rel=1e-9)
        assert da == db
    # in warning while the excess is held above the limit, and the ratio says which test is nearer
    first = int(np.flatnonzero(flight.t_s == events[0].t_s)[0])
    assert got["in_warning"][first] == 1.0 and not got["in_warning"][:first].any()
    ratio = max(det.statistic / det.limit, det.raw_excess / profile.evidence.z_limit)
    assert det.alarm_ratio == pytest.approx(ratio)


def test_the_profile_scores_the_imu_and_motor_groups(profile):
    ev = profile.evidence
    assert ev is not None and ev.specific_force_fit is not None and ev.motor_offset is not None
    assert {"specific_force", "angular_rate", "motor_balance", "timing"} <= set(ev.group_names)
    assert profile.model.rate_model == "motors"


def test_streaming_equals_batch_with_warnings_of_both_rules(profile):
    prof = _low_h(profile)
    flight = _attacked()
    det = StabilityDriftDetector(prof)
    res = det.run(flight)
    got, events = _stream(det, flight)
    np.testing.assert_allclose(got["divergence"], res.divergence, rtol=1e-9, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(got["sd"], res.sd, rtol=1e-9, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(got["statistic"], res.statistic, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(got["excess"], res.excess, rtol=1e-7, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(got["group_excess"], res.group_excess, rtol=1e-7, atol=1e-9, equal_nan=True)
    assert det.n_transitions == int(np.isfinite(res.divergence).sum()) == len(flight) - 2  # two segment starts
    # the reset (sample 150) and the vertical step (sample 100) are recognised as estimator corrections
    assert det.n_corrections == int(res.corrections.sum()) >= 2
    assert res.corrections[100] and res.corrections[150]
    # warnings of the default rule, every field
    assert len(res.warnings) >= 2 and len(events) == len(res.warnings) == len(det.warnings)
    assert {e.group for e in res.warnings} >= {"specific_force"}
    for a, b in zip(events, res.warnings):
        da, db = a.to_dict(), b.to_dict()
        assert da.pop("contributions").keys() == db.pop("contributions").keys()
        np.testing.assert_allclose(list(a.contributions.values()), list(b.contributions.values()), rtol=1e-7, atol=1e-9)
        assert da.pop("statistic") == pytest.approx(db.pop("statistic"), rel=1e-7)
        assert da.pop("sd") == pytest.approx(db.pop("sd"), rel=1e-9)
        assert da.pop("excess") == pytest.approx(db.pop("excess"), rel=1e-9)
        assert da == db
        assert a.rule == "default" and a.limit == 0.5 and a.statistic > 0.5 and a.t_cross_s <= a.t_s
        assert a.domain == {"specific_force": "translational", "angular_rate": "rotational", "rate": "rotational",
                            "attitude": "rotational", "motor_balance": "rotational", "timing": "timing"}[a.group]
        i = int(np.flatnonzero(flight.t_s == a.t_s)[0])
        assert a.segment == flight.segment[i] and a.t_boot_s == flight.t_boot_s[i]
        # the event names the deciding group with the largest z-score at the warning
        decide = [j for j, g in enumerate(res.groups) if g not in ("kinematics", "velocity")]
        assert a.group == res.groups[max(decide, key=lambda j: res.group_excess[i, j])]
    # the paper rule beside it
    assert res.paper_warnings and len(det.paper_warnings) == len(res.paper_warnings)
    for a, b in zip(det.paper_warnings, res.paper_warnings):
        assert (a.t_s, a.t_cross_s, a.dominant, a.domain, a.segment, a.rule) == (b.t_s, b.t_cross_s, b.dominant, b.domain, b.segment, "paper")
        assert a.sd == pytest.approx(b.sd, rel=1e-9) and a.sd > prof.threshold == a.threshold == a.limit
        np.testing.assert_allclose([a.contributions[g] for g in GROUP_NAMES], [b.contributions[g] for g in GROUP_NAMES],
                                   rtol=1e-7, atol=1e-12)
        assert sum(a.contributions.values()) == pytest.approx(1.0)
        assert a.dominant == max(a.contributions, key=a.contributions.get)


def test_the_cusum_restarts_with_a_segment_and_warning_state_follows_the_limit(profile):
    prof = _low_h(profile)
    flight = _attacked()
    det = StabilityDriftDetector(prof)
    got, events = _stream(det, flight)
    assert got["statistic"][SEG] == 0.0 and math.isnan(got["excess"][SEG])  # new segment: S = 0, window empty
    assert np.all(np.isnan(got["excess"][SEG:SEG + K]))                  # K transitions to fill the window again
    assert np.isfinite(got["excess"][SEG + K])
    # in_warning from a warning until the statistic is back at or below h
    first = int(np.flatnonzero(flight.t_s == events[0].t_s)[0])
    assert got["in_warning"][first] == 1.0 and got["statistic"][first] > 0.5
    assert not got["in_warning"][:first].any()
    back = first + int(np.argmax(got["statistic"][first:] <= 0.5))
    assert got["in_warning"][first:back].all() and got["in_warning"][back] == 0.0
    assert det.limit == 0.5 and det.alarm_ratio == pytest.approx(det.statistic / 0.5)


def test_unseen_regime_features_are_named_in_both_paths(profile):
    ev = profile.evidence
    prof = replace(_low_h(profile), evidence=replace(_low_h(profile).evidence, phi_max=(0.0,) * len(ev.phi_max)))
    flight = _attacked()
    det = StabilityDriftDetector(prof)
    res = det.run(flight)
    _, events = _stream(det, flight)
    assert events and [e.regime_unseen for e in events] == [e.regime_unseen for e in res.warnings]
    assert all(e.regime_unseen for e in events)  # nothing was seen: every non-zero feature is beyond


def test_the_profiles_rate_model_is_kept_when_the_stream_carries_other_controls(profile):
    # a profile fitted with "hold" streamed over samples that carry rate setpoints and motor outputs:
    # the rate must be held, as the batch path does, not resolved from each sample
    hold = replace(profile, model=replace(profile.model, rate_model="hold"), rule="paper", evidence=None)
    f = model_flight(60, seed=3, noise_scale=0.0, rate_model="setpoint")
    f = replace(f, motors=np.full((len(f), 4), 0.6))
    det = StabilityDriftDetector(hold)
    res = det.run(f)
    streamed = []
    for s in f:
        det.update(s)
        streamed.append(det.residual[9:12] if det.residual is not None else [math.nan] * 3)
    np.testing.assert_allclose(streamed, res.residuals[:, 9:12], rtol=1e-9, atol=1e-12, equal_nan=True)
    # and the held rate is what the residual measures: omega_{t+1} - omega_t
    np.testing.assert_allclose(res.residuals[1:, 9:12], f.omega_frd_rad_s[1:] - f.omega_frd_rad_s[:-1], atol=1e-12)


def test_an_auto_profile_streams_with_the_model_of_the_first_sample():
    # "auto" resolves from the samples: a flight with setpoints is predicted with the setpoint model
    p = replace(ModelParams(), rate_model="auto")
    f = model_flight(40, seed=4, noise_scale=0.0, rate_model="setpoint")
    prof = calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=K, rule="paper")
    prof = replace(prof, model=p)
    det = StabilityDriftDetector(prof)
    for s in f:
        det.update(s)
    want = QuadrotorModel(replace(p, rate_model="setpoint")).predict(f)
    np.testing.assert_allclose(det.residual[9:12], f.omega_frd_rad_s[-1] - want.omega_frd_rad_s[-2], atol=1e-12)
    assert np.max(np.abs(det.residual[9:12])) < 1e-9  # the flight was rolled out with that model


def test_body_z_is_the_thrust_axis_of_the_streaming_prediction(profile):
    # a tilted hover: the streaming residual of the velocity equals the batch's, which tests pin against scipy
    q = frames.quat_from_euler(0.3, -0.2, 0.5)
    f = model_flight(30, seed=9, noise_scale=0.0, rate_model="motors")
    f = replace(f, q_nb=np.tile(q, (len(f), 1)))
    det = StabilityDriftDetector(replace(profile, rule="paper", evidence=None))
    res = det.run(f)
    got = []
    for s in f:
        det.update(s)
        got.append(det.residual[:12] if det.residual is not None else [math.nan] * 12)
    np.testing.assert_allclose(got, res.residuals, rtol=1e-9, atol=1e-10, equal_nan=True)


def test_stream_presence_counts_each_sensor_groups_input_by_the_batch_rule():
    """A group is present when its input was finite at PRESENT_FRACTION of the valid transitions
    (``consistency.is_present`` on a whole flight); the streaming count applies the same rule."""
    import numpy as np

    from skydrift.consistency import PRESENT_FRACTION, StreamPresence, is_present
    from skydrift.samples import FLAT_SIZE, FLAT_SLICES

    n = 40
    k_accel = int(np.ceil(PRESENT_FRACTION * n))  # just enough finite accelerometer rows
    p = StreamPresence(("velocity", "specific_force", "angular_rate", "motor_balance", "timing"))
    fin = {"specific_force": np.zeros(n, bool), "angular_rate": np.zeros(n, bool)}
    for i in range(n):
        x = [0.0] * FLAT_SIZE
        if i >= k_accel:
            x[FLAT_SLICES["accel_frd_m_s2"].start + 1] = float("nan")
        fin["specific_force"][i] = i < k_accel
        if i % 2 == 0 or i < 3:  # fewer than half
            x[FLAT_SLICES["gyro_frd_rad_s"].start + 2] = float("inf")
        fin["angular_rate"][i] = not (i % 2 == 0 or i < 3)
        x[FLAT_SLICES["motors"].start] = float("nan")  # never any motor output
        p.update(tuple(x), 1.0 + 0.02 * i)
    valid = np.ones(n, bool)
    assert is_present("specific_force", fin["specific_force"], valid)
    assert not is_present("angular_rate", fin["angular_rate"], valid)
    assert p.n_finite == {"specific_force": k_accel, "angular_rate": int(fin["angular_rate"].sum()), "motor_balance": 0, "timing": n}
    assert p.absent() == ("angular_rate", "motor_balance")
    p.update(tuple([0.0] * (FLAT_SIZE - 3) + [float("nan")] * 3), float("nan"))  # one more, without gyroscope or vehicle clock
    assert p.n_valid == n + 1 and p.n_finite["timing"] == n


@pytest.mark.parametrize("which", ["cusum", "limit"])
def test_a_fired_warning_reports_the_ratio_test_and_group_the_live_detector_shows(profile, which):
    """``WarningEvent.alarm_ratio`` / ``group`` and ``Detector.deciding`` / ``leading_group`` at the
    sample that fired are one rule (``drift.nearest_test``, ``drift.leading_index``)."""
    prof, flight = (_low_h(profile), _attacked()) if which == "cusum" else (profile, _gyro_step())
    det = StabilityDriftDetector(prof)
    fired = []
    for s in flight:
        ev = det.update(s)
        if ev is not None:
            fired.append((ev, det.deciding, det.leading_group))
    assert fired and any(ev.trigger == which for ev, _, _ in fired)
    for ev, (test, value, level, ratio), lead in fired:
        assert ev.alarm_ratio == pytest.approx(ratio, rel=1e-12) and ratio >= 1.0
        if ev.trigger == "limit":  # S <= h when the limit fires, so the limit is the nearer test
            assert test == "limit" and value == pytest.approx(ev.excess) and level == ev.excess_limit
        else:
            assert value / level >= 1.0 if test == "cusum" else ev.statistic > ev.limit
        assert ev.group == lead
