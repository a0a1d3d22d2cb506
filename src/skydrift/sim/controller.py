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

from ..frames import GRAVITY_M_S2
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


class CascadeController:
    """The cascade, one ``update`` per control cycle.

    After ``update``: ``motors`` (4 outputs 0..1, PX4 order), ``thrust_sp`` (normalized
    collective), ``rate_sp`` (FRD, rad/s), ``q_sp`` (attitude setpoint, body->NED),
    ``acc_sp`` (NED, m/s^2).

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
        # all gains as one tuple (one unpack per cycle is the cheapest access in CPython)
        self._g = (
            *p.pos_p, *p.vel_p, *p.vel_i, *p.vel_d, p.vel_max_xy_m_s, p.vel_max_z_m_s, p.vel_int_limit_m_s2,
            math.tan(p.tilt_max_rad), p.thrust_min, p.thrust_max, *p.att_p, *p.rate_max_rad_s, *p.rate_p,
            *p.rate_i, *p.rate_d, p.rate_int_limit_rad_s2, *v.inertia_kg_m2,
        )
        tr = self._t_rotor_max
        self._kmix = (1.0 / (4.0 * v.arm_y_m * tr), 1.0 / (4.0 * v.arm_x_m * tr), 1.0 / (4.0 * v.moment_constant_m * tr))
        f = min(max(p.thr_mdl_fac, 0.0), 1.0)
        self._fac = (f, 1.0 - f, (1.0 - f) ** 2, 4.0 * f, 0.5 / f if f > 1e-9 else 0.0)
        self._yaw_cached = None
        self._cs_yaw = (1.0, 0.0)
        self.reset()

    def reset(self) -> None:
        """Clear integrators and memories; outputs at hover."""
        self.int_v = [0.0, 0.0, 0.0]
        self.int_r = [0.0, 0.0, 0.0]
        self._w_prev = None
        self._v_prev = None
        self._vdot = [0.0, 0.0, 0.0]
        h = self._hover
        self.thrust_sp = h
        self.motors = [self.output_for(h)] * 4
        self.rate_sp = (0.0, 0.0, 0.0)
        self.q_sp = (1.0, 0.0, 0.0, 0.0)
        self.acc_sp = (0.0, 0.0, 0.0)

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
        self.int_v[2] = _clip(GRAVITY_M_S2 - t * GRAVITY_M_S2 / self._hover, self.params.vel_int_limit_m_s2)
        self.thrust_sp = t
        self.motors = [self.output_for(t)] * 4

    def update(self, est, ref_pos, ref_vel, ref_acc, yaw_sp: float) -> None:
        """One control cycle on the estimate ``est`` (attributes px.., vx.., qw.., wx..)."""
        (ppx, ppy, ppz, vpx, vpy, vpz, vix, viy, viz, vdx, vdy, vdz, vmax_xy, vmax_z, vlim, tan_tilt,
         thr_min, thr_max, apx, apy, apz, rmx, rmy, rmz, rpx, rpy, rpz, rix, riy, riz, rdx, rdy, rdz,
         rlim, jx, jy, jz) = self._g
        dt = self.dt_s
        # -- position P -> velocity setpoint
        vsx = ref_vel[0] + ppx * (ref_pos[0] - est.px)
        vsy = ref_vel[1] + ppy * (ref_pos[1] - est.py)
        vsz = ref_vel[2] + ppz * (ref_pos[2] - est.pz)
        sxy = math.sqrt(vsx * vsx + vsy * vsy)
        if sxy > vmax_xy:
            vsx *= vmax_xy / sxy
            vsy *= vmax_xy / sxy
        vsz = vmax_z if vsz > vmax_z else (-vmax_z if vsz < -vmax_z else vsz)  # _clip, inlined (as below)
        # -- velocity PID -> acceleration setpoint
        vx, vy, vz = est.vx, est.vy, est.vz
        vp = self._v_prev if self._v_prev is not None else (vx, vy, vz)
        vd = self._vdot
        # velocity derivative, low-passed (~5 Hz) as PX4's vel_dot
        a_lp = dt / (dt + 0.032)
        vd[0] += a_lp * ((vx - vp[0]) / dt - vd[0])
        vd[1] += a_lp * ((vy - vp[1]) / dt - vd[1])
        vd[2] += a_lp * ((vz - vp[2]) / dt - vd[2])
        self._v_prev = (vx, vy, vz)
        ex, ey, ez = vsx - vx, vsy - vy, vsz - vz
        iv = self.int_v
        c = iv[0] + vix * ex * dt
        iv[0] = vlim if c > vlim else (-vlim if c < -vlim else c)
        c = iv[1] + viy * ey * dt
        iv[1] = vlim if c > vlim else (-vlim if c < -vlim else c)
        c = iv[2] + viz * ez * dt
        iv[2] = vlim if c > vlim else (-vlim if c < -vlim else c)
        # D on the measured acceleration relative to the feed-forward (damps without fighting it)
        ax = ref_acc[0] + vpx * ex + iv[0] - vdx * (vd[0] - ref_acc[0])
        ay = ref_acc[1] + vpy * ey + iv[1] - vdy * (vd[1] - ref_acc[1])
        az = ref_acc[2] + vpz * ez + iv[2] - vdz * (vd[2] - ref_acc[2])
        self.acc_sp = (ax, ay, az)
        # -- thrust vector (force direction, up = -z), tilt limited, vertical first
        fx, fy, fz = ax, ay, az - GRAVITY_M_S2
        if fz > -0.1 * GRAVITY_M_S2:
            fz = -0.1 * GRAVITY_M_S2
        fh = math.sqrt(fx * fx + fy * fy)
        fh_max = -fz * tan_tilt
        if fh > fh_max:
            fx *= fh_max / fh
            fy *= fh_max / fh
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        thrust = fn * self._hover / GRAVITY_M_S2
        thrust = thr_min if thrust < thr_min else (thr_max if thrust > thr_max else thrust)
        self.thrust_sp = thrust
        # -- attitude setpoint: body z = -f/|f|, yaw (PX4 bodyzToAttitude)
        zx, zy, zz = -fx / fn, -fy / fn, -fz / fn
        if yaw_sp != self._yaw_cached:
            self._yaw_cached = yaw_sp
            self._cs_yaw = (math.cos(yaw_sp), math.sin(yaw_sp))
        cy, sy = self._cs_yaw
        # body x = y_c x z_b, y_c = (-sin yaw, cos yaw, 0)
        bx, by, bz = cy * zz, sy * zz, -sy * zy - cy * zx
        nb = 1.0 / math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx * nb, by * nb, bz * nb
        # body y = z_b x x_b
        yx, yy, yz = zy * bz - zz * by, zz * bx - zx * bz, zx * by - zy * bx
        qsw, qsx, qsy, qsz = _quat_from_columns(bx, by, bz, yx, yy, yz, zx, zy, zz)
        self.q_sp = (qsw, qsx, qsy, qsz)
        # -- attitude P: q_err = q^-1 (x) q_sp
        qw, qx, qy, qz = est.qw, est.qx, est.qy, est.qz
        ew = qw * qsw + qx * qsx + qy * qsy + qz * qsz
        exq = qw * qsx - qx * qsw - qy * qsz + qz * qsy
        eyq = qw * qsy + qx * qsz - qy * qsw - qz * qsx
        ezq = qw * qsz - qx * qsy + qy * qsx - qz * qsw
        sgn = 2.0 if ew >= 0.0 else -2.0
        c = apx * sgn * exq
        rsx = rmx if c > rmx else (-rmx if c < -rmx else c)
        c = apy * sgn * eyq
        rsy = rmy if c > rmy else (-rmy if c < -rmy else c)
        c = apz * sgn * ezq
        rsz = rmz if c > rmz else (-rmz if c < -rmz else c)
        self.rate_sp = (rsx, rsy, rsz)
        # -- rate PID -> angular acceleration -> torque
        wx, wy, wz = est.wx, est.wy, est.wz
        wp = self._w_prev if self._w_prev is not None else (wx, wy, wz)
        self._w_prev = (wx, wy, wz)
        ir = self.int_r
        erx, ery, erz = rsx - wx, rsy - wy, rsz - wz
        c = ir[0] + rix * erx * dt
        ir[0] = rlim if c > rlim else (-rlim if c < -rlim else c)
        c = ir[1] + riy * ery * dt
        ir[1] = rlim if c > rlim else (-rlim if c < -rlim else c)
        c = ir[2] + riz * erz * dt
        ir[2] = rlim if c > rlim else (-rlim if c < -rlim else c)
        alx = rpx * erx + ir[0] - rdx * (wx - wp[0]) / dt
        aly = rpy * ery + ir[1] - rdy * (wy - wp[1]) / dt
        alz = rpz * erz + ir[2] - rdz * (wz - wp[2]) / dt
        self.motors = self._mix(thrust, jx * alx, jy * aly, jz * alz)

    def _mix(self, thrust: float, tx: float, ty: float, tz: float) -> list[float]:
        """Quad-X allocation with PX4-style desaturation; returns motor outputs 0..1."""
        c = thrust  # normalized collective = fraction of each rotor's maximum thrust
        kx, ky, kz = self._kmix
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
        f, g, g2, k4, inv2f = self._fac
        if f <= 1e-9:
            return [f1 if f1 > 0.0 else 0.0, f2 if f2 > 0.0 else 0.0, f3 if f3 > 0.0 else 0.0, f4 if f4 > 0.0 else 0.0]
        sq = math.sqrt  # the inverse of the THR_MDL_FAC curve, inlined (four calls per cycle cost more)
        return [(sq(g2 + k4 * f1) - g) * inv2f if f1 > 0.0 else 0.0, (sq(g2 + k4 * f2) - g) * inv2f if f2 > 0.0 else 0.0,
                (sq(g2 + k4 * f3) - g) * inv2f if f3 > 0.0 else 0.0, (sq(g2 + k4 * f4) - g) * inv2f if f4 > 0.0 else 0.0]


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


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
