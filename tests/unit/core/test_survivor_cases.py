"""Behaviours the rest of the selection did not pin (found as surviving mutants, docs/mutation.md).

Each test states the behaviour and checks it against a reference computed another way.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from skydrift import kernel, regime, sequential
from skydrift.calibration import MIN_ALARM_EXCESS_S, Calibrator, calibrate
from skydrift.consistency import DEFAULT_GROUPS, motor_torque_fraction, specific_force_model, transition_residuals_flat
from skydrift.detector import StabilityDriftDetector
from skydrift.evidence import Z_CAP
from skydrift.model import ModelParams, QuadrotorModel, fit_model_params
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight, with_imu
from skydrift.timing import IntervalModel

K = 10


@pytest.fixture(scope="module")
def two_flight_profile():
    """A default-rule profile of two short model flights with an IMU stream (window K)."""
    return calibrate([with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(2)], window_samples=K)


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


# -- found in the --seed 3 sample (docs/mutation.md) ---------------------------------------------

def test_the_kernels_model_specific_force_is_the_numpy_one_at_any_attitude_and_velocity():
    """Without a fitted accelerometer model, the specific-force residual is the IMU minus the state
    model's thrust and drag (``consistency.specific_force_model``, numpy and scipy-tested frames),
    transition by transition, for attitudes and velocities that exercise every rotation term."""

    rng = np.random.default_rng(7)
    f = with_imu(model_flight(40, seed=2, noise_scale=0.003), seed=2)
    q = rng.normal(size=(len(f), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True) * np.where(q[:, :1] < 0, -1.0, 1.0)
    g = replace(f, q_nb=q, vel_ned_m_s=rng.normal(scale=3.0, size=(len(f), 3)))
    p = replace(ModelParams(), drag_xy_per_s=0.31, drag_z_per_s=0.57)
    want = g.accel_frd_m_s2 - specific_force_model(p, g.q_nb, g.vel_ned_m_s, g.thrust)
    drag = (p.drag_xy_per_s, p.drag_xy_per_s, p.drag_z_per_s)
    for i in range(1, len(g)):
        x0, x1 = g.sample(i - 1).flat(), g.sample(i).flat()
        _, sf, _, _, _ = transition_residuals_flat(x0, x1, float(g.thrust[i]), float(g.t_boot_s[i]), float(g.dt_s[i]),
                                                   p.thrust_accel_m_s2, drag)
        np.testing.assert_allclose(sf, want[i], rtol=1e-12, atol=1e-12)
    assert isinstance(g, SampleArrays)


def test_a_batch_scored_in_short_stretches_gives_the_one_pass_numbers(monkeypatch, two_flight_profile):
    """``run`` scores a flight in stretches of ``BATCH_CHUNK`` samples, each with the sample before it;
    with stretches of 37 samples the numbers are those of one pass (every stretch is scored)."""
    import skydrift.detector as det_mod

    prof = two_flight_profile
    f = with_imu(model_flight(200, seed=9, noise_scale=0.003), seed=9)
    one = StabilityDriftDetector(prof).run(f)
    monkeypatch.setattr(det_mod, "BATCH_CHUNK", 37)
    short = StabilityDriftDetector(prof).run(f)
    for name in ("divergence", "sd", "residuals", "excess", "statistic"):
        np.testing.assert_array_equal(getattr(short, name), getattr(one, name), err_msg=name)
    assert np.isfinite(one.sd[150:]).all()  # the later stretches hold real numbers, compared above


def test_a_paper_warning_carries_its_statistic_and_limit():
    flights = [model_flight(300, seed=s, noise_scale=0.003) for s in range(2)]
    prof = calibrate(flights, window_samples=K, rule="paper")
    f = model_flight(300, seed=6, noise_scale=0.003)
    vel = f.vel_ned_m_s.copy()
    vel[150:, 0] += 0.05 * np.arange(150)
    ev = StabilityDriftDetector(prof).run(replace(f, vel_ned_m_s=vel)).warnings[0]
    assert (ev.statistic, ev.limit, ev.trigger) == (ev.sd, prof.threshold, "threshold")


def test_every_gap_on_the_vehicle_clock_is_counted(profile_k=K):
    prof = calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=profile_k, rule="paper")
    f = model_flight(60, seed=3, noise_scale=0.003)
    t_b = f.t_boot_s.copy()
    t_b[20:] += 2.0 * prof.max_gap_s
    t_b[40:] += 2.0 * prof.max_gap_s
    det = StabilityDriftDetector(prof)
    for s in replace(f, t_boot_s=t_b, dt_s=None):
        det.update(s)
    assert det.n_gaps == 2


def test_two_calibration_flights_are_cross_validated_without_a_note():
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(2)]
    one = Calibrator(window_samples=K).fit(flights[:1]).notes_
    two = Calibrator(window_samples=K).fit(flights).notes_
    assert any(n.startswith("one calibration flight: ") for n in one)
    assert not any(n.startswith("one calibration flight") for n in two)


def test_the_alarm_levels_rest_on_the_calibration_flights_hours():
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(3)]
    prof = calibrate(flights, window_samples=K)
    hours = sum(f.duration_s for f in flights) / 3600.0
    assert prof.evidence.alarm.nominal_hours == pytest.approx(hours, rel=1e-12)
    assert prof.evidence.limit_alarm.nominal_hours == pytest.approx(hours, rel=1e-12)


def test_a_rotation_below_the_series_switch_gives_half_the_rotation_vector():
    """Below 1e-8 rad the quaternion of a rotation vector r is (cos |r|/2, r sin(|r|/2)/|r|) with
    sin(x/2)/x = 1/2 - x^2/48 + ...: at |r| = 0.9e-8 the correction is 1.7e-18, below half an ulp
    of 1/2, so from the identity the vector part is exactly r / 2."""
    f = model_flight(3, seed=1, noise_scale=0.0)
    s = replace(f.sample(0), q_nb=np.array([1.0, 0.0, 0.0, 0.0]), omega_frd_rad_s=np.array([0.9e-6, 0.0, 0.0]))
    _, _, q, _ = QuadrotorModel(ModelParams()).predict_one(s, 0.01, "hold")
    r = 0.9e-6 * 0.01
    assert q == (math.cos(0.5 * r), 0.5 * r, 0.0, 0.0)


# -- found in the --seed 4 sample (docs/mutation.md) ---------------------------------------------

def test_the_default_rules_result_names_its_alarm_level(two_flight_profile):
    prof = two_flight_profile
    res = StabilityDriftDetector(prof).run(with_imu(model_flight(100, seed=4, noise_scale=0.003), seed=4))
    assert res.rule == "default" and res.statistic_limit == prof.evidence.alarm.h


def test_exact_sum_never_reads_scratch_it_did_not_write():

    x = np.array([1e16, 1.0, -1e16, 3.0, 2.0 ** -60, -7.5])
    for fill in (0.0, 1e300, -2.5, np.nan):
        assert kernel.exact_sum(x, np.full(x.size + 1, fill)) == math.fsum(x)


def test_an_interval_counts_at_most_its_cap_in_the_cusum(two_flight_profile):
    """The CUSUM adds (z - kappa) dt with dt capped at ``DT_CAP_INTERVALS`` nominal intervals: the
    detector's statistic is ``sequential.cusum_batch`` of its own excess over capped intervals."""

    prof = two_flight_profile
    f = with_imu(model_flight(200, seed=8, noise_scale=0.003), seed=8)
    acc = f.accel_frd_m_s2.copy()
    acc[60:, 1] += 2.0  # an excess for the CUSUM to sum
    t_b = f.t_boot_s.copy()
    for i in (90, 120, 150):  # intervals of 3 nominal ones: longer than the cap, not a gap
        t_b[i:] += 2.0 / prof.sample_rate_hz
    g = replace(f, accel_frd_m_s2=acc, t_boot_s=t_b, t_s=t_b - t_b[0] + f.t_s[0], dt_s=None)
    assert 2.0 / prof.sample_rate_hz + 0.02 < prof.max_gap_s
    res = StabilityDriftDetector(prof, check_rate=False).run(g)
    dt = np.minimum(np.r_[np.nan, np.diff(g.t_boot_s)], sequential.DT_CAP_INTERVALS / prof.sample_rate_hz)
    want = sequential.cusum_batch(res.excess, dt, prof.evidence.kappa, res.segment)
    np.testing.assert_allclose(res.statistic, want, rtol=1e-12, atol=1e-12)
    assert res.statistic[160] > 1.0  # the excess was summed, over the long intervals too


def test_a_fit_with_the_drag_kept_recovers_the_thrust_gain():
    """``fit_drag=False`` keeps the a-priori drag and fits k_T alone: on a noise-free flight of a
    model with that drag, the fitted k_T is the flight's."""

    true = replace(ModelParams(), thrust_accel_m_s2=17.5, drag_xy_per_s=0.4, drag_z_per_s=0.6)
    f = model_flight(400, seed=3, params=true)
    fit = fit_model_params([f], base=replace(ModelParams(), drag_xy_per_s=0.4, drag_z_per_s=0.6), fit_drag=False)
    assert fit.params.thrust_accel_m_s2 == pytest.approx(17.5, rel=1e-6)
    assert (fit.params.drag_xy_per_s, fit.params.drag_z_per_s) == (0.4, 0.6)


# -- found in the --seed 0 sample of 2026-12-21 (docs/mutation.md) -----------------------------
def test_motor_balance_of_an_asymmetric_rotor_layout_is_the_numpy_torque_fraction():
    """The kernel's motor-balance residual against ``consistency.motor_torque_fraction`` (numpy, the mean
    arm from both rotor coordinates): on rotors at (+-0.2, +-0.1) m an arm taken from one coordinate
    scales every torque fraction by 1.58."""

    xy = ((0.2, 0.1), (-0.2, -0.1), (0.2, -0.1), (-0.2, 0.1))
    base = replace(ModelParams(), rotor_xy_m=xy)
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003, rate_model="motors", params=base), seed=s,
                        params=base) for s in range(3)]
    prof = Calibrator(window_samples=K, rate_model="motors", groups=DEFAULT_GROUPS + ("motor_balance",)).fit(flights).profile_
    prof = replace(prof, model=replace(prof.model, rotor_xy_m=xy))
    det = StabilityDriftDetector(prof, check_rate=False)
    f = flights[0]
    fraction = motor_torque_fraction(f.motors[1:2], prof.model)[0]
    want = fraction - np.asarray(prof.evidence.motor_offset)
    src = np.zeros(kernel.N_SRC)
    x0, x1 = f.sample(0).flat_array(), f.sample(1).flat_array()
    kernel.consistency(x0, x1, float(f.thrust[1]), float(f.t_boot_s[1]), float(f.dt_s[1]), det._P, det._I,
                       det._log_prob, src)
    at = kernel.SRC_AT["motor_balance"]
    np.testing.assert_allclose(src[at:at + 3], want, rtol=1e-12, atol=1e-15)
    assert np.abs(fraction).max() > 1e-4  # a wrong arm would scale it far beyond the tolerance


def test_the_kernels_regime_features_are_the_numpy_ones():
    """``kernel.features`` (the streaming form) against ``regime.features_batch`` (numpy), rate-setpoint
    components all different and one missing (counted as 0)."""

    f = model_flight(50, seed=4, noise_scale=0.01, rate_model="setpoint")
    sp = np.random.default_rng(4).uniform(0.1, 1.0, size=(len(f), 3)) * np.array([1.0, -2.0, 3.0])
    sp[5, 1] = np.nan
    f = replace(f, rate_sp_frd_rad_s=sp)
    want = regime.features_batch(f, 0.45)
    got = np.array([kernel.features(f.sample(i).flat_array(), float(f.thrust[i]), 0.45) for i in range(len(f))])
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0.0)
    assert np.nanmin(np.abs(np.abs(sp[:, 0]) - np.abs(sp[:, 1]))) > 1e-3  # x^2 != y^2: a swapped axis shows


def test_a_sum_with_an_infinity_is_that_infinity():
    """A window holding an infinity (a corrupted residual) sums to it, with its sign -- as ``math.fsum``
    and plain addition do -- and inf - inf is NaN, not an error."""

    scratch = np.zeros(8)
    assert kernel.exact_sum(np.array([1.0, math.inf, 2.0]), scratch) == math.inf
    assert kernel.exact_sum(np.array([1.0, -math.inf]), scratch) == -math.inf
    assert math.isnan(kernel.exact_sum(np.array([math.inf, -math.inf]), scratch))
    buf = np.array([[1.0, -1.0], [math.inf, -math.inf], [2.0, 3.0]])
    sums = np.zeros(3)
    kernel.window_sums(buf, 2, sums, scratch)
    assert sums[:2].tolist() == [math.inf, -math.inf] == [math.fsum(buf[:, 0]), math.fsum(buf[:, 1])]


def test_a_one_sample_flight_is_scored_as_no_transition():
    """A flight of one sample: nothing to predict, every read-out NaN, no error (the kernel's loop
    must not read a sample after the only one)."""
    prof = calibrate([with_imu(model_flight(300, seed=s, noise_scale=0.003, rate_model="motors"), seed=s)
                      for s in range(3)], window_samples=K, rate_model="motors")
    f = with_imu(model_flight(300, seed=9, noise_scale=0.003, rate_model="motors"), seed=9).slice(0, 1)
    res = StabilityDriftDetector(prof, check_rate=False).run(f)
    assert len(res.sd) == 1 and np.isnan(res.sd[0]) and np.isnan(res.divergence[0])
    assert np.isnan(res.residuals).all() and res.warnings == []


def test_calm_flights_get_the_alarm_level_floor_of_one_second_of_the_capped_excess():
    """Nominal flights whose CUSUM never climbs: h is the floor, (Z_CAP - kappa) sigma for 1 s --
    no warning on less than one second of the largest excess that counts."""

    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003, rate_model="motors"), seed=s) for s in range(3)]
    ev = calibrate(flights, window_samples=K, rate_model="motors").evidence
    assert ev.alarm.max_nominal_peak < 7.5 * 0.5  # the fitted tail alone would be far lower
    assert ev.alarm.h == MIN_ALARM_EXCESS_S * (Z_CAP - ev.kappa) == 1.0 * (10.0 - 2.5)


def test_a_group_note_names_only_the_streams_some_flights_lack():
    """Calibration notes a group whose streams only some flights have -- and only then."""
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003, rate_model="motors"), seed=s) for s in range(3)]
    cal = Calibrator(window_samples=K, rate_model="motors")
    cal.fit(flights)
    assert not [n for n in cal.notes_ if "streams present in" in n]
    no_imu = replace(flights[2], accel_frd_m_s2=np.full((300, 3), np.nan), gyro_frd_rad_s=np.full((300, 3), np.nan))
    cal = Calibrator(window_samples=K, rate_model="motors")
    cal.fit(flights[:2] + [no_imu])
    lacking = sorted(n for n in cal.notes_ if "streams present in" in n)
    assert lacking == ["group angular_rate: streams present in 2 of 3 calibration flights",
                       "group specific_force: streams present in 2 of 3 calibration flights"]


def test_the_streaming_state_is_float64_throughout():
    """The compiled kernel takes float64 arrays only: every array of a streaming state is one."""

    det = StabilityDriftDetector(calibrate([with_imu(model_flight(300, seed=s, noise_scale=0.003, rate_model="motors"),
                                                     seed=s) for s in range(3)], window_samples=K, rate_model="motors"))
    st = kernel.State(det._I)
    for name in ("buf", "sums", "work", "res", "gsd", "gz", "sc"):
        assert getattr(st, name).dtype == np.float64, name
    assert st.counters.dtype == np.int64 and len(st.gz) == int(det._I[kernel.I_NGROUP]) > 0


# -- found in the --seed 5 sample of 2026-12-21 (docs/mutation.md) -----------------------------
@pytest.mark.parametrize("rule", ["paper", "default"])
def test_a_batch_result_carries_the_profiles_threshold(rule):
    """``DriftResult.threshold`` is the profile's T under either rule, and ``above`` compares SD with it."""
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(3)]
    prof = calibrate(flights, window_samples=K, rule=rule)
    res = StabilityDriftDetector(prof).run(with_imu(model_flight(200, seed=7, noise_scale=0.003), seed=7))
    assert res.threshold == prof.threshold > 0.0
    np.testing.assert_array_equal(res.above, res.sd > prof.threshold)


def test_prepare_runs_the_restart_step_and_leaves_the_detector_untouched():
    prof = calibrate([with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(3)], window_samples=K)
    flight = with_imu(model_flight(120, seed=4, noise_scale=0.003), seed=4)
    fresh = StabilityDriftDetector(prof)
    prepared = StabilityDriftDetector(prof)
    prepared.prepare()
    assert prepared.n_transitions == 0 and prepared.warnings == []
    a = [fresh.update(s) for s in flight]
    b = [prepared.update(s) for s in flight]
    assert a == b and fresh.sd == prepared.sd and fresh.statistic == prepared.statistic


def test_an_interval_past_the_last_bin_scores_as_the_last_bin():
    """A profile whose ``max_interval_s`` reaches past its histogram (hand-written, or from another
    version) scores the intervals beyond the last bin as that bin, never past the table."""
    im = IntervalModel(bin_s=0.01, max_interval_s=0.1, log_prob=(-3.0, -0.5, -2.0))
    assert (im.surprise(0.01), im.surprise(0.02)) == (0.5, 2.0)
    assert im.surprise(0.03) == 2.0 and im.surprise(0.09) == 2.0
    np.testing.assert_array_equal(im.surprise_batch(np.array([0.01, 0.03, 0.09])), [0.5, 2.0, 2.0])
    assert im.surprise(0.2) == im.neutral_surprise  # past max_interval_s: neutral


# -- found in the --seed 6 sample of 2026-12-21 (docs/mutation.md) -----------------------------
def test_the_streams_rate_is_judged_once_on_its_first_intervals():
    """``update`` compares the median of the first ``RATE_CHECK_INTERVALS`` intervals with the
    profile's rate, once: a stream that starts at the profile's rate is scored on (a later change of
    rate is the timing group's evidence, not a refusal); one that starts off-rate is refused."""
    from skydrift.detector import RATE_CHECK_INTERVALS
    from skydrift.errors import ProfileMismatchError

    prof = calibrate([model_flight(300, seed=s, noise_scale=0.003) for s in range(2)], window_samples=K, rule="paper")
    f = model_flight(400, seed=3, noise_scale=0.003)
    dt = float(np.median(np.diff(f.t_boot_s)))
    slow = 1.0 + 2.0 * prof.rate_tolerance  # outside the tolerance, within the gap limit
    assert slow * dt < prof.max_gap_s
    n0 = RATE_CHECK_INTERVALS + 10
    t_b = np.r_[f.t_boot_s[:n0], f.t_boot_s[n0 - 1] + slow * dt * np.arange(1, len(f) - n0 + 1)]
    det = StabilityDriftDetector(prof)
    for s in replace(f, t_boot_s=t_b, dt_s=None):
        det.update(s)  # most intervals are slow by the end: judged on the first ones, never again
    assert det.n_transitions == len(f) - 1
    off = replace(f, t_boot_s=f.t_boot_s[0] + slow * dt * np.arange(len(f)), dt_s=None)
    det = StabilityDriftDetector(prof)
    with pytest.raises(ProfileMismatchError, match="state rate"):
        for s in off:
            det.update(s)
    assert det.n_transitions == RATE_CHECK_INTERVALS - 1  # refused at the transition that completed the check


def test_the_timing_residual_needs_an_interval_model_and_the_vehicle_clock():
    """``kernel.consistency``'s timing residual sqrt(-ln p(dt)) exists only with an interval model
    and a vehicle-clock stamp; otherwise it is missing (NaN), which the detector scores as neutral."""
    f = model_flight(10, seed=1, noise_scale=0.003)
    x0, x1 = f.sample(3).flat(), f.sample(4).flat()
    dt = float(f.dt_s[4])
    im = IntervalModel(bin_s=0.001, max_interval_s=0.1, log_prob=tuple(float(x) for x in np.log(np.full(101, 1 / 101))))
    kt, drag = 20.0, (0.1, 0.1, 0.1)
    with_clock = transition_residuals_flat(x0, x1, 0.5, float(f.t_boot_s[4]), dt, kt, drag, interval_model=im)[3]
    assert with_clock == pytest.approx(math.sqrt(math.log(101)), rel=1e-12)
    assert math.isnan(transition_residuals_flat(x0, x1, 0.5, math.nan, dt, kt, drag, interval_model=im)[3])
    assert math.isnan(transition_residuals_flat(x0, x1, 0.5, float(f.t_boot_s[4]), dt, kt, drag)[3])


# -- found in the --seed 7 sample of the default rule's modules, 2026-12-21 (docs/mutation.md) ----
def test_a_kinematic_residual_of_exactly_the_correction_limit_is_not_a_correction():
    """An estimator correction is a kinematic residual *beyond* ``CORRECTION_SIGMA`` nominal RMS
    (the kernel's ``kn^2 / 3 > (sigma ks)^2``): exactly at the limit it is flight, one ulp above a
    correction (numbers chosen so that every step is exact in binary floating point)."""
    from skydrift.consistency import CORRECTION_SIGMA, group_residuals

    f = model_flight(20, seed=2, noise_scale=0.0)
    scale = 0.25
    step = CORRECTION_SIGMA * scale  # 2.0 m on each axis: sqrt((4 + 4 + 4) / 3) / 0.25 == 8.0 exactly
    valid = np.ones(len(f), dtype=bool)
    valid[0] = False
    for jump, corrected in ((step, False), (np.nextafter(step, np.inf), True)):
        pos = np.zeros((len(f), 3))
        pos[10:] = jump
        g = replace(f, pos_ned_m=pos, vel_ned_m_s=np.zeros((len(f), 3)))
        gr = group_residuals(g, ModelParams.preset("x500"), np.zeros((len(f), 12)), valid, kinematic_scale_m=scale)
        assert bool(gr.corrections[10]) is corrected
        assert not gr.corrections[np.arange(len(f)) != 10].any()


def test_a_zero_collective_gives_nan_torque_fractions_without_a_numpy_warning():
    import warnings

    params = ModelParams.preset("x500")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a motor-off sample is no reason for a RuntimeWarning
        out = motor_torque_fraction(np.array([[0.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]]), params)
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()


def test_the_limits_hold_time_is_read_back_from_a_profile(tmp_path, two_flight_profile):
    from skydrift.profile import VehicleProfile

    prof = two_flight_profile
    held = replace(prof, evidence=replace(prof.evidence, limit_hold_s=0.35))
    assert VehicleProfile.load(held.save(tmp_path / "p.json")).evidence.limit_hold_s == 0.35


def test_a_regime_scale_ignores_samples_whose_residual_is_missing():
    rng = np.random.default_rng(4)
    phi = rng.uniform(0.0, 2.0, size=(400, len(regime.FEATURES)))
    y = 0.1 + 0.3 * phi[:, 1] + rng.uniform(0.0, 0.05, 400)
    y_missing = y.copy()
    y_missing[::7] = np.nan
    keep = np.isfinite(y_missing)
    assert regime.fit_regime_scale(y_missing, phi) == regime.fit_regime_scale(y[keep], phi[keep])


def test_an_empty_flight_has_an_empty_cusum_path():
    out = sequential.cusum_batch(np.zeros(0), np.zeros(0), 2.5, np.zeros(0, dtype=np.int64))
    assert out.shape == (0,) and out.dtype == np.float64


# -- found in the --seed 8 sample of the default rule's modules, 2026-12-21 (docs/mutation.md) ----
def test_the_specific_force_fit_recovers_its_coefficients_in_climbs_and_turns():
    """Accelerometer readings made by the model itself (random attitudes, velocities with a vertical
    part, thrusts) give back the model's seven coefficients, the vertical drag with its sign."""
    from skydrift.consistency import SpecificForceFit, fit_specific_force
    from skydrift.frames import quat_from_euler

    rng = np.random.default_rng(11)
    n = 500
    q = quat_from_euler(rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n), rng.uniform(-np.pi, np.pi, n))
    v = rng.uniform(-3.0, 3.0, (n, 3))
    thrust = rng.uniform(0.3, 0.7, n)
    truth = SpecificForceFit((0.4, 0.05, 0.6, -0.03, 19.0, 0.3, 0.2))
    fit = fit_specific_force(truth.predict(q, v, thrust), q, v, thrust)
    np.testing.assert_allclose(fit.coef, truth.coef, rtol=1e-9, atol=1e-9)


def test_motor_outputs_of_another_rotor_count_give_float_nan_fractions():
    out = motor_torque_fraction(np.full((5, 6), 0.5), ModelParams.preset("x500"))  # six outputs, four rotors
    assert out.shape == (5, 3) and out.dtype == np.float64 and np.isnan(out).all()


def test_a_group_with_two_full_windows_calibrates_and_one_does_not():
    from skydrift.evidence import fit_group_statistics

    k = 5
    rng = np.random.default_rng(2)
    for n_windows, ok in ((2, True), (1, False)):
        n = k + n_windows  # the first sample ends no transition; then k for the first window, one more each
        r = rng.normal(0.0, 0.1, (n, 3))
        valid = np.ones(n, dtype=bool)
        valid[0] = False
        r[0] = np.nan
        args = ("specific_force", [r], [np.zeros((n, len(regime.FEATURES)))], [valid], [np.zeros(n, dtype=np.int64)], k, 2.5)
        if ok:
            assert fit_group_statistics(*args).name == "specific_force"
        else:
            with pytest.raises(ValueError, match="no full window"):
                fit_group_statistics(*args)


def test_an_evidence_model_without_an_interval_model_reads_back_without_one(two_flight_profile):
    from skydrift.evidence import EvidenceModel

    prof = two_flight_profile
    ev = replace(prof.evidence, interval_model=None)
    assert EvidenceModel.from_dict(ev.to_dict()).interval_model is None
    assert EvidenceModel.from_dict(prof.evidence.to_dict()).interval_model == prof.evidence.interval_model


def test_an_alarm_level_for_no_false_alarms_is_refused_with_the_reason():
    for target in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="target false-alarm rate must be > 0 per hour"):
            sequential.fit_alarm_level(np.ones(10), 1.0, target, 0.0)


# -- found in the --seed 9 sample of calibration.py, 2026-12-21 (docs/mutation.md) ---------------
def test_a_single_flights_stretches_are_contiguous_and_cover_it():
    from skydrift.calibration import _stretches

    f = model_flight(203, seed=3, noise_scale=0.003)
    parts = _stretches(f, 5)
    assert len(parts) == 5 and max(map(len, parts)) - min(map(len, parts)) <= 1
    np.testing.assert_array_equal(np.concatenate([p.t_s for p in parts]), f.t_s)  # in order, nothing twice


def test_a_single_flights_stretches_are_scored_with_the_flights_own_residual_models(monkeypatch):
    # the stretches are prepared with the same specific-force fit and interval model as the whole flight,
    # and each stretch's intervals are left out of the interval model it is scored against
    import skydrift.calibration as calibration

    seen, fitted = [], []
    prepare = calibration.Calibrator._prepare
    fit_im = calibration.fit_interval_model

    def spy_prepare(self, profile, flights, kin_scale, sf_fit=None, interval_model=None, motor_offset=None):
        seen.append((len(flights), sf_fit, interval_model))
        return prepare(self, profile, flights, kin_scale, sf_fit, interval_model, motor_offset)

    def spy_fit(intervals, dt):
        fitted.append(len(intervals))
        return fit_im(intervals, dt)

    monkeypatch.setattr(calibration.Calibrator, "_prepare", spy_prepare)
    monkeypatch.setattr(calibration, "fit_interval_model", spy_fit)
    flight = with_imu(model_flight(300, seed=10, noise_scale=0.003, dt_jitter_s=0.002, rate_model="motors"), seed=0)
    Calibrator(window_samples=K).fit(flight)
    whole, units = seen[-2], seen[-1]
    assert units[0] == 5 and whole[0] == 1
    assert units[1] is not None and units[1] == whole[1] and units[2] is not None and units[2] == whole[2]
    assert len(fitted) == 1 + 5 and all(n < fitted[0] for n in fitted[1:])  # the whole flight, then one per stretch


def test_two_calibration_flights_are_each_scored_without_their_own_intervals(monkeypatch):
    import skydrift.calibration as calibration

    fitted = []
    fit_im = calibration.fit_interval_model
    monkeypatch.setattr(calibration, "fit_interval_model", lambda iv, dt: (fitted.append(len(iv)), fit_im(iv, dt))[1])
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003, dt_jitter_s=0.002), seed=s) for s in range(2)]
    Calibrator(window_samples=K).fit(flights)
    assert len(fitted) == 3 and fitted[1] + fitted[2] == fitted[0]


def test_calibrate_records_the_sources_it_was_given():
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(2)]
    prof = calibrate(flights, sources=["a.tlog", "b.tlog"], window_samples=K)
    assert prof.calibration["sources"] == ["a.tlog", "b.tlog"]


def test_the_alarm_levels_count_the_airborne_stretches_not_the_time_between_them():
    """A log holding several flights: the ground time between its stretches is no nominal flight
    (before: 531 s counted for 250 s flown, halving the promised false-alarm rate)."""
    flights = [with_imu(model_flight(300, seed=s, noise_scale=0.003), seed=s) for s in range(3)]
    f = flights[0]
    keep = np.ones(len(f), dtype=bool)
    keep[100:110] = False                                   # a dropped run: two stretches
    split = f.select(keep)
    shifted, boot = split.t_s.copy(), split.t_boot_s.copy()
    shifted[100:] += 200.0                                  # 200 s on the ground between them
    boot[100:] += 200.0
    split = replace(split, t_s=shifted, t_boot_s=boot, dt_s=None)
    assert split.duration_s > 200.0 and len(set(split.segment.tolist())) == 2
    first, second = split.segment == split.segment[0], split.segment != split.segment[0]
    expected = float(np.ptp(split.t_boot_s[first]) + np.ptp(split.t_boot_s[second]))  # the vehicle clock
    assert split.covered_s == pytest.approx(expected) and expected < 10.0
    prof = calibrate([split] + flights[1:], window_samples=K)
    hours = (split.covered_s + sum(x.duration_s for x in flights[1:])) / 3600.0
    assert prof.evidence.alarm.nominal_hours == pytest.approx(hours, rel=1e-12)
    assert prof.calibration["nominal_duration_s"] == pytest.approx(round(hours * 3600.0, 3))
