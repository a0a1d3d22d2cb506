"""The common interface of the simulator's attacks and faults.

A fault is a frozen, seeded description (onset, schedule, magnitude) with hooks the
closed loop asks for before it starts, each returning ``None`` when the fault does not act
there: additive IMU errors (``accel_bias``/``gyro_bias``), an accelerometer scale factor
(``accel_scale``), per-motor thrust efficiency (``motor_efficiency``), an IMU vibration
amplitude (``vibration``), a GNSS offset (``gnss_offset``), control delays
(``draw_delays_s``), or a closed-loop attacker that watches the telemetry (``runtime``).
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Fault:
    """Mixin of default hooks (all ``None``: the fault does not act there)."""

    kind = "fault"
    magnitude_unit = ""

    def accel_bias(self, t_s: ArrayLike) -> NDArray[np.float64] | None:
        """Additive accelerometer error (N, 3), FRD, m/s^2."""
        return None

    def gyro_bias(self, t_s: ArrayLike) -> NDArray[np.float64] | None:
        """Additive gyroscope error (N, 3), FRD, rad/s."""
        return None

    def accel_scale(self, t_s: ArrayLike) -> NDArray[np.float64] | None:
        """Accelerometer scale-factor error (N, 3): reading = (1 + s) * specific force + ..."""
        return None

    def motor_efficiency(self, t_s: ArrayLike) -> NDArray[np.float64] | None:
        """Per-motor thrust efficiency (N, 4), 1 = healthy."""
        return None

    def vibration(self, t_s: ArrayLike) -> tuple[int, NDArray[np.float64]] | None:
        """(motor index, amplitude (N,) m/s^2 at the hover rotor speed) of a rotor imbalance."""
        return None

    def gnss_offset(self, t_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(position (N, 3) m, velocity (N, 3) m/s) added to the GNSS fixes, NED."""
        return None

    def draw_delays_s(self, t_s: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64] | None:
        """Delay (s) of each control update (0 = on time)."""
        return None

    def runtime(self):
        """A closed-loop attacker for one flight (``observe(sample)``, ``accel_bias``, ``gyro_bias``), or None."""
        return None

    def to_dict(self) -> dict:
        """Kind and parameters (plain JSON)."""
        return {"kind": self.kind, **asdict(self)}


def ramp(t_s: ArrayLike, onset_s: float, ramp_s: float) -> NDArray[np.float64]:
    """0 before onset, rising linearly to 1 over ``ramp_s`` (a step when ``ramp_s`` = 0)."""
    t = np.asarray(t_s, dtype=float)
    if ramp_s <= 0:
        return (t >= onset_s).astype(float)
    return np.clip((t - onset_s) / ramp_s, 0.0, 1.0)


def check_finite(obj, *vals: float) -> None:
    """Raise ``ValueError`` naming ``obj`` if any value is not finite."""
    if not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"{type(obj).__name__} parameters must be finite: {obj}")
