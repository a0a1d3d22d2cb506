"""6-DoF rigid-body quadrotor (x500 parameters): motors, battery, rotor aerodynamics, wind.

The true vehicle of the simulator.  State: position and velocity (NED, m, m/s),
attitude ``q_nb`` (w, x, y, z, body FRD -> NED), body rate (FRD, rad/s), the four
rotor speeds (rad/s) and the battery charge.  ``VehicleParams`` holds the *nominal*
airframe (what the controller is tuned for) and the spread of each physical effect;
``VehicleParams.draw(rng)`` gives one seeded airframe with its own per-motor gains, time
constants, inertia and battery state (docs/simulator.md lists every effect and its
source).  Per step (fixed ``dt_s``, 500 Hz by default):

* motors: steady rotor speed ``w_ss = w_max V/V_full sqrt((1 - f) u + f u^2)`` (PX4's
  THR_MDL_FAC thrust curve with the airframe's true factor ``f``, battery voltage ``V``),
  reached with a first-order lag, per-motor time constants ``tau_up`` when speeding up and
  ``tau_down`` when slowing down, discretized exactly;
* rotor thrust ``T_i = g_i k_f w_i^2 k_ge`` along body -z (per-motor gain ``g_i``, ground
  effect ``k_ge = 1 / (1 - (R / 4h)^2)``, Cheeseman & Bennett), yaw reaction ``+-m_i k_m T_i``
  (PX4 quad-X order: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW);
* rotor drag ``-k_rd (sum w_i) v_air,xy`` (body), blade flapping moment
  ``k_bf (sum w_i) (-v_air,y, +v_air,x, 0)`` (body) and quadratic body drag
  ``-c_b |v_air| v_air`` (body), with ``v_air = v - wind``;
* battery: current ``I = P / V`` with the induced rotor power ``P = T^1.5 / (sqrt(2 rho A) FM eta)``,
  terminal voltage ``V = V_oc(soc) - R_int I``, charge drawn per step (sag under load and over the flight);
* translation with constant acceleration over the step (exact for free fall);
* rotation: Euler's equations ``J dw/dt = tau - w x J w - c_w w`` (explicit midpoint), attitude by
  the exact exponential of the body rate over the step.

The step is ``advance_kernel``, compiled with numba (``skydrift.sim.jit``) on the float64
state array of ``Quadrotor``, written out on scalars (3-vectors as numpy arrays would cost
more than the whole step).  ``specific_force_frd_m_s2`` (what an ideal accelerometer
measures) is kept from the last step for the IMU model.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..frames import GRAVITY_M_S2
from .jit import kernel

# PX4 quad-X order, FRD body: (x forward sign, y right sign, spin: +1 CCW seen from above).
QUAD_X_LAYOUT = ((1.0, 1.0, 1.0), (-1.0, -1.0, 1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0))


@dataclass(frozen=True)
class VehicleParams:
    """Physical constants of the simulated quadrotor (defaults: the PX4 Gazebo x500 airframe).

    The nominal values are the airframe datasheet (what the controller's mixer and gains
    assume); the ``*_spread`` entries are the standard deviations of the per-airframe
    deviations that ``draw`` samples, and the per-motor tuples hold one drawn airframe.
    Sources and values of every entry: docs/simulator.md.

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
        Rotor speed at full output and full battery (rad/s).
    thrust_curve_fac : float
        True thrust curve of motor + ESC + propeller, PX4's THR_MDL_FAC form: at steady state
        the thrust fraction is ``(1 - f) u + f u^2`` of the output ``u`` (1 = rotor speed
        proportional to the output).
    motor_tau_up_s, motor_tau_down_s : float
        Motor time constants when accelerating / decelerating (s).
    rotor_drag_n_s_m : float
        Rotor (induced) drag per rotor: force per (rad/s of rotor speed * m/s of in-plane airspeed).
    blade_flapping_n_m_s : float
        Blade flapping moment per (rad/s of rotor speed summed over the rotors * m/s of in-plane airspeed).
    body_drag_n_s2_m2 : tuple of float
        Quadratic body drag coefficients per body axis (N / (m/s)^2) = 0.5 rho Cd A.
    angular_drag_n_m_s : float
        Linear aerodynamic damping of the body rate (N m / (rad/s)).
    rotor_radius_m : float
        Propeller radius (m), for the ground effect and the induced power.
    battery_cells, battery_capacity_ah, battery_r_internal_ohm : int, float, float
        Li-ion/LiPo pack: cells in series, capacity (A h), internal resistance (ohm).
    battery_soc : float
        State of charge at the start of the simulation (0..1).
    battery_v_full_v : float
        Open-circuit pack voltage at full charge (V), the voltage ``rotor_speed_max_rad_s`` refers to.
    power_efficiency : float
        Figure of merit times motor/ESC efficiency: induced power / electrical power.
    motor_thrust_gain, motor_torque_gain, motor_tau_scale : tuple of float
        Per-motor factors of the drawn airframe on ``motor_constant_n_s2``,
        ``moment_constant_m`` and the motor time constants (1 = nominal).
    mass_spread, inertia_spread, motor_thrust_spread, motor_torque_spread, motor_tau_spread : float
        Relative standard deviations used by ``draw``.
    thrust_curve_fac_spread : float
        Standard deviation of ``thrust_curve_fac`` used by ``draw``.
    battery_soc_range : tuple of float
        ``draw`` takes the start charge uniformly in this range.
    """

    mass_kg: float = 2.0
    inertia_kg_m2: tuple[float, float, float] = (0.02167, 0.02167, 0.04)
    arm_x_m: float = 0.174
    arm_y_m: float = 0.174
    motor_constant_n_s2: float = 8.54858e-6
    moment_constant_m: float = 0.016
    rotor_speed_max_rad_s: float = 1000.0
    thrust_curve_fac: float = 0.7
    motor_tau_up_s: float = 0.0125
    motor_tau_down_s: float = 0.025
    rotor_drag_n_s_m: float = 8.06428e-5
    blade_flapping_n_m_s: float = 3.0e-6
    body_drag_n_s2_m2: tuple[float, float, float] = (0.03, 0.03, 0.06)
    angular_drag_n_m_s: float = 2.0e-3
    rotor_radius_m: float = 0.127
    battery_cells: int = 4
    battery_capacity_ah: float = 5.0
    battery_r_internal_ohm: float = 0.03
    battery_soc: float = 0.95
    battery_v_full_v: float = 16.8
    power_efficiency: float = 0.5
    motor_thrust_gain: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    motor_torque_gain: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    motor_tau_scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    mass_spread: float = 0.02
    inertia_spread: float = 0.10
    motor_thrust_spread: float = 0.03
    motor_torque_spread: float = 0.05
    motor_tau_spread: float = 0.10
    thrust_curve_fac_spread: float = 0.05
    battery_soc_range: tuple[float, float] = (0.6, 1.0)

    @classmethod
    def preset(cls, name: str = "x500") -> "VehicleParams":
        """Named nominal airframes: ``"x500"`` (PX4 Gazebo x500) and ``"x500-ideal"`` (no mismatch effects)."""
        if name not in PRESETS:
            raise ValueError(f"unknown vehicle preset {name!r} (known: {', '.join(repr(k) for k in PRESETS)})")
        return PRESETS[name]

    @classmethod
    def ideal(cls) -> "VehicleParams":
        """The x500 without the mismatch effects: rotor speed proportional to the output, no battery sag,
        flapping or spreads (for tests of the dynamics, and as the old easy bench)."""
        return cls(thrust_curve_fac=1.0, blade_flapping_n_m_s=0.0, battery_r_internal_ohm=0.0, battery_capacity_ah=math.inf,
                   battery_soc=1.0, mass_spread=0.0, inertia_spread=0.0, motor_thrust_spread=0.0, motor_torque_spread=0.0,
                   motor_tau_spread=0.0, thrust_curve_fac_spread=0.0, battery_soc_range=(1.0, 1.0), rotor_radius_m=0.0)

    def draw(self, rng: np.random.Generator) -> "VehicleParams":
        """One airframe of this type: per-motor gains, time constants, mass, inertia, curve, battery.

        Draws in a fixed order from ``rng`` (same generator state -> same airframe).  The
        result has its spreads set to zero (drawing it again changes nothing).
        """
        e = rng.standard_normal(17).tolist()  # Python floats: numpy scalars would slow every step
        u = float(rng.random())
        lo, hi = self.battery_soc_range
        pos = lambda x: max(x, 0.05)  # noqa: E731 - a physical factor never flips sign
        return replace(
            self,
            mass_kg=self.mass_kg * pos(1.0 + self.mass_spread * e[0]),
            inertia_kg_m2=tuple(j * pos(1.0 + self.inertia_spread * e[1 + i]) for i, j in enumerate(self.inertia_kg_m2)),
            thrust_curve_fac=min(max(self.thrust_curve_fac + self.thrust_curve_fac_spread * e[4], 0.0), 1.0),
            motor_thrust_gain=tuple(g * pos(1.0 + self.motor_thrust_spread * e[5 + i]) for i, g in enumerate(self.motor_thrust_gain)),
            motor_torque_gain=tuple(g * pos(1.0 + self.motor_torque_spread * e[9 + i]) for i, g in enumerate(self.motor_torque_gain)),
            motor_tau_scale=tuple(g * pos(1.0 + self.motor_tau_spread * e[13 + i]) for i, g in enumerate(self.motor_tau_scale)),
            battery_soc=lo + (hi - lo) * u,
            mass_spread=0.0, inertia_spread=0.0, motor_thrust_spread=0.0, motor_torque_spread=0.0, motor_tau_spread=0.0,
            thrust_curve_fac_spread=0.0, battery_soc_range=(lo + (hi - lo) * u,) * 2,
        )

    @property
    def max_thrust_n(self) -> float:
        """Total nominal thrust at full output and full battery (N)."""
        return 4.0 * self.motor_constant_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def hover_thrust(self) -> float:
        """Normalized collective thrust (0..1 of ``max_thrust_n``) that balances gravity."""
        return self.mass_kg * GRAVITY_M_S2 / self.max_thrust_n

    def output_for_thrust_fraction(self, t: float) -> float:
        """Motor output ``u`` whose steady thrust fraction is ``t`` on this airframe's curve."""
        f = self.thrust_curve_fac
        if f <= 1e-9:
            return t
        return (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * t)) / (2.0 * f)

    def battery_open_circuit_v(self, soc: float) -> float:
        """Open-circuit pack voltage (V) at charge ``soc``: linear 3.5..4.2 V per cell (a LiPo's plateau)."""
        s = min(max(soc, 0.0), 1.0)
        return self.battery_v_full_v * (3.5 + 0.7 * s) / 4.2

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        d = asdict(self)
        if not math.isfinite(d["battery_capacity_ah"]):
            d["battery_capacity_ah"] = None
        return d


PRESETS: dict[str, VehicleParams] = {"x500": VehicleParams(), "x500-ideal": VehicleParams.ideal()}
"""The simulator's airframes: the one source of its physical constants."""

AIR_DENSITY_KG_M3 = 1.225


@dataclass
class RigidBodyState:
    """A snapshot of the true vehicle state (floats/tuples; see module docstring for frames)."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q_nb: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    omega_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_speed_rad_s: tuple[float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0))


# Layout of the true state (``Quadrotor.x``, float64): what the compiled step reads and writes.
X_PX, X_PY, X_PZ, X_VX, X_VY, X_VZ, X_QW, X_QX, X_QY, X_QZ, X_WX, X_WY, X_WZ = range(13)
X_ROT = 13  # four rotor speeds (rad/s), 13..16
X_FX, X_FY, X_FZ = 17, 18, 19  # specific force of the last step (FRD, m/s^2)
X_SOC, X_VOLTAGE, X_CURRENT = 20, 21, 22
X_EFF = 23  # four per-motor thrust efficiencies (1 = healthy), 23..26
N_X = 27
# Layout of the constants (``Quadrotor.k``): mass, inertia, per-motor thrust and yaw factors, ...
(K_M, K_JX, K_JY, K_JZ, K_KF1, K_KF2, K_KF3, K_KF4, K_KM1, K_KM2, K_KM3, K_KM4, K_WMAX, K_LX, K_LY, K_KRD, K_CBX, K_CBY,
 K_CBZ, K_CW, K_KBF, K_FAC, K_KP, K_RINT, K_CAP_AS, K_VFULL, K_RADIUS) = range(27)
N_K = 27

_SCALARS = (
    ("px", X_PX), ("py", X_PY), ("pz", X_PZ), ("vx", X_VX), ("vy", X_VY), ("vz", X_VZ), ("qw", X_QW), ("qx", X_QX),
    ("qy", X_QY), ("qz", X_QZ), ("wx", X_WX), ("wy", X_WY), ("wz", X_WZ), ("fx", X_FX), ("fy", X_FY), ("fz", X_FZ),
    ("soc", X_SOC), ("voltage_v", X_VOLTAGE), ("current_a", X_CURRENT),
)


def _state_property(i: int) -> property:
    def get(self) -> float:
        return float(self.x[i])

    def set(self, value: float) -> None:
        self.x[i] = value

    return property(get, set)


class Quadrotor:
    """The true 6-DoF quadrotor, stepped with ``step(motor_outputs, dt_s, wind)``.

    The state lives in the float64 array ``x`` (layout ``X_*``) and the constants in ``k``
    (layout ``K_*``), which the compiled ``advance_kernel`` works on; the attributes ``px``
    .. ``wz``, ``fx`` .. ``fz``, ``soc``, ``voltage_v``, ``current_a``, ``rot`` (rotor speeds,
    rad/s) and ``efficiency`` (per-motor thrust efficiency, 1 = healthy, set by faults) read
    and write it.

    Parameters
    ----------
    params : VehicleParams
        Physical constants.
    state : RigidBodyState, optional
        Initial state; default at rest at the origin, level, rotors stopped.
    """

    __slots__ = ("params", "x", "k", "_lag_cache", "_lag_dt", "_lag")

    def __init__(self, params: VehicleParams | None = None, state: RigidBodyState | None = None) -> None:
        self.params = params or VehicleParams()
        p = self.params
        jx, jy, jz = p.inertia_kg_m2
        g, m = p.motor_thrust_gain, p.motor_torque_gain
        km = p.moment_constant_m * p.motor_constant_n_s2  # yaw torque per squared rotor speed
        area = 4.0 * math.pi * p.rotor_radius_m**2
        # induced power factor P = T^1.5 * k_p (momentum theory over the four discs)
        k_p = 1.0 / (math.sqrt(2.0 * AIR_DENSITY_KG_M3 * area) * p.power_efficiency) if area > 0 else 0.0
        self.k = np.array([
            p.mass_kg, jx, jy, jz, p.motor_constant_n_s2 * g[0], p.motor_constant_n_s2 * g[1],
            p.motor_constant_n_s2 * g[2], p.motor_constant_n_s2 * g[3], km * g[0] * m[0], km * g[1] * m[1], km * g[2] * m[2], km * g[3] * m[3],
            p.rotor_speed_max_rad_s, p.arm_x_m, p.arm_y_m, p.rotor_drag_n_s_m,
            p.body_drag_n_s2_m2[0], p.body_drag_n_s2_m2[1], p.body_drag_n_s2_m2[2], p.angular_drag_n_m_s,
            p.blade_flapping_n_m_s, p.thrust_curve_fac,
            k_p, p.battery_r_internal_ohm, p.battery_capacity_ah * 3600.0, p.battery_v_full_v, p.rotor_radius_m,
        ], dtype=np.float64)
        self.x = np.zeros(N_X)
        self._lag_cache: dict[float, np.ndarray] = {}
        self._lag_dt = None
        self._lag = np.zeros(8)
        self.reset(state)

    @property
    def rot(self) -> list[float]:
        """The four rotor speeds (rad/s, PX4 order)."""
        return self.x[X_ROT:X_ROT + 4].tolist()

    @rot.setter
    def rot(self, value) -> None:
        self.x[X_ROT:X_ROT + 4] = value

    @property
    def efficiency(self) -> list[float]:
        """Per-motor thrust efficiency (1 = healthy), set by faults."""
        return self.x[X_EFF:X_EFF + 4].tolist()

    @efficiency.setter
    def efficiency(self, value) -> None:
        self.x[X_EFF:X_EFF + 4] = value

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
        self.efficiency = [1.0, 1.0, 1.0, 1.0]
        self.soc = float(self.params.battery_soc)
        self.current_a = 0.0
        self.voltage_v = self.params.battery_open_circuit_v(self.soc)

    @classmethod
    def hovering(cls, params: VehicleParams | None = None, pos_ned_m=(0.0, 0.0, -10.0), yaw_rad: float = 0.0) -> "Quadrotor":
        """A vehicle in hover at ``pos_ned_m``: each rotor at the speed that carries a quarter of the weight."""
        p = params or VehicleParams()
        w_hover = tuple(math.sqrt(p.mass_kg * GRAVITY_M_S2 / (4.0 * p.motor_constant_n_s2 * g)) for g in p.motor_thrust_gain)
        q = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
        v = cls(p, RigidBodyState(pos_ned_m=tuple(pos_ned_m), q_nb=q, rotor_speed_rad_s=w_hover))
        v.fz = -GRAVITY_M_S2
        return v

    def hover_outputs(self) -> list[float]:
        """Per-motor outputs that hold the current rotor speeds at the current battery voltage."""
        wmax = self.params.rotor_speed_max_rad_s * self.voltage_v / self.params.battery_v_full_v
        f = self.params.thrust_curve_fac
        out = []
        for w in self.rot:
            t = (w / wmax) ** 2
            out.append(t if f <= 1e-9 else (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * t)) / (2.0 * f))
        return out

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

    def motor_lag_factors(self, dt_s: float) -> np.ndarray:
        """Exact first-order lag blend factors (up 1..4, down 1..4) for a step of ``dt_s``."""
        if dt_s == self._lag_dt:
            return self._lag
        f = self._lag_cache.get(dt_s)
        if f is None:
            p = self.params
            tup = [p.motor_tau_up_s * c for c in p.motor_tau_scale]
            tdn = [p.motor_tau_down_s * c for c in p.motor_tau_scale]
            f = np.array([1.0 - math.exp(-dt_s / t) for t in tup + tdn])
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
        after each step (FRD, rad/s), which is what an IMU integrates (``advance_kernel``).
        """
        u = np.asarray(motor_outputs, dtype=np.float64)
        w = np.asarray(winds, dtype=np.float64).reshape(-1, 3)
        return advance_kernel(self.x, self.k, self.motor_lag_factors(float(dt_s)), u[0], u[1], u[2], u[3], float(dt_s), w,
                              int(k0), int(n))


for _name, _i in _SCALARS:  # px .. wz, fx .. fz, soc, voltage_v, current_a: views of Quadrotor.x
    setattr(Quadrotor, _name, _state_property(_i))
del _name, _i


@kernel
def advance_kernel(x, k, lag, u1, u2, u3, u4, dt_s, winds, k0, n):
    """``n`` physics steps of ``dt_s`` of the vehicle ``x`` (layout ``X_*``, updated in place).

    Parameters
    ----------
    x : (N_X,) float64
        True state, updated in place.
    k : (N_K,) float64
        Constants (``Quadrotor.k``).
    lag : (8,) float64
        Motor lag blend factors for ``dt_s`` (``Quadrotor.motor_lag_factors``).
    u1, u2, u3, u4 : float
        Motor outputs (0..1, PX4 order), held over the steps.
    dt_s : float
        Step (s).
    winds : (M, 3) float64
        Wind (NED, m/s) per physics step; steps ``k0 .. k0 + n - 1`` are used.
    k0, n : int
        First step index and number of steps.

    Returns
    -------
    tuple of 6 float
        Sums over the steps of the specific force (FRD, m/s^2) and of the body rate after each
        step (FRD, rad/s).
    """
    m, jx, jy, jz = k[K_M], k[K_JX], k[K_JY], k[K_JZ]
    kf1, kf2, kf3, kf4, km1, km2, km3, km4 = k[K_KF1], k[K_KF2], k[K_KF3], k[K_KF4], k[K_KM1], k[K_KM2], k[K_KM3], k[K_KM4]
    wmax, lx, ly, krd0, cbx, cby, cbz, cw = k[K_WMAX], k[K_LX], k[K_LY], k[K_KRD], k[K_CBX], k[K_CBY], k[K_CBZ], k[K_CW]
    kbf, fac = k[K_KBF], k[K_FAC]
    up1, up2, up3, up4, dn1, dn2, dn3, dn4 = lag[0], lag[1], lag[2], lag[3], lag[4], lag[5], lag[6], lag[7]
    # inertia differences of Euler's equations (the same values as written out in place)
    jzy, jxz, jyx = jz - jy, jx - jz, jy - jx
    h = 0.5 * dt_s * dt_s
    hd = 0.5 * dt_s
    # battery and ground effect change slowly: evaluated once per call (one control period)
    k_p, r_int, cap_as, v_full, radius = k[K_KP], k[K_RINT], k[K_CAP_AS], k[K_VFULL], k[K_RADIUS]
    wmax = wmax * x[X_VOLTAGE] / v_full
    hagl = -x[X_PZ]
    if radius > 0.0:
        r4 = radius / (4.0 * (hagl if hagl > radius else radius))
        ge = 1.0 / (1.0 - r4 * r4)
    else:
        ge = 1.0
    e1, e2, e3, e4 = x[X_EFF], x[X_EFF + 1], x[X_EFF + 2], x[X_EFF + 3]
    kf1, kf2, kf3, kf4 = kf1 * ge * e1, kf2 * ge * e2, kf3 * ge * e3, kf4 * ge * e4
    km1, km2, km3, km4 = km1 * ge * e1, km2 * ge * e2, km3 * ge * e3, km4 * ge * e4
    u1 = 0.0 if u1 < 0.0 else (1.0 if u1 > 1.0 else u1)
    u2 = 0.0 if u2 < 0.0 else (1.0 if u2 > 1.0 else u2)
    u3 = 0.0 if u3 < 0.0 else (1.0 if u3 > 1.0 else u3)
    u4 = 0.0 if u4 < 0.0 else (1.0 if u4 > 1.0 else u4)
    lin = 1.0 - fac
    u1, u2, u3, u4 = (wmax * math.sqrt(u1 * (lin + fac * u1)), wmax * math.sqrt(u2 * (lin + fac * u2)),
                      wmax * math.sqrt(u3 * (lin + fac * u3)), wmax * math.sqrt(u4 * (lin + fac * u4)))
    w1, w2, w3, w4 = x[X_ROT], x[X_ROT + 1], x[X_ROT + 2], x[X_ROT + 3]
    px, py, pz, vx, vy, vz = x[X_PX], x[X_PY], x[X_PZ], x[X_VX], x[X_VY], x[X_VZ]
    qw, qx, qy, qz = x[X_QW], x[X_QX], x[X_QY], x[X_QZ]
    wx, wy, wz = x[X_WX], x[X_WY], x[X_WZ]
    fx = fy = fz = 0.0
    sfx = sfy = sfz = swx = swy = swz = 0.0
    thrust = 0.0
    for kk in range(k0, k0 + n):
        # motors (first-order lag, exact) -> thrusts and torques
        w1 += (u1 - w1) * (up1 if u1 > w1 else dn1)
        w2 += (u2 - w2) * (up2 if u2 > w2 else dn2)
        w3 += (u3 - w3) * (up3 if u3 > w3 else dn3)
        w4 += (u4 - w4) * (up4 if u4 > w4 else dn4)
        w12, w22, w32, w42 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        t1, t2, t3, t4 = kf1 * w12, kf2 * w22, kf3 * w32, kf4 * w42
        thrust = t1 + t2 + t3 + t4
        tau_x = ly * (-t1 + t2 + t3 - t4)
        tau_y = lx * (t1 - t2 + t3 - t4)
        tau_z = km1 * w12 + km2 * w22 - km3 * w32 - km4 * w42

        # R_nb from the doubled products: scaling by 2 is exact in binary floating point, so
        # these are bit for bit 1 - 2 (qy^2 + qz^2), 2 (qx qy - qw qz), ... with fewer operations
        x2, y2, z2 = qx + qx, qy + qy, qz + qz
        xx, yy, zz, xy, xz, yz = qx * x2, qy * y2, qz * z2, qx * y2, qx * z2, qy * z2
        wxx, wyy, wzz = qw * x2, qw * y2, qw * z2
        r00 = 1 - (yy + zz); r01 = xy - wzz; r02 = xz + wyy
        r10 = xy + wzz; r11 = 1 - (xx + zz); r12 = yz - wxx
        r20 = xz - wyy; r21 = yz + wxx; r22 = 1 - (xx + yy)
        ax_n, ay_n, az_n = vx - winds[kk, 0], vy - winds[kk, 1], vz - winds[kk, 2]
        # air velocity in body axes (R^T v)
        ub = r00 * ax_n + r10 * ay_n + r20 * az_n
        vb = r01 * ax_n + r11 * ay_n + r21 * az_n
        wb = r02 * ax_n + r12 * ay_n + r22 * az_n
        speed = math.sqrt(ub * ub + vb * vb + wb * wb)
        wsum = w1 + w2 + w3 + w4
        krd = krd0 * wsum
        # blade flapping tilts the discs away from the in-plane wind: nose-up in forward flight
        kfw = kbf * wsum
        tau_x -= kfw * vb
        tau_y += kfw * ub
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
        mx = wx + hd * (tau_x - jzy * wy * wz - cw * wx) / jx
        my = wy + hd * (tau_y - jxz * wz * wx - cw * wy) / jy
        mz = wz + hd * (tau_z - jyx * wx * wy - cw * wz) / jz
        nwx = wx + dt_s * (tau_x - jzy * my * mz - cw * mx) / jx
        nwy = wy + dt_s * (tau_y - jxz * mz * mx - cw * my) / jy
        nwz = wz + dt_s * (tau_z - jyx * mx * my - cw * mz) / jz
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
    x[X_ROT], x[X_ROT + 1], x[X_ROT + 2], x[X_ROT + 3] = w1, w2, w3, w4
    x[X_PX], x[X_PY], x[X_PZ], x[X_VX], x[X_VY], x[X_VZ] = px, py, pz, vx, vy, vz
    x[X_QW], x[X_QX], x[X_QY], x[X_QZ] = qw, qx, qy, qz
    x[X_WX], x[X_WY], x[X_WZ] = wx, wy, wz
    x[X_FX], x[X_FY], x[X_FZ] = fx, fy, fz
    if k_p > 0.0 and n > 0:
        # battery: current of the (last) thrust, voltage sag, charge drawn over the call
        power = thrust**1.5 * k_p
        soc = x[X_SOC]  # battery_open_circuit_v, inlined
        soc = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        v_oc = v_full * (3.5 + 0.7 * soc) / 4.2
        v = v_oc
        for _ in range(3):  # I = P / V with V = V_oc - R I: a few fixed-point steps converge
            v = v_oc - r_int * power / v
        x[X_CURRENT] = power / v
        x[X_VOLTAGE] = v
        x[X_SOC] -= x[X_CURRENT] * n * dt_s / cap_as
    return sfx, sfy, sfz, swx, swy, swz
