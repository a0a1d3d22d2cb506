"""Which samples are airborne and scored: one rule, a streaming and a batch face.

A sample is airborne when the autopilot reports it (MAVLink
EXTENDED_SYS_STATE.landed_state == IN_AIR, ULog vehicle_land_detected.landed
false, DataFlash NOT_LANDED events), else when the vehicle is armed (or that is
unknown) and collective thrust exceeds ``AIRBORNE_THRUST_MIN``.  The first
``SETTLE_S`` of every airborne stretch, on the *vehicle* clock (``t_boot_s``),
are not scored: the lift-off transient (ground contact) is not flight dynamics.
This settling is also the minimum airborne time: a hop shorter than it is never
scored.  Nothing is trimmed before a touch-down or the end of the data, so a
fault that ends a flight is scored, live and in replay alike; the rule is
causal, so ``AirborneGate`` (live) and ``airborne_mask`` (logs) agree sample by
sample.  A vehicle clock going back (reboot) starts a new stretch.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

AIRBORNE_THRUST_MIN = 0.1
"""Fallback airborne rule: armed (when known) and collective thrust above this (0..1)."""
SETTLE_S = 3.0
"""Skipped after every lift-off (s, vehicle clock): lift-off transient and landed-state latency."""

GROUND = 0
"""Per-sample reason code: on the ground (or not known to be airborne)."""
SETTLING = 1
"""Per-sample reason code: airborne, within the lift-off settling."""
SCORED = 2
"""Per-sample reason code: scored."""
REASONS = {GROUND: "on the ground", SETTLING: f"lift-off settling ({SETTLE_S:g} s)"}
MAV_LANDED_STATE_IN_AIR = 2
"""EXTENDED_SYS_STATE.landed_state of a vehicle in the air (taking off and landing are not)."""


def in_air_flags(landed_state: NDArray[np.int64]) -> NDArray[np.int64]:
    """``in_air`` of MAVLink landed states: 1 in the air, 0 otherwise, -1 where not reported (< 0).
    ``in_air_flag`` is the same rule for one value (the live path, without numpy's per-call cost)."""
    return np.where(landed_state >= 0, (landed_state == MAV_LANDED_STATE_IN_AIR).astype(np.int64), -1)


def in_air_flag(landed_state: int) -> int:
    """``in_air_flags`` for one landed state."""
    return -1 if landed_state < 0 else int(landed_state == MAV_LANDED_STATE_IN_AIR)


def is_airborne(in_air: int, thrust: float, armed: int) -> bool:
    """The airborne rule for one sample (``in_air``/``armed``: 1, 0, or -1 unknown)."""
    if in_air >= 0:
        return in_air == 1
    return thrust > AIRBORNE_THRUST_MIN and armed != 0


class AirborneGate:
    """Streaming airborne rule (see the module docstring): ``update`` per aligned sample.

    Parameters
    ----------
    settle_s : float
        Time skipped after lift-off (s, vehicle clock).
    """

    def __init__(self, settle_s: float = SETTLE_S) -> None:
        self.settle_s = float(settle_s)
        self.reset()

    def reset(self) -> None:
        """Back to 'on the ground'."""
        self._air_since: float | None = None
        self._last_t = -np.inf
        self._epoch = 0
        self._skipping = True
        self.n_skipped = 0
        self.state = GROUND

    @property
    def skipping(self) -> bool:
        """True while samples are not scored (on the ground or settling)."""
        return self._skipping

    def update(self, t_boot_s: float, thrust: float, in_air: int, armed: int) -> int | None:
        """The stretch number (0, 1, ...) to score the sample under, or None to skip it.

        Parameters
        ----------
        t_boot_s : vehicle time of the sample (s).
        thrust : collective thrust (0..1).
        in_air, armed : 1, 0 or -1 (unknown).
        """
        air = is_airborne(in_air, thrust, armed)
        if t_boot_s < self._last_t:
            self._air_since = None  # vehicle clock went back: a new stretch
        self._last_t = t_boot_s
        if not air:
            self._air_since = None
            self.state = GROUND
        elif self._air_since is None:
            self._air_since = t_boot_s
        if not air or t_boot_s < self._air_since + self.settle_s:
            if air:
                self.state = SETTLING
            self._skipping = True
            self.n_skipped += 1
            return None
        if self._skipping:
            self._skipping = False
            self._epoch += 1
        self.state = SCORED
        return self._epoch - 1


def airborne_codes(t_boot_s: NDArray[np.float64], thrust: NDArray[np.float64], in_air: NDArray[np.int64] | None,
                   armed: NDArray[np.int64] | None, *, settle_s: float = SETTLE_S) -> NDArray[np.int8]:
    """Batch form of ``AirborneGate``: per sample ``GROUND``, ``SETTLING`` or ``SCORED``."""
    t = np.asarray(t_boot_s, dtype=float)
    n = len(t)
    ia = np.full(n, -1, dtype=np.int64) if in_air is None else np.asarray(in_air, dtype=np.int64)
    ar = np.full(n, -1, dtype=np.int64) if armed is None else np.asarray(armed, dtype=np.int64)
    fallback = (np.asarray(thrust, dtype=float) > AIRBORNE_THRUST_MIN) & (ar != 0)
    air = np.where(ia >= 0, ia == 1, fallback)
    codes = np.full(n, GROUND, dtype=np.int8)
    if not n:
        return codes
    # A stretch starts where air begins or the vehicle clock goes back while in the air.
    start = air.copy()
    start[1:] &= ~air[:-1] | (np.diff(t) < 0)
    stretch = np.cumsum(start) - 1
    t_start = t[np.flatnonzero(start)]
    since = np.where(air, t_start[np.clip(stretch, 0, None)] if len(t_start) else 0.0, np.inf)
    codes[air] = SETTLING
    codes[air & (t >= since + settle_s)] = SCORED
    return codes


def airborne_mask(t_boot_s, thrust, in_air, armed, *, settle_s: float = SETTLE_S) -> tuple[NDArray[np.bool_], str]:
    """Which samples are scored (batch form of ``AirborneGate``), and the rule used (text)."""
    codes = airborne_codes(t_boot_s, thrust, in_air, armed, settle_s=settle_s)
    return codes == SCORED, airborne_rule(in_air, settle_s=settle_s)


def airborne_rule(in_air, *, settle_s: float = SETTLE_S) -> str:
    """The airborne rule ``airborne_codes`` applies to a log with these landed-state reports, in words."""
    if in_air is not None and len(in_air) and np.any(np.asarray(in_air) >= 0):
        known = np.asarray(in_air) >= 0
        rule = "landed state reported by the autopilot" + ("" if known.all() else " (thrust fallback before the first report)")
    else:
        rule = f"armed and thrust > {AIRBORNE_THRUST_MIN:g} (no landed state in the log)"
    if settle_s > 0:
        rule += f", minus the first {settle_s:g} s after every lift-off (vehicle clock)"
    return rule
