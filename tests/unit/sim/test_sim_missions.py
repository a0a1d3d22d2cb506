"""Missions: consistent feed-forward, limits respected, parameters validated."""

from __future__ import annotations

import numpy as np
import pytest

from skydrift.sim.missions import SCENARIOS, Mission

DT = 0.004


@pytest.mark.parametrize("scenario", [s for s in SCENARIOS if s != "hover"])
def test_reference_derivatives_are_consistent(scenario):
    m = Mission.create(scenario, duration_s=60.0)
    t = np.arange(0, 60.0, DT)
    r = m.reference(t)
    v_num = np.gradient(r.pos_ned_m, DT, axis=0)
    a_num = np.gradient(r.vel_ned_m_s, DT, axis=0)
    assert np.max(np.abs(v_num - r.vel_ned_m_s)[2:-2]) < 2e-3 * max(1.0, m.speed_m_s)
    assert np.max(np.abs(a_num - r.acc_ned_m_s2)[2:-2]) < 2e-2 * max(1.0, m.accel_m_s2)
    speed = np.linalg.norm(r.vel_ned_m_s, axis=1)
    acc = np.linalg.norm(r.acc_ned_m_s2, axis=1)
    assert speed.max() <= m.speed_m_s + 1e-9
    assert acc.max() <= m.accel_m_s2 + 1e-9
    assert np.all(r.pos_ned_m[:, 2] == -m.altitude_m)


def test_square_visits_its_corners_and_loops():
    m = Mission.create("square", side_m=8.0, speed_m_s=2.0, accel_m_s2=1.0)
    t = np.arange(0, 200.0, DT)
    p = m.reference(t).pos_ned_m
    for corner in ((0, 0), (8, 0), (8, 8), (0, 8)):
        assert np.min(np.linalg.norm(p[:, :2] - corner, axis=1)) < 1e-6
    assert p[:, 0].min() >= -1e-9 and p[:, 0].max() <= 8 + 1e-9


def test_hover_holds_and_negative_time_holds_the_start():
    m = Mission.create("hover", altitude_m=5.0)
    r = m.reference(np.array([-2.0, 0.0, 30.0]))
    assert np.all(r.pos_ned_m == [0.0, 0.0, -5.0]) and np.all(r.vel_ned_m_s == 0)
    sq = Mission.create("square").reference(np.array([-1.0, 0.0]))
    assert np.all(sq.vel_ned_m_s == 0) and np.all(sq.pos_ned_m[0] == sq.pos_ned_m[1])


def test_short_side_lowers_the_cruise_speed():
    m = Mission.create("square", side_m=1.0, speed_m_s=5.0, accel_m_s2=1.0)
    r = m.reference(np.arange(0, 20, DT))
    assert np.linalg.norm(r.vel_ned_m_s, axis=1).max() < 5.0
    assert np.linalg.norm(r.acc_ned_m_s2, axis=1).max() <= 1.0 + 1e-9


@pytest.mark.parametrize("bad", [dict(scenario="loop"), dict(scenario="square", side_m=-1), dict(scenario="square", duration_s=0),
                                 dict(scenario="square", speed_m_s=float("nan")), dict(scenario="square", wobble=1)])
def test_bad_parameters_raise_value_error(bad):
    scenario = bad.pop("scenario")
    with pytest.raises(ValueError):
        Mission.create(scenario, **bad)
