"""The compiled per-transition kernel (``skydrift.kernel``).

``StabilityDriftDetector.update`` and ``.run`` both call ``kernel.step``, so they agree by
construction; what keeps the kernel honest is an independent reference: the numpy batch
functions calibration uses (``QuadrotorModel.predict``, ``drift.residuals_batch``,
``rolling_mean_segments``, ``consistency.group_residuals``, ``evidence.evidence_batch``,
``sequential.cusum_batch``), written separately and column-wise.  Also: the window's exact
resummation against ``math.fsum``, the plain-Python fallback (``NUMBA_DISABLE_JIT=1``) giving
the compiled numbers, and the module importing nothing from skydrift (numba's cache is checked
against the kernel's own file only, so a compiled function must not depend on another file).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from skydrift import kernel, regime, sequential
from skydrift.consistency import group_residuals
from skydrift.detector import StabilityDriftDetector
from skydrift.drift import residuals_batch, rolling_mean_segments
from skydrift.evidence import evidence_batch
from skydrift.samples import FLAT_FIELDS, SampleArrays
from skydrift.synthetic import model_flight, with_imu

from .flights import K, default_profile, nominal

SRC = Path(kernel.__file__)


@pytest.fixture(scope="module")
def profile():
    return default_profile()


def _flight() -> SampleArrays:
    """An accelerometer ramp, a lost gyro axis, an estimator reset and a segment break."""
    f = nominal(11, 400)
    t = f.t_s - f.t_s[0]
    acc = f.accel_frd_m_s2.copy()
    acc[:, 0] += np.where(t > 2.0, 1.5 * (t - 2.0), 0.0)
    gyr = f.gyro_frd_rad_s.copy()
    gyr[90, 1] = np.nan
    resets = np.zeros(len(f))
    resets[120:] = 1.0
    seg = f.segment.copy()
    seg[200:] += 1
    return replace(f, accel_frd_m_s2=acc, gyro_frd_rad_s=gyr, est_reset_count=resets, segment=seg, dt_s=None)


def test_the_kernel_imports_nothing_from_skydrift():
    text = SRC.read_text()
    found = re.findall(r"^\s*(?:from\s+(\S+)\s+import|import\s+(\S+))", text, re.M)
    modules = {a or b for a, b in found}
    # (under mutation testing the file also imports mutmut's trampoline)
    assert {m for m in modules if not m.startswith("mutmut")} == {"__future__", "math", "numba", "numba.core.cpu", "numpy"}


@pytest.mark.skipif(not hasattr(kernel.run, "targetoptions"), reason="NUMBA_DISABLE_JIT=1: nothing is compiled")
def test_every_compiled_function_runs_without_reference_counting():
    # nothing in the kernel allocates; with numba's refcounting runtime each call would incref and decref
    # every array argument (22 % of the kernel's time, docs/method.md)
    compiled = [f for f in vars(kernel).values() if hasattr(f, "targetoptions") and hasattr(f, "py_func")]
    assert {f.py_func.__name__ for f in compiled} >= {"run", "step", "predict", "residual", "consistency", "gather"}
    assert all(f.targetoptions.get("_nrt") is False for f in compiled)


def test_the_flat_layout_is_the_kernels():
    # the kernel reads the flat state at fixed offsets: pos 0, vel 3, q 6, omega 10, rate sp 13,
    # motors 16, accel 20, gyro 23
    assert FLAT_FIELDS == ("pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "rate_sp_frd_rad_s", "motors",
                           "accel_frd_m_s2", "gyro_frd_rad_s")


def test_batch_equals_the_independent_numpy_pipeline(profile):
    f = _flight()
    det = StabilityDriftDetector(profile)
    res = det.run(f)
    n = len(f)
    valid = np.zeros(n, dtype=bool)
    valid[1:] = (f.segment[1:] == f.segment[:-1]) & (f.dt_s[1:] > 0) & (f.dt_s[1:] <= profile.max_gap_s)
    seg = np.cumsum(~valid)
    # the paper rule: prediction, residual, divergence and its window, column-wise numpy
    pred = det.model.predict(f.slice(0, n - 1), dt_s=f.dt_s[1:], dt_rot_s=f.rotation_dt_s()[1:])
    r = np.full((n, 12), np.nan)
    r[1:] = residuals_batch(f.pos_ned_m[1:], f.vel_ned_m_s[1:], f.q_nb[1:], f.omega_frd_rad_s[1:], pred)
    r[~valid] = np.nan
    np.testing.assert_allclose(res.residuals, r, rtol=1e-9, atol=1e-12, equal_nan=True)
    gsq = profile.divergence_norm().group_squares(r)
    d = np.sqrt(gsq.sum(axis=1))
    np.testing.assert_allclose(res.divergence, d, rtol=1e-12, atol=1e-15, equal_nan=True)
    sd = rolling_mean_segments(d, valid, seg, K)
    np.testing.assert_allclose(res.sd, sd, rtol=1e-9, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(res.group_sd, rolling_mean_segments(gsq, valid, seg, K), rtol=1e-9, atol=1e-12,
                               equal_nan=True)
    # the default rule: group residuals, evidence and CUSUM as calibration computes them
    ev = profile.evidence
    gr = group_residuals(f, profile.model, res.residuals, valid, ev.kinematic_scale_m, ev.specific_force_fit,
                         ev.interval_model, ev.motor_offset)
    trace = evidence_batch(ev, gr, regime.features_batch(f, profile.model.hover_thrust), seg, K)
    assert res.groups == trace.groups and set(res.groups) >= {"specific_force", "angular_rate", "motor_balance", "timing"}
    np.testing.assert_array_equal(res.corrections, gr.corrections)
    assert res.corrections[120] and not res.corrections[119]
    np.testing.assert_allclose(res.group_excess, trace.group_z, rtol=1e-7, atol=1e-9, equal_nan=True)
    # the trace's z holds both statistics per group; the group's excess is the larger one
    assert trace.z.shape == (n, len(trace.groups), 2)
    np.testing.assert_array_equal(np.maximum(trace.z[:, :, 0], trace.z[:, :, 1]), trace.group_z)
    np.testing.assert_allclose(res.excess, trace.excess, rtol=1e-7, atol=1e-9, equal_nan=True)
    dt_c = np.minimum(np.where(valid, f.dt_s, np.nan), sequential.DT_CAP_INTERVALS / profile.sample_rate_hz)
    s = sequential.cusum_batch(trace.excess, dt_c, ev.kappa, seg)
    np.testing.assert_allclose(res.statistic, s, rtol=1e-7, atol=1e-9)
    assert np.nanmax(res.excess) > ev.kappa  # the ramp is seen: the comparison covers a moving statistic


def test_a_group_the_flight_lacks_is_reported_absent_and_neutral_in_both_faces(profile):
    f = replace(_flight(), gyro_frd_rad_s=np.full((400, 3), np.nan))
    det = StabilityDriftDetector(profile)
    res = det.run(f)
    assert res.absent_groups == ("angular_rate",) and res.groups == profile.evidence.group_names
    assert res.group_excess.shape == (len(f), len(profile.evidence.groups))
    for s in f:
        det.update(s)
    assert det.absent_groups == res.absent_groups
    j = profile.evidence.group_names.index("angular_rate")
    gz = det.group_excess
    np.testing.assert_allclose(gz, res.group_excess[-1], rtol=1e-12)  # the same numbers
    # zero residuals: the group's energy is at its floor, far below its nominal mean
    assert gz[j] < 0


def test_a_stream_that_starts_late_is_scored_from_then_on_in_both_faces(profile):
    """The gyroscope is missing for the first 60 % of the flight, then present: the batch face scores
    it where it is (as the streaming face must), and both report it absent by the same count."""
    f = _flight()
    gyro = f.gyro_frd_rad_s.copy()
    gyro[: int(0.6 * len(f))] = np.nan
    f = replace(f, gyro_frd_rad_s=gyro)
    det = StabilityDriftDetector(profile)
    res = det.run(f)
    streamed = []
    for s in f:
        det.update(s)
        streamed.append(det.group_excess or [np.nan] * len(profile.evidence.groups))
    j = profile.evidence.group_names.index("angular_rate")
    np.testing.assert_allclose(np.array(streamed)[:, j], res.group_excess[:, j], rtol=1e-9, equal_nan=True)
    late = res.group_excess[int(0.6 * len(f)) + profile.window_samples:, j]
    assert np.isfinite(late).all() and (late > res.group_excess[int(0.6 * len(f)) - 1, j]).all()  # scored, not floored
    assert res.absent_groups == det.absent_groups == ("angular_rate",)


def test_streaming_and_batch_are_the_same_numbers(profile):
    f = _flight()
    det = StabilityDriftDetector(profile)
    res = det.run(f)
    got = {"divergence": [], "sd": [], "statistic": [], "excess": []}
    for s in f:
        det.update(s)
        for k in got:
            got[k].append(getattr(det, k))
    for k, v in got.items():
        np.testing.assert_array_equal(np.asarray(v), getattr(res, k), err_msg=k)


@pytest.mark.parametrize("seed", range(5))
def test_the_window_resummation_is_fsums_correctly_rounded_sum(seed):
    rng = np.random.default_rng(seed)
    k, width = 97, 6
    buf = np.column_stack([
        rng.normal(size=k),                                   # mixed signs
        rng.normal(size=k) ** 2 * 1e-8,                       # tiny squares
        np.r_[1e16, 1.0, -1e16, rng.normal(size=k - 3)],      # catastrophic cancellation
        rng.normal(size=k) * 10.0 ** rng.integers(-12, 12, size=k),  # wide range of magnitudes
        np.full(k, 0.1),                                      # one value repeated
        np.r_[1.0, np.full(k - 1, 2.0 ** -53)],               # half-ulp increments: rounding ties
    ])
    sums = np.zeros(width + 1)
    kernel.window_sums(buf, width, sums, np.zeros(k + 1))
    assert sums[:width].tolist() == [math.fsum(buf[:, c]) for c in range(width)]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(st.floats(min_value=-1e290, max_value=1e290, allow_nan=False, allow_infinity=False)
                         | st.sampled_from([0.0, 1.0, -1.0, 2.0 ** -53, -(2.0 ** -53), 1e16, -1e16, 0.1]),
                         min_size=3, max_size=3), min_size=1, max_size=60))
def test_the_window_resummation_is_fsum_on_any_window(rows):
    """Whatever the window holds -- ties, cancellation, magnitudes 1e-300..1e290 -- each column's sum is
    fsum's: the double-double sum where its error bound proves the rounding, the exact sum elsewhere."""
    buf = np.array(rows, dtype=float)
    k, width = buf.shape
    sums = np.zeros(width + 1)
    kernel.window_sums(buf, width, sums, np.full(k + 1, np.nan))
    assert sums[:width].tolist() == [math.fsum(buf[:, c]) for c in range(width)]


@settings(max_examples=500, deadline=None)
@given(st.floats(min_value=0.0, max_value=math.pi), st.integers(min_value=0, max_value=8))
def test_the_rotation_angle_factor_is_atan2s_to_the_last_bits(angle_rad, decades):
    """theta / sin(theta/2) of a unit quaternion, from atan's series for the small one-step rotations
    and from atan2 above: within 4 ulp of 2 atan2(s, w) / s at every angle, the series' limit included."""
    angle_rad *= 10.0 ** -decades  # small angles as often as large ones
    s, w = math.sin(angle_rad / 2), math.cos(angle_rad / 2)
    got = kernel.rotation_angle_over_sin_half(s, w)
    want = 2.0 * math.atan2(s, w) / s if s > 0 else 2.0
    assert abs(got - want) <= 4 * math.ulp(want)


def test_the_rotation_angle_factor_switches_to_atan2_above_the_series_range():
    x = kernel.SERIES_MAX_TAN_HALF
    for tan_half in (0.5 * x, x, 1.5 * x, 0.3, 1.0, 1e3):
        w = 1.0 / math.sqrt(1.0 + tan_half * tan_half)
        s = tan_half * w
        assert abs(kernel.rotation_angle_over_sin_half(s, w) - 2.0 * math.atan2(s, w) / s) <= 4 * math.ulp(2.0)
    assert kernel.rotation_angle_over_sin_half(0.0, 1.0) == 2.0


def test_the_window_recomputes_its_sums_every_k_pushes():
    k = 4
    buf = np.zeros((k, 1))
    sums, counters = np.zeros(2), np.zeros(3, dtype=np.int64)
    vals = [1e16, 1.0, -1e16, 3.0, 5.0, 7.0, 11.0, 13.0]
    for i, v in enumerate(vals):
        kernel.window_push(buf, sums, counters, np.array([v]), 1, np.zeros(2 + k + 1))
        if i == k - 1:  # (1e16 + 1 - 1e16 + 3) in floating point is 2 or 4; exact: 4
            assert sums[0] == 4.0 and counters[kernel.S_SINCE] == 0
    assert sums[0] == 36.0 and counters[kernel.S_N] == k and counters[kernel.S_I] == 0


_FALLBACK = """
import json, sys
import numpy as np
from skydrift.detector import StabilityDriftDetector
from skydrift.profile import VehicleProfile
from skydrift.synthetic import model_flight, with_imu
profile = VehicleProfile.load(sys.argv[1])
f = with_imu(model_flight(120, seed=5, noise_scale=0.003, rate_model="motors"), seed=5)
res = StabilityDriftDetector(profile).run(f)
print(json.dumps({k: np.asarray(getattr(res, k)).tolist() for k in ("divergence", "sd", "excess", "statistic")}))
"""


def test_the_plain_python_fallback_gives_the_compiled_numbers(profile, tmp_path):
    path = tmp_path / "profile.json"
    profile.save(path)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(SRC.parents[1]))
    out = subprocess.run([sys.executable, "-c", _FALLBACK, str(path)], env=env, capture_output=True, text=True,
                         timeout=300, check=True)
    plain = json.loads(out.stdout.replace("NaN", "null"))
    f = with_imu(model_flight(120, seed=5, noise_scale=0.003, rate_model="motors"), seed=5)
    res = StabilityDriftDetector(type(profile).load(path)).run(f)
    for k, v in plain.items():
        np.testing.assert_array_equal(np.array(v, dtype=float), getattr(res, k), err_msg=k)


@pytest.mark.parametrize("seed", range(5))
def test_exact_sum_is_fsum(seed):
    rng = np.random.default_rng(seed)
    x = np.r_[1e16, 1.0, -1e16, rng.normal(size=50) * 10.0 ** rng.integers(-20, 20, size=50), 2.0 ** -53, 1.0]
    rng.shuffle(x)
    assert kernel.exact_sum(x, np.empty(x.size + 1)) == math.fsum(x)


def test_the_timing_bin_rounds_half_to_even_as_python_and_numpy():
    from skydrift.timing import IntervalModel

    im = IntervalModel(bin_s=1.0, max_interval_s=10.0, log_prob=tuple(-1.0 - 0.1 * b for b in range(11)))
    for dt in (0.5, 1.5, 2.5, 3.5, 2.4999, 2.5001, 3.0):
        assert im.surprise(dt) == -im.log_prob[round(dt)] == im.surprise_batch(np.array([dt]))[0]
