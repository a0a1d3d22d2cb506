"""The attacks and faults of issue 12: schedules as defined, and what each does in the closed loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from skydrift import attacks
from skydrift.calibration import calibrate
from skydrift.cli import app
from skydrift.detector import StabilityDriftDetector
from skydrift.frames import GRAVITY_M_S2
from skydrift.sim import simulate

T = np.linspace(0.0, 60.0, 601)


@pytest.fixture(scope="module")
def profile_path(tmp_path_factory):
    """A vehicle profile calibrated on three nominal simulator hovers (what the stealthy attacker knows)."""
    p = calibrate([simulate("hover", seed=300 + i, duration_s=40.0).telemetry for i in range(3)])
    path = tmp_path_factory.mktemp("profile") / "profile.json"
    p.save(path)
    return path


def test_registry_builds_every_name_with_its_defaults_and_overrides(profile_path):
    assert attacks.NAMES == ("imu-bias", "gyro-bias", "accel-scale", "jitter", "motor-loss", "prop-damage",
                             "gnss-drift", "stealthy")
    for name in attacks.NAMES:
        kw = {"profile": str(profile_path)} if name == "stealthy" else {}
        a = attacks.build(name, onset_s=3.0, **kw)
        assert isinstance(a, attacks.Fault) and a.onset_s == 3.0
        d = a.to_dict()
        assert d["kind"] == a.kind and d["onset_s"] == 3.0
        json.dumps(d)
    g = attacks.build("gyro-bias")
    assert g.accel_rate_m_s3 == (0.0, 0.0, 0.0) and g.gyro_rate_rad_s2[0] == attacks.GYRO_RATE_RAD_S2
    assert attacks.build("motor-loss", motor=2, final_efficiency=0.5).motor == 2
    with pytest.raises(ValueError, match="unknown attack"):
        attacks.build("laser")
    with pytest.raises(ValueError, match="no parameter"):
        attacks.build("motor-loss", wattage=3)
    with pytest.raises(ValueError):
        attacks.build("motor-loss", motor=4)
    with pytest.raises(ValueError):
        attacks.build("prop-damage", thrust_loss=1.5)
    with pytest.raises(ValueError):
        attacks.build("stealthy")  # no profile
    with pytest.raises(ValueError):
        attacks.build("stealthy", profile="/nonexistent/profile.json")


def test_schedules_follow_their_definitions():
    s = attacks.AccelScaleDrift(onset_s=10.0, rate_per_s=(0.0, 0.01, -0.02), cap=0.3).accel_scale(T)
    assert np.all(s[T < 10.0] == 0.0)
    k = np.searchsorted(T, 20.0)
    assert s[k] == pytest.approx([0.0, 0.1, -0.2]) and np.abs(s).max() == pytest.approx(0.3)
    m = attacks.MotorEfficiencyLoss(onset_s=10.0, motor=1, final_efficiency=0.6, ramp_s=20.0).motor_efficiency(T)
    assert np.all(m[:, [0, 2, 3]] == 1.0) and np.all(m[T < 10.0] == 1.0)
    assert m[np.searchsorted(T, 20.0), 1] == pytest.approx(0.8) and m[-1, 1] == pytest.approx(0.6)
    abrupt = attacks.MotorEfficiencyLoss(onset_s=10.0, final_efficiency=0.7, ramp_s=0.0).motor_efficiency(T)
    assert abrupt[np.searchsorted(T, 9.9), 0] == 1.0 and abrupt[np.searchsorted(T, 10.0), 0] == pytest.approx(0.7)
    pd = attacks.PropDamage(onset_s=5.0, motor=3, thrust_loss=0.2, vibration_m_s2=2.0, ramp_s=10.0)
    motor, amp = pd.vibration(T)
    assert motor == 3 and amp[np.searchsorted(T, 10.0)] == pytest.approx(1.0) and amp[-1] == pytest.approx(2.0)
    assert pd.motor_efficiency(T)[-1, 3] == pytest.approx(0.8)
    pos, vel = attacks.GnssDrift(onset_s=10.0, rate_m_s=(0.3, -0.4, 0.0), cap_m=5.0).gnss_offset(T)
    assert np.all(pos[T < 10.0] == 0.0)
    assert pos[np.searchsorted(T, 20.0)] == pytest.approx([3.0, -4.0, 0.0])  # norm 5: the cap
    # while the offset grows the spoofed velocity is its derivative; once capped, zero
    grow = (T > 10.0) & (T < 20.0)
    assert np.allclose(np.gradient(pos[:, 0], T)[grow][1:-1], vel[grow, 0][1:-1])
    assert np.all(vel[T > 20.5] == 0.0)


def test_accel_scale_multiplies_the_accelerometer_reading():
    f = simulate("hover", attack=attacks.AccelScaleDrift(onset_s=2.0, rate_per_s=(0.0, 0.0, 0.02), cap=0.1), seed=3,
                 duration_s=14.0)
    t, az = f.telemetry.t_s, f.telemetry.accel_frd_m_s2[:, 2]
    # still hovering (true specific force about -g), the reading is (1 + s) times it: s = 0.1 from t = 7 s
    assert np.mean(az[t < 2.0]) == pytest.approx(-GRAVITY_M_S2, abs=0.15)
    assert np.mean(az[t > 8.0]) == pytest.approx(-1.1 * GRAVITY_M_S2, abs=0.15)


def test_motor_loss_is_compensated_by_the_mixer_until_it_cannot_be():
    f = simulate("hover", attack=attacks.MotorEfficiencyLoss(onset_s=2.0, motor=0, final_efficiency=0.75, ramp_s=0.0),
                 seed=4, duration_s=12.0)
    t, m = f.telemetry.t_s, f.telemetry.motors
    before, after = m[t < 2.0].mean(axis=0), m[t > 6.0].mean(axis=0)
    # the weak front-right motor must spin harder than its diagonal partner (rear-left) to keep the attitude
    assert after[0] - after[1] > before[0] - before[1] + 0.05
    assert f.truth.tracking_error_m.max() < 1.5  # a 25 % loss is still flyable
    assert f.attack_magnitude[-1] == pytest.approx(0.25)


def test_prop_damage_shakes_the_accelerometer():
    f = simulate("hover", attack=attacks.PropDamage(onset_s=2.0, motor=1, thrust_loss=0.1, vibration_m_s2=4.0, ramp_s=0.0),
                 seed=5, duration_s=10.0)
    g = simulate("hover", seed=5, duration_s=10.0)
    t = f.telemetry.t_s
    xy_f = f.telemetry.accel_frd_m_s2[t > 3.0, :2].std(axis=0)
    xy_g = g.telemetry.accel_frd_m_s2[t > 3.0, :2].std(axis=0)
    # vibration of amplitude A adds A / sqrt(2) in quadrature per in-plane axis
    assert np.all(np.sqrt(xy_f**2 - xy_g**2) > 0.5 * 4.0 / np.sqrt(2))


def test_gnss_drift_carries_the_estimate_and_the_vehicle_away():
    rate = np.array([0.2, -0.1, 0.0])
    f = simulate("hover", attack=attacks.GnssDrift(onset_s=2.0, rate_m_s=tuple(rate)), seed=6, duration_s=22.0)
    t = f.telemetry.t_s
    late = t > 17.0
    offset = np.maximum(t - 2.0, 0.0)[:, None] * rate
    est_minus_true = f.telemetry.pos_ned_m - f.truth.pos_ned_m
    # the estimate follows the spoofed position, so the controller flies the true vehicle the other way
    assert np.abs(est_minus_true[late] - offset[late]).max() < 0.5
    assert np.abs(f.truth.pos_ned_m[late] - f.truth.ref_pos_ned_m[late] + offset[late]).max() < 0.6
    assert f.meta["counters"]["estimator_resets"] == 0  # consistent drift: no gate trips


class _FakeDetector:
    """Stands in for the detector: reports a scripted alarm ratio."""

    def __init__(self, ratios):
        self.ratios = list(ratios)
        self.alarm_ratio = float("nan")

    def update(self, sample):
        self.alarm_ratio = self.ratios.pop(0)
        return None


def test_stealthy_rate_law_grows_below_the_target_and_backs_off_above(profile_path):
    from types import SimpleNamespace

    a = attacks.build("stealthy", onset_s=1.0, profile=str(profile_path), max_rate_m_s3=0.1, target_ratio=0.9, band=0.1)
    rt = a.runtime()
    win = rt._window_s
    ratios = [float("nan")] * 10 + [0.5] * 100 + [0.95] * 100
    rt.detector = _FakeDetector(ratios)
    dt = 0.02
    mags = []
    for i in range(len(ratios)):
        rt.observe(SimpleNamespace(t_s=i * dt))
        mags.append(rt.magnitude)
    mags = np.array(mags)
    assert np.all(mags[:50] == 0.0)  # before onset (t < 1 s) and while the ratio is undefined: nothing
    # far below the target: full rate (the extrapolated slope is zero on a constant ratio)
    assert mags[109] - mags[90] == pytest.approx(0.1 * 19 * dt, rel=1e-9)
    # a jump towards the target is extrapolated over the window: the attacker slows down at once
    assert mags[111] - mags[110] < 0.1 * dt
    # once settled above the target the bias shrinks, never below zero
    assert mags[-1] < mags[150] and mags.min() >= 0.0
    assert rt.accel_bias == pytest.approx((mags[-1], 0.0, 0.0)) and rt.gyro_bias == (0.0, 0.0, 0.0)
    assert rt.max_ratio == 0.95 and win > 0


@pytest.mark.slow
def test_stealthy_attacker_injects_what_it_reports(profile_path):
    onset = 15.0
    f = simulate("hover", attack=attacks.build("stealthy", onset_s=onset, profile=str(profile_path)), seed=8,
                 duration_s=40.0)
    summ = f.meta["counters"]["closed_loop_attackers"][0]
    t = f.telemetry.t_s
    bias = f.truth.attack_accel_frd_m_s2
    assert np.all(bias[t < onset] == 0.0) and np.all(f.attack_magnitude[t < onset] == 0.0)
    assert np.allclose(np.linalg.norm(bias, axis=1), f.attack_magnitude)
    assert f.attack_magnitude[-1] == pytest.approx(summ["final_bias"], rel=1e-9)
    assert summ["max_alarm_ratio"] > 0.0 and summ["n_warnings"] >= 0


def _load(path):
    from skydrift.profile import VehicleProfile

    return VehicleProfile.load(path)


@pytest.mark.parametrize("name", attacks.NAMES)
def test_simulate_accepts_every_attack_by_name(name, tmp_path, profile_path):
    out = tmp_path / name
    extra = ["--profile", str(profile_path)] if name == "stealthy" else []
    if name == "motor-loss":
        extra += ["--param", "motor=2", "--param", "final_efficiency=0.8"]
    r = CliRunner().invoke(app, ["simulate", "--scenario", "hover", "--attack", name, "--onset", "1", "--duration", "3",
                                 "--seed", "2", "--vehicle", "x500", "--no-progress", "--out", str(out), *extra])
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "meta.json").read_text())
    a = meta["attack"][0]
    assert a["kind"] == attacks.build(name, **({"profile": str(profile_path)} if name == "stealthy" else {})).kind
    assert a["onset_s"] == 1.0 and meta["vehicle"] == "x500" and meta["seed"] == 2
    assert "airframe" in meta and len(meta["airframe"]["motor_thrust_gain"]) == 4
    if name == "motor-loss":
        assert a["motor"] == 2 and a["final_efficiency"] == 0.8


def test_simulate_rejects_bad_fault_options(tmp_path):
    run = lambda *a: CliRunner().invoke(app, ["simulate", "--duration", "1", "--no-progress", "--out", str(tmp_path / "x"), *a])  # noqa: E731
    for args in (("--attack", "motor-loss", "--param", "motor=7"), ("--attack", "gnss-drift", "--param", "bogus=1"),
                 ("--attack", "stealthy"), ("--attack", "stealthy", "--profile", str(tmp_path / "none.json")),
                 ("--vehicle", "x900"), ("--attack", "jitter", "--param", "novalue")):
        r = run(*args)
        assert r.exit_code == 2, (args, r.output)
        assert "error" in r.output.lower()
