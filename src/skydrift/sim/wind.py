"""Wind: steady mean, Dryden-like turbulence and discrete (1 - cos) gusts, NED (m/s).

The whole wind history is drawn up front from the seeded generator (one block of noise,
filtered with ``scipy.signal.lfilter``), so the per-step loop only reads a value.

Turbulence: per axis a first-order Gauss-Markov process (the first-order form of the
Dryden spectrum) with standard deviation ``turbulence_m_s`` (vertical: half) and
correlation time ``length_scale_m / max(airspeed, 1 m/s)``, where the airspeed used is the
mean-wind speed plus ``typical_airspeed_m_s``.  Gusts: Poisson arrivals at
``gust_rate_hz``, each a horizontal 1 - cos pulse of amplitude up to ``gust_m_s`` lasting
``gust_duration_s`` in a random direction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter


@dataclass(frozen=True)
class WindModel:
    """Wind settings (see the module docstring).

    Parameters
    ----------
    mean_ned_m_s : tuple of float
        Steady wind (NED, m/s; the air moves *towards* this direction).
    turbulence_m_s : float
        Horizontal turbulence standard deviation (m/s); 0 turns turbulence off.
    length_scale_m : float
        Turbulence length scale (m).
    typical_airspeed_m_s : float
        Airspeed used to turn the length scale into a correlation time (m/s).
    gust_m_s : float
        Peak gust amplitude (m/s); 0 turns gusts off.
    gust_rate_hz : float
        Mean number of gusts per second.
    gust_duration_s : float
        Duration of one gust (s).
    """

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_m_s: float = 0.3
    length_scale_m: float = 20.0
    typical_airspeed_m_s: float = 2.0
    gust_m_s: float = 0.0
    gust_rate_hz: float = 0.05
    gust_duration_s: float = 2.0

    @classmethod
    def calm(cls) -> "WindModel":
        """No wind at all."""
        return cls(turbulence_m_s=0.0, gust_m_s=0.0)

    def to_dict(self) -> dict:
        """Plain-JSON parameters."""
        return asdict(self)

    def sample(self, n: int, dt_s: float, rng: np.random.Generator) -> NDArray[np.float64]:
        """Wind (n, 3) NED (m/s) at ``n`` steps of ``dt_s``."""
        g_turb, g_gust = rng.spawn(2)  # independent streams: each is prefix-stable in n
        w = np.tile(np.asarray(self.mean_ned_m_s, dtype=float), (n, 1))
        if self.turbulence_m_s > 0:
            noise = g_turb.standard_normal((n, 3))
            speed = max(1.0, float(np.linalg.norm(self.mean_ned_m_s)) + self.typical_airspeed_m_s)
            tau = self.length_scale_m / speed
            a = math.exp(-dt_s / tau)
            sig = np.array([1.0, 1.0, 0.5]) * self.turbulence_m_s
            x0 = noise[0] * sig
            drive = noise * sig * math.sqrt(1.0 - a * a)
            turb, _ = lfilter([1.0], [1.0, -a], drive, axis=0, zi=(a * x0)[None, :])
            w += turb
        if self.gust_m_s > 0 and self.gust_rate_hz > 0:
            t_total = n * dt_s
            t = np.arange(n) * dt_s
            t0 = 0.0
            while True:
                # one gust at a time (waiting time, amplitude, heading): the sequence does not depend on n
                u_wait, u_amp, u_head = g_gust.random(3)
                t0 += -math.log(1.0 - u_wait) / self.gust_rate_hz
                if t0 >= t_total:
                    break
                amp = (0.3 + 0.7 * u_amp) * self.gust_m_s
                h = 2 * math.pi * u_head
                i0, i1 = np.searchsorted(t, [t0, t0 + self.gust_duration_s])
                g = 0.5 * amp * (1.0 - np.cos(2 * math.pi * (t[i0:i1] - t0) / self.gust_duration_s))
                w[i0:i1, 0] += g * math.cos(h)
                w[i0:i1, 1] += g * math.sin(h)
        return w
