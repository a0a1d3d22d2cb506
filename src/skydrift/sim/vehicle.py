"""6-DoF rigid-body quadrotor (x500 parameters): motors, rotor and body drag, wind.

The true vehicle of the simulator.  State: position and velocity (NED, m, m/s),
attitude ``q_nb`` (w, x, y, z, body FRD -> NED), body rate (FRD, rad/s) and the four
rotor speeds (rad/s).  Per step (fixed ``dt_s``, 500 Hz by default):

* motors: ``w_cmd = u * w_max`` with first-order lag, time constant ``tau_up`` when
  speeding up and ``tau_down`` when slowing down, discretized exactly;
* rotor thrust ``T_i = k_f w_i^2`` along body -z, yaw reaction ``+-k_m T_i`` (PX4 quad-X
  order: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW);
* rotor drag ``-k_rd (sum w_i) v_air,xy`` (body) and quadratic body drag
  ``-c_b |v_air| v_air`` (body), with ``v_air = v - wind``;
* translation with constant acceleration over the step (exact for free fall);
* rotation: Euler's equations ``J dw/dt = tau - w x J w - c_w w`` (explicit midpoint), attitude by
  the exact exponential of the body rate over the step.

Everything is written on Python floats: numpy's per-call overhead on 3-vectors would
cost more than the whole step.  ``specific_force_frd_m_s2`` (what an ideal
accelerometer measures) is kept from the last step for the IMU model.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from ..frames import GRAVITY_M_S2

# PX4 quad-X order, FRD body: (x forward sign, y right sign, spin: +1 CCW seen from above).
QUAD_X_LAYOUT = ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0))


@dataclass(frozen=True)
class VehicleParams:
    """Physical constants of the simulated quadrotor (defaults: PX4 Gazebo x500).

    Attributes
    ----------
    mass_kg : float
        Total mass (kg).
    inertia_kg_m2 : tuple of float
        Principal moments of inertia (Jxx, Jyy, Jzz) about FRD axes (kg m^2).
    arm_x_m, arm_y_m : float
        Rotor offsets from the centre of mass along body x and y (m); rotors at (+-x, +-y).
    motor_constant_n_s2 : float
        Thrust per squared rotor speed, ``T = k_f w^2`` (N / (rad/s)^2).
    moment_constant_m : float
        Yaw reaction torque per thrust (N m / N = m).
    rotor_speed_max_rad_s : float
        Rotor speed at full output (rad/s); output u in 0..1 commands ``u * max``.
    motor_tau_up_s, motor_tau_down_s : float
        Motor time constants when accelerating / decelerating (s).
    rotor_drag_n_s_m : float
        Rotor (induced) drag per rotor: force per (rad/s of rotor speed * m/s of in-plane airspeed).
    body_drag_n_s2_m2 : tuple of float
        Quadratic body drag coefficients per body axis (N / (m/s)^2) = 0.5 rho Cd A.
    angular_drag_n_m_s : float
        Linear aerodynamic damping of the body rate (N m / (rad/s)).
    """

    mass_kg: float = 2.0
    inertia_kg_m2: tuple[float, float, float] = (0.02167, 0.02167, 0.04)
    arm_x_m: float = 0.174
    arm_y_m: float = 0.174
    motor_constant_n_s2: float = 8.54858e-6
    moment_constant_m: float = 0.016
    rotor_speed_max_rad_s: float = 1000.0
    motor_tau_up_s: float = 0.0125
    motor_tau_down_s: float = 0.025
    rotor_drag_n_s_m: float = 8.06428e-5
    body_drag_n_s2_m2: tuple[float, float, float] = (0.03, 0.03, 0.06)
    angular_drag_n_m_s: float = 2.0e-3

    @classmethod
    def preset(cls, name: str = "x500") -> "VehicleParams":
        """Named parameter sets: ``"x500"`` (PX4 Gazebo x500) only, for now."""
        if name != "x500":
            raise ValueError(f"unknown vehicle preset {name!r} (known: 'x500')")
        return cls()

    @property
    def max_thrust_n(self) -> float:
        """Total thrust at full output (N)."""
        return 4.0 * self.motor_constant_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def hover_thrust(self) -> float:
        """Normalized collective thrust (0..1 of ``max_thrust_n``) that balances gravity."""
        return self.mass_kg * GRAVITY_M_S2 / self.max_thrust_n

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        return asdict(self)


@dataclass
class RigidBodyState:
    """A snapshot of the true vehicle state (floats/tuples; see module docstring for frames)."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q_nb: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    omega_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_speed_rad_s: tuple[float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0))


class Quadrotor:
    """The true 6-DoF quadrotor, stepped with ``step(motor_outputs, dt_s, wind)``.

    Parameters
    ----------
    params : VehicleParams
        Physical constants.
    state : RigidBodyState, optional
        Initial state; default at rest at the origin, level, rotors stopped.
    """

    __slots__ = (
        "params", "px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
        "rot", "fx", "fy", "fz", "_k", "_lag_cache", "_lag_dt", "_lag",
    )

    def __init__(self, params: VehicleParams | None = None, state: RigidBodyState | None = None) -> None:
        self.params = params or VehicleParams()
        p = self.params
        jx, jy, jz = p.inertia_kg_m2
        # constants as one tuple: a single unpack per step is the cheapest access in CPython
        self._k = (
            p.mass_kg, jx, jy, jz, p.motor_constant_n_s2, p.moment_constant_m, p.rotor_speed_max_rad_s,
            p.motor_tau_up_s, p.motor_tau_down_s, p.arm_x_m, p.arm_y_m, p.rotor_drag_n_s_m,
            p.body_drag_n_s2_m2[0], p.body_drag_n_s2_m2[1], p.body_drag_n_s2_m2[2], p.angular_drag_n_m_s,
        )
        self._lag_cache: dict[float, tuple[float, float]] = {}
        self._lag_dt = None
        self._lag = (0.0, 0.0)
        self.reset(state)

    def reset(self, state: RigidBodyState | None = None) -> None:
        """Set the state (default: at rest at the origin, level, rotors stopped)."""
        s = state or RigidBodyState()
        self.px, self.py, self.pz = map(float, s.pos_ned_m)
        self.vx, self.vy, self.vz = map(float, s.vel_ned_m_s)
        n = math.sqrt(sum(c * c for c in s.q_nb))
        self.qw, self.qx, self.qy, self.qz = (float(c) / n for c in s.q_nb)
        self.wx, self.wy, self.wz = map(float, s.omega_frd_rad_s)
        self.rot = [float(w) for w in s.rotor_speed_rad_s]
        self.fx, self.fy, self.fz = 0.0, 0.0, 0.0

    @classmethod
    def hovering(cls, params: VehicleParams | None = None, pos_ned_m=(0.0, 0.0, -10.0), yaw_rad: float = 0.0) -> "Quadrotor":
        """A vehicle in trimmed hover at ``pos_ned_m`` (rotors at the hover speed)."""
        p = params or VehicleParams()
        w_hover = math.sqrt(p.mass_kg * GRAVITY_M_S2 / (4.0 * p.motor_constant_n_s2))
        q = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
        v = cls(p, RigidBodyState(pos_ned_m=tuple(pos_ned_m), q_nb=q, rotor_speed_rad_s=(w_hover,) * 4))
        v.fz = -GRAVITY_M_S2
        return v

    # -- readable state -------------------------------------------------------------
    @property
    def state(self) -> RigidBodyState:
        """The current true state."""
        return RigidBodyState(
            (self.px, self.py, self.pz), (self.vx, self.vy, self.vz), (self.qw, self.qx, self.qy, self.qz),
            (self.wx, self.wy, self.wz), tuple(self.rot),
        )

    @property
    def specific_force_frd_m_s2(self) -> tuple[float, float, float]:
        """Non-gravitational acceleration of the last step in body axes (what an ideal accelerometer reads)."""
        return (self.fx, self.fy, self.fz)

    def motor_lag_factors(self, dt_s: float) -> tuple[float, float]:
        """Exact first-order lag blend factors (up, down) for a step of ``dt_s``."""
        if dt_s == self._lag_dt:
            return self._lag
        f = self._lag_cache.get(dt_s)
        if f is None:
            tup, tdn = self._k[7], self._k[8]
            f = (1.0 - math.exp(-dt_s / tup), 1.0 - math.exp(-dt_s / tdn))
            self._lag_cache[dt_s] = f
        self._lag_dt, self._lag = dt_s, f
        return f

    # -- dynamics ---------------------------------------------------------------------
    def step(self, motor_outputs, dt_s: float, wind_ned_m_s=(0.0, 0.0, 0.0)) -> None:
        """Advance by ``dt_s`` with the four motor outputs (0..1, PX4 order) and the wind (NED, m/s)."""
        self.advance(motor_outputs, dt_s, (wind_ned_m_s,), 0, 1)

    def advance(self, motor_outputs, dt_s: float, winds, k0: int, n: int) -> tuple[float, float, float, float, float, float]:
        """``n`` steps of ``dt_s`` with constant motor outputs and the winds ``winds[k0:k0+n]`` (NED, m/s).

        Returns the sums over the steps of the specific force (FRD, m/s^2) and of the body rate
        after each step (FRD, rad/s), which is what an IMU integrates.  The state stays in local
        variables across the steps (the cheapest form in CPython).
        """
        m, jx, jy, jz, kf, km, wmax, _, _, lx, ly, krd0, cbx, cby, cbz, cw = self._k
        a_up, a_dn = self.motor_lag_factors(dt_s)
        h = 0.5 * dt_s * dt_s
        hd = 0.5 * dt_s
        u1, u2, u3, u4 = motor_outputs
        u1 = 0.0 if u1 < 0.0 else (wmax if u1 > 1.0 else u1 * wmax)
        u2 = 0.0 if u2 < 0.0 else (wmax if u2 > 1.0 else u2 * wmax)
        u3 = 0.0 if u3 < 0.0 else (wmax if u3 > 1.0 else u3 * wmax)
        u4 = 0.0 if u4 < 0.0 else (wmax if u4 > 1.0 else u4 * wmax)
        w1, w2, w3, w4 = self.rot
        px, py, pz, vx, vy, vz = self.px, self.py, self.pz, self.vx, self.vy, self.vz
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        wx, wy, wz = self.wx, self.wy, self.wz
        fx = fy = fz = 0.0
        sfx = sfy = sfz = swx = swy = swz = 0.0
        for k in range(k0, k0 + n):
            # motors (first-order lag, exact) -> thrusts and torques
            w1 += (u1 - w1) * (a_up if u1 > w1 else a_dn)
            w2 += (u2 - w2) * (a_up if u2 > w2 else a_dn)
            w3 += (u3 - w3) * (a_up if u3 > w3 else a_dn)
            w4 += (u4 - w4) * (a_up if u4 > w4 else a_dn)
            t1, t2, t3, t4 = kf * w1 * w1, kf * w2 * w2, kf * w3 * w3, kf * w4 * w4
            thrust = t1 + t2 + t3 + t4
            tau_x = ly * (-t1 + t2 + t3 - t4)
            tau_y = lx * (t1 - t2 + t3 - t4)
            tau_z = km * (t1 + t2 - t3 - t4)

            r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
            r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
            r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
            wn = winds[k]
            ax_n, ay_n, az_n = vx - wn[0], vy - wn[1], vz - wn[2]
            # air velocity in body axes (R^T v)
            ub = r00 * ax_n + r10 * ay_n + r20 * az_n
            vb = r01 * ax_n + r11 * ay_n + r21 * az_n
            wb = r02 * ax_n + r12 * ay_n + r22 * az_n
            speed = math.sqrt(ub * ub + vb * vb + wb * wb)
            krd = krd0 * (w1 + w2 + w3 + w4)
            fx = (-krd * ub - cbx * speed * ub) / m
            fy = (-krd * vb - cby * speed * vb) / m
            fz = (-thrust - cbz * speed * wb) / m
            axn = r00 * fx + r01 * fy + r02 * fz
            ayn = r10 * fx + r11 * fy + r12 * fz
            azn = r20 * fx + r21 * fy + r22 * fz + GRAVITY_M_S2
            px += vx * dt_s + axn * h
            py += vy * dt_s + ayn * h
            pz += vz * dt_s + azn * h
            vx += axn * dt_s
            vy += ayn * dt_s
            vz += azn * dt_s

            # rotation: Euler's equations by the explicit midpoint rule (the gyroscopic term is
            # energy-neutral only if not over-shot), then the exact attitude increment of the mean rate
            mx = wx + hd * (tau_x - (jz - jy) * wy * wz - cw * wx) / jx
            my = wy + hd * (tau_y - (jx - jz) * wz * wx - cw * wy) / jy
            mz = wz + hd * (tau_z - (jy - jx) * wx * wy - cw * wz) / jz
            nwx = wx + dt_s * (tau_x - (jz - jy) * my * mz - cw * mx) / jx
            nwy = wy + dt_s * (tau_y - (jx - jz) * mz * mx - cw * my) / jy
            nwz = wz + dt_s * (tau_z - (jy - jx) * mx * my - cw * mz) / jz
            ox, oy, oz = 0.5 * (wx + nwx) * dt_s, 0.5 * (wy + nwy) * dt_s, 0.5 * (wz + nwz) * dt_s
            ang = math.sqrt(ox * ox + oy * oy + oz * oz)
            if ang > 1e-12:
                sa = math.sin(0.5 * ang) / ang
                dw, dx, dy, dz = math.cos(0.5 * ang), ox * sa, oy * sa, oz * sa
                nqw = qw * dw - qx * dx - qy * dy - qz * dz
                nqx = qw * dx + qx * dw + qy * dz - qz * dy
                nqy = qw * dy - qx * dz + qy * dw + qz * dx
                nqz = qw * dz + qx * dy - qy * dx + qz * dw
                nn = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
                qw, qx, qy, qz = nqw * nn, nqx * nn, nqy * nn, nqz * nn
            wx, wy, wz = nwx, nwy, nwz
            sfx += fx
            sfy += fy
            sfz += fz
            swx += wx
            swy += wy
            swz += wz
        rot = self.rot
        rot[0], rot[1], rot[2], rot[3] = w1, w2, w3, w4
        self.px, self.py, self.pz, self.vx, self.vy, self.vz = px, py, pz, vx, vy, vz
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.wx, self.wy, self.wz = wx, wy, wz
        self.fx, self.fy, self.fz = fx, fy, fz
        return sfx, sfy, sfz, swx, swy, swz
