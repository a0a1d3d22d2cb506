"""Property tests of the stability-drift computation, numpy as the reference."""

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.drift import RollingMean, rolling_mean_segments, threshold_value
from skydrift.model import ModelParams
from skydrift.profile import VehicleProfile
from skydrift.synthetic import model_flight

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
PROFILE = calibrate([model_flight(800, seed=s, noise_scale=0.003) for s in range(2)], window_samples=25)


@given(values=st.lists(finite, min_size=1, max_size=300), k=st.integers(1, 40))
@settings(max_examples=150, deadline=None)
def test_windowed_mean_equals_numpy_mean_of_last_k(values, k):
    rm = RollingMean(k)
    for i, v in enumerate(values):
        rm.update(v)
        if i + 1 >= k:
            assert np.isclose(rm.value, np.mean(values[i + 1 - k : i + 1]), rtol=1e-9, atol=1e-9)
        else:
            assert np.isnan(rm.value)


def _streamed(rows, valid, segment, k, width=1):
    """The streaming reference of ``rolling_mean_segments``: for each row i, (i, the RollingMean after
    it) where valid, (i, None) where not; a new segment resets the window."""
    rm = RollingMean(k, width=width)
    prev = None
    for i, row in enumerate(rows):
        if prev is not None and segment[i] != prev:
            rm.reset()
        prev = segment[i]
        if valid[i]:
            rm.update(row)
            yield i, rm
        else:
            yield i, None


@given(
    values=arrays(np.float64, st.integers(1, 200), elements=finite),
    k=st.integers(1, 30),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=100, deadline=None)
def test_batch_window_equals_streaming_window_with_segments(values, k, seed):
    rng = np.random.default_rng(seed)
    valid = rng.random(values.size) > 0.1
    segment = np.cumsum(rng.random(values.size) < 0.02)
    batch = rolling_mean_segments(values, valid, segment, k)
    for i, window in _streamed(values.tolist(), valid, segment, k):
        if window is None:
            assert np.isnan(batch[i])
        else:
            assert np.isclose(batch[i], window.value, rtol=1e-9, atol=1e-9, equal_nan=True)


@given(
    values=arrays(np.float64, st.integers(1, 200), elements=finite),
    k=st.integers(1, 30),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=100, deadline=None)
def test_batch_window_equals_streaming_window_when_only_segment_starts_are_invalid(values, k, seed):
    # the detector's pattern (an invalid transition opens a segment): the running sum is taken in place
    rng = np.random.default_rng(seed)
    segment = np.cumsum(rng.random(values.size) < 0.05)
    starts = np.r_[True, segment[1:] != segment[:-1]]
    valid = ~starts | (rng.random(values.size) < 0.3)
    cols = np.asfortranarray(np.column_stack((values, -2.0 * values)))
    cols[~valid] = np.nan
    batch = rolling_mean_segments(cols.copy(order="F"), valid, segment, k, overwrite_values=True)
    np.testing.assert_array_equal(batch, rolling_mean_segments(cols, valid, segment, k))
    for i, window in _streamed(cols.tolist(), valid, segment, k, width=2):
        if window is None:
            assert np.isnan(batch[i]).all()
        else:
            np.testing.assert_allclose(batch[i], window.values, rtol=1e-9, atol=1e-9, equal_nan=True)


@given(seed=st.integers(0, 10_000), jitter=st.floats(0.0, 0.008), gap_at=st.integers(50, 250))
@settings(max_examples=20, deadline=None)
def test_streaming_equals_batch(seed, jitter, gap_at):
    f = model_flight(300, seed=seed, noise_scale=0.003, dt_jitter_s=jitter, att_offset_s=0.006)
    seg = f.segment.copy()
    seg[gap_at:] += 1  # a gap in the middle
    f = replace(f, segment=seg, dt_s=None)
    det = StabilityDriftDetector(replace(PROFILE, min_duration_s=0.1, rearm_s=0.5, alpha=0.5))
    res = det.run(f)
    sd, dv, events = [], [], []
    for s in f:
        ev = det.update(s)
        sd.append(det.sd)
        dv.append(det.divergence)
        if ev is not None:
            events.append(ev)
    np.testing.assert_allclose(sd, res.sd, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(dv, res.divergence, rtol=1e-9, atol=1e-12)
    assert [e.t_s for e in events] == [e.t_s for e in res.warnings]
    assert [e.dominant for e in events] == [e.dominant for e in res.warnings]


@given(seed=st.integers(0, 10_000), rate_model=st.sampled_from(["setpoint", "motors", "hold"]), jitter=st.floats(0, 0.01),
       att_offset=st.sampled_from([0.0, 0.008]))
@settings(max_examples=20, deadline=None)
def test_model_generated_trajectory_has_zero_divergence(seed, rate_model, jitter, att_offset):
    params = replace(ModelParams.preset("x500"), rate_model=rate_model, drag_xy_per_s=0.2, drag_z_per_s=0.4)
    f = model_flight(200, seed=seed, params=params, rate_model=rate_model, dt_jitter_s=jitter, att_offset_s=att_offset)
    prof = replace(PROFILE, model=params, norm="plain", max_gap_s=1.0)
    res = StabilityDriftDetector(prof, check_rate=False).run(f)
    assert np.nanmax(res.divergence) < 1e-9
    det = StabilityDriftDetector(prof, check_rate=False)
    for s in f:
        det.update(s)
        assert not det.divergence > 1e-9


@given(mu=st.floats(0, 10), sigma=st.floats(0, 10), a1=st.floats(0, 5), a2=st.floats(0, 5))
def test_threshold_grows_with_alpha(mu, sigma, a1, a2):
    lo, hi = sorted((a1, a2))
    assert threshold_value(mu, sigma, lo) <= threshold_value(mu, sigma, hi)
    assert PROFILE.with_alpha(lo).threshold <= PROFILE.with_alpha(hi).threshold


@given(alpha=st.floats(1e-3, 10), k=st.integers(1, 500), mu=st.floats(1e-6, 1e3), rate=st.floats(1, 1000),
       norm=st.sampled_from(["plain", "normalized"]))
@settings(max_examples=50)
def test_profile_roundtrips_through_json(tmp_path_factory, alpha, k, mu, rate, norm):
    # the gap limit stays the same multiple of the sample interval (a profile's gap limit below its
    # interval is refused: every interval would be a gap)
    gap = PROFILE.max_gap_s * PROFILE.sample_rate_hz / rate
    p = replace(PROFILE, alpha=alpha, window_samples=k, window_s=k / rate, mu_sd=mu, sample_rate_hz=rate, norm=norm,
                max_gap_s=gap)
    path = tmp_path_factory.mktemp("prof") / "p.json"
    p.save(path)
    assert VehicleProfile.load(path) == p


@given(chunk=st.integers(2, 120), seed=st.integers(0, 1000))
@settings(max_examples=15, deadline=None)
def test_batch_chunking_does_not_change_the_numbers(chunk, seed):
    import skydrift.detector as detector_module

    f = model_flight(400, seed=seed, noise_scale=0.003, att_offset_s=0.004)
    det = StabilityDriftDetector(PROFILE)
    ref = det.run(f)
    old = detector_module.BATCH_CHUNK
    try:
        detector_module.BATCH_CHUNK = chunk
        res = det.run(f)
    finally:
        detector_module.BATCH_CHUNK = old
    np.testing.assert_array_equal(res.divergence, ref.divergence)
    np.testing.assert_array_equal(res.residuals, ref.residuals)
    np.testing.assert_allclose(res.sd, ref.sd, rtol=1e-12, atol=0)
