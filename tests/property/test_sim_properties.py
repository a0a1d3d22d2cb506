"""Properties of the simulator's pure parts (hypothesis, numpy as the reference)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift.attacks import ImuBiasDrift, TimingJitter
from skydrift.sim.missions import Mission

finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(scenario=st.sampled_from(["slow", "square", "aggressive"]),
       side=st.floats(0.5, 50.0, **finite), speed=st.floats(0.2, 12.0, **finite), accel=st.floats(0.3, 8.0, **finite))
def test_mission_respects_limits_and_is_continuous(scenario, side, speed, accel):
    m = Mission.create(scenario, side_m=side, speed_m_s=speed, accel_m_s2=accel, duration_s=30.0)
    dt = 0.004
    r = m.reference(np.arange(0.0, 30.0, dt))
    v = np.linalg.norm(r.vel_ned_m_s, axis=1)
    a = np.linalg.norm(r.acc_ned_m_s2, axis=1)
    assert v.max() <= speed + 1e-9 and a.max() <= accel + 1e-9
    # continuity: no step larger than the speed/acceleration limits allow
    assert np.abs(np.diff(r.pos_ned_m, axis=0)).max() <= speed * dt + 1e-9
    assert np.abs(np.diff(r.vel_ned_m_s, axis=0)).max() <= accel * dt + 1e-9
    # the path stays on its square / line
    assert r.pos_ned_m[:, :2].min() >= -1e-9 and r.pos_ned_m[:, :2].max() <= side + 1e-9


@settings(max_examples=60, deadline=None)
@given(onset=st.floats(-10.0, 50.0, **finite), rate=st.tuples(*[st.floats(-1.0, 1.0, **finite)] * 3),
       cap=st.one_of(st.none(), st.floats(0.0, 5.0, **finite)), t=st.lists(st.floats(-20.0, 200.0, **finite), min_size=1, max_size=50))
def test_bias_ramp_matches_its_definition(onset, rate, cap, t):
    a = ImuBiasDrift(onset_s=onset, accel_rate_m_s3=rate, accel_cap_m_s2=cap)
    t = np.array(t)
    b = a.accel_bias(t)
    ref = np.maximum(t - onset, 0.0)[:, None] * np.array(rate)
    if cap is not None:
        n = np.linalg.norm(ref, axis=1)
        assert np.all(np.linalg.norm(b, axis=1) <= cap + 1e-9)
        keep = n <= cap
        assert np.allclose(b[keep], ref[keep])
        assert np.allclose(np.cross(b[~keep], ref[~keep]), 0.0, atol=1e-9)  # same direction
    else:
        assert np.allclose(b, ref)
    assert np.all(a.magnitude(t[t <= onset]) == 0)


@settings(max_examples=40, deadline=None)
@given(p0=st.floats(0.0, 1.0, **finite), rate=st.floats(0.0, 0.1, **finite), pmax=st.floats(0.0, 1.0, **finite),
       lo=st.floats(0.0, 20.0, **finite), span=st.floats(0.0, 20.0, **finite), growth=st.floats(0.0, 0.5, **finite),
       cap=st.floats(0.0, 100.0, **finite), seed=st.integers(0, 2**31))
def test_jitter_delays_stay_in_their_envelope(p0, rate, pmax, lo, span, growth, cap, seed):
    j = TimingJitter(onset_s=5.0, probability=p0, probability_rate_per_s=rate, max_probability=pmax,
                     delay_ms=(lo, lo + span), delay_growth_per_s=growth, max_delay_ms=cap)
    t = np.linspace(0.0, 60.0, 3001)
    d = j.draw_delays_s(t, np.random.default_rng(seed))
    assert np.all(d[t < 5.0] == 0) and np.all(d >= 0)
    env = np.minimum((lo + span) * j.delay_scale_at(t), cap) * 1e-3
    assert np.all(d <= env + 1e-12)
    p = j.probability_at(t)
    assert np.all((0 <= p) & (p <= max(p0, pmax) + 1e-12))
