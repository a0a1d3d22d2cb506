"""Detector, calibration and profile behaviour on seeded synthetic flights."""

import json
import math
from dataclasses import fields, replace

import numpy as np
import pytest

from skydrift.calibration import Calibrator, calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.drift import GROUP_NAMES, DivergenceNorm
from skydrift.errors import NotCalibratedError, ProfileMismatchError, SampleError
from skydrift.model import ModelParams
from skydrift.profile import VehicleProfile
from skydrift.samples import FLAT_FIELDS, FLAT_SIZE, Sample, SampleArrays
from skydrift.synthetic import model_flight


@pytest.fixture(scope="module")
def profile() -> VehicleProfile:
    return calibrate([model_flight(1500, seed=s, noise_scale=0.002) for s in range(3)])


def _with_velocity_bias(f: SampleArrays, start: int, c_m_s: float) -> SampleArrays:
    """A reported velocity that departs from what thrust and attitude explain, like an
    accelerometer bias ramp: the unexplained acceleration grows linearly from ``start``."""
    vel = f.vel_ned_m_s.copy()
    ramp = c_m_s * np.clip(np.arange(len(f)) - start, 0, None) ** 2
    vel[:, 0] += ramp
    return replace(f, vel_ned_m_s=vel, dt_s=None)


def test_calibration_learns_model_and_baseline(profile):
    assert profile.model.rate_model == "setpoint"
    # the synthetic flights are rolled out with the x500 constants: the fit must recover them
    assert profile.model.thrust_accel_m_s2 == pytest.approx(ModelParams().thrust_accel_m_s2, rel=0.02)
    assert profile.model.rate_tau_s[0] == pytest.approx(0.05, rel=0.3)
    assert profile.sample_rate_hz == pytest.approx(50.0)
    assert profile.window_samples == 100
    assert profile.threshold > profile.mu_sd > 0
    assert profile.calibration["n_flights"] == 3


def test_nominal_flight_gives_no_warning_and_a_drift_does(profile):
    det = StabilityDriftDetector(profile)
    clean = model_flight(1500, seed=42, noise_scale=0.002)
    assert det.run(clean).warnings == []
    attacked = _with_velocity_bias(clean, start=500, c_m_s=6e-6)
    res = det.run(attacked)
    # default rule: a drifting velocity *estimate* is an estimator inconsistency; the velocity and
    # kinematics groups show it (report-only: on real logs they carry the estimator's GNSS corrections)
    i = int(np.nanargmax(res.group_excess[:, res.groups.index("kinematics")]))
    assert res.t_s[i] > attacked.t_s[500]
    assert res.group_excess[i, res.groups.index("kinematics")] > profile.evidence.kappa
    # the paper rule, as written (SD > T), warns on the same flight
    paper = StabilityDriftDetector(profile, rule="paper").run(attacked)
    assert paper.warnings == paper.paper_warnings == res.paper_warnings
    assert paper.warnings, "the paper rule also warns on this drift"
    pv = paper.warnings[0]
    assert pv.dominant in ("position", "velocity") and pv.domain == "translational"
    assert set(pv.contributions) == set(GROUP_NAMES)
    assert math.isclose(sum(pv.contributions.values()), 1.0)
    assert pv.sd > pv.threshold == pytest.approx(profile.threshold)


def test_one_event_per_crossing_and_rearm(profile):
    det = StabilityDriftDetector(replace(profile, min_duration_s=0.0, rearm_s=1.0))
    t = np.arange(0, 20, 0.02)
    sd = np.where((t > 5) & (t < 8), 10.0, 0.0) + np.where((t > 8.5) & (t < 9), 10.0, 0.0) + np.where(t > 12, 10.0, 0.0)
    from skydrift.drift import WarningRule, warning_events_batch

    events = warning_events_batch(t, sd, 1.0, 0.0, 1.0)
    # 8.0 -> 8.5 is shorter than the re-arm time: the second bump is part of the first warning
    assert [round(t[s], 2) for _, s in events] == [5.02, 12.02]
    rule = WarningRule(1.0, 0.0, 1.0)
    fired = [i for i in range(t.size) if rule.update(t[i], sd[i]) is not None]
    assert fired == [f for f, _ in events]
    assert det.threshold == pytest.approx(profile.threshold)


def test_min_duration_filters_short_spikes():
    from skydrift.drift import warning_events_batch

    t = np.arange(0, 10, 0.02)
    sd = np.where((t > 2) & (t < 2.3), 5.0, 0.0)
    assert warning_events_batch(t, sd, 1.0, 0.5, 2.0) == []
    assert len(warning_events_batch(t, sd, 1.0, 0.2, 2.0)) == 1


def test_gap_restarts_window(profile):
    f = model_flight(600, seed=3, noise_scale=0.002)
    t = f.t_s.copy()
    t[300:] += 5.0  # a 5 s telemetry gap
    tb = f.t_boot_s.copy()
    tb[300:] += 5.0
    gap = replace(f, t_s=t, t_boot_s=tb, dt_s=None)
    res = StabilityDriftDetector(profile).run(gap)
    assert np.isnan(res.divergence[300])
    k = profile.window_samples
    assert np.all(np.isnan(res.sd[300 : 300 + k]))
    assert np.isfinite(res.sd[300 + k])
    det = StabilityDriftDetector(profile)
    for s in gap:
        det.update(s)
    assert det.n_gaps == 1


def test_plain_and_normalized_norms(profile):
    f = model_flight(400, seed=5, noise_scale=0.002)
    plain = StabilityDriftDetector(replace(profile, norm="plain")).run(f)
    norm = StabilityDriftDetector(profile).run(f)
    ok = np.isfinite(plain.divergence)
    np.testing.assert_allclose(plain.divergence[ok], np.linalg.norm(plain.residuals[ok], axis=1), rtol=1e-12)
    scale = np.asarray(profile.residual_scale)
    expected = np.sqrt(np.mean((norm.residuals[ok] / scale) ** 2, axis=1))
    np.testing.assert_allclose(norm.divergence[ok], expected, rtol=1e-12)
    with pytest.raises(NotCalibratedError):
        DivergenceNorm("normalized", None)


def test_profile_mismatch_rate_and_vehicle(profile):
    fast = model_flight(300, dt_s=0.004, seed=1)
    with pytest.raises(ProfileMismatchError, match="Hz"):
        StabilityDriftDetector(profile).run(fast)
    det = StabilityDriftDetector(profile)
    with pytest.raises(ProfileMismatchError):
        for s in fast:
            det.update(s)
    with pytest.raises(ProfileMismatchError, match="hexarotor"):
        StabilityDriftDetector(profile, vehicle_type=13)
    StabilityDriftDetector(profile, vehicle_type=2)  # MAV_TYPE_QUADROTOR fits


def test_bad_input_is_a_clear_error(profile):
    f = model_flight(200, seed=2)
    det = StabilityDriftDetector(profile)
    pos = f.pos_ned_m.copy()
    pos[50, 1] = np.nan
    with pytest.raises(SampleError, match="pos_ned_m.*non-finite"):
        det.run(replace(f, pos_ned_m=pos))
    s = f.sample(10)
    with pytest.raises(SampleError, match="non-finite"):
        det.update(replace(s, thrust=float("nan")))
    det.reset()
    det.update(f.sample(10))
    with pytest.raises(SampleError, match="does not increase"):
        det.update(f.sample(9))
    with pytest.raises(SampleError, match="shape"):
        replace(f, q_nb=f.q_nb[:, :3]).validate()
    tb = f.t_boot_s.copy()
    tb[100] = tb[99]
    with pytest.raises(SampleError, match="does not increase"):
        det.run(replace(f, t_boot_s=tb, dt_s=None))
    with pytest.raises(TypeError):
        StabilityDriftDetector({"mu_sd": 1.0})


def test_a_sample_converts_its_vectors_once_and_a_replaced_sample_converts_its_own(profile):
    f = model_flight(20, seed=3)
    s = f.sample(5)
    x = s.flat()
    assert x is s.flat() and len(x) == FLAT_SIZE == 26
    assert list(x[:13]) == s.state_vector().tolist()
    bulk = np.array([t.flat() for t in f])  # iteration fills the caches in bulk ...
    np.testing.assert_array_equal(bulk, [f.sample(i).flat() for i in range(len(f))])  # ... with the same values
    moved = replace(s, pos_ned_m=s.pos_ned_m + 1.0)  # never the stale cache of the original
    assert moved.flat()[:3] == tuple((s.pos_ned_m + 1.0).tolist())
    np.testing.assert_array_equal(moved.flat()[3:], x[3:])
    with pytest.raises(SampleError, match="q_nb.*shape"):
        replace(s, q_nb=s.q_nb[:3]).flat()
    with pytest.raises(SampleError, match="motors.*shape"):
        StabilityDriftDetector(profile).update(replace(s, motors=np.zeros(3)))


def test_a_sample_built_from_its_flat_vector_is_the_sample_built_field_by_field():
    f = model_flight(20, seed=4)
    s = f.sample(7)
    scalars = dict(t_boot_s=s.t_boot_s, dt_s=s.dt_s, segment=s.segment, att_t_boot_s=s.att_t_boot_s,
                   imu_t_boot_s=s.imu_t_boot_s, est_reset_count=s.est_reset_count, est_flags=s.est_flags)
    fresh = replace(s)  # no cache: flat() converts the fields
    b = Sample.from_flat(fresh.flat(), t_s=s.t_s, thrust=s.thrust, **scalars)
    np.testing.assert_array_equal(b.flat(), fresh.flat())  # (the flight has no motors: NaN)
    for name in FLAT_FIELDS:
        np.testing.assert_array_equal(getattr(b, name), getattr(s, name), err_msg=name)
    assert (b.t_s, b.thrust, b.segment, b.est_flags, b.dt_s) == (s.t_s, s.thrust, s.segment, s.est_flags, s.dt_s)
    moved = replace(b, vel_ned_m_s=b.vel_ned_m_s * 2.0)
    assert moved.flat()[3:6] == tuple((s.vel_ned_m_s * 2.0).tolist()) and moved.flat()[:3] == b.flat()[:3]
    # the flat vector as one array, the same numbers, built once
    for t in (b, fresh, by_init := Sample(t_s=s.t_s, thrust=s.thrust, **{n: getattr(s, n) for n in FLAT_FIELDS})):
        assert t.flat_array() is t.flat_array() and t.flat_array().dtype == np.float64
        np.testing.assert_array_equal(t.flat_array(), t.flat())
    assert np.shares_memory(b.flat_array(), b.q_nb)  # from_flat: the fields are its slices
    np.testing.assert_array_equal(moved.flat_array()[3:6], s.vel_ned_m_s * 2.0)  # never the original's cache
    with pytest.raises(SampleError, match="26 values"):
        Sample.from_flat(fresh.flat()[:25], t_s=s.t_s, thrust=s.thrust)
    with pytest.raises(TypeError, match="not scalar fields"):
        Sample.from_flat(fresh.flat(), t_s=s.t_s, thrust=s.thrust, q_nb=s.q_nb)
    # every field set, the omitted ones to the constructor's defaults
    by_flat = Sample.from_flat(fresh.flat(), t_s=s.t_s, thrust=s.thrust)
    for fld in fields(Sample):
        if not fld.name.startswith("_"):  # the caches
            np.testing.assert_array_equal(getattr(by_flat, fld.name), getattr(by_init, fld.name), err_msg=fld.name)
    # the positional form (the aligners'): every scalar in its own field, here all distinct
    distinct = dict(dt_s=0.02, t_boot_s=3.5, segment=4, att_t_boot_s=3.49, imu_t_boot_s=3.48, est_reset_count=2.0,
                    est_flags=9)
    by_kw = Sample.from_flat(fresh.flat(), t_s=1.5, thrust=0.4, **distinct)
    by_pos = Sample.from_flat_fields(fresh.flat(), 1.5, 0.4, *distinct.values())
    for fld in fields(Sample):
        np.testing.assert_array_equal(getattr(by_pos, fld.name), getattr(by_kw, fld.name), err_msg=fld.name)
    assert (by_pos.segment, by_pos.est_flags, by_pos.imu_t_boot_s) == (4, 9, 3.48)
    with pytest.raises(SampleError, match="26 values"):
        Sample.from_flat_fields(fresh.flat()[:25], 1.5, 0.4, *distinct.values())


def test_uncalibrated_use_is_an_error():
    with pytest.raises(NotCalibratedError):
        Calibrator().profile
    with pytest.raises(NotCalibratedError):
        calibrate([model_flight(5, seed=0)])
    with pytest.raises(ValueError, match="unknown vehicle preset"):
        ModelParams.preset("no-such-drone")


def test_profile_load_errors(tmp_path, profile):
    p = profile.save(tmp_path / "p.json")
    assert VehicleProfile.load(p) == profile
    d = json.loads(p.read_text())
    d["format_version"] = 99
    (tmp_path / "v.json").write_text(json.dumps(d))
    with pytest.raises(ProfileMismatchError, match="format version"):
        VehicleProfile.load(tmp_path / "v.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        VehicleProfile.load(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="cannot read"):
        VehicleProfile.load(tmp_path / "missing.json")
    d = json.loads(p.read_text())
    del d["mu_sd"]
    (tmp_path / "m.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="mu_sd"):
        VehicleProfile.load(tmp_path / "m.json")


def test_motor_rate_model_is_fitted():
    flights = [model_flight(1500, seed=s, noise_scale=0.001, rate_model="motors") for s in range(2)]
    prof = calibrate(flights)
    assert prof.model.rate_model == "motors"
    np.testing.assert_allclose(prof.model.torque_gain, 1.0, atol=0.05)
    assert StabilityDriftDetector(prof).run(model_flight(800, seed=9, noise_scale=0.001, rate_model="motors")).warnings == []


def test_persistence_is_learned_from_nominal_excursions():
    flights = [model_flight(1500, seed=s, noise_scale=0.002) for s in range(3)]
    assert Calibrator().min_duration_s == 0.0  # the paper rule as written: no persistence
    cal = Calibrator(min_duration_s=None, rule="paper").fit(flights)  # the 0.1 learned persistence, on request
    from skydrift.calibration import PERSISTENCE_BOUNDS_S, PERSISTENCE_FACTOR, longest_stretch_above

    det = StabilityDriftDetector(replace(cal.profile_, min_duration_s=0.0))
    longest = max(longest_stretch_above(f.t_s, det.run(f).sd, cal.profile_.threshold) for f in flights)
    assert cal.longest_nominal_excursion_s_ == pytest.approx(longest)
    lo, hi = PERSISTENCE_BOUNDS_S
    assert cal.profile_.min_duration_s == pytest.approx(min(hi, max(lo, PERSISTENCE_FACTOR * longest)))
    # a calibration flight never warns with the learned persistence
    for f in flights:
        assert StabilityDriftDetector(cal.profile_).run(f).warnings == []
    assert Calibrator(min_duration_s=0.25, rule="paper").fit(flights).profile_.min_duration_s == 0.25


def test_longest_stretch_above():
    from skydrift.calibration import longest_stretch_above

    t = np.arange(10.0)
    sd = np.array([0, 2, 2, 0, 2, 2, 2, 2, 0, 2.0])
    assert longest_stretch_above(t, sd, 1.0) == 3.0
    assert longest_stretch_above(t, np.zeros(10), 1.0) == 0.0


def test_group_and_component_scales():
    flights = [model_flight(800, seed=s, noise_scale=0.002) for s in range(2)]
    comp = calibrate(flights, scale_by="component")
    grp = calibrate(flights, scale_by="group")
    from skydrift.drift import GROUPS

    for g in GROUPS.values():
        c = np.asarray(comp.residual_scale)[g]
        np.testing.assert_allclose(np.asarray(grp.residual_scale)[g], np.sqrt(np.mean(c**2)), rtol=1e-12)
    with pytest.raises(ValueError, match="scale_by"):
        Calibrator(scale_by="axis")


def test_clipped_divergence_caps_single_outliers(profile):
    f = model_flight(400, seed=8, noise_scale=0.002)
    pos = f.pos_ned_m.copy()
    pos[200, 0] += 1.0  # one 1 m estimator jump
    jumped = replace(f, pos_ned_m=pos)
    free = StabilityDriftDetector(profile).run(jumped)
    capped = StabilityDriftDetector(replace(profile, clip_sigma=3.0)).run(jumped)
    assert free.divergence[200] > 50
    sq = free.residuals[200] ** 2 / (np.asarray(profile.residual_scale) ** 2 * 12)
    assert sq[0] > 9.0 / 12  # the jump alone exceeds the cap ...
    assert capped.divergence[200] ** 2 == pytest.approx(np.minimum(sq, 9.0 / 12).sum())  # ... and is capped
    assert capped.divergence[200] <= 3.0
    det = StabilityDriftDetector(replace(profile, clip_sigma=3.0))
    for s in jumped:
        det.update(s)
    assert det.sd == pytest.approx(capped.sd[-1], rel=1e-9)


def test_nominal_interval_ignores_grid_and_gaps():
    from skydrift.samples import nominal_interval_s

    d = np.array([0.016, 0.024, 0.020, 0.016, 0.024, 0.020, 1.5])
    assert nominal_interval_s(d) == pytest.approx(0.020)
    assert np.isnan(nominal_interval_s([]))


def test_an_auto_rate_model_is_decided_alike_by_stream_and_batch(profile):
    """A profile with rate_model "auto" (calibrate always resolves it; a hand-built profile may not)
    decides the rotational model on the first valid transition in both faces, so a flight whose
    first sample lacks its rate setpoint gets the same numbers streamed and in one pass."""
    auto = replace(profile, model=replace(profile.model, rate_model="auto"))
    f = model_flight(600, seed=5, noise_scale=0.002)
    sp = f.rate_sp_frd_rad_s.copy()
    sp[0] = np.nan  # the first cycle came before its ATTITUDE_TARGET
    motors = np.full((len(f), 4), 0.5)  # and a motor-output stream is there throughout
    f = replace(f, rate_sp_frd_rad_s=sp, motors=motors)
    batch = StabilityDriftDetector(auto).run(f)
    det = StabilityDriftDetector(auto)
    streamed = []
    for s in f:
        det.update(s)
        streamed.append(det.divergence)
    np.testing.assert_allclose(streamed, batch.divergence, rtol=1e-12, equal_nan=True)
