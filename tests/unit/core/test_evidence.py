"""Consistency groups, windowed evidence statistics and the default rule, against numpy and physics."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift import frames
from skydrift.calibration import calibrate
from skydrift.consistency import CORRECTION_SIGMA, group_residuals, specific_force_model, transition_residuals
from skydrift.detector import StabilityDriftDetector
from skydrift.evidence import SHIFT_GROUPS, window_statistics
from skydrift.frames import GRAVITY_M_S2
from skydrift.model import ModelParams
from skydrift.synthetic import model_flight, with_imu
from skydrift.timing import fit_interval_model


def test_specific_force_of_a_hover_is_minus_gravity_along_body_z():
    p = ModelParams.preset("x500")
    q = frames.quat_from_euler(0.0, 0.0, 1.1)  # level, any heading
    f = specific_force_model(p, q[None], np.zeros((1, 3)), np.array([p.hover_thrust]))
    np.testing.assert_allclose(f[0], [0.0, 0.0, -GRAVITY_M_S2], atol=1e-12)


def test_specific_force_drag_rotates_into_the_body_frame():
    # Rotations that do not commute: roll then yaw differs from yaw then roll; drag must follow R_nb^T exactly.
    p = replace(ModelParams.preset("x500"), drag_xy_per_s=0.3, drag_z_per_s=0.5)
    q = frames.quat_multiply(frames.quat_from_euler(0.0, 0.0, 0.9), frames.quat_from_euler(0.4, 0.0, 0.0))
    v = np.array([[2.0, -1.0, 0.5]])
    f = specific_force_model(p, q[None], v, np.array([0.0]))
    drag_ned = -np.array([0.3, 0.3, 0.5]) * v[0]
    np.testing.assert_allclose(f[0], frames.quat_to_rotmat(q).T @ drag_ned, atol=1e-12)


def test_scalar_transition_residuals_equal_the_batch_groups():
    p = replace(ModelParams.preset("x500"), drag_xy_per_s=0.2, drag_z_per_s=0.4)
    f = with_imu(model_flight(60, seed=2, noise_scale=0.01), seed=2, params=p)
    valid = f.transition_mask()
    valid = np.r_[False, valid[:-1]]
    im = fit_interval_model(np.round(np.random.default_rng(3).normal(0.02, 0.002, 500), 3), 0.02)
    gr = group_residuals(f, p, np.zeros((len(f), 12)), valid, interval_model=im)
    assert gr.present["timing"]
    drag = (p.drag_xy_per_s, p.drag_xy_per_s, p.drag_z_per_s)
    for i in (1, 20, 59):
        kin, sf, ar, tm = transition_residuals(f.sample(i - 1), f.sample(i), float(f.dt_s[i]), p.thrust_accel_m_s2, drag,
                                               interval_model=im)
        np.testing.assert_allclose(kin, gr.residuals["kinematics"][i], atol=1e-12)
        np.testing.assert_allclose(sf, gr.residuals["specific_force"][i], atol=1e-12)
        np.testing.assert_allclose(ar, gr.residuals["angular_rate"][i], atol=1e-12)
        assert tm == pytest.approx(gr.residuals["timing"][i, 0])


def test_absent_imu_is_reported_absent_not_zero():
    f = model_flight(100, seed=1, noise_scale=0.01)  # no IMU fields
    valid = np.r_[False, np.ones(99, dtype=bool)]
    gr = group_residuals(f, ModelParams.preset("x500"), np.zeros((100, 12)), valid)
    assert gr.present["specific_force"] is False and gr.present["angular_rate"] is False
    assert gr.present["kinematics"] is True


def test_a_position_step_is_an_estimator_correction():
    f = model_flight(100, seed=5, noise_scale=0.0)
    pos = f.pos_ned_m.copy()
    pos[60:] += np.array([0.8, 0.0, 0.0])  # a GNSS correction step
    f = replace(f, pos_ned_m=pos)
    valid = np.r_[False, np.ones(99, dtype=bool)]
    gr = group_residuals(f, ModelParams.preset("x500"), np.zeros((100, 12)), valid, kinematic_scale_m=0.01)
    assert 0.8 / np.sqrt(3) / 0.01 > CORRECTION_SIGMA
    assert np.flatnonzero(gr.corrections).tolist() == [60]
    assert np.all(gr.residuals["kinematics"][60] == 0.0)


@given(seed=st.integers(0, 1000), k=st.integers(1, 30), d=st.integers(1, 3))
@settings(max_examples=60, deadline=None)
def test_window_statistics_equal_numpy_over_the_last_k(seed, k, d):
    rng = np.random.default_rng(seed)
    n = 80
    u = rng.normal(0, 1, (n, d)) + rng.normal(0, 0.5)
    valid = np.ones(n, dtype=bool)
    seg = np.zeros(n, dtype=np.int64)
    e, b = window_statistics(u, valid, seg, k)
    for i in range(k - 1, n):
        w = u[i + 1 - k:i + 1]
        assert e[i] == pytest.approx(np.mean(np.sum(w * w, axis=1)) / d, rel=1e-9)
        assert b[i] == pytest.approx(k * np.sum(np.mean(w, axis=0) ** 2) / d, rel=1e-9, abs=1e-12)
    assert np.all(np.isnan(e[:k - 1]))


NOMINAL = [with_imu(model_flight(1500, seed=s, noise_scale=0.003, dt_jitter_s=0.002), seed=s) for s in range(3)]
PROFILE = calibrate(NOMINAL, window_samples=25)


def test_default_profile_scores_the_imu_groups_and_paper_is_beside_it():
    ev = PROFILE.evidence
    assert PROFILE.rule == "default" and ev is not None
    assert {"specific_force", "angular_rate", "kinematics"} <= set(ev.group_names)
    assert set(SHIFT_GROUPS) <= set(ev.group_names)
    assert ev.alarm.h > 0 and ev.alarm.expected_per_hour <= ev.alarm.target_per_hour * (1 + 1e-9)
    r = StabilityDriftDetector(PROFILE).run(NOMINAL[0])
    assert r.rule == "default" and r.warnings == []          # its own calibration flight: never a warning
    assert np.isfinite(r.sd).any()                            # the paper's SD is computed beside it


def test_accelerometer_bias_ramp_warns_on_the_specific_force_group():
    f = model_flight(1500, seed=11, noise_scale=0.003, dt_jitter_s=0.002)
    t = f.t_s - f.t_s[0]
    ramp = np.where(t > 10.0, 0.3 * (t - 10.0), 0.0)        # 0.3 m/s^2 per s from 10 s
    bias = np.column_stack([ramp, np.zeros_like(ramp), np.zeros_like(ramp)])
    r = StabilityDriftDetector(PROFILE).run(with_imu(f, seed=11, accel_bias=bias))
    assert r.warnings, "a 0.3 m/s^2/s accelerometer ramp must be detected"
    w = r.warnings[0]
    assert w.t_s - f.t_s[0] > 10.0 and w.group == "specific_force"
    # nominal twin of the same flight: no warning
    assert StabilityDriftDetector(PROFILE).run(with_imu(f, seed=11)).warnings == []


@given(seed=st.integers(0, 10_000), gap_at=st.integers(50, 250), bias=st.floats(0.0, 2.0))
@settings(max_examples=8, deadline=None, derandomize=True)
def test_default_rule_streaming_equals_batch(seed, gap_at, bias):
    f = model_flight(320, seed=seed, noise_scale=0.003, dt_jitter_s=0.003, att_offset_s=0.006)
    t = f.t_s - f.t_s[0]
    b = np.column_stack([bias * t / t[-1], np.zeros(len(f)), np.zeros(len(f))])
    f = with_imu(f, seed=seed, accel_bias=b)
    seg = f.segment.copy()
    seg[gap_at:] += 1
    f = replace(f, segment=seg, dt_s=None)
    prof = replace(PROFILE, evidence=replace(PROFILE.evidence, alarm=replace(PROFILE.evidence.alarm, h=0.5)))
    det = StabilityDriftDetector(prof)
    res = det.run(f)
    stat, exc, events = [], [], []
    for s in f:
        ev = det.update(s)
        stat.append(det.statistic)
        exc.append(det.excess)
        if ev is not None:
            events.append(ev)
    np.testing.assert_allclose(stat, res.statistic, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(exc, res.excess, rtol=1e-7, atol=1e-9, equal_nan=True)
    assert [(e.t_s, e.group) for e in events] == [(e.t_s, e.group) for e in res.warnings]


def test_an_abrupt_fault_warns_within_half_a_second():
    # A motor failing: the body rate runs away from what the model predicts (the vehicle rolls).
    f = model_flight(1500, seed=21, noise_scale=0.003, dt_jitter_s=0.002)
    t = f.t_s - f.t_s[0]
    w = f.omega_frd_rad_s.copy()
    w[:, 0] += np.where(t > 20.0, 8.0 * (t - 20.0), 0.0)   # 8 rad/s^2 of unexplained roll acceleration
    f = with_imu(replace(f, omega_frd_rad_s=w), seed=21)
    ev = PROFILE.evidence
    assert ev.z_abrupt >= 2 * ev.z_cap
    r = StabilityDriftDetector(PROFILE).run(f)
    assert r.warnings and r.warnings[0].t_s - f.t_s[0] >= 20.0
    assert r.warnings[0].t_s - f.t_s[0] - 20.0 < 0.5
