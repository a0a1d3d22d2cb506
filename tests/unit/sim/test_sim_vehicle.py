"""Physics sanity of the true vehicle: hover balance, free fall, torque-free rotation, signs."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from skydrift import frames
from skydrift.frames import GRAVITY_M_S2
from skydrift.sim.vehicle import Quadrotor, RigidBodyState, VehicleParams

DT = 0.002
IDEAL = VehicleParams.ideal()
NO_DRAG = replace(IDEAL, rotor_drag_n_s_m=0.0, body_drag_n_s2_m2=(0.0, 0.0, 0.0), angular_drag_n_m_s=0.0)


def test_hover_thrust_equals_weight():
    p = IDEAL
    v = Quadrotor.hovering(p, pos_ned_m=(1.0, 2.0, -10.0))
    u = v.rot[0] / p.rotor_speed_max_rad_s
    thrust = sum(p.motor_constant_n_s2 * w * w for w in v.rot)
    assert thrust == pytest.approx(p.mass_kg * GRAVITY_M_S2, rel=1e-12)
    assert u * u == pytest.approx(p.hover_thrust, rel=1e-12)
    for _ in range(1000):  # 2 s
        v.step([u] * 4, DT)
    assert v.specific_force_frd_m_s2[2] == pytest.approx(-GRAVITY_M_S2, rel=1e-9)
    assert np.allclose((v.px, v.py, v.pz), (1.0, 2.0, -10.0), atol=1e-9)
    assert np.allclose((v.vx, v.vy, v.vz, v.wx, v.wy, v.wz), 0.0, atol=1e-9)


def test_x500_hover_thrust_is_plausible():
    # x500: 2 kg on four 8.55 N rotors -> a bit over half throttle
    assert 0.5 < VehicleParams.preset("x500").hover_thrust < 0.65
    with pytest.raises(ValueError):
        VehicleParams.preset("nope")


def test_free_fall_is_exact_without_drag():
    v = Quadrotor(NO_DRAG, RigidBodyState(pos_ned_m=(0.0, 0.0, -100.0), vel_ned_m_s=(1.0, 0.0, 0.0)))
    n = 1500
    for _ in range(n):
        v.step([0.0] * 4, DT)
    t = n * DT
    assert v.pz == pytest.approx(-100.0 + 0.5 * GRAVITY_M_S2 * t * t, abs=1e-9)
    assert v.vz == pytest.approx(GRAVITY_M_S2 * t, abs=1e-9)
    assert v.px == pytest.approx(t, abs=1e-9)
    assert v.specific_force_frd_m_s2 == (0.0, 0.0, 0.0)  # an accelerometer in free fall reads zero


def test_drag_slows_a_fall():
    v = Quadrotor(VehicleParams(), RigidBodyState(pos_ned_m=(0.0, 0.0, -100.0)))
    for _ in range(1500):
        v.step([0.0] * 4, DT)
    assert 0 < v.vz < GRAVITY_M_S2 * 3.0
    assert v.specific_force_frd_m_s2[2] < 0  # drag pushes up (body -z when level)


def test_rotation_without_torque_conserves_momentum_and_energy():
    p = NO_DRAG
    w0 = (1.0, -0.5, 2.0)
    v = Quadrotor(p, RigidBodyState(omega_frd_rad_s=w0))
    J = np.diag(p.inertia_kg_m2)

    def momentum_ned(veh):
        r = frames.quat_to_rotmat(np.array([veh.qw, veh.qx, veh.qy, veh.qz]))
        return r @ (J @ np.array([veh.wx, veh.wy, veh.wz]))

    def energy(veh):
        w = np.array([veh.wx, veh.wy, veh.wz])
        return 0.5 * w @ J @ w

    l0, e0 = momentum_ned(v), energy(v)
    for _ in range(1000):
        v.step([0.0] * 4, DT)
    assert np.allclose(momentum_ned(v), l0, rtol=0, atol=2e-3 * np.linalg.norm(l0))
    assert energy(v) == pytest.approx(e0, rel=5e-3)
    assert v.wz == pytest.approx(w0[2], rel=1e-12)  # Jxx == Jyy: spin about z is constant
    assert math.hypot(v.wx, v.wy) == pytest.approx(math.hypot(w0[0], w0[1]), rel=5e-3)
    assert v.qw**2 + v.qx**2 + v.qy**2 + v.qz**2 == pytest.approx(1.0, abs=1e-12)


def _rates_after(motors, n=50):
    v = Quadrotor.hovering()
    for _ in range(n):
        v.step(motors, DT)
    return v.wx, v.wy, v.wz


def test_torque_signs_follow_px4_quad_x():
    h = math.sqrt(VehicleParams().hover_thrust)
    d = 0.05
    # left motors (2 rear-left, 3 front-left) faster -> roll right (+x)
    assert _rates_after([h, h + d, h + d, h])[0] > 0
    # front motors (1, 3) faster -> pitch up (+y)
    assert _rates_after([h + d, h, h + d, h])[1] > 0
    # counter-clockwise motors (1, 2) faster -> +z yaw reaction
    assert _rates_after([h + d, h + d, h, h])[2] > 0


def test_motor_lag_time_constants():
    p = IDEAL
    v = Quadrotor(NO_DRAG, RigidBodyState(pos_ned_m=(0.0, 0.0, -100.0)))
    n_up = round(p.motor_tau_up_s / DT)
    for _ in range(n_up):
        v.step([1.0] * 4, DT)
    assert v.rot[0] / p.rotor_speed_max_rad_s == pytest.approx(1 - math.exp(-n_up * DT / p.motor_tau_up_s), rel=1e-9)
    w_top = v.rot[0]
    n_dn = round(p.motor_tau_down_s / DT)
    for _ in range(n_dn):
        v.step([0.0] * 4, DT)
    assert v.rot[0] == pytest.approx(w_top * math.exp(-n_dn * DT / p.motor_tau_down_s), rel=1e-9)


def test_advance_equals_repeated_steps_and_sums_the_imu_quantities():
    winds = [(0.5 * i, -0.2, 0.1) for i in range(6)]
    a = Quadrotor.hovering(IDEAL)  # (the battery is updated once per call: without sag, n steps = n calls)
    b = Quadrotor.hovering(IDEAL)
    u = [0.8, 0.7, 0.75, 0.78]
    sums = a.advance(u, DT, winds, 1, 4)
    acc = np.zeros(6)
    for k in range(1, 5):
        b.step(u, DT, winds[k])
        acc += (b.fx, b.fy, b.fz, b.wx, b.wy, b.wz)
    assert a.state == b.state
    assert np.allclose(sums, acc, rtol=0, atol=1e-12)


def test_thrust_curve_sets_the_steady_rotor_speed():
    p = replace(IDEAL, thrust_curve_fac=0.7)
    v = Quadrotor(p, RigidBodyState(pos_ned_m=(0.0, 0.0, -100.0)))
    for _ in range(2000):  # 4 s: the lag has settled
        v.step([0.6] * 4, DT)
    frac = (v.rot[0] / p.rotor_speed_max_rad_s) ** 2
    assert frac == pytest.approx(0.3 * 0.6 + 0.7 * 0.36, rel=1e-9)
    assert p.output_for_thrust_fraction(frac) == pytest.approx(0.6, rel=1e-12)


def test_battery_sags_under_load_and_drains():
    p = replace(IDEAL, battery_r_internal_ohm=0.03, battery_capacity_ah=5.0, battery_soc=0.8, rotor_radius_m=0.127)
    v = Quadrotor.hovering(p, pos_ned_m=(0.0, 0.0, -50.0))
    u = v.hover_outputs()
    v.advance(u, DT, [(0.0, 0.0, 0.0)] * 2, 0, 2)
    v_oc = p.battery_open_circuit_v(0.8)
    thrust = p.mass_kg * GRAVITY_M_S2
    power = thrust**1.5 / (math.sqrt(2 * 1.225 * 4 * math.pi * 0.127**2) * p.power_efficiency)
    assert v.current_a * v.voltage_v == pytest.approx(power, rel=1e-3)
    assert v.voltage_v == pytest.approx(v_oc - 0.03 * v.current_a, rel=1e-3)
    assert 10.0 < v.current_a < 25.0  # an x500 hovers on 15-20 A
    soc0 = v.soc
    for _ in range(250):  # 1 s
        v.advance(v.hover_outputs(), DT, [(0.0, 0.0, 0.0)] * 2, 0, 2)
    assert soc0 - v.soc == pytest.approx(v.current_a * 1.0 / (5.0 * 3600.0), rel=0.05)


def test_ground_effect_adds_thrust_near_the_ground():
    p = replace(IDEAL, rotor_radius_m=0.127)
    hi, lo = Quadrotor.hovering(p, pos_ned_m=(0.0, 0.0, -20.0)), Quadrotor.hovering(p, pos_ned_m=(0.0, 0.0, -0.254))
    u = hi.hover_outputs()
    hi.advance(u, DT, [(0.0, 0.0, 0.0)], 0, 1)
    lo.advance(u, DT, [(0.0, 0.0, 0.0)], 0, 1)
    ratio = lo.specific_force_frd_m_s2[2] / hi.specific_force_frd_m_s2[2]
    assert ratio == pytest.approx((1 - (0.127 / (4 * 20.0)) ** 2) / (1 - (1 / 8) ** 2), rel=1e-6)


def test_blade_flapping_pitches_the_nose_up_in_forward_flight():
    p = replace(NO_DRAG, blade_flapping_n_m_s=3e-6)
    v = Quadrotor.hovering(p)
    v.vx = 5.0  # flying north (body x) at 5 m/s, level
    v.step(v.hover_outputs(), DT)
    assert v.wy > 0 and abs(v.wx) < 1e-12


def test_each_seed_draws_its_own_airframe_reproducibly():
    p = VehicleParams.preset("x500")
    a, b = p.draw(np.random.default_rng(1)), p.draw(np.random.default_rng(1))
    c = p.draw(np.random.default_rng(2))
    assert a == b and a != c
    assert a.motor_thrust_gain != (1.0,) * 4 and a.inertia_kg_m2 != p.inertia_kg_m2
    assert a.draw(np.random.default_rng(3)) == a  # the draw has no spread left
    assert VehicleParams.ideal().draw(np.random.default_rng(0)) == VehicleParams.ideal()
