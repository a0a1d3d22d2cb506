"""PX4-like multicopter cascade: position P -> velocity PID -> thrust vector -> attitude P -> rate PID -> mixer.

Runs at 250 Hz on the *estimated* state (``ComplementaryEstimator``), with velocity and
acceleration feed-forward from the mission.  As in PX4:

* position P (``MPC_XY_P``/``MPC_Z_P``) gives a velocity setpoint (+ feed-forward, limited);
* velocity PID (``MPC_XY_VEL_*``/``MPC_Z_VEL_*``) gives an acceleration setpoint (+ feed-forward);
  the thrust vector is ``(a_sp - g e_z) * hover_thrust / g`` (normalized), tilt limited to
  ``tilt_max_rad`` with priority on the vertical axis;
* body z from the thrust vector and the yaw setpoint give the attitude setpoint
  (ATTITUDE_TARGET.q and .thrust);
* attitude P on the quaternion error (``MC_*_P``) gives the body-rate setpoint, limited;
* rate PID (P, I on the error, D on the measured rate) gives an angular acceleration, times the
  inertia a torque; the quad-X mixer turns torque + collective thrust into rotor thrusts,
  desaturating like PX4 without airmode (roll/pitch first, then collective, yaw last), and
  outputs per motor the ``u`` whose thrust fraction is ``(1 - f) u + f u^2`` with PX4's
  THR_MDL_FAC ``f`` (``thr_mdl_fac``; the airframe's true curve differs, see ``vehicle.py``).

Gains are in physical units (angular acceleration per rate error) rather than PX4's
normalized torque; the loop shapes are PX4's defaults for the x500.  Integrators and the
D term assume the nominal period ``dt_s`` (the controller does not measure its own timing),
which is what makes control-loop timing jitter harmful.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..frames import GRAVITY_M_S2
from .estimator import S_PX, S_PY, S_PZ, S_QW, S_QX, S_QY, S_QZ, S_VX, S_VY, S_VZ, S_WX, S_WY, S_WZ
from .jit import kernel
from .vehicle import VehicleParams


@dataclass(frozen=True)
class ControllerParams:
    """Gains and limits of the cascade (PX4 parameter names in brackets).

    Attributes
    ----------
    pos_p : tuple of float
        Position gains N, E, D (1/s) [MPC_XY_P, MPC_Z_P].
    vel_p, vel_i, vel_d : tuple of float
        Velocity PID gains (1/s, 1/s^2, -) [MPC_XY_VEL_P/I/D_ACC, MPC_Z_VEL_*_ACC].
    vel_max_xy_m_s, vel_max_z_m_s : float
        Velocity setpoint limits (m/s) [MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_*].
    vel_int_limit_m_s2 : float
        Limit of each velocity-integrator contribution (m/s^2).
    tilt_max_rad : float
        Maximum tilt of the thrust vector (rad) [MPC_TILTMAX_AIR].
    thrust_min, thrust_max : float
        Collective thrust limits (normalized) [MPC_THR_MIN/MAX].
    hover_thrust : float or None
        Normalized hover thrust [MPC_THR_HOVER]; None = from the vehicle parameters.
    att_p : tuple of float
        Attitude gains roll, pitch, yaw (1/s) [MC_ROLL_P, MC_PITCH_P, MC_YAW_P].
    rate_max_rad_s : tuple of float
        Body-rate setpoint limits (rad/s) [MC_ROLLRATE_MAX ...].
    rate_p, rate_i, rate_d : tuple of float
        Rate PID: angular acceleration per rate error (1/s), per integrated error (1/s^2), per
        rate derivative (-) [MC_*RATE_P/I/D, in physical units].
    rate_int_limit_rad_s2 : float
        Limit of each rate-integrator contribution (rad/s^2).
    thr_mdl_fac : float
        Thrust curve the mixer assumes [THR_MDL_FAC]: thrust fraction ``(1 - f) u + f u^2``.
    """

    pos_p: tuple[float, float, float] = (0.95, 0.95, 1.0)
    vel_p: tuple[float, float, float] = (1.8, 1.8, 4.0)
    vel_i: tuple[float, float, float] = (0.4, 0.4, 2.0)
    vel_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    vel_max_xy_m_s: float = 12.0
    vel_max_z_m_s: float = 3.0
    vel_int_limit_m_s2: float = 4.0
    tilt_max_rad: float = math.radians(45.0)
    thrust_min: float = 0.12
    thrust_max: float = 1.0
    hover_thrust: float | None = None
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)
    rate_max_rad_s: tuple[float, float, float] = (math.radians(220), math.radians(220), math.radians(200))
    rate_p: tuple[float, float, float] = (18.0, 18.0, 8.0)
    rate_i: tuple[float, float, float] = (30.0, 30.0, 8.0)
    rate_d: tuple[float, float, float] = (0.25, 0.25, 0.0)
    rate_int_limit_rad_s2: float = 10.0
    thr_mdl_fac: float = 0.5

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        return asdict(self)


# Layout of the controller state (``CascadeController.c``, float64), what ``update_kernel`` updates.
C_INT_V, C_INT_R = 0, 3  # velocity and rate integrators, 3 each
C_W_PREV, C_HAS_W_PREV = 6, 9  # last measured body rate (for the D term) and whether there is one
C_V_PREV, C_HAS_V_PREV = 10, 13  # last velocity estimate and whether there is one
C_VDOT = 14  # low-passed velocity derivative, 14..16
C_THRUST_SP = 17
C_MOTORS = 18  # 18..21
C_RATE_SP = 22  # 22..24
C_Q_SP = 25  # 25..28
C_ACC_SP = 29  # 29..31
C_YAW_CACHED, C_COS_YAW, C_SIN_YAW = 32, 33, 34
N_C = 35
# Layout of the gains (``CascadeController.g``).
(G_PPX, G_PPY, G_PPZ, G_VPX, G_VPY, G_VPZ, G_VIX, G_VIY, G_VIZ, G_VDX, G_VDY, G_VDZ, G_VMAX_XY, G_VMAX_Z, G_VLIM,
 G_TAN_TILT, G_THR_MIN, G_THR_MAX, G_APX, G_APY, G_APZ, G_RMX, G_RMY, G_RMZ, G_RPX, G_RPY, G_RPZ, G_RIX, G_RIY,
 G_RIZ, G_RDX, G_RDY, G_RDZ, G_RLIM, G_JX, G_JY, G_JZ, G_HOVER, G_KMIX_X, G_KMIX_Y, G_KMIX_Z, G_FAC, G_FAC_LIN,
 G_FAC_LIN2, G_FAC_4F, G_FAC_INV2F, G_DT) = range(47)
N_G = 47


class CascadeController:
    """The cascade, one ``update`` per control cycle.

    After ``update``: ``motors`` (4 outputs 0..1, PX4 order), ``thrust_sp`` (normalized
    collective), ``rate_sp`` (FRD, rad/s), ``q_sp`` (attitude setpoint, body->NED),
    ``acc_sp`` (NED, m/s^2).  They are views of the float64 state array ``c`` (layout
    ``C_*``) that the compiled ``update_kernel`` updates, with the gains ``g`` (layout ``G_*``).

    Parameters
    ----------
    params : ControllerParams
    vehicle : VehicleParams
        Geometry, inertia and rotor limits for the mixer.
    dt_s : float
        Nominal control period (s) that integrators and derivatives assume.
    """

    def __init__(self, params: ControllerParams | None = None, vehicle: VehicleParams | None = None, dt_s: float = 0.004) -> None:
        self.params = params or ControllerParams()
        self.vehicle = vehicle or VehicleParams()
        self.dt_s = float(dt_s)
        v = self.vehicle
        self._hover = self.params.hover_thrust if self.params.hover_thrust is not None else v.hover_thrust
        self._t_rotor_max = v.motor_constant_n_s2 * v.rotor_speed_max_rad_s**2
        p = self.params
        tr = self._t_rotor_max
        f = min(max(p.thr_mdl_fac, 0.0), 1.0)
        self._fac = (f, 1.0 - f, (1.0 - f) ** 2, 4.0 * f, 0.5 / f if f > 1e-9 else 0.0)
        self.g = np.array([
            *p.pos_p, *p.vel_p, *p.vel_i, *p.vel_d, p.vel_max_xy_m_s, p.vel_max_z_m_s, p.vel_int_limit_m_s2,
            math.tan(p.tilt_max_rad), p.thrust_min, p.thrust_max, *p.att_p, *p.rate_max_rad_s, *p.rate_p,
            *p.rate_i, *p.rate_d, p.rate_int_limit_rad_s2, *v.inertia_kg_m2, self._hover,
            1.0 / (4.0 * v.arm_y_m * tr), 1.0 / (4.0 * v.arm_x_m * tr), 1.0 / (4.0 * v.moment_constant_m * tr),
            *self._fac, self.dt_s,
        ], dtype=np.float64)
        self.c = np.zeros(N_C)
        self.reset()

    def reset(self) -> None:
        """Clear integrators and memories; outputs at hover."""
        c = self.c
        c[:] = 0.0
        h = self._hover
        c[C_THRUST_SP] = h
        c[C_MOTORS:C_MOTORS + 4] = self.output_for(h)
        c[C_Q_SP] = 1.0
        c[C_YAW_CACHED] = math.nan  # no yaw setpoint seen yet
        c[C_COS_YAW] = 1.0

    @property
    def motors(self) -> list[float]:
        """Motor outputs 0..1, PX4 order."""
        return self.c[C_MOTORS:C_MOTORS + 4].tolist()

    @property
    def thrust_sp(self) -> float:
        """Normalized collective thrust setpoint."""
        return float(self.c[C_THRUST_SP])

    @property
    def rate_sp(self) -> tuple[float, float, float]:
        """Body-rate setpoint (FRD, rad/s)."""
        return tuple(self.c[C_RATE_SP:C_RATE_SP + 3].tolist())

    @property
    def q_sp(self) -> tuple[float, float, float, float]:
        """Attitude setpoint (body->NED)."""
        return tuple(self.c[C_Q_SP:C_Q_SP + 4].tolist())

    @property
    def acc_sp(self) -> tuple[float, float, float]:
        """Acceleration setpoint (NED, m/s^2)."""
        return tuple(self.c[C_ACC_SP:C_ACC_SP + 3].tolist())

    @property
    def int_v(self) -> list[float]:
        """Velocity integrators (NED, m/s^2)."""
        return self.c[C_INT_V:C_INT_V + 3].tolist()

    @property
    def int_r(self) -> list[float]:
        """Rate integrators (FRD, rad/s^2)."""
        return self.c[C_INT_R:C_INT_R + 3].tolist()

    def output_for(self, t: float) -> float:
        """Motor output for the thrust fraction ``t`` on the assumed curve (THR_MDL_FAC inverse)."""
        f, g, g2, f4, inv2f = self._fac
        if t <= 0.0:
            return 0.0
        return t if f <= 1e-9 else (math.sqrt(g2 + f4 * t) - g) * inv2f

    def trim(self, motor_outputs) -> None:
        """Start as after a converged hover: set the vertical velocity integrator so that the
        collective thrust maps to the mean of ``motor_outputs`` (PX4's hover thrust estimate)."""
        u = sum(motor_outputs) / len(motor_outputs)
        f = self._fac[0]
        t = (1.0 - f) * u + f * u * u
        self.c[C_INT_V + 2] = _clip(GRAVITY_M_S2 - t * GRAVITY_M_S2 / self._hover, self.params.vel_int_limit_m_s2)
        self.c[C_THRUST_SP] = t
        self.c[C_MOTORS:C_MOTORS + 4] = self.output_for(t)

    def update(self, est, ref_pos, ref_vel, ref_acc, yaw_sp: float) -> None:
        """One control cycle on the estimate ``est`` (a ``ComplementaryEstimator``)."""
        f64 = np.float64
        update_kernel(self.c, self.g, est.s, np.asarray(ref_pos, dtype=f64).reshape(1, 3),
                      np.asarray(ref_vel, dtype=f64).reshape(1, 3), np.asarray(ref_acc, dtype=f64).reshape(1, 3),
                      np.array([yaw_sp], dtype=f64), 0)

    def _mix(self, thrust: float, tx: float, ty: float, tz: float) -> list[float]:
        """Quad-X allocation with PX4-style desaturation; returns motor outputs 0..1 (``mix_kernel``)."""
        return list(mix_kernel(self.g, float(thrust), float(tx), float(ty), float(tz)))


@kernel
def update_kernel(c, g, e, ref_pos, ref_vel, ref_acc, ref_yaw, j):
    """One control cycle: the controller state ``c`` (layout ``C_*``) updated in place.

    Parameters
    ----------
    c : (N_C,) float64
        Controller state and outputs.
    g : (N_G,) float64
        Gains (``CascadeController.g``).
    e : float64 array
        Estimator state (``skydrift.sim.estimator`` layout ``S_*``): position, velocity, attitude, body rate.
    ref_pos, ref_vel, ref_acc : (N, 3) float64
        Mission reference (NED, m, m/s, m/s^2) per control tick.
    ref_yaw : (N,) float64
        Yaw setpoint (rad) per control tick.
    j : int
        The tick whose reference row is used.
    """
    dt = g[G_DT]
    yaw_sp = ref_yaw[j]
    rpx, rpy, rpz = ref_pos[j, 0], ref_pos[j, 1], ref_pos[j, 2]
    rvx, rvy, rvz = ref_vel[j, 0], ref_vel[j, 1], ref_vel[j, 2]
    rax, ray, raz = ref_acc[j, 0], ref_acc[j, 1], ref_acc[j, 2]
    # -- position P -> velocity setpoint
    vsx = rvx + g[G_PPX] * (rpx - e[S_PX])
    vsy = rvy + g[G_PPY] * (rpy - e[S_PY])
    vsz = rvz + g[G_PPZ] * (rpz - e[S_PZ])
    vmax_xy, vmax_z = g[G_VMAX_XY], g[G_VMAX_Z]
    sxy = math.sqrt(vsx * vsx + vsy * vsy)
    if sxy > vmax_xy:
        vsx *= vmax_xy / sxy
        vsy *= vmax_xy / sxy
    vsz = vmax_z if vsz > vmax_z else (-vmax_z if vsz < -vmax_z else vsz)  # _clip, inlined (as below)
    # -- velocity PID -> acceleration setpoint
    vx, vy, vz = e[S_VX], e[S_VY], e[S_VZ]
    if c[C_HAS_V_PREV] != 0.0:
        vp0, vp1, vp2 = c[C_V_PREV], c[C_V_PREV + 1], c[C_V_PREV + 2]
    else:
        vp0, vp1, vp2 = vx, vy, vz
    # velocity derivative, low-passed (~5 Hz) as PX4's vel_dot
    a_lp = dt / (dt + 0.032)
    c[C_VDOT] += a_lp * ((vx - vp0) / dt - c[C_VDOT])
    c[C_VDOT + 1] += a_lp * ((vy - vp1) / dt - c[C_VDOT + 1])
    c[C_VDOT + 2] += a_lp * ((vz - vp2) / dt - c[C_VDOT + 2])
    c[C_V_PREV], c[C_V_PREV + 1], c[C_V_PREV + 2], c[C_HAS_V_PREV] = vx, vy, vz, 1.0
    ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
    vlim = g[G_VLIM]
    cc = c[C_INT_V] + g[G_VIX] * ex * dt
    c[C_INT_V] = vlim if cc > vlim else (-vlim if cc < -vlim else cc)
    cc = c[C_INT_V + 1] + g[G_VIY] * ey * dt
    c[C_INT_V + 1] = vlim if cc > vlim else (-vlim if cc < -vlim else cc)
    cc = c[C_INT_V + 2] + g[G_VIZ] * ez * dt
    c[C_INT_V + 2] = vlim if cc > vlim else (-vlim if cc < -vlim else cc)
    # D on the measured acceleration relative to the feed-forward (damps without fighting it)
    ax = rax + g[G_VPX] * ex + c[C_INT_V] - g[G_VDX] * (c[C_VDOT] - rax)
    ay = ray + g[G_VPY] * ey + c[C_INT_V + 1] - g[G_VDY] * (c[C_VDOT + 1] - ray)
    az = raz + g[G_VPZ] * ez + c[C_INT_V + 2] - g[G_VDZ] * (c[C_VDOT + 2] - raz)
    c[C_ACC_SP], c[C_ACC_SP + 1], c[C_ACC_SP + 2] = ax, ay, az
    # -- thrust vector (force direction, up = -z), tilt limited, vertical first
    fx, fy, fz = ax, ay, az - GRAVITY_M_S2
    if fz > -0.1 * GRAVITY_M_S2:
        fz = -0.1 * GRAVITY_M_S2
    fh = math.sqrt(fx * fx + fy * fy)
    fh_max = -fz * g[G_TAN_TILT]
    if fh > fh_max:
        fx *= fh_max / fh
        fy *= fh_max / fh
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    thrust = fn * g[G_HOVER] / GRAVITY_M_S2
    thr_min, thr_max = g[G_THR_MIN], g[G_THR_MAX]
    thrust = thr_min if thrust < thr_min else (thr_max if thrust > thr_max else thrust)
    c[C_THRUST_SP] = thrust
    # -- attitude setpoint: body z = -f/|f|, yaw (PX4 bodyzToAttitude)
    zx, zy, zz = -fx / fn, -fy / fn, -fz / fn
    if yaw_sp != c[C_YAW_CACHED]:
        c[C_YAW_CACHED] = yaw_sp
        c[C_COS_YAW], c[C_SIN_YAW] = math.cos(yaw_sp), math.sin(yaw_sp)
    cy, sy = c[C_COS_YAW], c[C_SIN_YAW]
    # body x = y_c x z_b, y_c = (-sin yaw, cos yaw, 0)
    bx, by, bz = cy * zz, sy * zz, -sy * zy - cy * zx
    nb = 1.0 / math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx * nb, by * nb, bz * nb
    # body y = z_b x x_b
    yx, yy, yz = zy * bz - zz * by, zz * bx - zx * bz, zx * by - zy * bx
    qsw, qsx, qsy, qsz = _quat_from_columns(bx, by, bz, yx, yy, yz, zx, zy, zz)
    c[C_Q_SP], c[C_Q_SP + 1], c[C_Q_SP + 2], c[C_Q_SP + 3] = qsw, qsx, qsy, qsz
    # -- attitude P: q_err = q^-1 (x) q_sp
    qw, qx, qy, qz = e[S_QW], e[S_QX], e[S_QY], e[S_QZ]
    ew = qw * qsw + qx * qsx + qy * qsy + qz * qsz
    exq = qw * qsx - qx * qsw - qy * qsz + qz * qsy
    eyq = qw * qsy + qx * qsz - qy * qsw - qz * qsx
    ezq = qw * qsz - qx * qsy + qy * qsx - qz * qsw
    sgn = 2.0 if ew >= 0.0 else -2.0
    rmx, rmy, rmz = g[G_RMX], g[G_RMY], g[G_RMZ]
    cc = g[G_APX] * sgn * exq
    rsx = rmx if cc > rmx else (-rmx if cc < -rmx else cc)
    cc = g[G_APY] * sgn * eyq
    rsy = rmy if cc > rmy else (-rmy if cc < -rmy else cc)
    cc = g[G_APZ] * sgn * ezq
    rsz = rmz if cc > rmz else (-rmz if cc < -rmz else cc)
    c[C_RATE_SP], c[C_RATE_SP + 1], c[C_RATE_SP + 2] = rsx, rsy, rsz
    # -- rate PID -> angular acceleration -> torque
    wx, wy, wz = e[S_WX], e[S_WY], e[S_WZ]
    if c[C_HAS_W_PREV] != 0.0:
        wp0, wp1, wp2 = c[C_W_PREV], c[C_W_PREV + 1], c[C_W_PREV + 2]
    else:
        wp0, wp1, wp2 = wx, wy, wz
    c[C_W_PREV], c[C_W_PREV + 1], c[C_W_PREV + 2], c[C_HAS_W_PREV] = wx, wy, wz, 1.0
    erx, ery, erz = rsx - wx, rsy - wy, rsz - wz
    rlim = g[G_RLIM]
    cc = c[C_INT_R] + g[G_RIX] * erx * dt
    c[C_INT_R] = rlim if cc > rlim else (-rlim if cc < -rlim else cc)
    cc = c[C_INT_R + 1] + g[G_RIY] * ery * dt
    c[C_INT_R + 1] = rlim if cc > rlim else (-rlim if cc < -rlim else cc)
    cc = c[C_INT_R + 2] + g[G_RIZ] * erz * dt
    c[C_INT_R + 2] = rlim if cc > rlim else (-rlim if cc < -rlim else cc)
    alx = g[G_RPX] * erx + c[C_INT_R] - g[G_RDX] * (wx - wp0) / dt
    aly = g[G_RPY] * ery + c[C_INT_R + 1] - g[G_RDY] * (wy - wp1) / dt
    alz = g[G_RPZ] * erz + c[C_INT_R + 2] - g[G_RDZ] * (wz - wp2) / dt
    m1, m2, m3, m4 = mix_kernel(g, thrust, g[G_JX] * alx, g[G_JY] * aly, g[G_JZ] * alz)
    c[C_MOTORS], c[C_MOTORS + 1], c[C_MOTORS + 2], c[C_MOTORS + 3] = m1, m2, m3, m4


@kernel
def mix_kernel(g, thrust, tx, ty, tz):
    """Quad-X allocation with PX4-style desaturation: the four motor outputs 0..1 (PX4 order) of the
    collective ``thrust`` (normalized) and the torque ``tx, ty, tz`` (FRD, N m), gains ``g``."""
    c = thrust  # normalized collective = fraction of each rotor's maximum thrust
    kx, ky, kz = g[G_KMIX_X], g[G_KMIX_Y], g[G_KMIX_Z]
    # roll/pitch part per motor (PX4 order: FR, RL, FL, RR); FR = -RL, FL = -RR
    r1 = -tx * kx + ty * ky
    r3 = tx * kx + ty * ky
    rmax = r1 if r1 > r3 else r3
    if -r1 > rmax:
        rmax = -r1
    if -r3 > rmax:
        rmax = -r3
    if 2.0 * rmax > 1.0:  # span max - min = 2 rmax: scale roll/pitch into the output range
        s = 0.5 / rmax
        r1 *= s
        r3 *= s
        rmax = 0.5
    # collective shifted into [rmax, 1 - rmax] (priority to roll/pitch)
    c = rmax if c < rmax else (1.0 - rmax if c > 1.0 - rmax else c)
    f1, f2, f3, f4 = c + r1, c - r1, c + r3, c - r3
    # yaw last: scale it into the remaining margin (motors 1, 2 get +y, motors 3, 4 get -y)
    y = tz * kz
    if y != 0.0:
        ay = abs(y)
        room = min(1.0 - f1, 1.0 - f2, f3, f4) if y > 0 else min(f1, f2, 1.0 - f3, 1.0 - f4)
        if ay > room:
            y = room if y > 0 else -room
            if room < 0.0:
                y = 0.0
        f1 += y
        f2 += y
        f3 -= y
        f4 -= y
    f, gl, g2, k4, inv2f = g[G_FAC], g[G_FAC_LIN], g[G_FAC_LIN2], g[G_FAC_4F], g[G_FAC_INV2F]
    if f <= 1e-9:
        return (f1 if f1 > 0.0 else 0.0, f2 if f2 > 0.0 else 0.0, f3 if f3 > 0.0 else 0.0, f4 if f4 > 0.0 else 0.0)
    # the inverse of the THR_MDL_FAC curve (as ``output_for``)
    return ((math.sqrt(g2 + k4 * f1) - gl) * inv2f if f1 > 0.0 else 0.0,
            (math.sqrt(g2 + k4 * f2) - gl) * inv2f if f2 > 0.0 else 0.0,
            (math.sqrt(g2 + k4 * f3) - gl) * inv2f if f3 > 0.0 else 0.0,
            (math.sqrt(g2 + k4 * f4) - gl) * inv2f if f4 > 0.0 else 0.0)


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


@kernel
def _quat_from_columns(x0, x1, x2, y0, y1, y2, z0, z1, z2):
    """Quaternion (w, x, y, z) of the rotation matrix with columns x, y, z (Shepperd's method)."""
    # R[i][j] = column j, component i: r01 = y0, r10 = x1, ...
    tr = x0 + y1 + z2
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (y2 - z1) / s, (z0 - x2) / s, (x1 - y0) / s
    elif x0 > y1 and x0 > z2:
        s = 2.0 * math.sqrt(1.0 + x0 - y1 - z2)
        w, x, y, z = (y2 - z1) / s, 0.25 * s, (y0 + x1) / s, (z0 + x2) / s
    elif y1 > z2:
        s = 2.0 * math.sqrt(1.0 + y1 - x0 - z2)
        w, x, y, z = (z0 - x2) / s, (y0 + x1) / s, 0.25 * s, (z1 + y2) / s
    else:
        s = 2.0 * math.sqrt(1.0 + z2 - x0 - y1)
        w, x, y, z = (x1 - y0) / s, (z0 + x2) / s, (z1 + y2) / s, 0.25 * s
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)
