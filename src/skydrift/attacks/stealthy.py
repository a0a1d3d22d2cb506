"""Threshold-aware IMU bias attacker: as much bias as the detector lets pass without a warning.

The attacker knows the vehicle profile (``skydrift.profile.VehicleProfile``) and runs the
default detector (``skydrift.detector.StabilityDriftDetector``) on the telemetry the vehicle
sends, one sample at a time, as an insider would.  From ``onset_s`` it grows an IMU bias
along ``direction`` (accelerometer, FRD) with a rate set by how close the detector's
decision statistic is to its alarm level: the detector's ``alarm_ratio`` (decision statistic
/ alarm level; >= 1 means the warning condition holds), or ``sd / threshold`` for a
detector without it.  The estimator absorbs a constant bias, so what the detector sees is
the bias *changing*: the attacker steers the growth rate, never reverses it (a decreasing
bias would be seen as much).  Rate law, with the ratio extrapolated over the detector's
window (its average lags): ``rate = max_rate * clip((target - ratio_pred) / band, 0, 1)``,
``ratio_pred = ratio + window_s * d(ratio)/dt`` (slope low-passed over one window).  While the
ratio is undefined (window filling, a gap) the bias holds.  The bias reaches the estimator
like ``ImuBiasDrift``'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..detector import StabilityDriftDetector
from ..profile import VehicleProfile
from .base import Fault, check_finite


@dataclass(frozen=True)
class StealthyBias(Fault):
    """Closed-loop accelerometer bias that keeps the detector just below its alarm level.

    Parameters
    ----------
    profile : str
        Path of the vehicle profile (JSON) the attacker's copy of the detector uses.
    onset_s : float
        Attack start (s).
    direction : tuple of float
        Bias direction, FRD (normalized internally).
    max_rate_m_s3 : float
        Largest bias growth (m/s^2 per s).
    target_ratio : float
        Alarm ratio the attacker aims at (< 1: below the alarm level).
    band : float
        Ratio distance below the target over which the rate goes from max to 0.
    sensor : {"accel", "gyro"}
        Which IMU sensor carries the bias (gyro: rad/s, rate in rad/s per s).
    """

    profile: str = ""
    onset_s: float = 20.0
    direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    max_rate_m_s3: float = 0.12
    target_ratio: float = 0.97
    band: float = 0.05
    sensor: str = "accel"

    kind = "stealthy"
    magnitude_unit = "bias norm: m/s^2 (accelerometer) or rad/s (gyroscope)"

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", tuple(float(v) for v in self.direction))
        if len(self.direction) != 3:
            raise ValueError("direction needs 3 components (FRD)")
        check_finite(self, self.onset_s, *self.direction, self.max_rate_m_s3, self.target_ratio, self.band)
        if not any(self.direction):
            raise ValueError("direction must not be zero")
        if self.max_rate_m_s3 < 0 or self.band <= 0 or self.target_ratio <= 0:
            raise ValueError("max_rate_m_s3 must be >= 0, band and target_ratio > 0")
        if self.sensor not in ("accel", "gyro"):
            raise ValueError(f"sensor must be 'accel' or 'gyro', got {self.sensor!r}")
        if not self.profile:
            raise ValueError("the stealthy attacker needs a vehicle profile (profile=PATH, e.g. from skydrift calibrate)")
        VehicleProfile.load(self.profile)  # a missing or broken profile fails here, before any flight

    def runtime(self) -> "StealthyRuntime":
        return StealthyRuntime(self, VehicleProfile.load(self.profile))

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Not known before the flight (the bias depends on the detector): NaN; the flight's
        ``attack_magnitude`` carries the bias actually applied."""
        return np.full(np.asarray(t_s).shape[0], np.nan)


class StealthyRuntime:
    """One flight's attacker state: ``observe(sample)`` per telemetry sample, then read the bias.

    Attributes
    ----------
    accel_bias, gyro_bias : tuple of float
        Bias to add to the IMU samples from now on (FRD, m/s^2 / rad/s).
    magnitude : float
        Current bias norm.
    ratio : float
        Last alarm ratio seen (NaN while undefined).
    max_ratio : float
        Largest alarm ratio seen after onset.
    n_warnings : int
        Warnings the attacker's detector raised (0 = stayed hidden).
    """

    def __init__(self, attack: StealthyBias, profile: VehicleProfile) -> None:
        self.attack = attack
        self.detector = StabilityDriftDetector(profile)
        d = np.asarray(attack.direction, dtype=float)
        self._dir = tuple((d / np.linalg.norm(d)).tolist())
        self.magnitude = 0.0
        self.ratio = math.nan
        self.max_ratio = 0.0
        self.n_warnings = 0
        self._t_last: float | None = None
        self._window_s = float(profile.window_s)
        self._slope = 0.0
        self._ratio_prev = math.nan
        self.accel_bias = (0.0, 0.0, 0.0)
        self.gyro_bias = (0.0, 0.0, 0.0)

    def alarm_ratio(self) -> float:
        """The detector's statistic relative to its alarm level (NaN while undefined)."""
        det = self.detector
        r = getattr(det, "alarm_ratio", None)
        if r is None:
            thr = det.threshold
            r = det.sd / thr if thr > 0 else math.nan
        return float(r)

    def observe(self, sample) -> None:
        """Feed one telemetry sample to the attacker's detector and adapt the bias."""
        if self.detector.update(sample) is not None:
            self.n_warnings += 1
        a = self.attack
        ratio = self.alarm_ratio()
        self.ratio = ratio
        t = float(sample.t_s)
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        prev, self._ratio_prev = self._ratio_prev, ratio
        if math.isfinite(prev) and math.isfinite(ratio) and dt > 0:
            k = min(1.0, dt / self._window_s)
            self._slope += k * ((ratio - prev) / dt - self._slope)
        if t < a.onset_s or not math.isfinite(ratio):
            return
        self.max_ratio = max(self.max_ratio, ratio)
        x = (a.target_ratio - (ratio + self._window_s * self._slope)) / a.band
        rate = a.max_rate_m_s3 * (1.0 if x > 1.0 else (-1.0 if x < -1.0 else x))
        self.magnitude = max(0.0, self.magnitude + rate * dt)
        b = tuple(self.magnitude * c for c in self._dir)
        if a.sensor == "accel":
            self.accel_bias = b
        else:
            self.gyro_bias = b

    def summary(self) -> dict:
        """Plain-JSON outcome for the flight's metadata."""
        return {"final_bias": self.magnitude, "max_alarm_ratio": self.max_ratio, "n_warnings": self.n_warnings}
