"""Attacks: schedules, and each changes what it should and nothing else; gradual degradation."""

from __future__ import annotations

import numpy as np
import pytest

from skydrift import frames
from skydrift.attacks import GYRO_RATE_RAD_S2, ImuBiasDrift, TimingJitter, as_attack_list, combine
from skydrift.sim import simulate

ONSET_S = 8.0  # as in conftest.py (fixtures hover_bias, hover_jitter)


def test_imu_bias_ramp_and_cap():
    a = ImuBiasDrift(onset_s=10.0, accel_rate_m_s3=(0.3, 0.0, -0.4), gyro_rate_rad_s2=(0.0, 0.01, 0.0), accel_cap_m_s2=1.0)
    t = np.array([0.0, 9.99, 10.0, 11.0, 12.0, 100.0])
    b = a.accel_bias(t)
    assert np.all(b[:3] == 0)
    assert np.allclose(b[3], (0.3, 0.0, -0.4))
    assert np.linalg.norm(b[-1]) == pytest.approx(1.0)  # capped, direction kept
    assert np.allclose(b[-1] / np.linalg.norm(b[-1]), (0.6, 0.0, -0.8))
    assert np.allclose(a.gyro_bias(t)[-1], (0.0, 0.9, 0.0))
    assert np.allclose(a.magnitude(t), np.linalg.norm(b, axis=1) + np.linalg.norm(a.gyro_bias(t), axis=1))


def test_jitter_schedule_and_draws():
    j = TimingJitter(onset_s=5.0, probability=0.1, probability_rate_per_s=0.02, max_probability=0.5,
                     delay_ms=(2.0, 10.0), delay_growth_per_s=0.1, max_delay_ms=25.0)
    assert np.allclose(j.probability_at([0.0, 5.0, 10.0, 100.0]), [0.0, 0.1, 0.2, 0.5])
    t = np.linspace(0, 60, 20000)
    d = j.draw_delays_s(t, np.random.default_rng(0))
    assert np.all(d[t < 5.0] == 0)
    hit = d > 0
    assert np.all(d[hit] >= 2e-3 - 1e-12) and d.max() <= 25e-3 + 1e-12
    late = t > 40
    assert abs(hit[late].mean() - 0.5) < 0.03
    assert np.all(j.magnitude(t[t < 5]) == 0) and np.all(np.diff(j.magnitude(t[t >= 5])) >= -1e-15)


def test_attacks_compose():
    a, b = ImuBiasDrift(), TimingJitter()
    assert combine(a, b) == (a, b) and as_attack_list(None) == () and as_attack_list(a) == (a,)
    with pytest.raises(TypeError):
        as_attack_list(["bias"])
    f = simulate("hover", attack=[ImuBiasDrift(onset_s=1.0), TimingJitter(onset_s=1.0, probability=0.5)], seed=2, duration_s=4.0)
    assert f.meta["attack_kinds"] == ["imu_bias", "timing_jitter"]
    assert f.meta["counters"]["n_delayed_updates"] > 0 and np.abs(f.truth.attack_accel_frd_m_s2).max() > 0


def _before(f, t=ONSET_S):
    return f.telemetry.t_s < t


@pytest.mark.parametrize("attacked", ["hover_bias", "hover_jitter"])
def test_nothing_changes_before_onset(hover_nominal, attacked, request):
    f = request.getfixturevalue(attacked)
    m = _before(f)
    n = int(m.sum())  # the frames before onset (the first ones: stamps are increasing)
    assert np.all(m[:n])
    for name in ("pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust", "motors", "rate_sp_frd_rad_s"):
        assert np.array_equal(getattr(f.telemetry, name)[:n], getattr(hover_nominal.telemetry, name)[:n]), name
    assert np.array_equal(f.truth.pos_ned_m[:n], hover_nominal.truth.pos_ned_m[:n])
    assert np.all(f.attack_magnitude[m] == 0)
    assert f.onset_s == ONSET_S
    # the attack never touches the sensors' own errors, nor the clocks before onset
    # (under jitter a frame may not be sent: the attacked flight's frames are then a subsequence of the nominal ones)
    for name in ("accel_bias_frd_m_s2", "gyro_bias_frd_rad_s"):
        where = {row.tobytes(): i for i, row in enumerate(getattr(hover_nominal.truth, name))}
        idx = np.array([where.get(row.tobytes(), -1) for row in getattr(f.truth, name)])
        assert np.all(idx >= 0) and np.all(np.diff(idx) > 0), name
    assert np.array_equal(f.telemetry.t_s[:n], hover_nominal.telemetry.t_s[:n])
    assert np.array_equal(f.telemetry.t_boot_s[:n], hover_nominal.telemetry.t_boot_s[:n])
    n_st = int(np.sum(f.estimator_t_s < ONSET_S))
    assert np.array_equal(f.estimator_t_s[:n_st], hover_nominal.estimator_t_s[:n_st])
    if attacked == "hover_bias":  # the IMU attack leaves every stamp where it was
        assert np.array_equal(f.telemetry.t_s, hover_nominal.telemetry.t_s)
        assert np.array_equal(f.telemetry.t_boot_s, hover_nominal.telemetry.t_boot_s)
        assert np.array_equal(f.estimator_t_s, hover_nominal.estimator_t_s)
    # ... and something does change after onset
    assert not np.array_equal(f.telemetry.q_nb[n:], hover_nominal.telemetry.q_nb[n:])


def test_imu_bias_changes_the_imu_samples_only(hover_bias, hover_nominal):
    tr = hover_bias.truth
    # each frame's content is the state at the tick it was due, on the 20 ms grid; it leaves a scheduling
    # latency (< half a frame period) later, so rounding its stamp to the grid gives that tick
    period = 1.0 / hover_bias.meta["rates_hz"]["telemetry"]
    t = np.round(tr.t_s / period) * period
    assert np.all((tr.t_s - t >= -1e-6) & (tr.t_s - t < 0.5 * period))
    on = t >= ONSET_S
    assert np.allclose(tr.attack_accel_frd_m_s2[on], np.outer(t[on] - ONSET_S, (0.2, 0.0, 0.1)))
    assert np.allclose(tr.attack_gyro_frd_rad_s[on], np.outer(t[on] - ONSET_S, (0.0, 0.004, 0.0)))
    assert hover_bias.meta["counters"]["n_delayed_updates"] == 0 and hover_bias.meta["counters"]["n_skipped_updates"] == 0
    assert np.all(hover_bias.attack_magnitude[on][1:] > 0)
    # the estimate is corrupted (here mostly its attitude), and the control flies on the estimate
    def att_err_deg(f):
        return np.degrees(np.linalg.norm(frames.attitude_error_frd(f.telemetry.q_nb, f.truth.q_nb), axis=1))
    assert att_err_deg(hover_bias)[-1] > 1.0
    assert att_err_deg(hover_bias)[-1] > 5 * att_err_deg(hover_nominal).max()


def test_jitter_changes_control_timing_only(hover_jitter, hover_nominal):
    c = hover_jitter.meta["counters"]
    assert c["n_delayed_updates"] > 50 and c["n_skipped_updates"] > 0
    assert np.all(hover_jitter.truth.attack_accel_frd_m_s2 == 0) and np.all(hover_jitter.truth.attack_gyro_frd_rad_s == 0)
    # the delayed outputs show up as stale / held motor commands: more identical consecutive outputs
    def held(f):
        m = f.telemetry.motors[f.telemetry.t_s > ONSET_S]
        return np.mean(np.all(np.diff(m, axis=0) == 0, axis=1))
    assert held(hover_jitter) >= held(hover_nominal)
    assert np.all(hover_jitter.attack_magnitude[hover_jitter.telemetry.t_s >= ONSET_S] > 0)


def test_jitter_delays_and_drops_the_telemetry_the_hog_blocks(hover_jitter, hover_nominal):
    """The hog blocks the flight software, telemetry included: frames due while it holds the CPU leave
    late, on the physics grid, stamped when they leave; a frame that would leave with or before the one
    before it is not sent.  Stamps stay strictly increasing; nothing changes before onset."""
    c = hover_jitter.meta["counters"]
    tel, nom = hover_jitter.telemetry, hover_nominal.telemetry
    assert c["n_late_frames"] > 0 and c["n_dropped_frames"] > 0
    assert np.all(np.diff(tel.t_boot_s) > 0) and np.all(np.diff(tel.t_s) > 0)
    # each sent frame is a nominal frame (the one due at the same tick: the sensors' own errors of that
    # tick identify it), stamped later by the time the hog held the CPU (same scheduling latency)
    where = {row.tobytes(): i for i, row in enumerate(hover_nominal.truth.accel_bias_frd_m_s2)}
    slot = np.array([where[row.tobytes()] for row in hover_jitter.truth.accel_bias_frd_m_s2])
    assert np.all(np.diff(slot) > 0)
    late_ms = np.rint((tel.t_boot_s - nom.t_boot_s[slot]) * 1000.0)
    assert np.all(late_ms >= 0) and int(np.sum(late_ms > 0)) == c["n_late_frames"]
    assert len(nom) - len(tel) == c["n_dropped_frames"] == int(np.sum(np.diff(slot) - 1))
    assert np.all(late_ms[tel.t_s < ONSET_S] == 0)
    physics_ms = 1000.0 / hover_jitter.meta["rates_hz"]["physics"]
    assert np.all(np.mod(late_ms, physics_ms) == 0)
    d = np.diff(tel.t_boot_s[tel.t_s > ONSET_S + 2.0]) * 1000.0
    assert d.std() > 2.0 * np.diff(nom.t_boot_s).std() * 1000.0


@pytest.mark.slow
@pytest.mark.parametrize("scenario, attack", [
    ("square", ImuBiasDrift()),
    ("square", ImuBiasDrift(accel_rate_m_s3=(0.0, 0.0, 0.0), gyro_rate_rad_s2=(GYRO_RATE_RAD_S2, 0.0, 0.0))),
    ("hover", TimingJitter()),
])
def test_default_attacks_degrade_gradually(scenario, attack):
    """The documented behaviour: no visible effect right after onset (the attacked vehicle stays
    within 0.5 m of where the same seed flies without attack), 0.5 m more error later."""
    f = simulate(scenario, attack=attack, seed=11)
    g = simulate(scenario, seed=11, duration_s=f.meta["mission"]["duration_s"])
    t = f.truth.t_s
    # frame by frame (under jitter a frame may leave late or not at all: the nominal one due at or before it)
    gi = np.searchsorted(g.truth.t_s, t, side="right") - 1
    dev = np.linalg.norm(f.truth.pos_ned_m - g.truth.pos_ned_m[gi], axis=1)
    on = f.onset_s
    early = (t >= on) & (t < on + 10.0)
    assert dev[early].max() < 0.5
    late = np.flatnonzero((t >= on) & (f.truth.tracking_error_m > g.truth.tracking_error_m.max() + 0.5))
    assert late.size and 10.0 < t[late[0]] - on < 60.0


def test_a_delayed_output_never_overrides_a_newer_one():
    """Every update delayed by exactly one control period: each output reaches the motors when the
    next update runs, and is applied before that update's own (delayed) output, so nothing is
    skipped and the loop only sees a constant 4 ms extra delay, which it tolerates."""
    f = simulate("hover", attack=TimingJitter(onset_s=0.0, probability=1.0, max_probability=1.0, delay_ms=(4.0, 4.0),
                                              delay_growth_per_s=0.0, probability_rate_per_s=0.0), seed=1, duration_s=3.0)
    c = f.meta["counters"]
    # a 4 ms delay blocks exactly until the next tick: no update is skipped, all are delayed
    assert c["n_skipped_updates"] == 0 and c["n_delayed_updates"] == 3 * 250 + 1  # every mission tick
    assert f.truth.tracking_error_m.max() < 0.5


def test_closed_loop_attacker_sees_the_decoded_telemetry(monkeypatch, tmp_path):
    """Every live sample the threshold-aware attacker's detector gets equals the flight's decoded telemetry,
    IMU reading and estimator status included (else its copy of the detector is blind to some evidence)."""
    from skydrift import attacks
    from skydrift.calibration import calibrate
    from skydrift.sim import flight as flight_mod

    prof = calibrate([simulate("square", seed=1, duration_s=30.0).telemetry])
    prof.save(tmp_path / "p.json")
    seen = []
    orig = flight_mod._frame_sample

    def spy(*a, **k):
        s = orig(*a, **k)
        seen.append(s)
        return s

    monkeypatch.setattr(flight_mod, "_frame_sample", spy)
    f = simulate("square", attack=attacks.build("stealthy", onset_s=5.0, profile=str(tmp_path / "p.json")), seed=2, duration_s=12.0)
    tel = f.telemetry
    assert len(seen) == len(tel)
    for name in ("t_boot_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust", "motors", "rate_sp_frd_rad_s",
                 "accel_frd_m_s2", "gyro_frd_rad_s", "imu_t_boot_s", "est_reset_count", "est_flags"):
        live = np.array([getattr(s, name) for s in seen], dtype=float)
        np.testing.assert_array_equal(live, np.asarray(getattr(tel, name), dtype=float), err_msg=name)
    # the arrival clock too, scheduling latency included (to the telemetry's float seconds since the
    # first packet: ~0.2 µs resolution at today's UNIX epoch)
    np.testing.assert_allclose([s.t_s for s in seen], tel.t_s, rtol=0, atol=1e-6)
    assert np.ptp(np.diff(tel.t_s)) > 1e-3  # the latency is there to be followed
