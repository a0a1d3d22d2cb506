"""The accelerometer model against PX4 SIH's ground truth (../shared/data/px4sitl, skipped when absent).

``consistency.SpecificForceFit`` predicts the body-frame specific force from the attitude, the
NED velocity and the collective: thrust along body z, linear drag along the body-frame velocity.
SIH's physics is of that class (thrust along body z, linear drag on the inertial velocity), so
fed with the simulator's *true* attitude and velocity the model must match the accelerometer on
every straight leg of the square flights -- whichever way the vehicle is yawed (one of the two
squares flies at yaw 0, the other at yaw 60 deg: a rotation applied the wrong way round fails
there).  Fed with the estimator's state instead, the legs show offsets of up to 0.17 m/s^2: the
estimator's own velocity and heading errors times SIH's drag of about 1/s (docs/evaluation.md,
"What the false warning is").  The test holds both halves of that statement.
"""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from skydrift import frames
from skydrift.alignment.logs import read_log
from skydrift.consistency import fit_specific_force

FLIGHTS = ("square_nominal_nolockstep_01", "square_nominal_nolockstep_02")
LEG_SPEED_M_S = 1.5
"""A sample is on a straight leg when one horizontal body-frame velocity component exceeds this
(the squares fly their legs at 2-2.4 m/s; corners and hovers are left out)."""


@pytest.fixture(scope="module")
def squares(shared_data):
    folder = shared_data / "px4sitl"
    if not all((folder / f"{n}.tlog").is_file() and (folder / f"{n}.gt.csv.gz").is_file() for n in FLIGHTS):
        pytest.skip("the PX4 SITL square flights are not present")
    out = []
    for name in FLIGHTS:
        ld = read_log(folder / f"{name}.tlog")
        s = ld.samples
        with gzip.open(folder / f"{name}.gt.csv.gz", "rt") as f:
            gt = np.genfromtxt(f, delimiter=",", names=True)
        t = ld.t0_unix_s + s.t_s  # the samples on the ground truth's clock (UNIX s)
        at = {k: np.interp(t, gt["unix_s"], gt[k]) for k in ("gt_vx", "gt_vy", "gt_vz", "gt_roll", "gt_pitch")}
        # yaw through its sine and cosine: a plain interpolation across +-pi would turn the vehicle round
        at["gt_yaw"] = np.arctan2(np.interp(t, gt["unix_s"], np.sin(gt["gt_yaw"])),
                                  np.interp(t, gt["unix_s"], np.cos(gt["gt_yaw"])))
        truth_q = frames.quat_from_euler(at["gt_roll"], at["gt_pitch"], at["gt_yaw"])
        truth_v = np.column_stack([at["gt_vx"], at["gt_vy"], at["gt_vz"]])
        out.append((s, truth_q, truth_v))
    return out


def _leg_means(squares, use_truth: bool):
    """The fit, and the mean horizontal residual (m/s^2, body x and y) on every leg of every square."""
    state = [(tq, tv) if use_truth else (s.q_nb, s.vel_ned_m_s) for s, tq, tv in squares]
    fit = fit_specific_force(np.concatenate([s.accel_frd_m_s2 for s, _, _ in squares]),
                             np.concatenate([q for q, _ in state]), np.concatenate([v for _, v in state]),
                             np.concatenate([s.thrust for s, _, _ in squares]))
    means = []
    for (s, _, _), (q, v) in zip(squares, state):
        r = s.accel_frd_m_s2 - fit.predict(q, v, s.thrust)
        vb = frames.rotate_ned_to_frd(q, v)
        for axis in (0, 1):
            for sign in (1.0, -1.0):
                leg = sign * vb[:, axis] > LEG_SPEED_M_S
                assert leg.sum() > 100, "a leg of the square is missing from the flight"
                means.append(np.nanmean(r[leg, :2], axis=0))
    return fit, np.abs(np.array(means))


def test_with_the_true_state_the_accelerometer_model_holds_on_every_leg(squares):
    est_fit, est = _leg_means(squares, use_truth=False)
    true_fit, true = _leg_means(squares, use_truth=True)
    # the estimator-fed residual carries the offsets the false warning was made of
    assert est.max() > 0.1
    # with the true attitude and velocity at least half of every such offset is gone, on every leg
    assert true.max() < 0.5 * est.max()
    # SIH's drag is isotropic; the fitted horizontal drag of the true state is too (the axes were not mixed up)
    dx, dy = true_fit.coef[0], true_fit.coef[2]  # coef = (d_x, b_x, d_y, b_y, ...)
    assert dx > 0.0 and dy > 0.0
    assert abs(dx - dy) < 0.1 * max(dx, dy)
