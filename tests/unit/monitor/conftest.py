"""Fixtures for the live-monitor tests: a calibrated profile, nominal and drifting flights."""

from __future__ import annotations

import numpy as np
import pytest

from skydrift.samples import SampleArrays


@pytest.fixture(scope="session")
def nominal_flight() -> SampleArrays:
    from skydrift.synthetic import model_flight

    return model_flight(n=1500, dt_s=0.02, seed=3, noise_scale=0.002)


@pytest.fixture(scope="session")
def profile(nominal_flight):
    from skydrift.calibration import calibrate

    return calibrate([nominal_flight], window_s=1.0)


@pytest.fixture(scope="session")
def drift_flight() -> SampleArrays:
    """A model flight whose reported attitude rate gets a growing bias after 10 s (a gyro-bias-like drift)."""
    from dataclasses import replace

    from skydrift.synthetic import model_flight

    f = model_flight(n=1500, dt_s=0.02, seed=4, noise_scale=0.002)
    bias = np.clip(f.t_s - 10.0, 0.0, None)[:, None] * np.array([0.02, 0.0, 0.0])
    return replace(f, omega_frd_rad_s=f.omega_frd_rad_s + bias)


@pytest.fixture(scope="session")
def short_drift_flight() -> SampleArrays:
    """14 s; the reported body rate gets a growing bias from 4 s (short enough to stream in a test)."""
    from dataclasses import replace

    from skydrift.synthetic import model_flight

    f = model_flight(n=700, dt_s=0.02, seed=5, noise_scale=0.002)
    bias = np.clip(f.t_s - 4.0, 0.0, None)[:, None] * np.array([0.0, 0.03, 0.0])
    return replace(f, omega_frd_rad_s=f.omega_frd_rad_s + bias)
