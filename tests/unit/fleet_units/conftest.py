"""A calibrated profile for the fleet unit tests (a model flight, as the monitor tests use)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def profile():
    from skydrift.calibration import calibrate
    from skydrift.synthetic import model_flight

    return calibrate([model_flight(n=1500, dt_s=0.02, seed=3, noise_scale=0.002)], window_s=1.0)
