"""Calibration (``Calibrator.fit``) against its steps recomputed independently.

Each learned quantity is recomputed here from its definition (calibration's module docstring):
the state rate from the flights' intervals, the residual scales as numpy RMS of the fitted
model's residuals, mu and sigma as numpy's mean and sample standard deviation of the pooled
SD values, the kinematic scale from the kinematic identity written out with numpy, the regime
maxima, the motor offset and the specific-force fit from their own (unmutated) definitions.
Small flights (a few hundred samples, a 10-sample window): these tests are in the selection
mutation testing (bench/mutants.py) runs against calibration.py.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
import pytest

from skydrift import calibration, regime
from skydrift.calibration import (MIN_ALARM_EXCESS_S, PERSISTENCE_BOUNDS_S, PERSISTENCE_FACTOR, Calibrator, calibrate,
                                  longest_stretch_above)
from skydrift.consistency import DEFAULT_GROUPS, fit_specific_force, motor_torque_fraction
from skydrift.detector import StabilityDriftDetector
from skydrift.drift import GROUPS
from skydrift.errors import NotCalibratedError, SampleError
from skydrift.evidence import Z_CAP
from skydrift.sequential import LIMIT_HOLD_S, LIMIT_SHARE
from skydrift.model import fit_model_params, ModelParams
from skydrift.samples import SampleArrays, nominal_interval_s
from skydrift.synthetic import model_flight, with_imu
from skydrift.timing import fit_interval_model

K = 10


@pytest.fixture(scope="module")
def paper_flights() -> list[SampleArrays]:
    return [model_flight(300, seed=s, noise_scale=0.003, dt_jitter_s=0.002) for s in range(2)]


@pytest.fixture(scope="module")
def paper_cal(paper_flights) -> Calibrator:
    return Calibrator(window_samples=K, rule="paper", alpha=2.0, max_gap_intervals=4.0).fit(paper_flights, sources=["a", "b"])


@pytest.fixture(scope="module")
def imu_flights() -> list[SampleArrays]:
    out = []
    for s in range(3):
        f = model_flight(300, seed=10 + s, noise_scale=0.003, dt_jitter_s=0.002, rate_model="motors")
        out.append(with_imu(f, seed=s))
    return out


@pytest.fixture(scope="module")
def default_cal(imu_flights) -> Calibrator:
    return Calibrator(window_samples=K, rate_model="motors", groups=DEFAULT_GROUPS + ("motor_balance",)).fit(imu_flights)


def _valid_intervals(flights):
    return np.concatenate([f.dt_s[1:][(f.segment[1:] == f.segment[:-1]) & np.isfinite(f.dt_s[1:])] for f in flights])


# -- the paper rule's calibration -----------------------------------------------------------------

def test_rate_window_and_gap_come_from_the_flights_intervals(paper_cal, paper_flights):
    p = paper_cal.profile_
    dt = nominal_interval_s(_valid_intervals(paper_flights))
    assert p.sample_rate_hz == pytest.approx(1.0 / dt, rel=1e-12) == paper_cal.sample_rate_hz_
    assert p.max_gap_s == pytest.approx(4.0 * dt, rel=1e-12)
    assert p.window_samples == K and p.window_s == pytest.approx(K * dt, rel=1e-12)
    assert p.alpha == 2.0 and p.rule == "paper" and p.evidence is None and paper_cal.evidence_ is None
    assert p.min_duration_s == 0.0 == paper_cal.min_duration_s_ and p.rearm_s == 2.0
    assert p.vehicle == "x500" and p.frame == "quadrotor" and p.norm == "normalized" and p.clip_sigma is None


def test_a_window_in_seconds_is_rounded_to_samples(paper_flights):
    dt = nominal_interval_s(_valid_intervals(paper_flights))
    for window_s in (0.3, 0.31, 0.29):
        p = Calibrator(window_s=window_s, rule="paper").fit(paper_flights).profile_
        assert p.window_samples == round(window_s / dt)
    # never less than one sample
    assert Calibrator(window_s=1e-6, rule="paper").fit(paper_flights).profile_.window_samples == 1


def test_the_model_is_fitted_on_the_flights(paper_cal, paper_flights):
    want = fit_model_params(paper_flights, base=ModelParams.preset("x500"), rate_model="auto", fit_drag=True)
    assert paper_cal.profile_.model == want.params and paper_cal.model_fit_ == want
    nodrag = Calibrator(window_samples=K, rule="paper", fit_drag=False).fit(paper_flights).profile_.model
    assert nodrag == fit_model_params(paper_flights, base=ModelParams.preset("x500"), fit_drag=False).params
    gq = Calibrator(vehicle="generic_quad", window_samples=K, rule="paper", rate_model="hold").fit(paper_flights).profile_
    assert gq.vehicle == "generic_quad" and gq.model.mass_kg == 1.5 and gq.model.rate_model == "hold"


def test_residual_scales_are_the_nominal_rms_of_the_fitted_models_residuals(paper_cal, paper_flights):
    p = paper_cal.profile_
    plain = replace(p, norm="plain", residual_scale=(1.0,) * 12, mu_sd=0.0, sigma_sd=0.0)
    res = np.concatenate([StabilityDriftDetector(plain, check_rate=False).run(f).residuals for f in paper_flights])
    res = res[np.isfinite(res).all(axis=1)]
    rms = np.sqrt(np.mean(res**2, axis=0))
    want = np.empty(12)
    for g in GROUPS.values():  # scale_by="group": the three axes pooled
        want[g] = np.sqrt(np.mean(rms[g] ** 2))
    np.testing.assert_allclose(p.residual_scale, want, rtol=1e-9)
    np.testing.assert_allclose(paper_cal.residual_scale_, want, rtol=1e-9)
    comp = Calibrator(window_samples=K, rule="paper", scale_by="component").fit(paper_flights).profile_
    np.testing.assert_allclose(comp.residual_scale, rms, rtol=1e-9)


def test_a_silent_residual_gets_a_tiny_positive_scale():
    f = model_flight(200, seed=1, noise_scale=0.0)  # rolled out by the model: every residual ~0
    p = Calibrator(window_samples=K, rule="paper").fit([f, model_flight(200, seed=2)]).profile_
    assert min(p.residual_scale) >= 1e-9


def test_threshold_is_mean_plus_alpha_sample_std_of_the_pooled_nominal_sd(paper_cal, paper_flights):
    p = paper_cal.profile_
    det = StabilityDriftDetector(replace(p, mu_sd=0.0, sigma_sd=0.0), check_rate=False)
    sd = np.concatenate([det.run(f).sd for f in paper_flights])
    sd = sd[np.isfinite(sd)]
    assert sd.size == sum(len(f) - K for f in paper_flights)  # the first full window ends at sample K
    assert p.mu_sd == pytest.approx(np.mean(sd), rel=1e-12) == paper_cal.mu_sd_
    assert p.sigma_sd == pytest.approx(np.std(sd, ddof=1), rel=1e-12) == paper_cal.sigma_sd_
    assert p.threshold == pytest.approx(np.mean(sd) + 2.0 * np.std(sd, ddof=1), rel=1e-12)
    c = p.calibration
    assert c["n_sd_values"] == sd.size == paper_cal.n_sd_
    assert c["sd_max"] == pytest.approx(float(sd.max()), rel=1e-12)
    longest = max(longest_stretch_above(f.t_boot_clock(), det.run(f).sd, p.threshold) for f in paper_flights)
    assert c["longest_nominal_excursion_s"] == pytest.approx(round(longest, 3)) and paper_cal.longest_nominal_excursion_s_ == longest


def test_the_record_says_what_the_profile_was_learned_from(paper_cal, paper_flights):
    c = paper_cal.profile_.calibration
    assert c["n_flights"] == 2 and c["n_samples"] == 600 and c["sources"] == ["a", "b"]
    assert c["n_transitions"] == paper_cal.model_fit_.n_transitions == 598
    assert c["nominal_duration_s"] == pytest.approx(round(sum(f.duration_s for f in paper_flights), 3))
    assert c["translational_fit_rms_m_s2"] == paper_cal.model_fit_.translational_rms_m_s2
    assert c["rotational_fit_rms_rad_s2"] == paper_cal.model_fit_.rotational_rms_rad_s2
    assert c["notes"] == paper_cal.notes_
    assert Calibrator(window_samples=K, rule="paper").fit(paper_flights).profile_.calibration["sources"] == []


def test_thin_baselines_are_noted_and_logged(paper_flights, caplog):
    with caplog.at_level(logging.WARNING, logger="skydrift.calibration"):
        cal = Calibrator(window_samples=K, rule="paper").fit(paper_flights[:1])
    # 300 samples at 50 Hz: 6 s of one flight
    assert any(n.startswith("only 6 s of nominal flight (< 60 s)") for n in cal.notes_)
    assert "only 1 nominal flight(s): calibrate on several to avoid false warnings" in cal.notes_
    assert [r.getMessage() for r in caplog.records] == [f"calibration: {n}" for n in cal.notes_]
    long = [model_flight(161, dt_s=0.2, seed=s, noise_scale=0.003) for s in range(2)]  # 2 x 32 s at 5 Hz
    assert Calibrator(window_samples=K, rule="paper").fit(long).notes_ == []


def test_flights_of_one_sample_are_left_out(paper_flights):
    a = Calibrator(window_samples=K, rule="paper").fit(paper_flights + [paper_flights[0].slice(0, 1)])
    b = Calibrator(window_samples=K, rule="paper").fit(paper_flights)
    assert a.profile_.calibration["n_flights"] == 2 and a.mu_sd_ == b.mu_sd_


def test_calibration_refuses_too_little_data(paper_flights):
    with pytest.raises(NotCalibratedError, match="no nominal samples to calibrate on"):
        Calibrator().fit([paper_flights[0].slice(0, 1)])
    with pytest.raises(NotCalibratedError, match="only 9 valid transitions in the nominal data; need far more"):
        Calibrator(rule="paper").fit(paper_flights[0].slice(0, 10))
    Calibrator(window_samples=2, rule="paper").fit(paper_flights[0].slice(0, 11))  # 10 transitions are enough
    with pytest.raises(NotCalibratedError, match=r"nominal flights too short for the window of 300 samples \(6\.0\d s\)"):
        Calibrator(window_samples=300, rule="paper").fit(paper_flights)
    # fewer than two windows of SD values: about one independent value, no spread to learn
    one = paper_flights[0]
    with pytest.raises(NotCalibratedError, match=r"\d+ SD value\(s\), need at least 100 \(2 windows"):
        Calibrator(window_samples=50, rule="paper").fit(one.slice(0, 140))
    Calibrator(window_samples=50, rule="paper").fit(one.slice(0, 160))
    with pytest.raises(SampleError, match="calibrate\\(\\) needs SampleArrays or a list of them, got dict"):
        calibrate({"t_s": []})


@pytest.mark.parametrize(("kw", "msg"), [
    (dict(rule="cusum"), "rule must be one of ('default', 'paper'), got 'cusum'"),
    (dict(false_alarms_per_hour=0.0), "false_alarms_per_hour must be > 0, got 0.0"),
    (dict(norm="l1"), "norm must be one of ('plain', 'normalized'), got 'l1'"),
    (dict(scale_by="axis"), "scale_by must be one of ('group', 'component'), got 'axis'"),
    (dict(alpha=-0.1), "alpha must be > 0 (T = mu + alpha sigma, and the default rule's levels scale with it), got -0.1"),
    (dict(alpha=0.0), "alpha must be > 0 (T = mu + alpha sigma, and the default rule's levels scale with it), got 0.0"),
    (dict(window_s=0.0), "window_s must be > 0, got 0.0"),
])
def test_bad_settings_are_refused_with_the_reason(kw, msg):
    with pytest.raises(ValueError) as err:
        Calibrator(**kw)
    assert str(err.value) == msg


def test_boundary_settings_are_accepted(paper_flights):
    Calibrator(alpha=1e-6)  # any alpha > 0 (a saved profile must load: the profile schema asks alpha > 0)
    Calibrator(window_s=0.0, window_samples=5)  # the window in samples wins
    c = Calibrator(norm="plain", rule="paper", clip_sigma=3.0, window_samples=K, min_duration_s=0.25, rearm_s=1.5,
                   frame="hexarotor")
    p = c.fit(paper_flights).profile_
    assert p.norm == "plain" and p.clip_sigma is None  # a cap only applies to the normalized norm
    assert p.min_duration_s == 0.25 and p.rearm_s == 1.5 and p.frame == "hexarotor"
    capped = Calibrator(rule="paper", clip_sigma=3.0, window_samples=K).fit(paper_flights).profile_
    assert capped.clip_sigma == 3.0


def test_learned_persistence_is_the_longest_excursion_times_the_factor_within_bounds(paper_flights):
    lo, hi = PERSISTENCE_BOUNDS_S
    for alpha in (0.01, 1.0, 3.0):
        cal = Calibrator(window_samples=K, rule="paper", min_duration_s=None, alpha=alpha).fit(paper_flights)
        longest = cal.longest_nominal_excursion_s_
        assert cal.min_duration_s_ == pytest.approx(min(hi, max(lo, PERSISTENCE_FACTOR * longest)))
        assert cal.profile_.min_duration_s == cal.min_duration_s_
        assert cal.profile_.calibration["longest_nominal_excursion_s"] == round(longest, 3)  # recorded to the ms
    # a quiet and a ten times noisier flight (10 s each, 10 Hz): with alpha near 0 the noisy one's SD
    # stays above T ~ mu for most of its 10 s, longer than hi / factor: capped, and said so
    mixed = [model_flight(100, dt_s=0.1, seed=1, noise_scale=0.003), model_flight(100, dt_s=0.1, seed=2, noise_scale=0.03)]
    cal = Calibrator(window_samples=K, rule="paper", min_duration_s=None, alpha=0.01).fit(mixed)
    assert PERSISTENCE_FACTOR * cal.longest_nominal_excursion_s_ > hi and cal.min_duration_s_ == hi
    assert cal.longest_nominal_excursion_s_ % 1.0 > 0.05  # not a whole number of seconds (the record keeps ms)
    assert cal.profile_.calibration["longest_nominal_excursion_s"] == round(cal.longest_nominal_excursion_s_, 3)
    assert any(n.startswith(f"nominal SD stayed above T for {cal.longest_nominal_excursion_s_:.1f} s: persistence capped "
                            "at 10 s") for n in cal.notes_)


def test_profile_before_fit_is_not_calibrated():
    with pytest.raises(NotCalibratedError, match=r"Calibrator.profile read before fit\(\)"):
        Calibrator().profile


# -- the default rule's evidence ----------------------------------------------------------------

def test_evidence_settings_follow_the_calibrator(default_cal):
    ev = default_cal.evidence_
    p = default_cal.profile_
    assert p.rule == "default" and p.evidence is ev and default_cal.profile is p
    assert ev.kappa == 2.5 and ev.z_cap == Z_CAP and ev.z_abrupt >= 2 * Z_CAP
    assert ev.alarm.h >= MIN_ALARM_EXCESS_S * (Z_CAP - ev.kappa)
    # the combined scheme's 0.01 per hour, shared between the CUSUM and the limit on the excess
    assert ev.alarm.target_per_hour == pytest.approx(0.01 * (1 - LIMIT_SHARE))
    assert ev.limit_alarm.target_per_hour == pytest.approx(0.01 * LIMIT_SHARE)
    assert ev.z_limit == ev.kappa + ev.limit_alarm.h and ev.limit_hold_s == LIMIT_HOLD_S
    assert ev.group_names == DEFAULT_GROUPS + ("motor_balance",) and ev.absent == ()
    assert p.model.rate_model == "motors"


def test_the_kinematic_scale_is_the_rms_of_the_kinematic_identity(default_cal, imu_flights):
    # p_{t+1} - p_t - (v_t + v_{t+1}) dt / 2 over every valid transition, all three axes pooled
    rows = []
    for f in imu_flights:
        dt = f.dt_s[1:, None]
        kin = f.pos_ned_m[1:] - f.pos_ned_m[:-1] - 0.5 * (f.vel_ned_m_s[1:] + f.vel_ned_m_s[:-1]) * dt
        rows.append(kin)
    kin = np.concatenate(rows)
    assert default_cal.evidence_.kinematic_scale_m == pytest.approx(float(np.sqrt(np.mean(kin**2))), rel=1e-9)


def test_regime_maxima_motor_offset_and_sensor_fits_come_from_the_nominal_flights(default_cal, imu_flights):
    ev = default_cal.evidence_
    hover = default_cal.profile_.model.hover_thrust
    phi = np.concatenate([regime.features_batch(f, hover)[1:] for f in imu_flights])
    np.testing.assert_allclose(ev.phi_max, np.nanmax(phi, axis=0), rtol=1e-12)
    frac = np.concatenate([motor_torque_fraction(f.motors, default_cal.profile_.model)[1:] for f in imu_flights])
    np.testing.assert_allclose(ev.motor_offset, frac.mean(axis=0), rtol=1e-9, atol=1e-15)
    cat = lambda name: np.concatenate([getattr(f, name) for f in imu_flights])  # noqa: E731
    want_sf = fit_specific_force(cat("accel_frd_m_s2"), cat("q_nb"), cat("vel_ned_m_s"), cat("thrust"))
    np.testing.assert_allclose(ev.specific_force_fit.coef, want_sf.coef, rtol=1e-9, atol=1e-12)
    want_im = fit_interval_model(_valid_intervals(imu_flights), 1.0 / default_cal.profile_.sample_rate_hz)
    assert ev.interval_model == want_im


def test_groups_without_streams_are_absent_and_noted(paper_flights):
    cal = Calibrator(window_samples=K, groups=DEFAULT_GROUPS + ("motor_balance",)).fit(paper_flights)
    ev = cal.evidence_
    assert set(ev.absent) == {"specific_force", "angular_rate", "motor_balance"}
    assert "motor_balance" not in ev.group_names and ev.specific_force_fit is None and ev.motor_offset is None
    assert "motor balance: no motor outputs in the nominal flights; not scored" in cal.notes_
    assert any(n.startswith("no streams for group(s) specific_force, angular_rate") for n in cal.notes_)
    # without a vehicle clock there is no timing group
    noclock = [replace(f, t_boot_s=np.full(len(f), np.nan)) for f in paper_flights]
    ev = Calibrator(window_samples=K).fit(noclock).evidence_
    assert ev.interval_model is None and "timing" not in ev.group_names


def test_one_calibration_flight_is_cross_validated_between_its_stretches(imu_flights, monkeypatch):
    blocked = Calibrator(window_samples=K).fit(imu_flights[0])
    assert any("cross-validated between 5 stretches" in n for n in blocked.notes_)
    monkeypatch.setattr(calibration, "SINGLE_FLIGHT_BLOCKS", 1)  # one stretch: the flight scored by what it teaches
    in_sample = Calibrator(window_samples=K).fit(imu_flights[0])
    assert "one calibration flight: the alarm level could not be cross-validated and may be too low" in in_sample.notes_
    # a stretch scored by what the other stretches teach looks less nominal than the flight scored by itself
    assert blocked.evidence_.z_limit > in_sample.evidence_.z_limit
    assert blocked.evidence_.alarm.h >= in_sample.evidence_.alarm.h >= MIN_ALARM_EXCESS_S * (Z_CAP - blocked.evidence_.kappa)


def test_a_single_flight_too_short_to_cut_is_not_cross_validated():
    # 150 samples cannot hold 5 stretches of 4 windows of K samples
    flight = with_imu(model_flight(150, seed=10, noise_scale=0.003, dt_jitter_s=0.002, rate_model="motors"), seed=0)
    cal = Calibrator(window_samples=K).fit(flight)
    assert "one calibration flight: the alarm level could not be cross-validated and may be too low" in cal.notes_
    assert cal.evidence_.alarm.h >= MIN_ALARM_EXCESS_S * (Z_CAP - cal.evidence_.kappa)


def test_the_alarm_level_comes_from_held_out_flights(default_cal, imu_flights):
    # a calibration flight scored with the profile never warns (h was set above its cross-validated peaks)
    for f in imu_flights:
        assert StabilityDriftDetector(default_cal.profile_).run(f).warnings == []
    # a lower false-alarm rate asks for a higher (or equal) alarm level
    strict = Calibrator(window_samples=K, rate_model="motors", false_alarms_per_hour=1e-4).fit(imu_flights).evidence_
    loose = Calibrator(window_samples=K, rate_model="motors", false_alarms_per_hour=100.0).fit(imu_flights).evidence_
    assert strict.alarm.h >= loose.alarm.h and strict.alarm.target_per_hour == pytest.approx(1e-4 * (1 - LIMIT_SHARE))
    assert strict.z_limit >= loose.z_limit and strict.limit_alarm.target_per_hour == pytest.approx(1e-4 * LIMIT_SHARE)
    assert math.isfinite(strict.alarm.h)


def test_flights_at_different_rates_calibrate_together():
    # 50 Hz and 30 Hz logs: the pooled nominal rate fits neither within the rate tolerance, and
    # calibration must still score each flight (it does not check its own flights' rates)
    flights = [with_imu(model_flight(300, seed=1, noise_scale=0.003), seed=1),
               with_imu(model_flight(200, dt_s=1 / 30, seed=2, noise_scale=0.003), seed=2)]
    p = Calibrator(window_samples=K).fit(flights).profile_
    lo, hi = p.scorable_rates_hz
    assert not lo <= 50.0 <= hi or not lo <= 30.0 <= hi
    assert p.evidence is not None and p.calibration["n_flights"] == 2


def test_an_estimator_correction_in_the_nominal_flights_does_not_set_the_kinematic_scale(imu_flights):
    # a 0.8 m GNSS step in one nominal flight: recognised as a correction (> CORRECTION_SIGMA nominal RMS),
    # so the kinematics group's nominal mean square stays what the flights without the step give
    jumped = list(imu_flights)
    pos = jumped[0].pos_ned_m.copy()
    pos[150:, 0] += 0.8
    jumped[0] = replace(jumped[0], pos_ned_m=pos)
    kw = dict(window_samples=K, rate_model="motors", regime_conditioned=False)
    ms = {}
    for name, fl in (("clean", imu_flights), ("jumped", jumped)):
        ev = Calibrator(**kw).fit(fl).evidence_
        g = ev.groups[ev.group_names.index("kinematics")]
        ms[name] = np.array([sc.beta[0] for sc in g.scales])
    # one zeroed transition out of 897 instead of a 0.8 m residual, which alone would add 0.64/897 m^2
    # (forty times the nominal mean square) to the x axis
    np.testing.assert_allclose(ms["jumped"], ms["clean"], rtol=0.02)
    assert 0.64 / 897 > 10 * ms["clean"].max()


def test_a_group_missing_from_some_flights_is_noted(imu_flights, paper_flights):
    cal = Calibrator(window_samples=K).fit(imu_flights[:2] + paper_flights[:1])
    assert "group specific_force: streams present in 2 of 3 calibration flights" in cal.notes_
    assert "group angular_rate: streams present in 2 of 3 calibration flights" in cal.notes_
    assert "specific_force" in cal.evidence_.group_names


def test_one_odd_interval_moves_the_timing_z_score_by_at_most_one():
    # nominal flights stamped on an exact 20 ms grid: the interval distribution is one bin, so its
    # nominal windowed surprise barely varies; calibration floors its sigma at what one never-seen
    # interval adds to the window (timing.IntervalModel.max_surprise over k), or a single late
    # message would be a many-sigma excess
    flights = [model_flight(300, seed=s, noise_scale=0.003) for s in range(3)]
    p = Calibrator(window_samples=K).fit(flights).profile_
    f = model_flight(300, seed=7, noise_scale=0.003)
    t = f.t_s.copy()
    t[150:] += 0.005  # one 25 ms interval
    odd = replace(f, t_s=t, t_boot_s=t + 100.0, dt_s=None)
    j = p.evidence.group_names.index("timing")
    z_base = StabilityDriftDetector(p).run(f).group_excess[:, j]
    z_odd = StabilityDriftDetector(p).run(odd).group_excess[:, j]
    assert np.nanmax(z_odd - z_base) <= 1.0 + 1e-9
    assert np.nanmax(z_odd - z_base) > 0.5  # and it does move it: the interval was scored


def test_a_motor_offset_needs_ten_transitions_with_every_output():
    groups = DEFAULT_GROUPS + ("motor_balance",)
    f = model_flight(11, seed=1, noise_scale=0.003, rate_model="motors")  # 10 transitions
    assert Calibrator(window_samples=2, groups=groups, rate_model="motors").fit(f).evidence_.motor_offset is not None
    motors = f.motors.copy()
    motors[4, 1] = np.nan  # 9 transitions with every output
    cal = Calibrator(window_samples=2, groups=groups, rate_model="motors").fit(replace(f, motors=motors))
    assert cal.evidence_.motor_offset is None
    assert "motor balance: no motor outputs in the nominal flights; not scored" in cal.notes_


def _with_motors(f: SampleArrays, seed: int, offset: float) -> SampleArrays:
    """Motor outputs around 0.6 (noise 0.01), motor 1 ``offset`` higher (a centre-of-gravity offset)."""
    m = 0.6 + np.random.default_rng(seed).normal(0.0, 0.01, (len(f), 4))
    m[:, 0] += offset
    return replace(f, motors=m)


def test_a_held_out_flight_is_scored_against_the_other_flights_motor_offset():
    # the third flight's motor balance is one no other flight has: scored as unseen (cross-validated),
    # its motor-balance excess sits at the cap for the whole flight, and the largest nominal CUSUM
    # peak is (z_cap - kappa) times its duration; were its own outputs in the offset it is scored
    # against, it would look like a milder imbalance (under half of that)
    flights = [_with_motors(model_flight(300, seed=s, noise_scale=0.003), s, off) for s, off in enumerate((0.0, 0.0, 0.05))]
    ev = Calibrator(window_samples=K, groups=DEFAULT_GROUPS + ("motor_balance",)).fit(flights).evidence_
    assert ev.alarm.max_nominal_peak >= 0.9 * (ev.z_cap - ev.kappa) * flights[2].duration_s


def test_a_held_out_flight_is_scored_against_the_other_flights_intervals():
    # two flights on an exact 20 ms grid, one with +-4 ms jitter: held out, the jittered flight's
    # intervals are unseen, its timing excess stays near the cap and its CUSUM peak reaches most of
    # (z_cap - kappa) times its duration; with its own intervals in the interval model it would not
    # (about a tenth of it)
    flights = [model_flight(300, seed=0, noise_scale=0.003), model_flight(300, seed=1, noise_scale=0.003),
               model_flight(300, seed=2, noise_scale=0.003, dt_jitter_s=0.004)]
    ev = Calibrator(window_samples=K).fit(flights).evidence_
    assert ev.alarm.max_nominal_peak >= 0.5 * (ev.z_cap - ev.kappa) * flights[2].duration_s


def test_a_slow_state_stream_and_a_tiny_window_are_noted():
    slow = with_imu(model_flight(300, dt_s=1.0, seed=3, noise_scale=0.003), seed=3)  # 1 Hz
    cal = Calibrator(window_s=2.0).fit(slow)
    assert any(n.startswith("state rate 1 Hz is below 5 Hz") for n in cal.notes_)
    assert any(n.startswith("SD window of 2 sample(s)") for n in cal.notes_)
    fast = Calibrator(window_samples=K).fit(with_imu(model_flight(300, seed=3, noise_scale=0.003), seed=3))
    assert not any("state rate" in n or "SD window of" in n for n in fast.notes_)
