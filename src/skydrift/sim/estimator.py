"""State estimator the controller flies on: IMU strapdown + GPS/baro/heading complementary filter.

Like PX4's EKF2 it propagates position, velocity and attitude with the (bias-corrected)
IMU at 250 Hz and corrects them with the aiding sensors; unlike EKF2 the gains are
fixed (a well-tuned complementary filter), which keeps it fast and transparent.

Propagation (each IMU sample, ``dt``): ``w = gyro - b_g``, ``q <- q (x) exp(w dt)``,
``f = accel - b_a``, ``a = R(q) f + g e_z``, ``p <- p + v dt + a dt^2/2``, ``v <- v + a dt``.

Corrections (innovation ``y = measurement - estimate``, gains per second):

* GPS (10 Hz): ``p_xy += K_p y_p dt``, ``v += (K_v y_v + K_vp y_p) dt``; the velocity innovation
  also rotates the attitude so that the measured specific force ``f_n = R f`` turns towards
  ``f_n + K_tilt y_v`` (rotation ``phi = dt K_tilt (f_n x y_v) / |f_n|^2``, NED), and drives the
  biases: ``b_g -= K_bg R^T phi``, ``b_a -= K_ba R^T y_v dt``.
* Barometer (50 Hz): vertical position and velocity.
* Heading (10 Hz): rotation about NED z, and the gyro bias through the same rule.

Bias estimates are clipped to ``accel_bias_limit_m_s2`` and ``gyro_bias_limit_rad_s`` (as
EKF2's learning limits): what exceeds them is absorbed as attitude / velocity error, which
is how an IMU bias attack eventually corrupts control.  As EKF2, a measurement whose
innovation test ratio ``y^2 / (gate^2 S)`` exceeds 1 is rejected; when GPS has been rejected
for ``reset_timeout_s`` the position and velocity are reset to it.  ``S`` is the sum of the
measurement variance that PX4 assumes (EKF2_GPS_V_NOISE etc.) and a fixed state variance.
The test ratios are what ESTIMATOR_STATUS reports (vel, pos_horiz, pos_vert, mag; hagl and
tas are 0: no range finder, no airspeed sensor), ``flags`` its status bits (PX4 SIH in a
nominal flight reports 895; a rejected GPS fix sets GPS_GLITCH, a bias estimate at its
learning limit ACCEL_ERROR) and ``reset_count`` counts the state resets (as ULog's
vehicle_local_position reset counters).

The published body rate ``wx..wz`` is the bias-corrected gyro through PX4's gyro low-pass
(IMU_GYRO_CUTOFF, a second-order Butterworth; ``vehicle_angular_velocity``, what
ATTITUDE.rollspeed and the rate controller see); the attitude integrates the unfiltered rate.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from scipy.signal import butter

from ..frames import GRAVITY_M_S2

FLAGS_NOMINAL = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512
"""ESTIMATOR_STATUS.flags of a healthy solution: attitude, velocity h/v, position h rel/abs, v abs, v agl,
predicted position h rel/abs (895, what PX4 SIH reports)."""
FLAG_GPS_GLITCH = 1024
FLAG_ACCEL_ERROR = 2048

RATIO_NAMES = ("vel_ratio", "pos_horiz_ratio", "pos_vert_ratio", "mag_ratio", "hagl_ratio", "tas_ratio")
"""ESTIMATOR_STATUS test-ratio fields, in order; no range finder or airspeed sensor: the last two stay 0."""


@dataclass(frozen=True)
class EstimatorParams:
    """Gains (1/s), limits and innovation gates of the complementary filter.

    Attributes
    ----------
    k_pos, k_vel, k_vel_pos : float
        GPS position -> position, GPS velocity -> velocity, GPS position -> velocity (1/s, 1/s, 1/s^2).
    k_tilt : float
        Velocity innovation -> attitude (1/s).
    k_gyro_bias, k_accel_bias : float
        Bias learning gains (1/s).
    k_baro_pos, k_baro_vel : float
        Barometer -> vertical position (1/s) and velocity (1/s^2).
    k_heading : float
        Heading innovation -> yaw (1/s).
    accel_bias_limit_m_s2, gyro_bias_limit_rad_s : float
        Limits of the bias estimates (per axis).
    gate_vel, gate_pos, gate_baro, gate_heading : float
        Innovation gates in standard deviations (EKF2_GPS_V_GATE, _P_GATE, BARO_GATE, HDG_GATE).
    var_vel_m2_s2, var_pos_m2, var_baro_m2, var_heading_rad2 : float
        Innovation variances S used for the test ratios (PX4 noise parameters + state variance).
    reset_timeout_s : float
        GPS rejected this long -> position/velocity reset to GPS (s).
    gyro_cutoff_hz : float
        Low-pass of the published / controlled body rate [IMU_GYRO_CUTOFF]; 0 = none.
    """

    k_pos: float = 1.0
    k_vel: float = 2.0
    k_vel_pos: float = 0.5
    k_tilt: float = 1.0
    k_gyro_bias: float = 0.5
    k_accel_bias: float = 0.1
    k_baro_pos: float = 1.0
    k_baro_vel: float = 0.4
    k_heading: float = 0.5
    accel_bias_limit_m_s2: float = 0.4
    gyro_bias_limit_rad_s: float = 0.15
    gate_vel: float = 5.0
    gate_pos: float = 5.0
    gate_baro: float = 5.0
    gate_heading: float = 2.6
    var_vel_m2_s2: float = 0.3**2 + 0.05**2
    var_pos_m2: float = 0.5**2 + 0.1**2
    var_baro_m2: float = 2.0**2 + 0.1**2
    var_heading_rad2: float = 0.3**2 + 0.02**2
    reset_timeout_s: float = 5.0
    gyro_cutoff_hz: float = 40.0

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        return asdict(self)


class ComplementaryEstimator:
    """Streaming estimator: ``predict`` per IMU sample, ``fuse_*`` per aiding measurement.

    Readable attributes: ``px..pz``, ``vx..vz`` (NED), ``qw..qz`` (body->NED), ``wx..wz``
    (bias-corrected body rate, FRD), ``bgx..bgz``, ``bax..baz`` (bias estimates, FRD),
    the last innovations ``y_vel``, ``y_pos`` and ``ratios`` (dict of test ratios), and the
    counters ``n_rejected`` (per kind) and ``n_resets``.
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params or EstimatorParams()
        self.reset()

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0), q_nb=(1.0, 0.0, 0.0, 0.0),
              gyro_bias_frd_rad_s=(0.0, 0.0, 0.0), accel_bias_frd_m_s2=(0.0, 0.0, 0.0)) -> None:
        """Start over from the given state (e.g. the ground alignment before take-off)."""
        self.px, self.py, self.pz = map(float, pos_ned_m)
        self.vx, self.vy, self.vz = map(float, vel_ned_m_s)
        self.qw, self.qx, self.qy, self.qz = map(float, q_nb)
        self.bgx, self.bgy, self.bgz = map(float, gyro_bias_frd_rad_s)
        self.bax, self.bay, self.baz = map(float, accel_bias_frd_m_s2)
        self.wx = self.wy = self.wz = 0.0
        self.ax = self.ay = self.az = 0.0  # bias-corrected accelerometer (FRD)
        self._fn_sum = [0.0, 0.0, 0.0]
        self._fn_count = 0
        self.y_vel = (0.0, 0.0, 0.0)
        self.y_pos = (0.0, 0.0, 0.0)
        self.ratios = {k: 0.0 for k in RATIO_NAMES}
        self.n_rejected = {"gps_vel": 0, "gps_pos": 0, "baro": 0, "heading": 0}
        self.n_resets = 0
        self._gps_rejected_s = 0.0
        self._gps_glitch = False
        self._lpf_dt = None
        self._lpf = (1.0, 0.0, 0.0, 0.0, 0.0)
        self._lpf_z = [0.0] * 6  # transposed direct form II state, two per axis
        self._lpf_init = False

    @property
    def reset_count(self) -> int:
        """Number of state resets so far (position/velocity jumps to GPS)."""
        return self.n_resets

    @property
    def flags(self) -> int:
        """ESTIMATOR_STATUS.flags of the current solution."""
        f = FLAGS_NOMINAL
        if self._gps_glitch:
            f |= FLAG_GPS_GLITCH
        p = self.params
        lim_a, lim_g = 0.999 * p.accel_bias_limit_m_s2, 0.999 * p.gyro_bias_limit_rad_s
        if max(abs(self.bax), abs(self.bay), abs(self.baz)) >= lim_a or max(abs(self.bgx), abs(self.bgy), abs(self.bgz)) >= lim_g:
            f |= FLAG_ACCEL_ERROR
        return f

    def _rate_filter(self, dt_s: float) -> tuple[float, float, float, float, float]:
        if dt_s != self._lpf_dt:
            fc = self.params.gyro_cutoff_hz
            nyq = 0.5 / dt_s
            if fc <= 0 or fc >= nyq:
                self._lpf = (1.0, 0.0, 0.0, 0.0, 0.0)
            else:
                b, a = butter(2, fc / nyq)
                self._lpf = (float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2]))
            self._lpf_dt = dt_s
        return self._lpf

    # -- propagation -------------------------------------------------------------------
    def predict(self, gyro_frd_rad_s, accel_frd_m_s2, dt_s: float) -> None:
        """Propagate with one IMU sample (gyro rad/s, accelerometer m/s^2, FRD) over ``dt_s``."""
        wx = gyro_frd_rad_s[0] - self.bgx
        wy = gyro_frd_rad_s[1] - self.bgy
        wz = gyro_frd_rad_s[2] - self.bgz
        b0, b1, b2, a1, a2 = self._lpf if dt_s == self._lpf_dt else self._rate_filter(dt_s)
        z = self._lpf_z
        if not self._lpf_init:  # start settled on the first sample
            self._lpf_init = True
            g = (b0 + b1 + b2) / (1.0 + a1 + a2)
            for i, w in enumerate((wx, wy, wz)):
                z[2 * i + 1] = (b2 - a2 * g) * w
                z[2 * i] = (b1 - a1 * g) * w + z[2 * i + 1]
        ox = b0 * wx + z[0]
        z[0] = b1 * wx - a1 * ox + z[1]
        z[1] = b2 * wx - a2 * ox
        oy = b0 * wy + z[2]
        z[2] = b1 * wy - a1 * oy + z[3]
        z[3] = b2 * wy - a2 * oy
        oz = b0 * wz + z[4]
        z[4] = b1 * wz - a1 * oz + z[5]
        z[5] = b2 * wz - a2 * oz
        self.wx, self.wy, self.wz = ox, oy, oz
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        hx, hy, hz = 0.5 * wx * dt_s, 0.5 * wy * dt_s, 0.5 * wz * dt_s
        nqw = qw - qx * hx - qy * hy - qz * hz
        nqx = qx + qw * hx + qy * hz - qz * hy
        nqy = qy - qx * hz + qw * hy + qz * hx
        nqz = qz + qx * hy - qy * hx + qw * hz
        n = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        qw, qx, qy, qz = nqw * n, nqx * n, nqy * n, nqz * n
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        fx = accel_frd_m_s2[0] - self.bax
        fy = accel_frd_m_s2[1] - self.bay
        fz = accel_frd_m_s2[2] - self.baz
        self.ax, self.ay, self.az = fx, fy, fz
        # R_nb f from doubled products (x2 = 2 qx, ...): scaling by 2 is exact, so this is bit for bit
        # (1 - 2 (qy^2 + qz^2)) fx + 2 (qx qy - qw qz) fy + ... with fewer operations
        x2, y2, z2 = qx + qx, qy + qy, qz + qz
        xx, yy, zz, xy, xz, yz = qx * x2, qy * y2, qz * z2, qx * y2, qx * z2, qy * z2
        wxx, wyy, wzz = qw * x2, qw * y2, qw * z2
        fnx = (1 - (yy + zz)) * fx + (xy - wzz) * fy + (xz + wyy) * fz
        fny = (xy + wzz) * fx + (1 - (xx + zz)) * fy + (yz - wxx) * fz
        fnz = (xz - wyy) * fx + (yz + wxx) * fy + (1 - (xx + yy)) * fz
        s = self._fn_sum
        s[0] += fnx
        s[1] += fny
        s[2] += fnz
        self._fn_count += 1
        anz = fnz + GRAVITY_M_S2
        h = 0.5 * dt_s * dt_s
        vx, vy, vz = self.vx, self.vy, self.vz
        self.px += vx * dt_s + fnx * h
        self.py += vy * dt_s + fny * h
        self.pz += vz * dt_s + anz * h
        self.vx = vx + fnx * dt_s
        self.vy = vy + fny * dt_s
        self.vz = vz + anz * dt_s

    # -- corrections -------------------------------------------------------------------
    def fuse_gps(self, pos_ned_m, vel_ned_m_s, dt_s: float) -> None:
        """Correct with a GPS fix (position m, velocity m/s, NED); ``dt_s`` since the previous fix."""
        p = self.params
        yvx, yvy, yvz = vel_ned_m_s[0] - self.vx, vel_ned_m_s[1] - self.vy, vel_ned_m_s[2] - self.vz
        ypx, ypy, ypz = pos_ned_m[0] - self.px, pos_ned_m[1] - self.py, pos_ned_m[2] - self.pz
        self.y_vel = (yvx, yvy, yvz)
        self.y_pos = (ypx, ypy, ypz)
        r_vel = max(yvx * yvx, yvy * yvy, yvz * yvz) / (p.gate_vel**2 * p.var_vel_m2_s2)
        r_pos = max(ypx * ypx, ypy * ypy) / (p.gate_pos**2 * p.var_pos_m2)
        self.ratios["vel_ratio"] = r_vel
        self.ratios["pos_horiz_ratio"] = r_pos
        fn = self._fn_sum
        c = self._fn_count
        fnx, fny, fnz = (fn[0] / c, fn[1] / c, fn[2] / c) if c else (0.0, 0.0, -GRAVITY_M_S2)
        self._fn_sum = [0.0, 0.0, 0.0]
        self._fn_count = 0
        use_vel = r_vel <= 1.0
        use_pos = r_pos <= 1.0
        if not use_vel:
            self.n_rejected["gps_vel"] += 1
        if not use_pos:
            self.n_rejected["gps_pos"] += 1
        self._gps_glitch = not (use_vel and use_pos)
        if use_vel or use_pos:
            self._gps_rejected_s = 0.0
        else:
            self._gps_rejected_s += dt_s
            if self._gps_rejected_s >= p.reset_timeout_s:
                # as EKF2: aiding lost for too long -> jump to the measurement
                self.px, self.py = pos_ned_m[0], pos_ned_m[1]
                self.vx, self.vy, self.vz = vel_ned_m_s[0], vel_ned_m_s[1], vel_ned_m_s[2]
                self.n_resets += 1
                self._gps_rejected_s = 0.0
            return
        if use_pos:
            k = p.k_pos * dt_s
            self.px += k * ypx
            self.py += k * ypy
            kvp = p.k_vel_pos * dt_s
            self.vx += kvp * ypx
            self.vy += kvp * ypy
        if not use_vel:
            return
        k = p.k_vel * dt_s
        self.vx += k * yvx
        self.vy += k * yvy
        self.vz += k * yvz
        # attitude: turn the mean specific force towards f_n + K_tilt * y_v
        f2 = fnx * fnx + fny * fny + fnz * fnz
        if f2 > 1.0:
            kt = p.k_tilt * dt_s / f2
            phx = kt * (fny * yvz - fnz * yvy)
            phy = kt * (fnz * yvx - fnx * yvz)
            phz = kt * (fnx * yvy - fny * yvx)
            self._rotate_ned(phx, phy, phz)
        else:
            phx = phy = phz = 0.0
        # biases, in body axes
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
        kb = p.k_gyro_bias
        lim = p.gyro_bias_limit_rad_s
        self.bgx = _clip(self.bgx - kb * (r00 * phx + r10 * phy + r20 * phz), lim)
        self.bgy = _clip(self.bgy - kb * (r01 * phx + r11 * phy + r21 * phz), lim)
        self.bgz = _clip(self.bgz - kb * (r02 * phx + r12 * phy + r22 * phz), lim)
        ka = p.k_accel_bias * dt_s
        lim = p.accel_bias_limit_m_s2
        self.bax = _clip(self.bax - ka * (r00 * yvx + r10 * yvy + r20 * yvz), lim)
        self.bay = _clip(self.bay - ka * (r01 * yvx + r11 * yvy + r21 * yvz), lim)
        self.baz = _clip(self.baz - ka * (r02 * yvx + r12 * yvy + r22 * yvz), lim)

    def fuse_baro(self, alt_m: float, dt_s: float) -> None:
        """Correct with a barometric altitude (m, up); ``dt_s`` since the previous one."""
        p = self.params
        y = -alt_m - self.pz
        r = y * y / (p.gate_baro**2 * p.var_baro_m2)
        self.ratios["pos_vert_ratio"] = r
        if r > 1.0:
            self.n_rejected["baro"] += 1
            return
        self.pz += p.k_baro_pos * dt_s * y
        self.vz += p.k_baro_vel * dt_s * y

    def fuse_heading(self, yaw_rad: float, dt_s: float) -> None:
        """Correct with a heading (yaw, rad, NED); ``dt_s`` since the previous one."""
        p = self.params
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        y = (yaw_rad - yaw + math.pi) % (2 * math.pi) - math.pi
        r = y * y / (p.gate_heading**2 * p.var_heading_rad2)
        self.ratios["mag_ratio"] = r
        if r > 1.0:
            self.n_rejected["heading"] += 1
            return
        phz = p.k_heading * dt_s * y
        self._rotate_ned(0.0, 0.0, phz)
        kb = p.k_gyro_bias
        lim = p.gyro_bias_limit_rad_s
        # R^T (0, 0, phz): third row of R
        self.bgx = _clip(self.bgx - kb * 2 * (qx * qz - qw * qy) * phz, lim)
        self.bgy = _clip(self.bgy - kb * 2 * (qy * qz + qw * qx) * phz, lim)
        self.bgz = _clip(self.bgz - kb * (1 - 2 * (qx * qx + qy * qy)) * phz, lim)

    def _rotate_ned(self, phx: float, phy: float, phz: float) -> None:
        """q <- exp(phi) (x) q for a small NED rotation vector phi (rad)."""
        hx, hy, hz = 0.5 * phx, 0.5 * phy, 0.5 * phz
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        nqw = qw - hx * qx - hy * qy - hz * qz
        nqx = qx + hx * qw + hy * qz - hz * qy
        nqy = qy - hx * qz + hy * qw + hz * qx
        nqz = qz + hx * qy - hy * qx + hz * qw
        n = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
        self.qw, self.qx, self.qy, self.qz = nqw * n, nqx * n, nqy * n, nqz * n

    @property
    def state(self) -> dict:
        """The estimate as a dict of tuples (pos, vel, q_nb, omega, biases)."""
        return {
            "pos_ned_m": (self.px, self.py, self.pz),
            "vel_ned_m_s": (self.vx, self.vy, self.vz),
            "q_nb": (self.qw, self.qx, self.qy, self.qz),
            "omega_frd_rad_s": (self.wx, self.wy, self.wz),
            "gyro_bias_frd_rad_s": (self.bgx, self.bgy, self.bgz),
            "accel_bias_frd_m_s2": (self.bax, self.bay, self.baz),
        }


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)
