"""Accelerometer scale-factor drift: the reading grows (or shrinks) relative to the true specific force.

From ``onset_s`` the scale error per FRD axis grows linearly, ``s(t) = rate (t - onset)``,
capped at ``cap``; the sample the estimator receives is ``(1 + s) f + bias + noise``.  In
hover only the z axis carries a force (gravity's reaction), so the default z-axis drift of
1 %/s reads like a vertical bias ramp of about 0.1 m/s^2 per s that scales with the load.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import Fault, check_finite


@dataclass(frozen=True)
class AccelScaleDrift(Fault):
    """Linear accelerometer scale-factor drift from ``onset_s`` (see module docstring).

    Parameters
    ----------
    onset_s : float
        Fault start (s, mission/telemetry time).
    rate_per_s : tuple of float
        Growth of the scale error per FRD axis (1/s; 0.01 = 1 % per s).
    cap : float or None
        Largest absolute scale error per axis; None = unbounded.
    """

    onset_s: float = 20.0
    rate_per_s: tuple[float, float, float] = (0.0, 0.0, 0.01)
    cap: float | None = 0.5

    kind = "accel_scale"
    magnitude_unit = "scale-factor error, largest axis (-)"

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate_per_s", tuple(float(v) for v in self.rate_per_s))
        if len(self.rate_per_s) != 3:
            raise ValueError("rate_per_s needs 3 components (FRD)")
        check_finite(self, self.onset_s, *self.rate_per_s)
        if self.cap is not None and not (self.cap >= 0):
            raise ValueError(f"cap must be >= 0 or None, got {self.cap}")

    def accel_scale(self, t_s: ArrayLike) -> NDArray[np.float64]:
        t = np.asarray(t_s, dtype=float)
        s = np.maximum(t - self.onset_s, 0.0)[:, None] * np.asarray(self.rate_per_s)[None, :]
        return s if self.cap is None else np.clip(s, -self.cap, self.cap)

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Largest absolute scale error over the axes (N,)."""
        return np.abs(self.accel_scale(t_s)).max(axis=1)
