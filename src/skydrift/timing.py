"""Control-cycle timing: how surprising each vehicle-clock interval is (the ``timing`` group).

Irregular delays in the control loop (the timing-jitter attack: CPU bursts that hold up
the flight stack's tasks) show first in *which* intervals the vehicle clock puts
between consecutive state messages, seconds before they move the vehicle.  An
autopilot publishes on its scheduler's grid, so nominal intervals take a few discrete
values that depend on the build and the link: PX4 lockstep SITL 16 / 24 ms, PX4
real-time SITL 11 / 12 / 22 / 23 ms, a 50 Hz stream on a 4 ms grid 16 / 20 / 24 ms.
The distance to the mean interval is a poor measure of irregularity (the nominal values
themselves lie 4 ms from it, and a lost message is 20 ms from it); the *surprise*
``s(dt) = -ln p(dt)`` under the interval distribution learned from nominal flights is
not: nominal intervals cost about their entropy, the in-between intervals that jitter
creates cost many nats.

``IntervalModel`` is that distribution: a histogram of the nominal intervals at the
vehicle clock's resolution (1 ms, MAVLink ``time_boot_ms``), with half a count added to
every bin (the Jeffreys prior) so that an interval never seen costs a finite
``max_surprise``.  Intervals longer than ``MAX_INTERVAL_FACTOR`` nominal intervals are
late or lost messages (a radio link drops packets; the detector counts gaps on its own)
and are neutral here: they cost the nominal entropy, as do intervals of zero or less
(duplicates and reordering are dropped by the aligner).

The group's residual is ``sqrt(s(dt))`` (sqrt(nat)), so that the evidence stage's energy
``mean_k(u^2)`` is the windowed mean surprise relative to its nominal mean.  Calibration
floors the energy's sigma at what a single interval can add (``max_surprise`` over the
window): one odd interval alone moves the z-score by at most one; a rate of odd
intervals is what counts (see ``evidence.fit_group_statistics``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import kernel

Array = NDArray[np.float64]

BIN_S = 0.001
"""Histogram bin width (s): the resolution of MAVLink's ``time_boot_ms``; finer clocks
(ULog, DataFlash: microseconds) are binned to it too, so a profile's bins mean the same
whatever the source."""
MAX_INTERVAL_FACTOR = 1.5
"""Intervals above this many nominal intervals are late or lost messages, not jitter
(neutral here; the detector's gap handling and the link statistics report them)."""
PRIOR_COUNT = 0.5
"""Pseudo-count of every histogram bin (Jeffreys prior)."""


@dataclass(frozen=True)
class IntervalModel:
    """Nominal distribution of the vehicle-clock interval between consecutive samples.

    Attributes
    ----------
    bin_s : bin width (s).
    max_interval_s : longest interval scored (s); longer ones are neutral.
    log_prob : ln p of each bin ``round(dt / bin_s)``, bins 0 .. n-1 (nats, all < 0).
    """

    bin_s: float
    max_interval_s: float
    log_prob: tuple[float, ...]

    @property
    def max_surprise(self) -> float:
        """Surprise of an interval never seen in calibration (nats)."""
        return -min(self.log_prob)

    @cached_property
    def neutral_surprise(self) -> float:
        """What an unscored interval costs: the nominal entropy sum_b p_b (-ln p_b) (nats).

        Cached: ``surprise`` returns it for every out-of-range interval (a radio link's lost
        messages), and the sum runs over all bins."""
        return float(-sum(math.exp(lp) * lp for lp in self.log_prob))

    def surprise(self, dt_s: float) -> float:
        """-ln p(dt) of one interval (nats); the neutral value outside (0, max_interval_s]."""
        return float(kernel.surprise(float(dt_s), self._log_prob_array, self.bin_s, self.max_interval_s,
                                     self.neutral_surprise))

    @cached_property
    def _log_prob_array(self) -> Array:
        return np.asarray(self.log_prob, dtype=float)

    def surprise_batch(self, dt_s: Array) -> Array:
        """``surprise`` of every interval (N,) (nats)."""
        dt = np.asarray(dt_s, dtype=float)
        lp = np.asarray(self.log_prob)
        ok = np.isfinite(dt) & (dt > 0.0) & (dt <= self.max_interval_s)
        idx = np.clip(np.round(np.where(ok, dt, 0.0) / self.bin_s).astype(np.int64), 0, lp.size - 1)
        return np.where(ok, -lp[idx], self.neutral_surprise)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"bin_s": self.bin_s, "max_interval_s": self.max_interval_s, "log_prob": list(self.log_prob)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "IntervalModel":
        """Inverse of ``to_dict`` (the profile validates the values first)."""
        return cls(bin_s=float(d["bin_s"]), max_interval_s=float(d["max_interval_s"]),
                   log_prob=tuple(float(x) for x in d["log_prob"]))


def fit_interval_model(intervals_s: Array, nominal_dt_s: float, bin_s: float = BIN_S) -> IntervalModel:
    """Learn the interval distribution from the nominal flights' transition intervals (s).

    Raises ``ValueError`` when fewer than 10 intervals lie in the scored range.
    """
    if not (nominal_dt_s > 0 and bin_s > 0):
        raise ValueError(f"nominal interval and bin width must be > 0, got {nominal_dt_s!r}, {bin_s!r}")
    max_dt = MAX_INTERVAL_FACTOR * nominal_dt_s
    dt = np.asarray(intervals_s, dtype=float)
    dt = dt[np.isfinite(dt) & (dt > 0.0) & (dt <= max_dt)]
    if dt.size < 10:
        raise ValueError(f"only {dt.size} nominal intervals up to {max_dt * 1e3:.1f} ms")
    n_bins = int(round(max_dt / bin_s)) + 1
    counts = np.bincount(np.clip(np.round(dt / bin_s).astype(np.int64), 0, n_bins - 1), minlength=n_bins) + PRIOR_COUNT
    return IntervalModel(bin_s=float(bin_s), max_interval_s=float(max_dt),
                         log_prob=tuple(float(x) for x in np.log(counts / counts.sum())))
