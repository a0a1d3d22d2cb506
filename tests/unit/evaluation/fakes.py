"""Seeded stand-in for the simulator: synthetic model flights with a fake degradation.

Lets the evaluation pipeline be tested without ``skydrift.sim``: nominal flights are
the prediction model's own rollout plus white noise (so the divergence is stationary);
an "attack" makes the reported-state noise grow after onset, and the fake ground-truth
tracking error grow with it (later), which is the qualitative picture of the paper.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from skydrift.evaluation.protocol import RunSpec
from skydrift.evaluation.runner import FlightData
from skydrift.synthetic import model_flight


def fake_simulate(spec: RunSpec) -> FlightData:
    rng = np.random.default_rng(spec.seed)
    n = int(spec.duration_s / 0.02)
    base = model_flight(n=n, dt_s=0.02, seed=rng, noise_scale=0.002)
    t = base.t_s
    onset = spec.onset_s
    growth = np.zeros(n)
    if spec.attack is not None:
        level = 1.0 + spec.intensity
        growth = np.clip(t - onset, 0.0, None) * 0.002 * level
    # growing extra noise on the reported state = growing divergence
    noise = rng.normal(size=(n, 3)) * growth[:, None]
    tel = replace(base, pos_ned_m=base.pos_ned_m + noise * 0.5, vel_ned_m_s=base.vel_ned_m_s + noise, dt_s=None)
    err = 0.1 + 0.02 * np.abs(rng.normal(size=n))
    if spec.attack is not None:
        err = err + 0.004 * np.clip(t - onset - 4.0, 0.0, None) ** 2 * (1.0 + spec.intensity)
    tilt = 0.02 + 0.005 * np.abs(rng.normal(size=n))
    est_t = t[::5]
    ratios = np.column_stack([0.2 + 0.05 * rng.random(est_t.size), err[::5] / 1.5])
    return FlightData(
        run_id=spec.run_id,
        telemetry=tel,
        truth_t_s=t,
        tracking_error_m=err,
        tilt_rad=tilt,
        observed_error_m=err * 0.8,
        estimator_t_s=est_t,
        estimator_test_ratios=ratios,
        onset_s=onset,
        meta={"scenario": spec.scenario},
    )


def flaky_simulate(spec: RunSpec) -> FlightData:
    """``fake_simulate`` that fails for one calibration run and one attack run."""
    if spec.run_id in ("hover/nominal/00", "hover/imu_bias_accel/L2/00"):
        raise ValueError(f"simulated failure of {spec.run_id}")
    return fake_simulate(spec)
