"""Sensor models: IMU (250 Hz), GPS position/velocity (10 Hz), barometer (50 Hz), heading (10 Hz).

Each sensor reads the true state and adds its errors.  All random errors of a flight are
drawn in one block per sensor from the seeded generator (``SensorErrors.draw``); the
simulation loop reads them as Python lists, so it does no numpy calls per step.

* IMU: white noise per sample and axis, at the level of a real airframe's vibration (the
  values PX4's SIH uses, from Bulka & Nahon 2018: gyro 0.14 / 0.07 / 0.03 rad/s,
  accelerometer 0.5 / 1.7 / 1.4 m/s^2, FRD), plus a bias = turn-on bias + random walk.
* GPS: white noise plus a slow Gauss-Markov drift on position (NED, m); white noise on velocity.
* Barometer: altitude (m, up) with white noise and a slow Gauss-Markov offset.
* Heading: yaw (rad) with white noise, standing in for a calibrated magnetometer.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter


@dataclass(frozen=True)
class SensorParams:
    """Error settings of the simulated sensors (standard deviations unless stated).

    Attributes
    ----------
    gyro_noise_rad_s, accel_noise_m_s2 : tuple of float
        White noise per IMU sample and FRD axis (rad/s, m/s^2).
    gyro_bias_init_rad_s, accel_bias_init_m_s2 : float
        Turn-on bias per axis (rad/s, m/s^2).
    gyro_bias_walk_rad_s2, accel_bias_walk_m_s3 : float
        Bias random-walk density (rad/s per sqrt(s), m/s^2 per sqrt(s)).
    gps_pos_noise_h_m, gps_pos_noise_v_m : float
        GPS position white noise, horizontal / vertical (m).
    gps_pos_drift_m, gps_pos_drift_tau_s : float
        GPS position Gauss-Markov drift (m) and its correlation time (s).
    gps_vel_noise_h_m_s, gps_vel_noise_v_m_s : float
        GPS velocity white noise (m/s).
    baro_noise_m, baro_drift_m, baro_drift_tau_s : float
        Barometric altitude noise (m), slow offset (m) and its correlation time (s).
    heading_noise_rad : float
        Heading (yaw) measurement noise (rad).
    mag_field_ned_gauss : tuple of float
        Earth magnetic field (NED, gauss), only for the HIGHRES_IMU magnetometer fields.
    """

    gyro_noise_rad_s: tuple[float, float, float] = (0.14, 0.07, 0.03)
    accel_noise_m_s2: tuple[float, float, float] = (0.5, 1.7, 1.4)
    gyro_bias_init_rad_s: float = 2.0e-3
    accel_bias_init_m_s2: float = 0.03
    gyro_bias_walk_rad_s2: float = 2.0e-5
    accel_bias_walk_m_s3: float = 2.0e-4
    gps_pos_noise_h_m: float = 0.10
    gps_pos_noise_v_m: float = 0.20
    gps_pos_drift_m: float = 0.03
    gps_pos_drift_tau_s: float = 60.0
    gps_vel_noise_h_m_s: float = 0.05
    gps_vel_noise_v_m_s: float = 0.08
    baro_noise_m: float = 0.14
    baro_drift_m: float = 0.03
    baro_drift_tau_s: float = 100.0
    heading_noise_rad: float = 0.02
    mag_field_ned_gauss: tuple[float, float, float] = (0.21, 0.01, 0.42)

    @classmethod
    def noise_free(cls) -> "SensorParams":
        """Perfect sensors (for tests of the dynamics, estimator and controller)."""
        def zero(k, v):
            if k.endswith("_tau_s") or k == "mag_field_ned_gauss":
                return v
            return (0.0,) * len(v) if isinstance(v, tuple) else 0.0

        return cls(**{k: zero(k, v) for k, v in asdict(cls()).items()})

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        return asdict(self)


def _gauss_markov(rng: np.random.Generator, n: int, dim: int, sigma: float, dt_s: float, tau_s: float) -> NDArray[np.float64]:
    """Stationary first-order Gauss-Markov sequence (n, dim) with std ``sigma``."""
    return _gauss_markov_from(rng.standard_normal((n, dim)), sigma, dt_s, tau_s)


def _gauss_markov_from(e: NDArray[np.float64], sigma: float, dt_s: float, tau_s: float) -> NDArray[np.float64]:
    """Gauss-Markov sequence driven by the unit white noise ``e`` (n, dim); causal, so prefix-stable."""
    n, dim = e.shape
    if sigma <= 0 or n == 0:
        return np.zeros((n, dim))
    a = math.exp(-dt_s / tau_s)
    x0 = e[0] * sigma
    drive = e * sigma * math.sqrt(1.0 - a * a)
    out, _ = lfilter([1.0], [1.0, -a], drive, axis=0, zi=(a * x0)[None, :])
    return out


@dataclass
class SensorErrors:
    """All sensor errors of one flight, indexed by sample number.

    Attributes
    ----------
    accel_bias_frd_m_s2, gyro_bias_frd_rad_s : ndarray (n_imu, 3)
        True IMU biases over time (for checking the estimator).
    imu_accel_add, imu_gyro_add : ndarray (n_imu, 3)
        Bias + white noise added to each IMU sample (m/s^2, rad/s; FRD).
    gps_pos_add, gps_vel_add : ndarray (n_gps, 3)
        Errors of each GPS fix (m, m/s; NED).
    baro_add : ndarray (n_baro,)
        Error of each barometer altitude (m).
    heading_add : ndarray (n_heading,)
        Error of each heading measurement (rad).
    """

    accel_bias_frd_m_s2: NDArray[np.float64]
    gyro_bias_frd_rad_s: NDArray[np.float64]
    imu_accel_add: NDArray[np.float64]
    imu_gyro_add: NDArray[np.float64]
    gps_pos_add: NDArray[np.float64]
    gps_vel_add: NDArray[np.float64]
    baro_add: NDArray[np.float64]
    heading_add: NDArray[np.float64]

    @classmethod
    def draw(
        cls, p: SensorParams, rng: np.random.Generator, n_imu: int, imu_dt_s: float,
        n_gps: int, gps_dt_s: float, n_baro: int, baro_dt_s: float, n_heading: int,
    ) -> "SensorErrors":
        """Draw every error of a flight.

        Each error stream has its own child generator, so a stream's first samples do not depend
        on how long the flight is: a shorter flight sees the beginning of a longer one's errors.
        """
        g = rng.spawn(8)
        gb0 = g[0].standard_normal(3) * p.gyro_bias_init_rad_s
        ab0 = g[1].standard_normal(3) * p.accel_bias_init_m_s2
        gw, aw = g[2].standard_normal((n_imu, 6)), g[3].standard_normal((n_imu, 6))
        gwalk = np.cumsum(gw[:, :3], axis=0) * (p.gyro_bias_walk_rad_s2 * math.sqrt(imu_dt_s))
        awalk = np.cumsum(aw[:, :3], axis=0) * (p.accel_bias_walk_m_s3 * math.sqrt(imu_dt_s))
        gyro_bias = gb0 + gwalk
        accel_bias = ab0 + awalk
        gyro = gyro_bias + gw[:, 3:] * np.asarray(p.gyro_noise_rad_s, dtype=float)
        accel = accel_bias + aw[:, 3:] * np.asarray(p.accel_noise_m_s2, dtype=float)
        sig_p = np.array([p.gps_pos_noise_h_m, p.gps_pos_noise_h_m, p.gps_pos_noise_v_m])
        sig_v = np.array([p.gps_vel_noise_h_m_s, p.gps_vel_noise_h_m_s, p.gps_vel_noise_v_m_s])
        ge = g[4].standard_normal((n_gps, 6))
        gps_pos = ge[:, :3] * sig_p + _gauss_markov(g[5], n_gps, 3, p.gps_pos_drift_m, gps_dt_s, p.gps_pos_drift_tau_s)
        gps_vel = ge[:, 3:] * sig_v
        be = g[6].standard_normal((n_baro, 2))
        baro = be[:, 0] * p.baro_noise_m + _gauss_markov_from(be[:, 1:], p.baro_drift_m, baro_dt_s, p.baro_drift_tau_s)[:, 0]
        heading = g[7].standard_normal(n_heading) * p.heading_noise_rad
        return cls(accel_bias, gyro_bias, accel, gyro, gps_pos, gps_vel, baro, heading)


def pressure_from_altitude_hpa(alt_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """ISA static pressure (hPa) at altitude above mean sea level (m), troposphere."""
    return 1013.25 * (1.0 - 2.25577e-5 * np.asarray(alt_m, dtype=float)) ** 5.25588
