"""Values a multicopter can have: the one check, for logs (arrays) and streams (one sample).

A log without checksums (ULog, DataFlash) can carry damaged values, and a CRC-valid MAVLink
packet can carry values no vehicle has (a damaged sender, an injected packet). Such a sample is
dropped, counted, and what follows it starts a new segment, in replay and live alike: the tlog
reader and the live monitor share ``MavlinkAligner``, which applies ``plausible_state`` to every
sample it emits; ``build_logdata`` applies ``plausible_mask`` to what every reader aligned.

Limits (in the samples' units and frames): |position NED| < 100 km per axis, |velocity NED|
< 300 m/s per axis, |body rate FRD| < 100 rad/s per axis, normalised thrust in (-0.5, 1.5), an
attitude quaternion within 1e-3 of unit norm.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..samples import SampleArrays

MAX_ABS_POS_M = 1e5
MAX_ABS_VEL_M_S = 300.0
MAX_ABS_RATE_RAD_S = 100.0
THRUST_RANGE = (-0.5, 1.5)
QUAT_NORM_TOLERANCE = 1e-3


def plausible_mask(s: SampleArrays) -> NDArray[np.bool_]:
    """Per sample: its values are ones a multicopter can have (the limits above); false for damaged data."""
    with np.errstate(invalid="ignore"):
        ok = np.all(np.abs(s.pos_ned_m) < MAX_ABS_POS_M, axis=1)
        ok &= np.all(np.abs(s.vel_ned_m_s) < MAX_ABS_VEL_M_S, axis=1)
        ok &= np.all(np.abs(s.omega_frd_rad_s) < MAX_ABS_RATE_RAD_S, axis=1)
        ok &= (s.thrust > THRUST_RANGE[0]) & (s.thrust < THRUST_RANGE[1])
        ok &= np.abs(np.linalg.norm(s.q_nb, axis=1) - 1.0) < QUAT_NORM_TOLERANCE
    return ok


def plausible_state(pos: tuple[float, float, float], vel: tuple[float, float, float],
                    q: tuple[float, float, float, float], omega: tuple[float, float, float], thrust: float) -> bool:
    """``plausible_mask`` for one sample, on Python floats (the aligner's per-message path, where
    numpy's per-call cost on 3-vectors would exceed the check itself)."""
    return (all(abs(v) < MAX_ABS_POS_M for v in pos) and all(abs(v) < MAX_ABS_VEL_M_S for v in vel)
            and all(abs(v) < MAX_ABS_RATE_RAD_S for v in omega) and THRUST_RANGE[0] < thrust < THRUST_RANGE[1]
            and abs(math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) - 1.0) < QUAT_NORM_TOLERANCE)
