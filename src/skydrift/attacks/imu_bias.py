"""IMU bias drift: a slowly growing offset added to the accelerometer and/or gyroscope samples.

From ``onset_s`` the bias grows linearly, ``b(t) = rate * (t - onset)`` per axis (FRD), until
an optional cap on its norm.  It is injected into the IMU samples *the estimator receives*
(as a compromised sensor driver would), so it reaches control only through the estimate.
Each sample looks normal; what the attack changes is the estimator's view of the motion.

Defaults: accelerometer, body x, 0.12 m/s^2 per s, no cap (the PX4 SITL reference run used
0.15).  With the built-in estimator this is absorbed as a slowly growing attitude error:
stability drift sees it early, while the vehicle still tracks its path; the true tracking
error exceeds 0.5 m about 30-40 s after onset (see docs/simulator.md for measured times).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import Fault


GYRO_RATE_RAD_S2 = 0.005
"""A gyroscope ramp (rad/s per s) comparable to the default accelerometer one: the estimator's
0.15 rad/s bias limit is reached 30 s after onset, the error exceeds 0.5 m ~35-40 s after."""


@dataclass(frozen=True)
class ImuBiasDrift(Fault):
    """Linear IMU bias ramp from ``onset_s`` (telemetry/mission time, s).

    Parameters
    ----------
    onset_s : float
        Attack start (s since the start of the mission / telemetry).
    accel_rate_m_s3 : tuple of float
        Accelerometer bias growth per FRD axis (m/s^2 per s).
    gyro_rate_rad_s2 : tuple of float
        Gyroscope bias growth per FRD axis (rad/s per s).
    accel_cap_m_s2 : float or None
        Maximum norm of the accelerometer bias (m/s^2); None = unbounded.
    gyro_cap_rad_s : float or None
        Maximum norm of the gyroscope bias (rad/s); None = unbounded.
    """

    onset_s: float = 20.0
    accel_rate_m_s3: tuple[float, float, float] = (0.12, 0.0, 0.0)
    gyro_rate_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_cap_m_s2: float | None = None
    gyro_cap_rad_s: float | None = None

    kind = "imu_bias"
    magnitude_unit = "bias norm: m/s^2 (accelerometer) + rad/s (gyroscope)"

    def __post_init__(self) -> None:
        object.__setattr__(self, "accel_rate_m_s3", tuple(float(v) for v in self.accel_rate_m_s3))
        object.__setattr__(self, "gyro_rate_rad_s2", tuple(float(v) for v in self.gyro_rate_rad_s2))
        if len(self.accel_rate_m_s3) != 3 or len(self.gyro_rate_rad_s2) != 3:
            raise ValueError("accel_rate_m_s3 and gyro_rate_rad_s2 need 3 components (FRD)")
        vals = (self.onset_s, *self.accel_rate_m_s3, *self.gyro_rate_rad_s2)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"ImuBiasDrift parameters must be finite: {self}")
        for cap in (self.accel_cap_m_s2, self.gyro_cap_rad_s):
            if cap is not None and not (cap >= 0):
                raise ValueError(f"caps must be >= 0 or None, got {cap}")

    @staticmethod
    def _ramp(t_s: ArrayLike, onset_s: float, rate, cap) -> NDArray[np.float64]:
        t = np.asarray(t_s, dtype=float)
        b = np.maximum(t - onset_s, 0.0)[:, None] * np.asarray(rate, dtype=float)[None, :]
        if cap is not None:
            n = np.linalg.norm(b, axis=1, keepdims=True)
            b = np.where(n > cap, b * (cap / np.where(n > 0, n, 1.0)), b)
        return b

    def accel_bias(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Injected accelerometer bias (N, 3), FRD, m/s^2, at times ``t_s``."""
        return self._ramp(t_s, self.onset_s, self.accel_rate_m_s3, self.accel_cap_m_s2)

    def gyro_bias(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Injected gyroscope bias (N, 3), FRD, rad/s, at times ``t_s``."""
        return self._ramp(t_s, self.onset_s, self.gyro_rate_rad_s2, self.gyro_cap_rad_s)

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Attack magnitude (N,): |accel bias| (m/s^2) + |gyro bias| (rad/s); 0 before onset."""
        return np.linalg.norm(self.accel_bias(t_s), axis=1) + np.linalg.norm(self.gyro_bias(t_s), axis=1)

