"""The compiled simulator steps compute bit for bit what the same functions compute in the interpreter."""

from __future__ import annotations

import numpy as np
import pytest

from skydrift.sim.controller import CascadeController, mix_kernel, update_kernel
from skydrift.sim.estimator import ComplementaryEstimator, predict_kernel
from skydrift.sim.vehicle import Quadrotor, VehicleParams, advance_kernel

KERNELS = (advance_kernel, predict_kernel, update_kernel, mix_kernel)
compiled = pytest.mark.skipif(not all(hasattr(k, "py_func") for k in KERNELS),
                              reason="NUMBA_DISABLE_JIT=1: the kernels are the plain functions")


@compiled
def test_kernels_are_cached_and_not_fast_math():
    for k in KERNELS:
        assert not k.targetoptions.get("fastmath"), k  # fast-math would reorder and fuse operations
        assert type(k._cache).__name__ == "FunctionCache", k  # compiled once per machine, then loaded


@compiled
def test_physics_step_compiled_equals_interpreted():
    rng = np.random.default_rng(3)
    veh = Quadrotor.hovering(VehicleParams().draw(rng))
    x_jit, x_py = veh.x.copy(), veh.x.copy()
    x_jit[3:6] = x_py[3:6] = (2.0, -1.0, 0.3)  # flying through wind: drag, flapping, body drag
    lag = veh.motor_lag_factors(0.002)
    wind = rng.normal(0.0, 2.0, (400, 3))
    for i in range(100):
        u = rng.uniform(0.3, 0.8, 4)
        a = advance_kernel(x_jit, veh.k, lag, *u, 0.002, wind, 2 * i, 2)
        b = advance_kernel.py_func(x_py, veh.k, lag, *u, 0.002, wind, 2 * i, 2)
        assert a == b
    np.testing.assert_array_equal(x_jit, x_py)
    assert np.abs(x_jit[6:10] - (1.0, 0.0, 0.0, 0.0)).max() > 1e-3  # it did turn: the test exercised the rotation


@compiled
def test_estimator_and_controller_compiled_equal_interpreted():
    rng = np.random.default_rng(4)
    est = ComplementaryEstimator()
    est.set_imu_period(0.004)
    ctrl = CascadeController(dt_s=0.004)
    s_jit, s_py, c_jit, c_py = est.s.copy(), est.s.copy(), ctrl.c.copy(), ctrl.c.copy()
    n = 200
    ref_pos, ref_vel, ref_acc = rng.normal(0, 3, (n, 3)), rng.normal(0, 1, (n, 3)), rng.normal(0, 0.5, (n, 3))
    ref_yaw = rng.uniform(-3.0, 3.0, n)
    for j in range(n):
        imu = (*rng.normal(0, 0.2, 3), *(rng.normal(0, 1.0, 3) + (0.0, 0.0, -9.8)))
        predict_kernel(s_jit, est.p, *imu, 0.004)
        predict_kernel.py_func(s_py, est.p, *imu, 0.004)
        update_kernel(c_jit, ctrl.g, s_jit, ref_pos, ref_vel, ref_acc, ref_yaw, j)
        update_kernel.py_func(c_py, ctrl.g, s_py, ref_pos, ref_vel, ref_acc, ref_yaw, j)
    np.testing.assert_array_equal(s_jit, s_py)
    np.testing.assert_array_equal(c_jit, c_py)
    for _ in range(200):  # the mixer's saturated branches too
        args = (rng.uniform(0, 1.2), *rng.normal(0, 3, 2), rng.normal(0, 1))
        assert mix_kernel(ctrl.g, *args) == mix_kernel.py_func(ctrl.g, *args)


@compiled
def test_without_a_writable_cache_directory_kernels_still_compile(monkeypatch, caplog):
    from numba.core import caching

    from skydrift.sim import jit

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])  # as on a read-only install without a home
    monkeypatch.setattr(jit, "_warned_no_cache", False)

    def twice(x):
        return 2.0 * x

    with caplog.at_level("WARNING", logger="skydrift.sim.jit"):
        k = jit.kernel(twice)
        jit.kernel(twice)
    assert k(1.5) == 3.0 and hasattr(k, "py_func")
    assert sum("no writable numba cache directory" in r.getMessage() for r in caplog.records) == 1
