"""A synthetic analysed flight for the report tests (unit and browser): ground, an airborne
stretch whose reported velocity departs more and more from what the model explains (like an
accelerometer bias ramp), ground again."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np

from skydrift.calibration import calibrate
from skydrift.profile import VehicleProfile
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight
from skydrift.alignment.airborne import GROUND, SCORED, SETTLING
from skydrift.alignment.logdata import LogData, not_scored_stretches


def _subset(f: SampleArrays, keep: np.ndarray) -> SampleArrays:
    kw = {}
    for name in ("t_s", "pos_ned_m", "vel_ned_m_s", "q_nb", "omega_frd_rad_s", "thrust", "t_boot_s", "motors",
                 "rate_sp_frd_rad_s", "segment"):
        kw[name] = np.asarray(getattr(f, name))[keep]
    return SampleArrays(**kw)


PERSISTENCE_S = 0.5
"""Paper-rule persistence of the report fixtures (s), so the decision panel has a duration to show."""


SETTLING_SAMPLES = 50
"""Samples marked as lift-off settling before each airborne stretch of ``make_log`` (1 s)."""
SECOND_FLIGHT_NORTH_M = 40.0
"""How far north of the first the second flight of a two-flight log (``make_log(landed=...)``) flies (m)."""


def make_log(attack: bool = True, t0_unix_s: float = 1.7e9, kind: str = "tlog", airborne_from: int = 200,
             airborne_to: int = 1800, landed: tuple[int, int] | None = None) -> LogData:
    """The synthetic log: airborne on samples [airborne_from, airborne_to) (0.02 s each).

    ``landed`` = (first, end) sample indices of a landing inside that stretch: two flights in one log,
    the second a new segment (as after a reboot) flown ``SECOND_FLIGHT_NORTH_M`` further north.
    """
    f = model_flight(2000, seed=42, noise_scale=0.002)
    if attack:
        vel = f.vel_ned_m_s.copy()
        vel[:, 0] += 6e-6 * np.clip(np.arange(len(f)) - 900, 0, None) ** 2
        f = replace(f, vel_ned_m_s=vel, dt_s=None)
    f = replace(f, t_boot_s=f.t_s + 100.0, dt_s=None)
    airborne = np.zeros(len(f), bool)
    airborne[airborne_from:airborne_to] = True
    if landed is not None:
        airborne[landed[0]:landed[1]] = False
        pos, segment = f.pos_ned_m.copy(), np.asarray(f.segment).copy()
        pos[landed[1]:, 0] += SECOND_FLIGHT_NORTH_M
        segment[landed[1]:] = segment[landed[1] - 1] + 1
        f = replace(f, pos_ned_m=pos, segment=segment, dt_s=None)
    # what the log says was not scored, as ``build_logdata`` gives it: the ground, and the lift-off settling
    # (here the samples just before each airborne stretch, so that the scored ones stay these)
    codes = np.where(airborne, SCORED, GROUND).astype(np.int8)
    for a in np.flatnonzero(airborne[1:] & ~airborne[:-1]) + 1:
        codes[max(0, a - SETTLING_SAMPLES):a] = SETTLING
    return LogData(samples=_subset(f, airborne), all_samples=f, airborne=airborne, airborne_rule="test rule",
                   not_scored=not_scored_stretches(f.t_s, codes),
                   estimator_t_s=np.zeros(0), estimator_test_ratios=np.zeros((0, 6)), stats={}, t0_unix_s=t0_unix_s,
                   source="/logs/synthetic_attack.tlog", kind=kind, autopilot="px4", notes=["a test note"])


@lru_cache(maxsize=1)
def synthetic_profile() -> VehicleProfile:
    """A profile calibrated on three nominal synthetic flights (computed once per test process)."""
    return calibrate([model_flight(1000, seed=s, noise_scale=0.002) for s in range(3)])
