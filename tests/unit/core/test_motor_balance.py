"""The motor_balance group: torque of the motor outputs over their collective, against the nominal offset."""

from dataclasses import replace

import numpy as np
import pytest

from skydrift.calibration import calibrate
from skydrift.consistency import DEFAULT_GROUPS, group_residuals, motor_torque_fraction, transition_residuals
from skydrift.detector import StabilityDriftDetector
from skydrift.model import ModelParams
from skydrift.synthetic import model_flight, with_imu


def test_torque_fraction_of_equal_outputs_is_zero_and_one_hot_outputs_point_at_the_rotor():
    p = ModelParams.preset("x500")
    arm = np.mean(np.hypot(*np.asarray(p.rotor_xy_m).T))
    np.testing.assert_allclose(motor_torque_fraction(np.full((1, 4), 0.6), p), 0.0, atol=1e-12)
    for i, (x, y) in enumerate(p.rotor_xy_m):
        u = np.zeros((1, 4))
        u[0, i] = 0.5
        roll, pitch, yaw = motor_torque_fraction(u, p)[0]
        # thrust along -z at (x, y): torque r x F = (-y T, x T, spin km T), over T * arm
        assert roll == pytest.approx(-y / arm) and pitch == pytest.approx(x / arm)
        assert yaw == pytest.approx(p.rotor_spin[i] * p.moment_constant_m / arm)
    assert np.isnan(motor_torque_fraction(np.array([[0.5, np.nan, 0.5, 0.5], [0.0, 0.0, 0.0, 0.0]]), p)).all()


def test_scalar_motor_balance_equals_the_batch_group():
    p = ModelParams.preset("x500")
    f = with_imu(model_flight(80, seed=4, noise_scale=0.01, rate_model="motors"), seed=4)
    valid = np.r_[False, f.transition_mask()[:-1]]
    off = (0.01, -0.02, 0.003)
    gr = group_residuals(f, p, np.zeros((len(f), 12)), valid, motor_offset=off)
    assert gr.present["motor_balance"]
    xy = np.asarray(p.rotor_xy_m)
    m = p.torque_matrix() / np.mean(np.hypot(xy[:, 0], xy[:, 1]))
    motor_map = (*(tuple(r) for r in m), off)
    drag = (p.drag_xy_per_s, p.drag_xy_per_s, p.drag_z_per_s)
    for i in (1, 33, 79):
        *_, mb = transition_residuals(f.sample(i - 1), f.sample(i), float(f.dt_s[i]), p.thrust_accel_m_s2, drag,
                                      motor_map=motor_map)
        np.testing.assert_allclose(mb, gr.residuals["motor_balance"][i], atol=1e-12)


def _flight(seed: int, weak_from: int | None = None, n: int = 3000):
    """A model flight with motor outputs; from ``weak_from`` on, rotor 0 has lost thrust (a damaged propeller)
    and the controller runs it 6 % harder for the same torque balance."""
    f = with_imu(model_flight(n, seed=seed, noise_scale=0.002, rate_model="motors"), seed=seed)
    m = f.motors.copy()
    m += np.random.default_rng(seed + 50).normal(0.0, 0.01, m.shape)  # output noise of a real mixer
    if weak_from is not None:
        m[weak_from:, 0] *= 1.06
    return replace(f, motors=np.clip(m, 0.0, 1.0))


def test_a_weak_rotor_warns_in_the_motor_balance_group_and_nominal_flights_do_not():
    prof = calibrate([_flight(s) for s in (1, 2, 3)], vehicle="x500", alpha=2.5, groups=DEFAULT_GROUPS + ("motor_balance",))
    assert prof.evidence is not None and prof.evidence.motor_offset is not None
    assert "motor_balance" in prof.evidence.group_names
    det = StabilityDriftDetector(prof)
    assert det.run(_flight(7)).warnings == []
    attacked = det.run(_flight(8, weak_from=1500))
    assert attacked.warnings, "a rotor run 6 % harder went unseen"
    first = attacked.warnings[0]
    assert first.t_s > attacked.t_s[1500] and first.group == "motor_balance"
    # streaming gives the same answer
    det.reset()
    for s in _flight(8, weak_from=1500):
        det.update(s)
    assert [w.t_s for w in det.warnings] == pytest.approx([w.t_s for w in attacked.warnings])


def test_motor_balance_is_optional_and_an_unknown_optional_group_is_refused(tmp_path):
    from typer.testing import CliRunner

    from skydrift.cli import app

    assert "motor_balance" not in calibrate([_flight(s) for s in (1, 2)], vehicle="x500").evidence.group_names
    log = tmp_path / "x.tlog"
    log.write_bytes(b"")
    r = CliRunner().invoke(app, ["calibrate", str(log), "-o", str(tmp_path / "p.json"), "--with-group", "vibes"])
    assert r.exit_code == 2 and "unknown group" in " ".join(r.output.split())
