"""Flights shared by the simulator tests (simulated once per session; each takes well under 1 s)."""

from __future__ import annotations

import pytest

from skydrift.attacks import ImuBiasDrift, TimingJitter
from skydrift.sim import simulate

ONSET_S = 8.0


@pytest.fixture(scope="session")
def square_nominal():
    return simulate("square", seed=0, duration_s=20.0)


@pytest.fixture(scope="session")
def hover_nominal():
    return simulate("hover", seed=5, duration_s=16.0)


@pytest.fixture(scope="session")
def hover_bias():
    """Same seed as ``hover_nominal``, accelerometer and gyro bias ramps from ONSET_S."""
    return simulate("hover", attack=ImuBiasDrift(onset_s=ONSET_S, accel_rate_m_s3=(0.2, 0.0, 0.1),
                                                 gyro_rate_rad_s2=(0.0, 0.004, 0.0)), seed=5, duration_s=16.0)


@pytest.fixture(scope="session")
def hover_jitter():
    """Same seed as ``hover_nominal``, strong timing jitter from ONSET_S."""
    return simulate("hover", attack=TimingJitter(onset_s=ONSET_S, probability=0.3), seed=5, duration_s=16.0)
