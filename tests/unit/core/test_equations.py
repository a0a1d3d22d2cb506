"""The equations themselves, against independent references (scipy's rotations, numpy's statistics).

Small and fast: these are the tests mutation testing (bench/mutants.py) runs against
frames.py, drift.py and model.py, so each pins a formula, a sign or a boundary.  The model
is checked against its equations written out here again (scipy for the rotations), never
against flights it generated itself.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skydrift import frames
from skydrift.drift import (
    GROUP_NAMES,
    DivergenceNorm,
    RollingMean,
    Threshold,
    WarningEvent,
    WarningRule,
    condition_events,
    elapsed_clock,
    contributions_from_group_means,
    residual_one,
    residuals_batch,
    rolling_mean_segments,
    threshold_value,
    warning_events_batch,
)
from skydrift.errors import NotCalibratedError, SampleError
from skydrift.frames import GRAVITY_M_S2
from skydrift.model import ModelParams, Prediction, QuadrotorModel, fit_model_params, resolve_rate_model
from skydrift.samples import Sample, SampleArrays

RNG = np.random.default_rng(20261216)


def _scipy(q_nb) -> Rotation:
    q = np.asarray(q_nb, dtype=float)
    return Rotation.from_quat(np.concatenate((q[..., 1:], q[..., :1]), axis=-1))


def _q(rot: Rotation) -> np.ndarray:
    x = rot.as_quat()
    return frames.quat_normalize(np.concatenate((x[..., 3:], x[..., :3]), axis=-1))


# -- frames -----------------------------------------------------------------------------------

def test_quaternion_product_is_scipys_composition_for_rotations_that_do_not_commute():
    a = Rotation.from_rotvec([0.7, 0.0, 0.0])
    b = Rotation.from_rotvec([0.0, 0.0, 1.1])
    ab = frames.quat_normalize(frames.quat_multiply(_q(a), _q(b)))
    ba = frames.quat_normalize(frames.quat_multiply(_q(b), _q(a)))
    np.testing.assert_allclose(ab, _q(a * b), atol=1e-12)  # apply b first, then a
    np.testing.assert_allclose(ba, _q(b * a), atol=1e-12)
    assert np.max(np.abs(ab - ba)) > 0.1  # the order matters: these two do not commute
    # random pairs, every component of the product
    qa = frames.quat_normalize(RNG.normal(size=(40, 4)))
    qb = frames.quat_normalize(RNG.normal(size=(40, 4)))
    np.testing.assert_allclose(frames.quat_normalize(frames.quat_multiply(qa, qb)), _q(_scipy(qa) * _scipy(qb)), atol=1e-12)


def test_scalar_product_twin_equals_the_array_product():
    qa = frames.quat_normalize(RNG.normal(size=(30, 4)))
    qb = frames.quat_normalize(RNG.normal(size=(30, 4)))
    ref = frames.quat_normalize(frames.quat_multiply(qa, qb))
    got = np.array([frames.quat_multiply_unit(*a, *b) for a, b in zip(qa.tolist(), qb.tolist())])
    np.testing.assert_allclose(got, ref, atol=1e-12)
    assert np.all(got[:, 0] >= 0)


def test_normalize_gives_unit_norm_and_a_non_negative_scalar_part():
    q = np.array([[-2.0, 1.0, 0.5, -0.5], [0.0, 0.0, 0.0, 3.0], [1e-3, -4.0, 0.0, 0.0]])
    n = frames.quat_normalize(q)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(n[0], -q[0] / np.linalg.norm(q[0]))
    np.testing.assert_allclose(n[1], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(n[2], q[2] / np.linalg.norm(q[2]))


def test_conjugate_is_the_inverse_rotation():
    q = frames.quat_normalize(RNG.normal(size=(10, 4)))
    np.testing.assert_allclose(frames.quat_conjugate(q), _q(_scipy(q).inv()) * np.sign(q[:, :1]), atol=1e-12)
    ident = frames.quat_normalize(frames.quat_multiply(q, frames.quat_conjugate(q)))
    np.testing.assert_allclose(ident, np.tile([1.0, 0.0, 0.0, 0.0], (10, 1)), atol=1e-12)


def test_rotation_matrix_and_vector_rotations_match_scipy():
    q = frames.quat_normalize(RNG.normal(size=(25, 4)))
    v = RNG.normal(size=(25, 3))
    np.testing.assert_allclose(frames.quat_to_rotmat(q), _scipy(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(frames.rotate_frd_to_ned(q, v), _scipy(q).apply(v), atol=1e-12)
    np.testing.assert_allclose(frames.rotate_ned_to_frd(q, v), _scipy(q).inv().apply(v), atol=1e-12)
    np.testing.assert_allclose(frames.body_z_in_ned(q), _scipy(q).apply([0.0, 0.0, 1.0]), atol=1e-12)


def test_euler_angles_are_px4s_zyx_convention():
    eul = np.column_stack((RNG.uniform(-3, 3, 30), RNG.uniform(-1.5, 1.5, 30), RNG.uniform(-3, 3, 30)))
    q = frames.quat_from_euler(eul[:, 0], eul[:, 1], eul[:, 2])
    np.testing.assert_allclose(q, _q(Rotation.from_euler("ZYX", eul[:, ::-1])), atol=1e-12)
    np.testing.assert_allclose(frames.euler_from_quat(q), eul, atol=1e-9)
    # the aligner's scalar twin gives the same quaternion (ATTITUDE messages carry Euler angles)
    np.testing.assert_allclose([frames.quat_from_euler_scalar(*e) for e in eul.tolist()], q, atol=1e-12)
    # pitch beyond +-90 degrees: clipped, not NaN
    q_up = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4) * (1 + 1e-9), 0.0])
    assert frames.euler_from_quat(q_up)[1] == pytest.approx(math.pi / 2)


def test_rotation_vectors_match_scipy_including_tiny_and_large_angles():
    for v in ([0.3, -0.2, 0.1], [0.0, 0.0, 3.0], [2e-9, -1e-9, 0.0], [1e-5, 0.0, 2e-5], [0.0, 0.0, 0.0]):
        v = np.array(v)
        np.testing.assert_allclose(frames.quat_from_rotvec(v), _q(Rotation.from_rotvec(v)), atol=1e-15)
        np.testing.assert_allclose(frames.quat_to_rotvec(frames.quat_from_rotvec(v)), v, atol=1e-15)
    q = frames.quat_normalize(RNG.normal(size=(20, 4)))
    np.testing.assert_allclose(frames.quat_to_rotvec(q), _scipy(q).as_rotvec(), atol=1e-12)
    # the shorter rotation: -q is the same attitude
    np.testing.assert_allclose(frames.quat_to_rotvec(-q), _scipy(q).as_rotvec(), atol=1e-12)


def test_integration_applies_the_body_rate_in_the_body_frame():
    q0 = frames.quat_from_euler(0.3, 0.0, 0.0)  # rolled: a body yaw rate is not a NED yaw rate
    w = np.array([0.0, 0.0, 0.8])
    q1 = frames.quat_integrate(q0, w, 0.25)
    np.testing.assert_allclose(q1, _q(_scipy(q0) * Rotation.from_rotvec(w * 0.25)), atol=1e-12)
    assert not np.allclose(q1, _q(Rotation.from_rotvec(w * 0.25) * _scipy(q0)), atol=1e-6)


def test_attitude_error_is_the_body_rotation_from_predicted_to_measured():
    qp = frames.quat_normalize(RNG.normal(size=(10, 4)))
    err = RNG.normal(scale=0.05, size=(10, 3))
    qm = _q(_scipy(qp) * Rotation.from_rotvec(err))
    np.testing.assert_allclose(frames.attitude_error_frd(qm, qp), err, atol=1e-12)


# -- drift: residuals, divergence, window, threshold, warning rule ----------------------------

def _prediction(n: int) -> Prediction:
    return Prediction(RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3)), frames.quat_normalize(RNG.normal(size=(n, 4))),
                      RNG.normal(size=(n, 3)))


def test_residuals_are_measured_minus_predicted_and_the_scalar_twin_agrees():
    n = 12
    pred = _prediction(n)
    pos, vel, w = RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3)), RNG.normal(size=(n, 3))
    q = _q(_scipy(pred.q_nb) * Rotation.from_rotvec(RNG.normal(scale=0.1, size=(n, 3))))
    r = residuals_batch(pos, vel, q, w, pred)
    np.testing.assert_allclose(r[:, 0:3], pos - pred.pos_ned_m)
    np.testing.assert_allclose(r[:, 3:6], vel - pred.vel_ned_m_s)
    np.testing.assert_allclose(r[:, 6:9], (_scipy(pred.q_nb).inv() * _scipy(q)).as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(r[:, 9:12], w - pred.omega_frd_rad_s)
    for j in range(n):
        one = residual_one(pos[j].tolist(), vel[j].tolist(), q[j].tolist(), w[j].tolist(),
                           (pred.pos_ned_m[j], pred.vel_ned_m_s[j], pred.q_nb[j], pred.omega_frd_rad_s[j]))
        np.testing.assert_allclose(one, r[j], atol=1e-12)
    # no attitude error: exactly zero (the small-angle branch)
    same = residual_one([0.0] * 3, [0.0] * 3, pred.q_nb[0].tolist(), [0.0] * 3,
                        (np.zeros(3), np.zeros(3), pred.q_nb[0], np.zeros(3)))
    assert same[6:9] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)


def test_divergence_norms_weigh_residuals_as_eq_2():
    s = np.array([0.1, 0.1, 0.2, 0.5, 0.5, 1.0, 0.01, 0.01, 0.02, 0.1, 0.2, 0.3])
    r = RNG.normal(size=(7, 12)) * s
    norm = DivergenceNorm("normalized", tuple(s))
    gs = norm.group_squares(r)
    np.testing.assert_allclose(gs.sum(axis=1), np.mean((r / s) ** 2, axis=1))  # D^2 = mean_i (r_i/s_i)^2
    for j, sl in enumerate((slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12))):
        np.testing.assert_allclose(gs[:, j], np.sum((r[:, sl] / s[sl]) ** 2, axis=1) / 12)
    plain = DivergenceNorm("plain")
    np.testing.assert_allclose(plain.weights, np.ones(12))
    np.testing.assert_allclose(plain.group_squares(r).sum(axis=1), np.sum(r**2, axis=1))
    assert plain.square_cap == math.inf and norm.square_cap == math.inf
    capped = DivergenceNorm("normalized", tuple(s), clip_sigma=3.0)
    assert capped.square_cap == pytest.approx(9.0 / 12)
    big = np.zeros((1, 12))
    big[0, 0] = 10 * s[0]
    assert capped.group_squares(big)[0, 0] == pytest.approx(9.0 / 12)  # counts 3 sigma, not 10
    assert DivergenceNorm("plain", clip_sigma=3.0).square_cap == math.inf


@pytest.mark.parametrize("bad", [dict(kind="l1"), dict(clip_sigma=0.0), dict(clip_sigma=-1.0), dict(scale=(1.0,) * 11),
                                 dict(scale=(1.0,) * 11 + (0.0,)), dict(scale=(1.0,) * 11 + (math.nan,))])
def test_divergence_norm_refuses_bad_settings(bad):
    kw = dict(kind="normalized", scale=(1.0,) * 12) | bad
    with pytest.raises(ValueError):
        DivergenceNorm(**kw)


def test_normalized_norm_without_scales_is_not_calibrated():
    with pytest.raises(NotCalibratedError):
        DivergenceNorm("normalized")
    DivergenceNorm("normalized", (1.0,) * 12, clip_sigma=1e-9)  # any positive cap is allowed


@pytest.mark.parametrize("k", [1, 3, 7])
def test_rolling_mean_equals_numpy_over_the_last_k_after_every_update(k):
    x = RNG.normal(size=(40, 2)) * 100
    rm = RollingMean(k, width=2)
    one = RollingMean(k)
    for j in range(len(x)):
        rm.update(x[j].tolist())
        one.update(float(x[j, 0]))
        assert rm.count == min(j + 1, k) and rm.full == (j + 1 >= k)
        if j + 1 < k:
            assert math.isnan(one.value) and all(math.isnan(v) for v in rm.values)
        else:
            np.testing.assert_allclose(rm.values, x[j + 1 - k : j + 1].mean(axis=0), rtol=1e-12)
            assert one.value == pytest.approx(x[j + 1 - k : j + 1, 0].mean(), rel=1e-12)
    rm.reset()
    assert rm.count == 0 and not rm.full
    with pytest.raises(ValueError):
        RollingMean(0)


def test_rolling_mean_stays_exact_over_long_runs():
    rm = RollingMean(4)
    for j in range(2000):
        rm.update(1e8 if j % 2 else 1e-8)
    assert rm.value == (2 * 1e8 + 2 * 1e-8) / 4  # the periodic exact re-sum removes the rounding drift


def test_batch_rolling_mean_restarts_with_each_segment_and_skips_invalid_values():
    v = np.arange(10, dtype=float)
    valid = np.array([1, 1, 1, 0, 1, 1, 1, 1, 1, 1], dtype=bool)
    seg = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 1])
    out = rolling_mean_segments(v, valid, seg, 2)
    want = [np.nan, 0.5, 1.5, np.nan, 3.0, np.nan, 5.5, 6.5, 7.5, 8.5]
    np.testing.assert_allclose(out, want)
    two = rolling_mean_segments(np.column_stack((v, -v)), valid, seg, 2)
    np.testing.assert_allclose(two[:, 1], -np.array(want))
    assert np.all(np.isnan(rolling_mean_segments(v, np.zeros(10, bool), seg, 2)))


def test_threshold_is_mean_plus_alpha_sample_std_of_pooled_nominal_sd():
    sd = np.r_[RNG.gamma(2.0, 0.5, size=200), np.nan]
    th = Threshold(alpha=3.0).fit(sd)
    ok = sd[np.isfinite(sd)]
    assert th.mu_ == pytest.approx(np.mean(ok)) and th.sigma_ == pytest.approx(np.std(ok, ddof=1))
    assert th.n_ == 200
    assert th.value == pytest.approx(np.mean(ok) + 3.0 * np.std(ok, ddof=1))
    assert threshold_value(1.0, 0.5, 2.0) == 2.0
    with pytest.raises(NotCalibratedError):
        Threshold().fit([1.0, np.nan])
    Threshold().fit([1.0, 2.0])  # two values are enough
    with pytest.raises(NotCalibratedError):
        _ = Threshold().value


def test_warning_rule_persistence_one_event_per_crossing_and_rearm():
    rule = WarningRule(1.0, min_duration_s=0.5, rearm_s=2.0)
    t = np.arange(0, 12, 0.1)
    sd = np.where((t >= 1.0) & (t < 3.0), 2.0, 0.5)
    sd[(t >= 4.0) & (t < 4.4)] = 2.0  # too short, and before re-arm
    sd[(t >= 6.0) & (t < 7.0)] = 1.0  # at T: not above
    sd[(t >= 9.0)] = 2.0
    fired = [(round(ti, 1), tag) for ti, s in zip(t, sd) if (tag := rule.update(float(ti), float(s), float(ti) + 100)) is not None]
    assert [f[0] for f in fired] == [1.5, 9.5]
    assert [f[1] for f in fired] == pytest.approx([101.0, 109.0])  # the crossing start, as tagged
    ev = warning_events_batch(t, sd, 1.0, 0.5, 2.0)
    assert [(round(t[a], 1), round(t[b], 1)) for a, b in ev] == [(1.5, 1.0), (9.5, 9.0)]
    r0 = WarningRule(1.0, min_duration_s=0.0)
    assert r0.update(0.0, 1.5) == 0.0 and r0.in_warning
    assert r0.update(0.1, 0.5) is None and not r0.in_warning
    r0.reset()
    assert r0.armed and r0.update(0.2, 1.5) == 0.2
    nan_rule = WarningRule(1.0, 0.0)
    assert nan_rule.update(0.0, math.nan) is None


def test_rearm_needs_the_full_quiet_time():
    for quiet, fires_again in ((1.9, False), (2.0, True), (2.5, True)):
        # quiet from the first sample at or below T to the last one before the next crossing
        t = [0.0, 1.0, 1.0 + quiet, 1.1 + quiet, 1.2 + quiet]
        above = np.array([True, False, False, True, True])
        ev = condition_events(np.array(t), above, 0.0, 2.0)
        assert len(ev) == (2 if fires_again else 1)
        rule = WarningRule(0.5, 0.0, 2.0)
        got = [rule.update(ti, 1.0 if a else 0.0) for ti, a in zip(t, above)]
        assert sum(g is not None for g in got) == len(ev)
    assert condition_events(np.array([]), np.array([], bool), 0.5, 2.0) == []


def test_a_clock_reset_counts_as_no_time_in_both_faces_of_the_rule():
    """A reboot sets the vehicle clock back: a re-arm (or persistence) time that began before it
    goes on after it, instead of waiting until the new clock passes the old one."""
    # flight 1 on 1000..1010 s, above T 1008..1009.5 (one event), then the reboot: clock from 5 s
    t = np.r_[np.arange(1000, 1010, 0.02), np.arange(5, 120, 0.02)]
    above = ((t >= 1008) & (t < 1009.5)) | ((t >= 60) & (t < 70))
    want = [int(np.argmax(t >= 1008)), int(np.argmax((t >= 60) & (t < 70)))]
    assert [f for f, _ in condition_events(t, above, 0.0, 2.0)] == want
    rule = WarningRule(0.5, 0.0, 2.0)
    fired = [i for i, (ti, a) in enumerate(zip(t, above)) if rule.update(float(ti), 1.0 if a else 0.0) is not None]
    assert fired == want
    # the crossing start returned is the sample's own time (tag), not the shifted clock
    rule = WarningRule(0.5, 0.0, 2.0)
    starts = [s for ti, a in zip(t, above) if (s := rule.update(float(ti), 1.0 if a else 0.0)) is not None]
    assert starts == pytest.approx([1008.0, 60.0], abs=0.021)
    # persistence across a reset: 0.4 s above before and 0.2 s after is 0.6 s, enough for 0.5 s
    t2 = np.array([10.0, 10.2, 10.4, 1.0, 1.2])
    assert condition_events(t2, np.ones(5, bool), 0.5, 2.0) == [(4, 0)]
    assert elapsed_clock(t2) == pytest.approx([10.0, 10.2, 10.4, 10.4, 10.6])


def test_persistence_needs_the_full_duration():
    t = np.array([0.0, 0.2, 0.4, 0.5, 0.6])
    assert condition_events(t, np.array([1, 1, 1, 0, 0], bool), 0.5, 1.0) == []
    assert condition_events(t, np.array([1, 1, 1, 1, 0], bool), 0.5, 1.0) == [(3, 0)]


def test_contributions_share_the_windowed_squares_and_the_event_serializes_cleanly():
    c = contributions_from_group_means([1.0, 3.0, 0.0, 4.0])
    assert c == {"position": 0.125, "velocity": 0.375, "attitude": 0.0, "rate": 0.5}
    assert contributions_from_group_means([0.0] * 4) == dict.fromkeys(GROUP_NAMES, 0.0)
    ev = WarningEvent(t_s=3.0, t_boot_s=math.nan, t_cross_s=2.5, sd=1.5, threshold=1.0, dominant="rate",
                      domain="rotational", contributions={"rate": 0.1234567}, statistic=math.inf)
    d = ev.to_dict()
    assert d["t_boot_s"] is None and d["statistic"] is None and d["t_s"] == 3.0 and d["t_cross_s"] == 2.5
    assert d["contributions"] == {"rate": 0.123457} and d["group"] == "rate" and d["rule"] == "paper"
    assert d["limit"] is None and d["regime_unseen"] == [] and d["segment"] == 0


# -- model: the prediction x̂_{t+1} = f(x_t, u_t) (eq. 1), worked by hand ----------------------

def _sample(q=None, w=(0.1, -0.2, 0.3), thrust=0.6, sp=(0.5, -0.4, 0.2), motors=(0.5, 0.6, 0.55, 0.45)) -> Sample:
    q = frames.quat_from_euler(0.2, -0.1, 0.7) if q is None else np.asarray(q, float)
    return Sample(t_s=0.0, pos_ned_m=np.array([1.0, -2.0, -10.0]), vel_ned_m_s=np.array([2.0, -1.0, 0.5]), q_nb=q,
                  omega_frd_rad_s=np.array(w, float), thrust=thrust, motors=np.array(motors, float),
                  rate_sp_frd_rad_s=np.array(sp, float))


PARAMS = ModelParams(thrust_accel_m_s2=17.0, drag_xy_per_s=0.3, drag_z_per_s=0.7, rate_tau_s=(0.05, 0.08, 0.2),
                     torque_gain=(0.9, 1.1, 0.7), torque_offset_rad_s2=(0.2, -0.3, 0.1))


def _arrays(samples: list[Sample]) -> SampleArrays:
    """Samples as arrays, the intervals measured from their times."""
    return replace(SampleArrays.from_samples(samples), dt_s=None)


def _expected(s: Sample, dt: float, rate_model: str, p: ModelParams = PARAMS):
    """The model's equations written out independently (scipy for the rotations)."""
    z_b = _scipy(s.q_nb).apply([0.0, 0.0, 1.0])
    c = np.array([p.drag_xy_per_s, p.drag_xy_per_s, p.drag_z_per_s])
    acc = -p.thrust_accel_m_s2 * s.thrust * z_b + np.array([0.0, 0.0, GRAVITY_M_S2]) - c * s.vel_ned_m_s
    vel = s.vel_ned_m_s + acc * dt
    pos = s.pos_ned_m + s.vel_ned_m_s * dt + 0.5 * acc * dt**2
    w = s.omega_frd_rad_s
    if rate_model == "setpoint":
        sp = np.where(np.isfinite(s.rate_sp_frd_rad_s), s.rate_sp_frd_rad_s, w)
        w1 = sp + (w - sp) * np.exp(-dt / np.array(p.rate_tau_s))
    elif rate_model == "motors":
        thrust_n = p.motor_constant_n_per_rad2_s2 * (np.nan_to_num(s.motors) * p.max_rotor_speed_rad_s) ** 2
        xy = np.array(p.rotor_xy_m)
        torque = np.array([np.sum(-xy[:, 1] * thrust_n), np.sum(xy[:, 0] * thrust_n),
                           np.sum(np.array(p.rotor_spin) * p.moment_constant_m * thrust_n)])
        w1 = w + dt * (np.array(p.torque_gain) * torque / np.array(p.inertia_kg_m2) + np.array(p.torque_offset_rad_s2))
    else:
        w1 = w.copy()
    q1 = _q(_scipy(s.q_nb) * Rotation.from_rotvec(0.5 * (w + w1) * dt))
    return pos, vel, q1, w1


@pytest.mark.parametrize("rate_model", ["setpoint", "motors", "hold"])
def test_one_step_prediction_is_eq_1_written_out(rate_model):
    s = _sample()
    model = QuadrotorModel(replace(PARAMS, rate_model=rate_model))
    want = _expected(s, 0.02, rate_model)
    got = model.predict_one(s, 0.02, rate_model)
    for g, w_ in zip(got, want):
        np.testing.assert_allclose(np.asarray(g, float), w_, rtol=1e-10, atol=1e-12)
    batch = model.predict(SampleArrays.from_samples([s, s]), dt_s=np.array([0.02, 0.02]))
    for g, w_ in zip((batch.pos_ned_m[0], batch.vel_ned_m_s[0], batch.q_nb[0], batch.omega_frd_rad_s[0]), want):
        np.testing.assert_allclose(g, w_, rtol=1e-10, atol=1e-12)


def test_a_nan_setpoint_component_holds_that_axis_and_nan_motors_count_as_off():
    s = _sample(sp=(np.nan, -0.4, np.nan), motors=(0.5, np.nan, 0.55, 0.45))
    for rm in ("setpoint", "motors"):
        model = QuadrotorModel(replace(PARAMS, rate_model=rm))
        want = _expected(s, 0.05, rm)
        got = model.predict_one(s, 0.05, rm)
        np.testing.assert_allclose(got[3], want[3], rtol=1e-10, atol=1e-12)
        batch = model.predict(SampleArrays.from_samples([s, s]), dt_s=np.array([0.05, 0.05]))
        np.testing.assert_allclose(batch.omega_frd_rad_s[0], want[3], rtol=1e-10, atol=1e-12)


def test_rotation_uses_its_own_interval_and_the_default_intervals_are_the_next_samples():
    s = _sample()
    model = QuadrotorModel(replace(PARAMS, rate_model="setpoint"))
    pos, vel, q1, w1 = model.predict_one(s, 0.02, "setpoint", dt_rot_s=0.04)
    rot = _expected(s, 0.04, "setpoint")
    trans = _expected(s, 0.02, "setpoint")
    np.testing.assert_allclose(pos, trans[0], rtol=1e-12)
    np.testing.assert_allclose(q1, rot[2], atol=1e-12)
    np.testing.assert_allclose(w1, rot[3], atol=1e-12)
    flight = _arrays([replace(s, t_s=t) for t in (0.0, 0.02, 0.05)])
    pred = model.predict(flight)
    np.testing.assert_allclose(pred.pos_ned_m[0], _expected(s, 0.02, "setpoint")[0], rtol=1e-12)
    np.testing.assert_allclose(pred.pos_ned_m[1], _expected(s, 0.03, "setpoint")[0], rtol=1e-12)
    assert np.all(np.isnan(pred.pos_ned_m[2]))  # no next sample


def test_a_small_rotation_step_uses_the_series_and_stays_exact():
    s = _sample(w=(1e-7, 0.0, 0.0))
    model = QuadrotorModel(replace(PARAMS, rate_model="hold"))
    q1 = model.predict_one(s, 0.02, "hold")[2]
    np.testing.assert_allclose(q1, _expected(s, 0.02, "hold")[2], atol=1e-15)


def test_model_constants():
    p = ModelParams()
    assert p.max_specific_thrust_m_s2 == pytest.approx(4 * 8.54858e-6 * 1000.0**2 / 2.0)
    assert p.thrust_accel_m_s2 == p.max_specific_thrust_m_s2  # NaN k_T -> the a-priori value
    assert p.hover_thrust == pytest.approx(GRAVITY_M_S2 / p.max_specific_thrust_m_s2)
    assert ModelParams(thrust_accel_m_s2=20.0).hover_thrust == pytest.approx(GRAVITY_M_S2 / 20.0)
    assert ModelParams.preset("generic_quad").mass_kg == 1.5
    with pytest.raises(ValueError, match="unknown vehicle preset"):
        ModelParams.preset("x501")
    with pytest.raises(ValueError, match="rate_model"):
        ModelParams(rate_model="gyro")
    back = ModelParams.from_dict(PARAMS.to_dict())
    assert back == PARAMS
    with pytest.raises(ValueError, match="unknown model parameter"):
        ModelParams.from_dict(PARAMS.to_dict() | {"mass": 1.0})
    m = p.torque_matrix()
    xy = np.array(p.rotor_xy_m)
    np.testing.assert_allclose(m, np.vstack((-xy[:, 1], xy[:, 0], np.array(p.rotor_spin) * p.moment_constant_m)))
    k = p.motor_constant_n_per_rad2_s2 * p.max_rotor_speed_rad_s**2
    np.testing.assert_allclose(p.motor_ang_accel_matrix(), m * k / np.array(p.inertia_kg_m2)[:, None])


def test_auto_rate_model_takes_what_nine_tenths_of_the_samples_support():
    def flight(n_sp: int, n_mot: int) -> SampleArrays:
        n = 20
        sp = np.full((n, 3), np.nan)
        sp[:n_sp] = 0.1
        mot = np.full((n, 4), np.nan)
        mot[:n_mot] = 0.5
        return SampleArrays(t_s=np.arange(n) * 0.02, pos_ned_m=np.zeros((n, 3)), vel_ned_m_s=np.zeros((n, 3)),
                            q_nb=np.tile([1.0, 0, 0, 0], (n, 1)), omega_frd_rad_s=np.zeros((n, 3)), thrust=np.full(n, 0.5),
                            motors=mot, rate_sp_frd_rad_s=sp)

    auto = ModelParams(rate_model="auto")
    assert resolve_rate_model(auto, flight(19, 0)) == "setpoint"
    assert resolve_rate_model(auto, flight(18, 19)) == "motors"  # 90 % is not more than 90 %
    assert resolve_rate_model(auto, flight(18, 18)) == "hold"
    assert resolve_rate_model(ModelParams(rate_model="motors"), flight(20, 0)) == "motors"


@functools.lru_cache(maxsize=8)
def _rollout(params: ModelParams, rate_model: str, n: int = 400, dt: float = 0.02, seed: int = 3) -> SampleArrays:
    """A noise-free flight integrated with the hand-written equations above (not with the model)."""
    rng = np.random.default_rng(seed)
    s = _sample(q=frames.quat_from_euler(0.05, -0.03, 0.4), w=(0.0, 0.0, 0.0), thrust=params.hover_thrust)
    out = [s]
    for j in range(1, n):
        sp = 0.6 * np.sin(0.02 * j + np.array([0.0, 1.0, 2.0])) + rng.normal(scale=0.05, size=3)
        motors = np.clip(0.55 + 0.15 * np.sin(0.03 * j + np.array([0.0, 1.5, 3.0, 4.5])), 0, 1)
        thrust = params.hover_thrust * (1 + 0.2 * math.sin(0.05 * j))
        prev = replace(out[-1], rate_sp_frd_rad_s=sp if rate_model == "setpoint" else np.full(3, np.nan),
                       motors=motors if rate_model == "motors" else np.full(4, np.nan), thrust=thrust)
        out[-1] = prev
        pos, vel, q1, w1 = _expected(prev, dt, rate_model, params)
        out.append(replace(prev, t_s=j * dt, pos_ned_m=pos, vel_ned_m_s=vel, q_nb=q1, omega_frd_rad_s=w1))
    return _arrays(out)


@pytest.mark.parametrize("rate_model", ["setpoint", "motors"])
def test_least_squares_recovers_the_parameters_of_a_noise_free_flight(rate_model):
    true = replace(PARAMS, rate_model=rate_model)
    fit = fit_model_params([_rollout(true, rate_model)], base=ModelParams(), rate_model="auto")
    p = fit.params
    assert fit.rate_model == rate_model == p.rate_model and fit.n_transitions == 399 and fit.notes == []
    assert p.thrust_accel_m_s2 == pytest.approx(true.thrust_accel_m_s2, rel=1e-6)
    assert (p.drag_xy_per_s, p.drag_z_per_s) == pytest.approx((true.drag_xy_per_s, true.drag_z_per_s), rel=1e-5)
    assert fit.translational_rms_m_s2 < 1e-6
    if rate_model == "setpoint":
        # the first-order fit is linear in dt (a forward difference), exact only for dt << tau
        assert p.rate_tau_s == pytest.approx(true.rate_tau_s, rel=0.25)
        assert fit.rotational_rms_rad_s2 < 2.0
    else:
        assert p.torque_gain == pytest.approx(true.torque_gain, rel=1e-6)
        assert p.torque_offset_rad_s2 == pytest.approx(true.torque_offset_rad_s2, abs=1e-6)
        assert fit.rotational_rms_rad_s2 < 1e-6
    # the fitted model predicts the flight it was fitted on
    flight = _rollout(true, rate_model)
    pred = QuadrotorModel(p).predict(flight)
    assert np.nanmax(np.abs(pred.pos_ned_m[:-1] - flight.pos_ned_m[1:])) < 1e-6


def test_fit_without_drag_keeps_the_base_drag_and_refuses_implausible_thrust_gains():
    true = replace(PARAMS, rate_model="hold", drag_xy_per_s=0.0, drag_z_per_s=0.0)
    flight = _rollout(true, "hold")
    fit = fit_model_params([flight], base=replace(ModelParams(), drag_xy_per_s=0.0, drag_z_per_s=0.0), fit_drag=False,
                           rate_model="hold")
    assert fit.params.thrust_accel_m_s2 == pytest.approx(17.0, rel=1e-6)
    assert (fit.params.drag_xy_per_s, fit.params.drag_z_per_s) == (0.0, 0.0)
    assert fit.rotational_rms_rad_s2 == pytest.approx(0.0, abs=1e-9)  # hold: the rate never changes
    # a thrust gain five times the a-priori one is not believed
    weak = replace(ModelParams(), motor_constant_n_per_rad2_s2=8.54858e-6 / 10)
    fit = fit_model_params([flight], base=weak, rate_model="hold")
    assert fit.params.thrust_accel_m_s2 == weak.max_specific_thrust_m_s2
    assert "implausible" in fit.notes[0]
    with pytest.raises(SampleError):
        fit_model_params([flight.slice(0, 1)])


# -- calibration ---------------------------------------------------------------------------------

def test_calibration_takes_one_flight_as_a_list_of_one_and_keeps_a_given_window():
    from skydrift.calibration import Calibrator
    from skydrift.synthetic import model_flight

    flight = model_flight(900, seed=5, noise_scale=0.002)
    one = Calibrator(window_samples=80).fit(flight).profile_
    listed = Calibrator(window_samples=80).fit([flight]).profile_
    assert one.window_samples == listed.window_samples == 80
    assert one.threshold == listed.threshold and one.mu_sd == listed.mu_sd
    assert one.calibration["created_utc"].endswith("+00:00")  # UTC, whatever the machine's zone


def test_batch_prediction_with_the_auto_rate_model_takes_the_model_the_samples_support():
    s = _sample()
    flight = _arrays([replace(s, t_s=t) for t in (0.0, 0.02, 0.04)])
    auto = QuadrotorModel(replace(PARAMS, rate_model="auto")).predict(flight)
    setpoint = QuadrotorModel(replace(PARAMS, rate_model="setpoint")).predict(flight)
    np.testing.assert_allclose(auto.omega_frd_rad_s[:2], setpoint.omega_frd_rad_s[:2])
    np.testing.assert_allclose(auto.omega_frd_rad_s[0], _expected(s, 0.02, "setpoint")[3], rtol=1e-10)


def _base_with_ratio(ratio: float) -> ModelParams:
    """x500 constants whose a-priori k_T (4 k_m w_max^2 / m) is 17 m/s^2 / ``ratio``."""
    return replace(ModelParams(), motor_constant_n_per_rad2_s2=17.0 / ratio * 2.0 / (4 * 1000.0**2))


@pytest.mark.parametrize(("ratio", "believed"), [(0.15, False), (0.25, True), (4.5, True), (5.5, False)])
def test_the_fitted_thrust_gain_is_believed_between_a_fifth_and_five_times_the_a_priori_one(ratio, believed):
    flight = _rollout(replace(PARAMS, rate_model="hold"), "hold")
    base = _base_with_ratio(ratio)
    assert base.max_specific_thrust_m_s2 == pytest.approx(17.0 / ratio)
    fit = fit_model_params([flight], base=base, rate_model="hold")
    if believed:
        assert fit.params.thrust_accel_m_s2 == pytest.approx(17.0, rel=1e-6) and fit.notes == []
    else:
        assert fit.params.thrust_accel_m_s2 == base.max_specific_thrust_m_s2
        assert fit.notes == [f"fitted thrust gain {17.0:.2f} m/s^2 implausible for x500; kept a-priori value"]


@pytest.mark.parametrize(("true_drag", "want"), [((-0.2, -0.1), (0.0, 0.0)), ((6.0, 7.0), (5.0, 5.0)), ((0.3, 4.9), (0.3, 4.9))])
def test_fitted_drag_is_kept_within_zero_and_five_per_second(true_drag, want):
    true = replace(PARAMS, rate_model="hold", drag_xy_per_s=true_drag[0], drag_z_per_s=true_drag[1])
    fit = fit_model_params([_rollout(true, "hold", n=120)], base=ModelParams(), rate_model="hold")
    assert (fit.params.drag_xy_per_s, fit.params.drag_z_per_s) == pytest.approx(want, rel=1e-6, abs=1e-9)


def test_a_rate_response_outside_the_plausible_range_is_clipped_and_noted():
    # hand-made transitions: rate steps dw = k (sp - w) dt with k = 1000 1/s on x (beyond 200), 0.1 on y
    # (below 0.5), 20 on z (plausible); the least-squares k of each axis is that k exactly
    n, dt = 50, 0.02
    rng = np.random.default_rng(1)
    w = np.zeros((n, 3))
    sp = rng.normal(size=(n, 3))
    k_true = np.array([1000.0, 0.1, 20.0])
    for j in range(n - 1):
        w[j + 1] = w[j] + k_true * (sp[j] - w[j]) * dt
    f = SampleArrays(t_s=np.arange(n) * dt, pos_ned_m=np.zeros((n, 3)), vel_ned_m_s=np.zeros((n, 3)),
                     q_nb=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), omega_frd_rad_s=w, thrust=np.full(n, 0.5),
                     rate_sp_frd_rad_s=sp)
    fit = fit_model_params([f], rate_model="setpoint")
    assert fit.params.rate_tau_s == pytest.approx((1 / 200.0, 1 / 0.5, 1 / 20.0), rel=1e-9)
    assert fit.notes == ["rate response axis 0: fitted 1/tau=1e+03 1/s out of range, clipped",
                         "rate response axis 1: fitted 1/tau=0.1 1/s out of range, clipped"]
    # residual of the clipped fit: dw - k_clipped (sp - w), pooled over the axes
    dw = (w[1:] - w[:-1]) / dt
    e = sp[:-1] - w[:-1]
    want = np.sqrt(np.mean((dw - np.array([200.0, 0.5, 20.0]) * e) ** 2))
    assert fit.rotational_rms_rad_s2 == pytest.approx(want, rel=1e-9)
    # an axis whose setpoint never differs from its rate keeps the a-priori time constant
    still = replace(f, rate_sp_frd_rad_s=np.column_stack((sp[:, 0], w[:, 1], sp[:, 2])))
    assert fit_model_params([still], rate_model="setpoint").params.rate_tau_s[1] == ModelParams().rate_tau_s[1]


def test_held_rates_fit_nothing_and_their_rms_is_the_rate_change():
    n, dt = 30, 0.02
    w = np.cumsum(np.full((n, 3), 0.01), axis=0)  # dw/dt = 0.5 rad/s^2 on every axis
    f = SampleArrays(t_s=np.arange(n) * dt, pos_ned_m=np.zeros((n, 3)), vel_ned_m_s=np.zeros((n, 3)),
                     q_nb=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), omega_frd_rad_s=w, thrust=np.full(n, 0.5))
    fit = fit_model_params([f], rate_model="auto")
    assert fit.rate_model == "hold" and fit.params.rate_tau_s == ModelParams().rate_tau_s
    assert fit.rotational_rms_rad_s2 == pytest.approx(0.5, rel=1e-9)
    assert fit.n_transitions == n - 1


def test_flights_without_transitions_are_skipped_and_none_at_all_is_an_error():
    flight = _rollout(replace(PARAMS, rate_model="hold"), "hold")
    one = fit_model_params([flight.slice(0, 1), flight], rate_model="hold")
    assert one.n_transitions == len(flight) - 1
    assert one.params.thrust_accel_m_s2 == fit_model_params([flight], rate_model="hold").params.thrust_accel_m_s2
    with pytest.raises(SampleError, match=r"^no valid transitions to fit the model on \(flights empty or all gaps\)$"):
        fit_model_params([flight.slice(0, 1)])
    assert fit_model_params([flight]).params.vehicle == "x500"  # default base: the x500 preset


def test_motor_fit_uses_only_samples_with_every_output():
    true = replace(PARAMS, rate_model="motors")
    flight = _rollout(true, "motors")
    motors = flight.motors.copy()
    motors[::7, 2] = np.nan  # every 7th sample lost one output
    fit = fit_model_params([replace(flight, motors=motors)], base=ModelParams(), rate_model="motors")
    assert fit.params.torque_gain == pytest.approx(true.torque_gain, rel=1e-6)
    assert fit.params.torque_offset_rad_s2 == pytest.approx(true.torque_offset_rad_s2, abs=1e-6)


def test_divergence_norm_errors_say_what_is_wrong():
    with pytest.raises(ValueError) as err:
        DivergenceNorm("l1")
    assert str(err.value) == "norm must be one of ('plain', 'normalized'), got 'l1'"
    with pytest.raises(ValueError) as err:
        DivergenceNorm("plain", clip_sigma=0.0)
    assert str(err.value) == "clip_sigma must be > 0 (inf = no clipping), got 0.0"
    with pytest.raises(ValueError, match=r"^scale must be 12 positive finite values, got \(1\.0, 1\.0\)$"):
        DivergenceNorm("normalized", (1.0, 1.0))
    with pytest.raises(NotCalibratedError, match="^the normalized divergence needs residual scales from calibration$"):
        DivergenceNorm("normalized")
    with pytest.raises(ValueError, match="clip_sigma"):
        DivergenceNorm("plain", clip_sigma=math.nan)  # NaN is not > 0
    DivergenceNorm("plain", scale=(0.0,) * 3)  # the plain norm ignores scales
    assert DivergenceNorm("normalized", (2.0,) * 12).weights == pytest.approx(np.full(12, 1 / (4.0 * 12)))


def test_rolling_mean_settings_and_components():
    with pytest.raises(ValueError, match="^window must hold at least 1 value, got 0$"):
        RollingMean(0)
    rm = RollingMean(2.9, width=3)  # k is an integer count
    assert rm.k == 2 and rm.width == 3
    rm.update([1.0, 2.0, 3.0])
    assert rm.count == 1 and not rm.full and math.isnan(rm.value)
    rm.update([3.0, 6.0, 9.0])
    assert rm.values == [2.0, 4.0, 6.0] and rm.value == 2.0 and rm.full
    rm.update([5.0, 0.0, 0.0])  # the oldest row leaves
    assert rm.values == [4.0, 3.0, 4.5]
    one = RollingMean(1)
    for x in (3.0, -1.0, 7.5):
        one.update(x)
        assert one.value == x and one.values == [x]


def test_the_exact_resum_happens_every_k_updates_once_full():
    # 0.1 + 0.2 - 0.1 ... in floating point drifts; after every k updates the sum is exact again
    k = 3
    rm = RollingMean(k)
    xs = [0.1, 0.2, 0.3, 1e16, 0.1, 0.2, 0.3, 0.4, 0.5]
    for j, x in enumerate(xs):
        rm.update(x)
        if j + 1 >= k and (j + 1) % k == 0:
            assert rm.value == math.fsum(xs[j + 1 - k:j + 1]) / k
    # after the 1e16 left the window, the running sum has lost the small terms unless re-summed
    assert rm.value == pytest.approx((0.3 + 0.4 + 0.5) / 3, rel=1e-15)


def test_warning_event_serialization_defaults():
    ev = WarningEvent(t_s=1.0, t_boot_s=101.0, t_cross_s=0.5, sd=2.0, threshold=1.0, dominant="attitude",
                      domain="rotational", group="rate", rule="default", statistic=3.0, limit=2.5, segment=4,
                      regime_unseen=("thrust",))
    d = ev.to_dict()
    assert d == {"t_s": 1.0, "t_boot_s": 101.0, "t_cross_s": 0.5, "sd": 2.0, "threshold": 1.0, "dominant": "attitude",
                 "domain": "rotational", "contributions": {}, "segment": 4, "group": "rate", "rule": "default",
                 "statistic": 3.0, "limit": 2.5, "regime_unseen": ["thrust"], "trigger": "", "excess": None,
                 "excess_limit": None, "alarm_ratio": 3.0 / 2.5, "decision": "CUSUM 3 > h 2.5 σ·s"}
    limited = WarningEvent(t_s=1.0, t_boot_s=1.0, t_cross_s=1.0, sd=1.0, threshold=1.0, dominant="rate", domain="rotational",
                           trigger="limit", excess=40.0, excess_limit=12.5).to_dict()
    assert (limited["trigger"], limited["excess"], limited["excess_limit"]) == ("limit", 40.0, 12.5)
    nan_times = WarningEvent(t_s=math.nan, t_boot_s=math.inf, t_cross_s=-math.inf, sd=2.0, threshold=1.0, dominant="rate",
                             domain="rotational").to_dict()
    assert nan_times["t_s"] is None and nan_times["t_boot_s"] is None and nan_times["t_cross_s"] is None
    assert nan_times["group"] == "rate" and math.isnan(WarningEvent(0.0, 0.0, 0.0, 1.0, 1.0, "rate", "rotational").statistic)


def test_contributions_of_a_non_positive_or_nan_total_are_zero():
    for bad in ([0.0] * 4, [-1.0, 0.5, 0.0, 0.0], [math.nan, 1.0, 1.0, 1.0]):
        assert contributions_from_group_means(bad) == dict.fromkeys(GROUP_NAMES, 0.0)
    assert contributions_from_group_means([0.0, 0.0, 0.0, 2.0])["rate"] == 1.0


def test_warning_rule_tags_and_stays_in_warning_while_above():
    rule = WarningRule(1.0, min_duration_s=0.2, rearm_s=1.0)
    assert rule.threshold == 1.0 and rule.min_duration_s == 0.2 and rule.rearm_s == 1.0
    assert rule.update(0.0, 2.0) is None and not rule.in_warning      # above, not yet for 0.2 s
    assert rule.update(0.1, 2.0) is None
    assert rule.update(0.2, 2.0) == 0.0 and rule.in_warning           # exactly 0.2 s: fires, tagged with its start
    assert rule.update(0.3, 2.0) is None and rule.in_warning and not rule.armed
    assert rule.update(0.5, 0.5) is None and not rule.in_warning
    assert rule.update(1.25, 0.5) is None and not rule.armed          # 0.75 s below: not yet re-armed
    assert rule.update(1.5, 0.5) is None and rule.armed               # 1.0 s below: re-armed
    assert rule.update(2.0, 3.0, t_tag=42.0) is None
    assert rule.update(2.25, 3.0, t_tag=43.0) == 42.0                 # the tag of the crossing's first sample
    # a dip below T restarts the persistence clock
    r = WarningRule(1.0, min_duration_s=0.2)
    r.update(0.0, 2.0)
    r.update(0.1, 0.0)
    assert r.update(0.2, 2.0) is None and r.update(0.4, 2.0) == 0.2


def test_a_zero_scalar_part_is_kept_positive_by_both_products():
    # (0, 1, 0, 0) = a half turn about x; the product with the identity has w = 0 exactly, and
    # "non-negative scalar part" must not flip its sign (q and -q are the same attitude, but the
    # twins must agree bit for bit)
    a, ident = (0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    assert frames.quat_multiply_unit(*a, *ident) == (0.0, 1.0, 0.0, 0.0)
    np.testing.assert_array_equal(frames.quat_normalize(frames.quat_multiply(a, ident)), [0.0, 1.0, 0.0, 0.0])
    # a negative scalar part is flipped: (-1, 0, 0, 0) * identity -> identity
    assert frames.quat_multiply_unit(-2.0, 0.0, 0.0, 0.0, *ident) == (1.0, -0.0, -0.0, -0.0)


def test_pitch_beyond_minus_ninety_degrees_is_clipped_too():
    q_down = np.array([math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4) * (1 + 1e-9), 0.0])
    assert frames.euler_from_quat(q_down)[1] == pytest.approx(-math.pi / 2)
    assert np.isfinite(frames.euler_from_quat(q_down)).all()


def test_integer_inputs_give_the_float_results_of_float_inputs():
    # the frame functions return float64 arrays (their annotation) whatever the input's dtype
    qi, qj = [0, 1, 0, 0], [0, 0, 1, 0]
    cases = {
        "quat_multiply": (frames.quat_multiply, (qi, qj)),
        "quat_conjugate": (frames.quat_conjugate, (qi,)),
        "quat_to_rotmat": (frames.quat_to_rotmat, (qi,)),
        "body_z_in_ned": (frames.body_z_in_ned, (qi,)),
        "rotate_frd_to_ned": (frames.rotate_frd_to_ned, (qi, [1, 2, 3])),
        "rotate_ned_to_frd": (frames.rotate_ned_to_frd, (qi, [1, 2, 3])),
        "quat_normalize": (frames.quat_normalize, ([0, 0, 0, 2],)),
        "quat_from_rotvec": (frames.quat_from_rotvec, ([0, 0, 0],)),
        "quat_to_rotvec": (frames.quat_to_rotvec, (qi,)),
        "euler_from_quat": (frames.euler_from_quat, (qi,)),
        "quat_from_euler": (frames.quat_from_euler, (0, 0, 1)),
        "quat_integrate": (frames.quat_integrate, (qi, [0, 0, 1], 1)),
    }
    for name, (fn, args) in cases.items():
        got = fn(*args)
        assert got.dtype == np.float64, name
        want = fn(*(np.asarray(a, dtype=float) for a in args))
        np.testing.assert_array_equal(got, want, err_msg=name)
    assert frames.quat_multiply(qi, qj).tolist() == [0.0, 0.0, 0.0, 1.0]  # i j = k


def test_frame_functions_take_any_number_of_leading_axes():
    # one quaternion, a (2, 3) grid of them: each entry of the grid gives what it gives alone
    q = frames.quat_normalize(RNG.normal(size=(2, 3, 4)))
    v = RNG.normal(size=(2, 3, 3))
    one_arg = (frames.quat_normalize, frames.quat_conjugate, frames.quat_to_rotmat, frames.body_z_in_ned,
               frames.euler_from_quat, frames.quat_to_rotvec)
    for fn in one_arg:
        grid = fn(q)
        for i in range(2):
            for j in range(3):
                np.testing.assert_allclose(grid[i, j], fn(q[i, j]), rtol=0, atol=1e-15, err_msg=fn.__name__)
    for fn in (frames.quat_multiply,):
        grid = fn(q, q[::-1])
        np.testing.assert_allclose(grid[1, 2], fn(q[1, 2], q[0, 2]), atol=1e-15)
    for fn in (frames.rotate_frd_to_ned, frames.rotate_ned_to_frd):
        np.testing.assert_allclose(fn(q, v)[1, 0], fn(q[1, 0], v[1, 0]), atol=1e-15)
    rv = frames.quat_to_rotvec(q)
    np.testing.assert_allclose(frames.quat_from_rotvec(rv)[0, 1], frames.quat_from_rotvec(rv[0, 1]), atol=1e-15)
    np.testing.assert_allclose(frames.quat_integrate(q, v, np.full((2, 3), 0.1))[1, 1], frames.quat_integrate(q[1, 1], v[1, 1], 0.1),
                               atol=1e-15)
    np.testing.assert_allclose(frames.attitude_error_frd(q, q[::-1])[0, 2], frames.attitude_error_frd(q[0, 2], q[1, 2]), atol=1e-15)
