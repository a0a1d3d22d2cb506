"""Missions: reference trajectories (position, velocity, acceleration, yaw) the controller tracks.

A mission is a pure function of time.  ``Mission.reference(t_s)`` is vectorized and is
evaluated once for the whole flight at the controller rate (feed-forward of velocity and
acceleration comes with it).  All flights start airborne, hovering at the first point of
the path at ``altitude_m``; ``t_s = 0`` is the start of the mission (and of telemetry).

Scenarios
---------
* ``hover``: hold one point.
* ``slow``: back and forth along a north line of ``side_m`` at ``speed_m_s`` (default 1 m/s).
* ``square``: a ``side_m`` square (north, east, south, west) at constant altitude; each side
  accelerates from rest to ``speed_m_s`` and back with smooth (raised-cosine) acceleration
  limited to ``accel_m_s2`` and stops at the corner (the paper's waypoint mission, without
  the sharp corners, so that nominal tracking error stays small). Laps repeat until the end.
* ``aggressive``: the same square, larger and at high speed and acceleration (healthy but
  demanding; tilt ~30 deg), for false-alarm testing.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

SCENARIOS = ("hover", "slow", "square", "aggressive")

_DEFAULTS = {
    #              side_m speed  alt   duration accel
    "hover": dict(side_m=0.0, speed_m_s=0.0, altitude_m=10.0, duration_s=60.0, accel_m_s2=1.0),
    "slow": dict(side_m=15.0, speed_m_s=1.0, altitude_m=10.0, duration_s=60.0, accel_m_s2=0.5),
    "square": dict(side_m=10.0, speed_m_s=2.0, altitude_m=10.0, duration_s=60.0, accel_m_s2=1.0),
    "aggressive": dict(side_m=30.0, speed_m_s=8.0, altitude_m=10.0, duration_s=60.0, accel_m_s2=6.0),
}


@dataclass(frozen=True)
class Reference:
    """Reference at times ``t_s`` (N,): position, velocity, acceleration (NED, m, m/s, m/s^2), yaw (rad)."""

    t_s: NDArray[np.float64]
    pos_ned_m: NDArray[np.float64]
    vel_ned_m_s: NDArray[np.float64]
    acc_ned_m_s2: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]


@dataclass(frozen=True)
class Mission:
    """A parameterized scenario (see the module docstring).

    Parameters
    ----------
    scenario : str
        One of ``SCENARIOS``.
    side_m : float
        Square side / line length (m); unused by ``hover``.
    speed_m_s : float
        Cruise speed along a side (m/s); lowered automatically if the side is too short to reach it.
    altitude_m : float
        Height above the origin (m, positive up; NED z = -altitude).
    duration_s : float
        Mission (and telemetry) duration (s).
    accel_m_s2 : float
        Peak acceleration along the path (m/s^2).
    yaw_rad : float
        Constant heading (rad, NED, 0 = north).
    """

    scenario: str = "square"
    side_m: float = 10.0
    speed_m_s: float = 2.0
    altitude_m: float = 10.0
    duration_s: float = 60.0
    accel_m_s2: float = 1.5
    yaw_rad: float = 0.0

    @classmethod
    def create(cls, scenario: str, **params) -> "Mission":
        """The scenario with its defaults, overridden by ``params`` (None values are ignored)."""
        if scenario not in _DEFAULTS:
            raise ValueError(f"unknown scenario {scenario!r} (known: {', '.join(SCENARIOS)})")
        kw = dict(_DEFAULTS[scenario])
        unknown = set(params) - set(kw) - {"yaw_rad"}
        if unknown:
            raise ValueError(f"unknown mission parameter(s) {sorted(unknown)} for {scenario!r}")
        kw.update({k: float(v) for k, v in params.items() if v is not None})
        m = cls(scenario=scenario, **kw)
        m.check()
        return m

    def check(self) -> None:
        """Raise ``ValueError`` on unusable parameters."""
        for name in ("side_m", "speed_m_s", "altitude_m", "duration_s", "accel_m_s2"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if self.duration_s <= 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if self.scenario != "hover" and (self.side_m <= 0 or self.speed_m_s <= 0 or self.accel_m_s2 <= 0):
            raise ValueError(f"{self.scenario}: side_m, speed_m_s and accel_m_s2 must be > 0")

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        return asdict(self)

    @property
    def start_ned_m(self) -> tuple[float, float, float]:
        """Where the flight starts (NED, m): first point of the path at altitude."""
        return (0.0, 0.0, -self.altitude_m)

    def reference(self, t_s: NDArray[np.float64]) -> Reference:
        """Reference at times ``t_s`` (s since mission start; negative times hold the start point)."""
        t = np.asarray(t_s, dtype=float)
        n = t.shape[0]
        pos = np.zeros((n, 3))
        vel = np.zeros((n, 3))
        acc = np.zeros((n, 3))
        pos[:, 2] = -self.altitude_m
        if self.scenario != "hover":
            tt = np.maximum(t, 0.0)
            s, v, a, t_side, _ = _side_profile(tt, self.side_m, self.speed_m_s, self.accel_m_s2)
            k = np.floor(tt / t_side).astype(np.int64)
            if self.scenario == "slow":
                dirs = np.array([[1.0, 0.0], [-1.0, 0.0]])
                starts = np.array([[0.0, 0.0], [self.side_m, 0.0]])
                idx = k % 2
            else:
                L = self.side_m
                dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
                starts = np.array([[0.0, 0.0], [L, 0.0], [L, L], [0.0, L]])
                idx = k % 4
            d = dirs[idx]
            pos[:, :2] = starts[idx] + d * s[:, None]
            vel[:, :2] = d * v[:, None]
            acc[:, :2] = d * a[:, None]
        return Reference(t, pos, vel, acc, np.full(n, self.yaw_rad))


def _side_profile(t_s, length_m, speed_m_s, accel_m_s2):
    """Rest-to-rest motion along one side, repeated: distance, speed, acceleration at ``t_s``.

    Raised-cosine acceleration ramps of duration ``T_r = pi V / (2 a)`` (peak ``a``), cruise at
    ``V``; ``V`` is lowered when the side is too short.  Returns (s, v, a, T_side, V).
    """
    v_max = speed_m_s
    t_r = math.pi * v_max / (2.0 * accel_m_s2)
    if v_max * t_r > length_m:  # cannot reach cruise speed: the two ramps meet
        v_max = math.sqrt(2.0 * accel_m_s2 * length_m / math.pi)
        t_r = math.pi * v_max / (2.0 * accel_m_s2)
    t_c = max(0.0, (length_m - v_max * t_r) / v_max)
    t_side = 2.0 * t_r + t_c
    tau = np.mod(t_s, t_side)
    w = math.pi / t_r
    s = np.empty_like(tau)
    v = np.empty_like(tau)
    a = np.empty_like(tau)
    up = tau < t_r
    dn = tau >= t_r + t_c
    cr = ~up & ~dn
    x = tau[up]
    s[up] = 0.5 * v_max * (x - np.sin(w * x) / w)
    v[up] = 0.5 * v_max * (1.0 - np.cos(w * x))
    a[up] = 0.5 * v_max * w * np.sin(w * x)
    x = tau[cr]
    s[cr] = 0.5 * v_max * t_r + v_max * (x - t_r)
    v[cr] = v_max
    a[cr] = 0.0
    x = t_side - tau[dn]
    s[dn] = length_m - 0.5 * v_max * (x - np.sin(w * x) / w)
    v[dn] = 0.5 * v_max * (1.0 - np.cos(w * x))
    a[dn] = -0.5 * v_max * w * np.sin(w * x)
    return s, v, a, t_side, v_max
