"""The small default-rule flights and profile that the kernel, streaming and tiering tests share.

Nominal flights of the detector's own model (``synthetic.model_flight``, motors rate model, a
little noise, interval jitter and an attitude stamp offset) with an IMU stream, and a profile
calibrated on three of them with a 10-sample window and the motor-balance group: every path of
the kernel runs, and each run costs milliseconds (also as plain Python under mutation testing).
"""

from __future__ import annotations

from skydrift.calibration import calibrate
from skydrift.consistency import DEFAULT_GROUPS
from skydrift.profile import VehicleProfile
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight, with_imu

K = 10
"""Window of the shared profile (samples)."""


def nominal(seed: int, n: int = 300) -> SampleArrays:
    """A nominal flight of ``n`` samples with an IMU stream."""
    f = model_flight(n, seed=seed, noise_scale=0.003, dt_jitter_s=0.002, rate_model="motors", att_offset_s=0.004)
    return with_imu(f, seed=seed)


def default_profile() -> VehicleProfile:
    """The default rule calibrated on ``nominal`` seeds 0-2, motor balance included."""
    return calibrate([nominal(s) for s in range(3)], window_samples=K, rate_model="motors",
                     groups=DEFAULT_GROUPS + ("motor_balance",))
