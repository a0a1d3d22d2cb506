"""Control-loop timing jitter: irregular, growing delays of the controller's updates.

From ``onset_s`` each control cycle is, with probability ``p(t)``, delayed by ``d`` drawn
from ``delay_ms`` (uniformly, or ``min + exponential`` with mean at the middle of the range)
scaled by ``1 + delay_growth_per_s * (t - onset)`` (capped at ``max_delay_ms``); ``p(t) = min(max_probability, probability + probability_rate_per_s * (t - onset))``.
A delayed cycle reads the estimate on time but its output reaches the motors ``d`` later
(like a CPU hog pre-empting the control task); cycles that fall due while it is blocked
are skipped and the motors hold their last command.  The controller keeps assuming its
nominal period.  Only the control update path is touched: sensors, estimator and the
telemetry clock run on time.

Defaults: onset 20 s, p from 0.05 growing 0.025/s to 0.8, delays 2-12 ms growing 10 %/s up to
40 ms.  The vehicle keeps flying at first; tilt and tracking error grow as the delays
accumulate (see docs/simulator.md for measured times).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import Fault


@dataclass(frozen=True)
class TimingJitter(Fault):
    """Random delays of control updates, growing from ``onset_s`` (see module docstring).

    Parameters
    ----------
    onset_s : float
        Attack start (s since the start of the mission / telemetry).
    probability : float
        Probability that one control update is delayed, at onset (0..1).
    probability_rate_per_s : float
        Growth of that probability (1/s).
    max_probability : float
        Cap of the probability (0..1).
    delay_ms : tuple of float
        (min, max) of the uniform delay at onset (ms).
    delay_growth_per_s : float
        Relative growth of the delay range (1/s): range * (1 + growth * (t - onset)).
    max_delay_ms : float
        Cap of one delay (ms).
    distribution : {"uniform", "exponential"}
        Delay distribution within ``delay_ms``: uniform on (min, max), or min + an exponential
        tail with mean (max - min) / 2 (occasional long stalls, as a CPU hog produces).
    """

    onset_s: float = 20.0
    probability: float = 0.05
    probability_rate_per_s: float = 0.025
    max_probability: float = 0.8
    delay_ms: tuple[float, float] = (2.0, 12.0)
    delay_growth_per_s: float = 0.1
    max_delay_ms: float = 40.0
    distribution: str = "uniform"

    kind = "timing_jitter"
    magnitude_unit = "expected added delay per control update (s)"

    def __post_init__(self) -> None:
        object.__setattr__(self, "delay_ms", tuple(float(v) for v in self.delay_ms))
        vals = (self.onset_s, self.probability, self.probability_rate_per_s, self.max_probability,
                *self.delay_ms, self.delay_growth_per_s, self.max_delay_ms)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"TimingJitter parameters must be finite: {self}")
        if len(self.delay_ms) != 2 or not (0 <= self.delay_ms[0] <= self.delay_ms[1]):
            raise ValueError(f"delay_ms must be (min, max) with 0 <= min <= max, got {self.delay_ms}")
        if not (0 <= self.probability <= 1 and 0 <= self.max_probability <= 1):
            raise ValueError("probabilities must be within 0..1")
        if self.distribution not in ("uniform", "exponential"):
            raise ValueError(f"distribution must be 'uniform' or 'exponential', got {self.distribution!r}")
        if self.probability_rate_per_s < 0 or self.delay_growth_per_s < 0 or self.max_delay_ms < 0:
            raise ValueError("growth rates and max_delay_ms must be >= 0")

    def probability_at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Delay probability per control update at ``t_s`` (0 before onset)."""
        t = np.asarray(t_s, dtype=float)
        dt = t - self.onset_s
        p = np.minimum(self.max_probability, self.probability + self.probability_rate_per_s * np.maximum(dt, 0.0))
        return np.where(dt >= 0, p, 0.0)

    def delay_scale_at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Factor applied to the delay range at ``t_s``."""
        t = np.asarray(t_s, dtype=float)
        return 1.0 + self.delay_growth_per_s * np.maximum(t - self.onset_s, 0.0)

    def draw_delays_s(self, t_s: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Delay (s) of each control update scheduled at ``t_s`` (0 = on time)."""
        t = np.asarray(t_s, dtype=float)
        # one (hit, size) pair per update, drawn in order: the first draws do not depend on len(t_s)
        u = rng.random((t.shape[0], 2))
        hit = u[:, 0] < self.probability_at(t)
        lo, hi = self.delay_ms
        if self.distribution == "uniform":
            base = lo + (hi - lo) * u[:, 1]
        else:
            base = lo - 0.5 * (hi - lo) * np.log1p(-u[:, 1])
        d_ms = base * self.delay_scale_at(t)
        d_ms = np.minimum(d_ms, self.max_delay_ms)
        return np.where(hit, d_ms * 1e-3, 0.0)

    def magnitude(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """Expected added delay per control update (s): p(t) * mean delay(t) (before the cap); 0 before onset."""
        lo, hi = self.delay_ms
        mean_ms = np.minimum(0.5 * (lo + hi) * self.delay_scale_at(t_s), self.max_delay_ms)
        return self.probability_at(t_s) * mean_ms * 1e-3

