"""Estimator: accuracy on nominal flights, test ratios as PX4 defines them, bias limits."""

from __future__ import annotations

import numpy as np
import pytest

from skydrift import frames
from skydrift.sim import ComplementaryEstimator, EstimatorParams, SimConfig, SensorParams, VehicleParams, WindModel, simulate


def _errors(flight):
    tel, tr = flight.telemetry, flight.truth
    pos = np.linalg.norm(tel.pos_ned_m - tr.pos_ned_m, axis=1)
    vel = np.linalg.norm(tel.vel_ned_m_s - tr.vel_ned_m_s, axis=1)
    att = np.linalg.norm(frames.attitude_error_frd(tel.q_nb, tr.q_nb), axis=1)
    rate = np.linalg.norm(tel.omega_frd_rad_s - tr.omega_frd_rad_s, axis=1)
    return pos, vel, att, rate


@pytest.mark.parametrize("name", ["square_nominal", "hover_nominal"])
def test_estimator_accuracy_on_nominal_flights(name, request):
    flight = request.getfixturevalue(name)
    pos, vel, att, rate = _errors(flight)
    # GPS noise 0.1 m (+0.05 m drift), baro 0.14 m: the fused estimate must do at least as well
    assert np.sqrt(np.mean(pos**2)) < 0.15 and pos.max() < 0.3
    # below the GPS velocity noise (0.05, 0.05, 0.08 m/s: norm 0.11), although the vibration-level
    # accelerometer noise integrates to ~0.035 m/s per axis between two 10 Hz fixes
    assert np.sqrt(np.mean(vel**2)) < 0.11
    # gyro noise 0.14 rad/s per 4 ms sample: ~0.5 deg of random walk per second between corrections
    assert np.degrees(att.max()) < 3.0
    # the published rate is the gyro through the 40 Hz low-pass: less noisy than one raw sample
    # (norm of the per-axis noise 0.159 rad/s), but not noise-free
    rate_rms = np.sqrt(np.mean(rate**2))
    assert 0.03 < rate_rms < np.linalg.norm(SensorParams().gyro_noise_rad_s)
    tr = flight.truth
    gb_err = np.abs(tr.est_gyro_bias_frd_rad_s - tr.gyro_bias_frd_rad_s).max(axis=0)
    # under vibration-level noise the bias estimates wander around the truth, by well under the
    # 0.15 rad/s learning limit
    assert np.all(gb_err < 0.03)
    assert np.abs(tr.est_accel_bias_frd_m_s2 - tr.accel_bias_frd_m_s2).max() < 0.05
    r = flight.estimator_test_ratios
    assert r.shape == (len(flight.estimator_t_s), len(flight.estimator_ratio_names))
    assert np.all(r >= 0) and r.max() < 0.3  # nominal innovations stay far inside the gates
    c = flight.meta["counters"]
    assert c["estimator_resets"] == 0 and not any(c["estimator_rejected"].values())


def test_noise_free_hover_estimate_matches_truth():
    cfg = SimConfig(vehicle=VehicleParams.ideal(), sensors=SensorParams.noise_free(), wind=WindModel.calm())
    f = simulate("hover", seed=0, duration_s=5.0, config=cfg)
    pos, vel, att, rate = _errors(f)
    assert pos.max() < 1e-3 and vel.max() < 1e-3 and att.max() < 1e-4 and rate.max() < 1e-4
    assert f.truth.tracking_error_m.max() < 1e-3


def test_test_ratio_is_innovation_squared_over_gate_squared_variance():
    p = EstimatorParams()
    est = ComplementaryEstimator(p)
    est.fuse_gps((0.3, -0.1, 0.0), (0.2, 0.0, -0.05), 0.1)
    assert est.ratios["vel_ratio"] == pytest.approx(0.2**2 / (p.gate_vel**2 * p.var_vel_m2_s2))
    assert est.ratios["pos_horiz_ratio"] == pytest.approx(0.3**2 / (p.gate_pos**2 * p.var_pos_m2))
    est.fuse_baro(0.5, 0.02)  # altitude up 0.5 m, estimate at 0
    assert est.ratios["pos_vert_ratio"] == pytest.approx(0.5**2 / (p.gate_baro**2 * p.var_baro_m2))
    est.fuse_heading(0.1, 0.1)
    assert est.ratios["mag_ratio"] == pytest.approx(0.1**2 / (p.gate_heading**2 * p.var_heading_rad2))


def test_measurements_beyond_the_gate_are_rejected_then_reset():
    p = EstimatorParams(reset_timeout_s=0.5)
    est = ComplementaryEstimator(p)
    for _ in range(4):
        est.fuse_gps((50.0, 0.0, 0.0), (20.0, 0.0, 0.0), 0.1)
    assert est.px == 0.0 and est.vx == 0.0  # rejected, as EKF2 does
    assert est.n_rejected["gps_pos"] == 4 and est.n_rejected["gps_vel"] == 4
    est.fuse_gps((50.0, 0.0, 0.0), (20.0, 0.0, 0.0), 0.1)
    assert est.n_resets == 1 and est.px == 50.0 and est.vx == 20.0


def test_bias_estimates_stay_within_their_limits(hover_bias):
    p = EstimatorParams()
    tr = hover_bias.truth
    assert np.abs(tr.est_accel_bias_frd_m_s2).max() <= p.accel_bias_limit_m_s2 + 1e-12
    assert np.abs(tr.est_gyro_bias_frd_rad_s).max() <= p.gyro_bias_limit_rad_s + 1e-12
    # the injected accelerometer ramp (0.2 m/s^2 per s on x) outgrows the limit within the flight
    assert np.abs(tr.attack_accel_frd_m_s2[:, 0]).max() > p.accel_bias_limit_m_s2
