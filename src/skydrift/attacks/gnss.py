"""Slow GNSS position drift, as a spoofer that pulls the receiver's solution away.

From ``onset_s`` the reported position moves at ``rate_m_s`` (NED) away from the truth, up
to ``cap_m`` (norm); the reported velocity carries the same drift velocity while the offset
grows, so position and velocity stay consistent and the estimator's innovation gates do not
trip (the classic "carry-off" spoofing attack, e.g. Kerns et al. 2014).  The estimator
follows the false position, the controller flies the vehicle the other way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import Fault, check_finite


@dataclass(frozen=True)
class GnssDrift(Fault):
    """Linear GNSS position offset from ``onset_s`` (see module docstring).

    Parameters
    ----------
    onset_s : float
        Attack start (s).
    rate_m_s : tuple of float
        Drift velocity of the reported position, NED (m/s).
    cap_m : float or None
        Largest offset norm (m); None = unbounded.
    """

    onset_s: float = 20.0
    rate_m_s: tuple[float, float, float] = (0.1, 0.05, 0.0)
    cap_m: float | None = None

    kind = "gnss_drift"
    magnitude_unit = "GNSS position offset (m)"

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate_m_s", tuple(float(v) for v in self.rate_m_s))
        if len(self.rate_m_s) != 3:
            raise ValueError("rate_m_s needs 3 components (NED)")
        check_finite(self, self.onset_s, *self.rate_m_s)
        if self.cap_m is not None and not (self.cap_m >= 0):
            raise ValueError(f"cap_m must be >= 0 or None, got {self.cap_m}")

    def gnss_offset(self, t_s: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        t = np.asarray(t_s, dtype=float)
        rate = np.asarray(self.rate_m_s)[None, :]
        dt = np.maximum(t - self.onset_s, 0.0)[:, None]
        pos = dt * rate
        growing = np.broadcast_to((t >= self.onset_s)[:, None], pos.shape).copy()
        if self.cap_m is not None:
            n = np.linalg.norm(pos, axis=1, keepdims=True)
            over = n > self.cap_m
            pos = np.where(over, pos * (self.cap_m / np.where(n > 0, n, 1.0)), pos)
            growing &= ~over
        return pos, np.where(growing, rate, 0.0)

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        return np.linalg.norm(self.gnss_offset(t_s)[0], axis=1)
