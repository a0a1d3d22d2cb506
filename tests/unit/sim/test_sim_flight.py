"""Closed loop: tracking, airborne start, telemetry contents, reproducibility, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from skydrift.attacks import ImuBiasDrift, TimingJitter
from skydrift.samples import SampleArrays
from skydrift.sim import SimConfig, simulate
from skydrift.sim.controller import CascadeController
from skydrift.sim.vehicle import VehicleParams


def test_square_tracking_error_under_half_a_metre(square_nominal):
    # model mismatch and vibration-level IMU noise cost tracking accuracy, yet the cascade keeps the
    # vehicle on the path (PX4 SITL's square, with its larger GPS wander: mean 1.4 m, max 2.4 m)
    err = square_nominal.truth.tracking_error_m
    assert err.mean() < 0.3
    assert np.percentile(err, 95) < 0.45
    assert err.max() < 0.5
    # it really flew the square: the reference moved ~20 m in 20 s
    path = np.sum(np.linalg.norm(np.diff(square_nominal.truth.ref_pos_ned_m, axis=0), axis=1))
    assert path > 15.0


def test_flight_is_airborne_from_the_first_sample(square_nominal, hover_nominal):
    for f in (square_nominal, hover_nominal):
        alt = -f.truth.pos_ned_m[:, 2]
        assert alt.min() > 9.5  # default altitude 10 m, from t = 0
        assert np.all(f.telemetry.thrust > 0.4) and np.all(f.telemetry.thrust < 0.8)


def test_telemetry_is_valid_50_hz_sample_arrays(square_nominal):
    tel = square_nominal.telemetry
    assert isinstance(tel, SampleArrays)
    tel.validate()
    assert len(tel) == 20 * 50 + 1
    # t_s from µs UNIX packet stamps (float seconds: ~0.2 µs resolution at today's epoch); each frame
    # due on the 20 ms grid leaves within the scheduling latency's cap after it, the first on time
    cfg = square_nominal.meta["config"]
    cap_s = cfg["telemetry_latency_max_ms"] * 1e-3
    grid = np.arange(len(tel)) * 0.02
    late = tel.t_s - grid
    assert tel.t_s[0] == 0.0 and np.all(late > -1e-6) and np.all(late <= cap_s + 1e-6)
    boot_late = tel.t_boot_s - tel.t_boot_s[0] - grid
    assert np.all(boot_late > -1e-9) and np.all(boot_late <= cap_s + 1e-9)
    assert np.all(np.diff(tel.t_boot_s) > 0)
    # the interval spread of PX4 without lockstep (~2 ms) from an exponential latency of mean 1.4 ms
    assert cfg["telemetry_latency_ms"] == 1.4 and 1.5e-3 < np.diff(tel.t_s).std() < 2.5e-3
    assert np.all(np.isfinite(tel.motors)) and tel.motors.min() > 0 and tel.motors.max() < 1
    assert np.all(np.isfinite(tel.rate_sp_frd_rad_s))
    # MAVLink float fields: values are exactly float32
    for a in (tel.pos_ned_m, tel.vel_ned_m_s, tel.omega_frd_rad_s, tel.thrust):
        assert np.array_equal(a, a.astype(np.float32).astype(np.float64))
    assert np.allclose(np.linalg.norm(tel.q_nb, axis=1), 1.0, atol=1e-15) and np.all(tel.q_nb[:, 0] >= 0)
    tr = square_nominal.truth
    assert np.array_equal(tr.t_s, tel.t_s)
    assert square_nominal.onset_s is None and np.all(square_nominal.attack_magnitude == 0)


def test_same_seed_same_flight_other_seed_other_flight():
    a = simulate("hover", seed=3, duration_s=3.0)
    b = simulate("hover", seed=3, duration_s=3.0)
    c = simulate("hover", seed=4, duration_s=3.0)
    assert np.array_equal(a.telemetry.pos_ned_m, b.telemetry.pos_ned_m)
    assert np.array_equal(a.truth.q_nb, b.truth.q_nb)
    assert a.meta == b.meta
    assert not np.array_equal(a.telemetry.pos_ned_m, c.telemetry.pos_ned_m)


def test_generator_seed_is_accepted():
    f = simulate("hover", seed=np.random.default_rng(1), duration_s=1.0)
    assert f.meta["seed"] is None and len(f.telemetry) == 51


def test_attack_extends_default_duration():
    f = simulate("hover", attack=TimingJitter(onset_s=30.0))
    assert f.meta["mission"]["duration_s"] == 90.0
    # the telemetry ends with the mission; its last frame may leave up to one frame period late (the hog)
    assert 90.0 <= f.duration_s < 90.0 + 1.0 / f.meta["rates_hz"]["telemetry"]
    assert f.onset_s == 30.0


def test_mixer_outputs_hover_for_hover_thrust():
    v = VehicleParams()
    c = CascadeController(vehicle=v)
    out = c._mix(v.hover_thrust, 0.0, 0.0, 0.0)
    f = c.params.thr_mdl_fac  # the mixer inverts PX4's THR_MDL_FAC curve
    assert np.allclose((1 - f) * np.asarray(out) + f * np.square(out), v.hover_thrust, rtol=0, atol=1e-12)
    # a roll-right torque speeds up the left motors (2, 3) and slows the right ones (1, 4)
    m = c._mix(v.hover_thrust, 0.1, 0.0, 0.0)
    assert m[1] > out[1] and m[2] > out[2] and m[0] < out[0] and m[3] < out[3]
    # saturation keeps outputs within 0..1
    m = c._mix(1.0, 5.0, -5.0, 2.0)
    assert min(m) >= 0.0 and max(m) <= 1.0


@pytest.mark.parametrize("kw, exc", [
    (dict(scenario="loop"), ValueError),
    (dict(scenario="square", duration_s=-1.0), ValueError),
    (dict(scenario="square", side_m=0.0), ValueError),
    (dict(scenario="square", attack="imu"), TypeError),
    (dict(scenario="hover", config=SimConfig(control_rate_hz=240)), ValueError),
])
def test_bad_input_raises_clear_errors(kw, exc):
    with pytest.raises(exc):
        simulate(**kw)


def test_bad_attack_parameters_raise():
    with pytest.raises(ValueError):
        ImuBiasDrift(accel_rate_m_s3=(1.0, 2.0))
    with pytest.raises(ValueError):
        ImuBiasDrift(onset_s=float("nan"))
    with pytest.raises(ValueError):
        TimingJitter(delay_ms=(5.0, 1.0))
    with pytest.raises(ValueError):
        TimingJitter(probability=1.5)


def test_wind_model_statistics():
    from skydrift.sim import WindModel

    w = WindModel(mean_ned_m_s=(2.0, -1.0, 0.0), turbulence_m_s=0.5, length_scale_m=10.0)
    x = w.sample(200_000, 0.01, np.random.default_rng(0))
    assert np.allclose(x.mean(axis=0), (2.0, -1.0, 0.0), atol=0.1)
    assert np.allclose(x.std(axis=0), (0.5, 0.5, 0.25), rtol=0.15)
    assert np.all(WindModel.calm().sample(10, 0.01, np.random.default_rng(0)) == 0)
    # gusts: horizontal 1 - cos pulses of 0.3..1 x 3 m/s (they may overlap)
    g = WindModel(turbulence_m_s=0.0, gust_m_s=3.0, gust_rate_hz=0.5).sample(10_000, 0.01, np.random.default_rng(1))
    gh = np.linalg.norm(g[:, :2], axis=1)
    assert np.all(g[:, 2] == 0) and gh.max() >= 0.9 and np.mean(gh > 0) > 0.5


def test_steady_wind_is_held_against_by_tilting_into_it():
    from skydrift.sim import WindModel

    cfg = SimConfig(wind=WindModel(mean_ned_m_s=(6.0, 0.0, 0.0), turbulence_m_s=0.0))
    f = simulate("hover", seed=0, duration_s=10.0, config=cfg)
    late = f.truth.t_s > 5.0
    assert f.truth.tracking_error_m[late].max() < 0.3
    # drag pushes north; to hold, the thrust must point south: the body z axis leans north (+x component)
    from skydrift import frames

    bz = frames.body_z_in_ned(f.truth.q_nb[late])
    assert np.all(bz[:, 0] > 0.005)


def test_heading_is_held_and_a_yawed_square_is_tracked():
    from skydrift import frames

    f = simulate("square", seed=2, duration_s=12.0, yaw_rad=np.radians(60.0))
    yaw = frames.euler_from_quat(f.truth.q_nb)[:, 2]
    assert np.degrees(np.abs(yaw - np.radians(60.0))).max() < 1.0
    assert f.truth.tracking_error_m.max() < 0.5


def test_a_shorter_flight_is_the_beginning_of_a_longer_one():
    """Every random stream is drawn in order, independent of the flight's length."""
    from skydrift.sim import WindModel

    cfg = SimConfig(wind=WindModel(turbulence_m_s=0.5, gust_m_s=2.0, gust_rate_hz=0.3))
    atk = TimingJitter(onset_s=1.0, probability=0.3)
    short = simulate("square", attack=atk, seed=9, duration_s=6.0, config=cfg)
    long = simulate("square", attack=atk, seed=9, duration_s=10.0, config=cfg)
    n = len(short.telemetry)
    for name in ("pos_ned_m", "q_nb", "motors", "thrust", "t_s"):
        assert np.array_equal(getattr(short.telemetry, name), getattr(long.telemetry, name)[:n]), name
    assert np.array_equal(short.truth.pos_ned_m, long.truth.pos_ned_m[:n])
    assert np.array_equal(short.estimator_test_ratios, long.estimator_test_ratios[: len(short.estimator_t_s)])


def test_mixer_reproduces_torque_and_thrust_when_not_saturated():
    v = VehicleParams()
    c = CascadeController(vehicle=v)
    tr = v.motor_constant_n_s2 * v.rotor_speed_max_rad_s**2
    rng = np.random.default_rng(0)
    for _ in range(200):
        thrust = rng.uniform(0.4, 0.6)
        tx, ty, tz = rng.normal(0, 0.2), rng.normal(0, 0.2), rng.normal(0, 0.02)
        u = np.asarray(c._mix(thrust, tx, ty, tz))
        fac = c.params.thr_mdl_fac
        f = ((1 - fac) * u + fac * u * u) * tr  # rotor thrusts (N) on the curve the mixer assumes
        assert np.sum(f) == pytest.approx(4 * thrust * tr, rel=1e-9)
        assert v.arm_y_m * (-f[0] + f[1] + f[2] - f[3]) == pytest.approx(tx, abs=1e-9)
        assert v.arm_x_m * (f[0] - f[1] + f[2] - f[3]) == pytest.approx(ty, abs=1e-9)
        assert v.moment_constant_m * (f[0] + f[1] - f[2] - f[3]) == pytest.approx(tz, abs=1e-9)
    for _ in range(200):  # saturated: still valid outputs
        m = c._mix(rng.uniform(0, 1.2), *rng.normal(0, 3, 2), rng.normal(0, 1))
        assert min(m) >= 0.0 and max(m) <= 1.0
