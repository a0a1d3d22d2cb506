"""Behaviours the rest of the selection did not pin (found as surviving mutants, docs/mutation.md).

Each test states the behaviour and checks it against a reference computed another way.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from skydrift.calibration import Calibrator, calibrate
from skydrift.consistency import DEFAULT_GROUPS
from skydrift.detector import StabilityDriftDetector
from skydrift.evidence import Z_CAP
from skydrift.model import ModelParams, QuadrotorModel
from skydrift.synthetic import model_flight, with_imu

K = 10


def test_default_intervals_propagate_the_rotation_over_the_attitude_stamps():
    f = model_flight(30, seed=1, noise_scale=0.0, att_offset_s=0.006)
    model = QuadrotorModel(replace(ModelParams(), rate_model="setpoint"))
    dt_rot = f.rotation_dt_s()
    assert not np.allclose(dt_rot[1:], f.dt_s[1:])  # the stamps differ from the state's
    auto = model.predict(f)
    explicit = model.predict(f, dt_s=np.r_[f.dt_s[1:], np.nan], dt_rot_s=np.r_[dt_rot[1:], np.nan])
    np.testing.assert_array_equal(auto.q_nb[:-1], explicit.q_nb[:-1])
    np.testing.assert_array_equal(auto.omega_frd_rad_s[:-1], explicit.omega_frd_rad_s[:-1])


def test_with_rate_model_changes_only_the_rate_model():
    m = QuadrotorModel(replace(ModelParams(), rate_model="setpoint", drag_xy_per_s=0.3))
    h = m.with_rate_model("hold")
    assert h.params == replace(m.params, rate_model="hold")
    # an "auto" profile in batch: the flight's own model (setpoint here), as if the profile said so
    flights = [model_flight(300, seed=s, noise_scale=0.003) for s in range(2)]
    prof = calibrate(flights, window_samples=K, rule="paper")
    f = model_flight(200, seed=5, noise_scale=0.003)
    auto = StabilityDriftDetector(replace(prof, model=replace(prof.model, rate_model="auto"))).run(f)
    fixed = StabilityDriftDetector(replace(prof, model=replace(prof.model, rate_model="setpoint"))).run(f)
    np.testing.assert_array_equal(auto.residuals, fixed.residuals)


def test_a_paper_warning_is_stamped_with_the_sample_it_fired_at():
    flights = [model_flight(300, seed=s, noise_scale=0.003) for s in range(2)]
    prof = calibrate(flights, window_samples=K, rule="paper")
    f = model_flight(300, seed=6, noise_scale=0.003)
    vel = f.vel_ned_m_s.copy()
    vel[150:, 0] += 0.05 * np.arange(150)  # a velocity the model does not explain
    g = replace(f, vel_ned_m_s=vel)
    res = StabilityDriftDetector(prof).run(g)
    first = int(np.argmax(res.sd > prof.threshold))  # min_duration 0: fires at the first SD above T
    assert res.sd[first] > prof.threshold and res.warnings
    ev = res.warnings[0]
    assert (ev.t_s, ev.t_cross_s, ev.t_boot_s) == (g.t_s[first], g.t_s[first], g.t_boot_s[first])
    det = StabilityDriftDetector(prof)
    streamed = [e for s in g if (e := det.update(s)) is not None]
    assert streamed[0].t_s == g.t_s[first] and streamed[0].t_boot_s == g.t_boot_s[first]


def test_regime_conditioning_can_be_turned_off():
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(3)]
    cond = Calibrator(window_samples=K).fit(flights).evidence_
    flat = Calibrator(window_samples=K, regime_conditioned=False).fit(flights).evidence_
    # conditioned: some scale grows with a regime feature; not conditioned: every scale is constant
    assert any(any(b > 0 for b in sc.beta[1:]) for g in cond.groups for sc in g.scales)
    assert all(all(b == 0 for b in sc.beta[1:]) for g in flat.groups for sc in g.scales)


def test_an_unprecedented_nominal_excess_raises_the_abrupt_level():
    # a held-out flight whose motor balance no other flight has gives a raw excess far beyond Z_CAP in
    # the cross-validation; the abrupt level is twice the largest, above its floor of 2 Z_CAP
    def motors(f, seed, off):
        m = 0.6 + np.random.default_rng(seed).normal(0.0, 0.01, (len(f), 4))
        m[:, 0] += off
        return replace(f, motors=m)

    flights = [motors(model_flight(300, seed=s, noise_scale=0.003), s, off) for s, off in enumerate((0.0, 0.0, 0.05))]
    ev = Calibrator(window_samples=K, groups=DEFAULT_GROUPS + ("motor_balance",)).fit(flights).evidence_
    assert ev.z_abrupt > 2 * Z_CAP
    quiet = Calibrator(window_samples=K).fit(flights[:2]).evidence_
    assert quiet.z_abrupt >= 2 * Z_CAP


def test_group_excess_is_empty_until_the_first_sample():
    prof = calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=K)
    det = StabilityDriftDetector(prof)
    assert det.group_excess == [] and math.isnan(det.excess)
    det.update(model_flight(3, seed=1).sample(0))
    assert len(det.group_excess) == len(prof.evidence.groups)


def test_motor_balance_streams_like_the_batch_for_an_asymmetric_rotor_layout():
    # rotors at (+-0.2, +-0.1) m: |x| != |y|, so the mean arm is not |y| sqrt(2)
    xy = ((0.2, 0.1), (-0.2, -0.1), (0.2, -0.1), (-0.2, 0.1))
    base = replace(ModelParams(), rotor_xy_m=xy)
    flights = []
    for s in range(3):
        f = model_flight(300, seed=s, noise_scale=0.003, rate_model="motors", params=base)
        flights.append(with_imu(f, seed=s, params=base))
    cal = Calibrator(window_samples=K, rate_model="motors", groups=DEFAULT_GROUPS + ("motor_balance",))
    prof = cal.fit(flights).profile_
    prof = replace(prof, model=replace(prof.model, rotor_xy_m=xy))
    f = flights[0]
    det = StabilityDriftDetector(prof, check_rate=False)
    res = det.run(f)
    j = prof.evidence.group_names.index("motor_balance")
    got = []
    for s in f:
        det.update(s)
        got.append(det.group_excess[j] if det.group_excess else math.nan)
    np.testing.assert_allclose(got, res.group_excess[:, j], rtol=1e-7, atol=1e-9, equal_nan=True)
    assert np.isfinite(res.group_excess[:, j]).sum() > 200
