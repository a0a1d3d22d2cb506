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

import numpy as np
from scipy.signal import butter

from ..frames import GRAVITY_M_S2
from .jit import kernel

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


# Layout of the estimator state (``ComplementaryEstimator.s``, float64), what the compiled steps use.
(S_PX, S_PY, S_PZ, S_VX, S_VY, S_VZ, S_QW, S_QX, S_QY, S_QZ, S_BGX, S_BGY, S_BGZ, S_BAX, S_BAY, S_BAZ,
 S_WX, S_WY, S_WZ, S_AX, S_AY, S_AZ) = range(22)
S_FN = 22  # sum of the specific force in NED since the last GPS fix, 22..24
S_FN_COUNT = 25
S_YVEL, S_YPOS = 26, 29  # last GPS innovations, 3 each
S_RATIO = 32  # test ratios in RATIO_NAMES order, 32..37
S_NREJ = 38  # rejected measurements: gps_vel, gps_pos, baro, heading (38..41)
S_NRESETS, S_GPS_REJ_S, S_GLITCH = 42, 43, 44
S_LPF_Z = 45  # gyro low-pass, transposed direct form II state, two per axis (45..50)
S_LPF_INIT = 51
N_S = 52
REJECT_KINDS = ("gps_vel", "gps_pos", "baro", "heading")
# Layout of the parameters (``ComplementaryEstimator.p``): EstimatorParams, the gates' test-ratio
# denominators gate^2 S, and the gyro low-pass coefficients for the current IMU period.
(P_K_POS, P_K_VEL, P_K_VEL_POS, P_K_TILT, P_K_GYRO_BIAS, P_K_ACCEL_BIAS, P_K_BARO_POS, P_K_BARO_VEL, P_K_HEADING,
 P_ACCEL_BIAS_LIMIT, P_GYRO_BIAS_LIMIT, P_DEN_VEL, P_DEN_POS, P_DEN_BARO, P_DEN_HEADING, P_RESET_TIMEOUT,
 P_B0, P_B1, P_B2, P_A1, P_A2) = range(21)
N_P = 21

_SCALARS = (
    ("px", S_PX), ("py", S_PY), ("pz", S_PZ), ("vx", S_VX), ("vy", S_VY), ("vz", S_VZ), ("qw", S_QW), ("qx", S_QX),
    ("qy", S_QY), ("qz", S_QZ), ("bgx", S_BGX), ("bgy", S_BGY), ("bgz", S_BGZ), ("bax", S_BAX), ("bay", S_BAY),
    ("baz", S_BAZ), ("wx", S_WX), ("wy", S_WY), ("wz", S_WZ), ("ax", S_AX), ("ay", S_AY), ("az", S_AZ),
)


def _state_property(i: int) -> property:
    def get(self) -> float:
        return float(self.s[i])

    def set(self, value: float) -> None:
        self.s[i] = value

    return property(get, set)


class ComplementaryEstimator:
    """Streaming estimator: ``predict`` per IMU sample, ``fuse_*`` per aiding measurement.

    Readable attributes: ``px..pz``, ``vx..vz`` (NED), ``qw..qz`` (body->NED), ``wx..wz``
    (bias-corrected body rate, FRD), ``bgx..bgz``, ``bax..baz`` (bias estimates, FRD),
    the last innovations ``y_vel``, ``y_pos`` and ``ratios`` (dict of test ratios), and the
    counters ``n_rejected`` (per kind) and ``n_resets``.  They are views of the float64 state
    array ``s`` (layout ``S_*``) that the compiled propagation ``predict_kernel`` and the
    corrections ``fuse_*_state`` update, with the parameters ``p`` (layout ``P_*``).
    """

    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.params = params or EstimatorParams()
        q = self.params
        self.p = np.zeros(N_P)
        self.p[:P_DEN_VEL] = (q.k_pos, q.k_vel, q.k_vel_pos, q.k_tilt, q.k_gyro_bias, q.k_accel_bias, q.k_baro_pos,
                              q.k_baro_vel, q.k_heading, q.accel_bias_limit_m_s2, q.gyro_bias_limit_rad_s)
        self.p[P_DEN_VEL:P_B0] = (q.gate_vel**2 * q.var_vel_m2_s2, q.gate_pos**2 * q.var_pos_m2,
                                  q.gate_baro**2 * q.var_baro_m2, q.gate_heading**2 * q.var_heading_rad2, q.reset_timeout_s)
        self.s = np.zeros(N_S)
        self.reset()

    def reset(self, pos_ned_m=(0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0), q_nb=(1.0, 0.0, 0.0, 0.0),
              gyro_bias_frd_rad_s=(0.0, 0.0, 0.0), accel_bias_frd_m_s2=(0.0, 0.0, 0.0)) -> None:
        """Start over from the given state (e.g. the ground alignment before take-off)."""
        s = self.s
        s[:] = 0.0
        s[S_PX:S_PZ + 1] = pos_ned_m
        s[S_VX:S_VZ + 1] = vel_ned_m_s
        s[S_QW:S_QZ + 1] = q_nb
        s[S_BGX:S_BGZ + 1] = gyro_bias_frd_rad_s
        s[S_BAX:S_BAZ + 1] = accel_bias_frd_m_s2
        self._lpf_dt = None
        self.p[P_B0:] = (1.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def y_vel(self) -> tuple[float, float, float]:
        """Last GPS velocity innovation (NED, m/s)."""
        return tuple(self.s[S_YVEL:S_YVEL + 3].tolist())

    @property
    def y_pos(self) -> tuple[float, float, float]:
        """Last GPS position innovation (NED, m)."""
        return tuple(self.s[S_YPOS:S_YPOS + 3].tolist())

    @property
    def ratios(self) -> dict[str, float]:
        """The last innovation test ratios, by ESTIMATOR_STATUS field name (``RATIO_NAMES``)."""
        return dict(zip(RATIO_NAMES, self.s[S_RATIO:S_RATIO + len(RATIO_NAMES)].tolist()))

    @property
    def n_rejected(self) -> dict[str, int]:
        """Rejected measurements per kind (gps_vel, gps_pos, baro, heading)."""
        return {k: int(v) for k, v in zip(REJECT_KINDS, self.s[S_NREJ:S_NREJ + 4])}

    @property
    def n_resets(self) -> int:
        """Number of state resets so far (position/velocity jumps to GPS)."""
        return int(self.s[S_NRESETS])

    @property
    def reset_count(self) -> int:
        """Number of state resets so far (position/velocity jumps to GPS)."""
        return self.n_resets

    @property
    def flags(self) -> int:
        """ESTIMATOR_STATUS.flags of the current solution."""
        return flags_of(self.s, self.p)

    def set_imu_period(self, dt_s: float) -> None:
        """Set the gyro low-pass (``gyro_cutoff_hz``, second-order Butterworth) for IMU samples ``dt_s`` apart."""
        if dt_s == self._lpf_dt:
            return
        fc = self.params.gyro_cutoff_hz
        nyq = 0.5 / dt_s
        if fc <= 0 or fc >= nyq:
            self.p[P_B0:] = (1.0, 0.0, 0.0, 0.0, 0.0)
        else:
            b, a = butter(2, fc / nyq)
            self.p[P_B0:] = (float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2]))
        self._lpf_dt = dt_s

    def predict(self, gyro_frd_rad_s, accel_frd_m_s2, dt_s: float) -> None:
        """Propagate with one IMU sample (gyro rad/s, accelerometer m/s^2, FRD) over ``dt_s``."""
        self.set_imu_period(float(dt_s))
        g, a = gyro_frd_rad_s, accel_frd_m_s2
        predict_kernel(self.s, self.p, float(g[0]), float(g[1]), float(g[2]), float(a[0]), float(a[1]), float(a[2]),
                       float(dt_s))

    def fuse_gps(self, pos_ned_m, vel_ned_m_s, dt_s: float) -> None:
        """Correct with a GPS fix (position m, velocity m/s, NED); ``dt_s`` since the previous fix."""
        p, v = pos_ned_m, vel_ned_m_s
        fuse_gps_state(self.s, self.p, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2]),
                        float(dt_s))

    def fuse_baro(self, alt_m: float, dt_s: float) -> None:
        """Correct with a barometric altitude (m, up); ``dt_s`` since the previous one."""
        fuse_baro_state(self.s, self.p, float(alt_m), float(dt_s))

    def fuse_heading(self, yaw_rad: float, dt_s: float) -> None:
        """Correct with a heading (yaw, rad, NED); ``dt_s`` since the previous one."""
        fuse_heading_state(self.s, self.p, float(yaw_rad), float(dt_s))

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


for _name, _i in _SCALARS:  # px .. az: views of ComplementaryEstimator.s
    setattr(ComplementaryEstimator, _name, _state_property(_i))
del _name, _i


def flags_of(s, p) -> int:
    """ESTIMATOR_STATUS.flags of the estimate ``s`` (layout ``S_*``) with parameters ``p``."""
    f = FLAGS_NOMINAL
    if s[S_GLITCH] != 0.0:
        f |= FLAG_GPS_GLITCH
    lim_a, lim_g = 0.999 * p[P_ACCEL_BIAS_LIMIT], 0.999 * p[P_GYRO_BIAS_LIMIT]
    if (max(abs(s[S_BAX]), abs(s[S_BAY]), abs(s[S_BAZ])) >= lim_a
            or max(abs(s[S_BGX]), abs(s[S_BGY]), abs(s[S_BGZ])) >= lim_g):
        f |= FLAG_ACCEL_ERROR
    return f


# -- propagation -----------------------------------------------------------------------
@kernel
def predict_kernel(s, p, gx, gy, gz, accx, accy, accz, dt_s):
    """Propagate the estimate ``s`` in place with one IMU sample (gyro rad/s, accelerometer m/s^2, FRD)
    over ``dt_s`` (s); ``p`` holds the gyro low-pass for this ``dt_s`` (``set_imu_period``)."""
    wx = gx - s[S_BGX]
    wy = gy - s[S_BGY]
    wz = gz - s[S_BGZ]
    b0, b1, b2, a1, a2 = p[P_B0], p[P_B1], p[P_B2], p[P_A1], p[P_A2]
    z = S_LPF_Z
    if s[S_LPF_INIT] == 0.0:  # start settled on the first sample
        s[S_LPF_INIT] = 1.0
        g = (b0 + b1 + b2) / (1.0 + a1 + a2)
        s[z + 1] = (b2 - a2 * g) * wx
        s[z] = (b1 - a1 * g) * wx + s[z + 1]
        s[z + 3] = (b2 - a2 * g) * wy
        s[z + 2] = (b1 - a1 * g) * wy + s[z + 3]
        s[z + 5] = (b2 - a2 * g) * wz
        s[z + 4] = (b1 - a1 * g) * wz + s[z + 5]
    ox = b0 * wx + s[z]
    s[z] = b1 * wx - a1 * ox + s[z + 1]
    s[z + 1] = b2 * wx - a2 * ox
    oy = b0 * wy + s[z + 2]
    s[z + 2] = b1 * wy - a1 * oy + s[z + 3]
    s[z + 3] = b2 * wy - a2 * oy
    oz = b0 * wz + s[z + 4]
    s[z + 4] = b1 * wz - a1 * oz + s[z + 5]
    s[z + 5] = b2 * wz - a2 * oz
    s[S_WX], s[S_WY], s[S_WZ] = ox, oy, oz
    qw, qx, qy, qz = s[S_QW], s[S_QX], s[S_QY], s[S_QZ]
    hx, hy, hz = 0.5 * wx * dt_s, 0.5 * wy * dt_s, 0.5 * wz * dt_s
    nqw = qw - qx * hx - qy * hy - qz * hz
    nqx = qx + qw * hx + qy * hz - qz * hy
    nqy = qy - qx * hz + qw * hy + qz * hx
    nqz = qz + qx * hy - qy * hx + qw * hz
    n = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
    qw, qx, qy, qz = nqw * n, nqx * n, nqy * n, nqz * n
    s[S_QW], s[S_QX], s[S_QY], s[S_QZ] = qw, qx, qy, qz
    fx = accx - s[S_BAX]
    fy = accy - s[S_BAY]
    fz = accz - s[S_BAZ]
    s[S_AX], s[S_AY], s[S_AZ] = fx, fy, fz
    # R_nb f from doubled products (x2 = 2 qx, ...): scaling by 2 is exact, so this is bit for bit
    # (1 - 2 (qy^2 + qz^2)) fx + 2 (qx qy - qw qz) fy + ... with fewer operations
    x2, y2, z2 = qx + qx, qy + qy, qz + qz
    xx, yy, zz, xy, xz, yz = qx * x2, qy * y2, qz * z2, qx * y2, qx * z2, qy * z2
    wxx, wyy, wzz = qw * x2, qw * y2, qw * z2
    fnx = (1 - (yy + zz)) * fx + (xy - wzz) * fy + (xz + wyy) * fz
    fny = (xy + wzz) * fx + (1 - (xx + zz)) * fy + (yz - wxx) * fz
    fnz = (xz - wyy) * fx + (yz + wxx) * fy + (1 - (xx + yy)) * fz
    s[S_FN] += fnx
    s[S_FN + 1] += fny
    s[S_FN + 2] += fnz
    s[S_FN_COUNT] += 1.0
    anz = fnz + GRAVITY_M_S2
    h = 0.5 * dt_s * dt_s
    vx, vy, vz = s[S_VX], s[S_VY], s[S_VZ]
    s[S_PX] += vx * dt_s + fnx * h
    s[S_PY] += vy * dt_s + fny * h
    s[S_PZ] += vz * dt_s + anz * h
    s[S_VX] = vx + fnx * dt_s
    s[S_VY] = vy + fny * dt_s
    s[S_VZ] = vz + anz * dt_s


# -- corrections (10-50 Hz: plain Python on the state array, compiling them would cost more than it saves)
def fuse_gps_state(s, p, pos_n, pos_e, pos_d, vel_n, vel_e, vel_d, dt_s):
    """Correct ``s`` in place with a GPS fix (position m, velocity m/s, NED); ``dt_s`` since the previous fix."""
    yvx, yvy, yvz = vel_n - s[S_VX], vel_e - s[S_VY], vel_d - s[S_VZ]
    ypx, ypy, ypz = pos_n - s[S_PX], pos_e - s[S_PY], pos_d - s[S_PZ]
    s[S_YVEL], s[S_YVEL + 1], s[S_YVEL + 2] = yvx, yvy, yvz
    s[S_YPOS], s[S_YPOS + 1], s[S_YPOS + 2] = ypx, ypy, ypz
    r_vel = max(yvx * yvx, yvy * yvy, yvz * yvz) / p[P_DEN_VEL]
    r_pos = max(ypx * ypx, ypy * ypy) / p[P_DEN_POS]
    s[S_RATIO] = r_vel
    s[S_RATIO + 1] = r_pos
    c = s[S_FN_COUNT]
    if c != 0.0:
        fnx, fny, fnz = s[S_FN] / c, s[S_FN + 1] / c, s[S_FN + 2] / c
    else:
        fnx, fny, fnz = 0.0, 0.0, -GRAVITY_M_S2
    s[S_FN], s[S_FN + 1], s[S_FN + 2] = 0.0, 0.0, 0.0
    s[S_FN_COUNT] = 0.0
    use_vel = r_vel <= 1.0
    use_pos = r_pos <= 1.0
    if not use_vel:
        s[S_NREJ] += 1.0
    if not use_pos:
        s[S_NREJ + 1] += 1.0
    s[S_GLITCH] = 0.0 if (use_vel and use_pos) else 1.0
    if use_vel or use_pos:
        s[S_GPS_REJ_S] = 0.0
    else:
        s[S_GPS_REJ_S] += dt_s
        if s[S_GPS_REJ_S] >= p[P_RESET_TIMEOUT]:
            # as EKF2: aiding lost for too long -> jump to the measurement
            s[S_PX], s[S_PY] = pos_n, pos_e
            s[S_VX], s[S_VY], s[S_VZ] = vel_n, vel_e, vel_d
            s[S_NRESETS] += 1.0
            s[S_GPS_REJ_S] = 0.0
        return
    if use_pos:
        k = p[P_K_POS] * dt_s
        s[S_PX] += k * ypx
        s[S_PY] += k * ypy
        kvp = p[P_K_VEL_POS] * dt_s
        s[S_VX] += kvp * ypx
        s[S_VY] += kvp * ypy
    if not use_vel:
        return
    k = p[P_K_VEL] * dt_s
    s[S_VX] += k * yvx
    s[S_VY] += k * yvy
    s[S_VZ] += k * yvz
    # attitude: turn the mean specific force towards f_n + K_tilt * y_v
    f2 = fnx * fnx + fny * fny + fnz * fnz
    if f2 > 1.0:
        kt = p[P_K_TILT] * dt_s / f2
        phx = kt * (fny * yvz - fnz * yvy)
        phy = kt * (fnz * yvx - fnx * yvz)
        phz = kt * (fnx * yvy - fny * yvx)
        _rotate_ned(s, phx, phy, phz)
    else:
        phx = phy = phz = 0.0
    # biases, in body axes
    qw, qx, qy, qz = s[S_QW], s[S_QX], s[S_QY], s[S_QZ]
    r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
    kb = p[P_K_GYRO_BIAS]
    lim = p[P_GYRO_BIAS_LIMIT]
    s[S_BGX] = _clip(s[S_BGX] - kb * (r00 * phx + r10 * phy + r20 * phz), lim)
    s[S_BGY] = _clip(s[S_BGY] - kb * (r01 * phx + r11 * phy + r21 * phz), lim)
    s[S_BGZ] = _clip(s[S_BGZ] - kb * (r02 * phx + r12 * phy + r22 * phz), lim)
    ka = p[P_K_ACCEL_BIAS] * dt_s
    lim = p[P_ACCEL_BIAS_LIMIT]
    s[S_BAX] = _clip(s[S_BAX] - ka * (r00 * yvx + r10 * yvy + r20 * yvz), lim)
    s[S_BAY] = _clip(s[S_BAY] - ka * (r01 * yvx + r11 * yvy + r21 * yvz), lim)
    s[S_BAZ] = _clip(s[S_BAZ] - ka * (r02 * yvx + r12 * yvy + r22 * yvz), lim)


def fuse_baro_state(s, p, alt_m, dt_s):
    """Correct ``s`` in place with a barometric altitude (m, up); ``dt_s`` since the previous one."""
    y = -alt_m - s[S_PZ]
    r = y * y / p[P_DEN_BARO]
    s[S_RATIO + 2] = r
    if r > 1.0:
        s[S_NREJ + 2] += 1.0
        return
    s[S_PZ] += p[P_K_BARO_POS] * dt_s * y
    s[S_VZ] += p[P_K_BARO_VEL] * dt_s * y


def fuse_heading_state(s, p, yaw_rad, dt_s):
    """Correct ``s`` in place with a heading (yaw, rad, NED); ``dt_s`` since the previous one."""
    qw, qx, qy, qz = s[S_QW], s[S_QX], s[S_QY], s[S_QZ]
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    y = (yaw_rad - yaw + math.pi) % (2 * math.pi) - math.pi
    r = y * y / p[P_DEN_HEADING]
    s[S_RATIO + 3] = r
    if r > 1.0:
        s[S_NREJ + 3] += 1.0
        return
    phz = p[P_K_HEADING] * dt_s * y
    _rotate_ned(s, 0.0, 0.0, phz)
    kb = p[P_K_GYRO_BIAS]
    lim = p[P_GYRO_BIAS_LIMIT]
    # R^T (0, 0, phz): third row of R
    s[S_BGX] = _clip(s[S_BGX] - kb * 2 * (qx * qz - qw * qy) * phz, lim)
    s[S_BGY] = _clip(s[S_BGY] - kb * 2 * (qy * qz + qw * qx) * phz, lim)
    s[S_BGZ] = _clip(s[S_BGZ] - kb * (1 - 2 * (qx * qx + qy * qy)) * phz, lim)


def _rotate_ned(s, phx, phy, phz):
    """q <- exp(phi) (x) q for a small NED rotation vector phi (rad)."""
    hx, hy, hz = 0.5 * phx, 0.5 * phy, 0.5 * phz
    qw, qx, qy, qz = s[S_QW], s[S_QX], s[S_QY], s[S_QZ]
    nqw = qw - hx * qx - hy * qy - hz * qz
    nqx = qx + hx * qw + hy * qz - hz * qy
    nqy = qy - hx * qz + hy * qw + hz * qx
    nqz = qz + hx * qy - hy * qx + hz * qw
    n = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
    s[S_QW], s[S_QX], s[S_QY], s[S_QZ] = nqw * n, nqx * n, nqy * n, nqz * n


def _clip(x, lim):
    return lim if x > lim else (-lim if x < -lim else x)
