"""Can a stream be scored with a profile?  One check for replay and live.

The state rate is measured from *all* state intervals on the vehicle clock,
before any gap splitting (a 1 Hz stream has every interval above the
profile's ``max_gap_s``; measuring within gap-free segments would see none and
silently score nothing).  ``state_rate_hz`` (batch) and ``RateMeter``
(streaming) use the same estimator (``samples.nominal_interval_s``); the
verdict comes from ``profile.check_stream`` with the rate and the vehicle type.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import ProfileMismatchError
from ..samples import nominal_interval_s

RATE_INTERVALS = 10
"""State intervals a live stream needs before its rate is judged."""


def state_rate_hz(t_boot_s) -> float:
    """State rate (Hz) from every positive interval of the vehicle clock; NaN with none."""
    t = np.asarray(t_boot_s, dtype=float)
    d = np.diff(t[np.isfinite(t)])
    nd = nominal_interval_s(d)
    return 1.0 / nd if nd == nd and nd > 0 else float("nan")


class RateMeter:
    """Streaming ``state_rate_hz``: ``update(t_boot_s)`` per state sample; ``rate_hz`` once known."""

    def __init__(self, n_intervals: int = RATE_INTERVALS) -> None:
        self.n_intervals = int(n_intervals)
        self._last = math.nan
        self._intervals: list[float] = []

    def update(self, t_boot_s: float) -> None:
        """One state sample's vehicle time (s)."""
        if len(self._intervals) < self.n_intervals and self._last == self._last:
            d = t_boot_s - self._last
            if d > 0:
                self._intervals.append(d)
        self._last = t_boot_s

    @property
    def rate_hz(self) -> float:
        """The measured rate (Hz), NaN until ``n_intervals`` intervals were seen."""
        if len(self._intervals) < self.n_intervals:
            return float("nan")
        return 1.0 / nominal_interval_s(self._intervals)


def not_scored_reason(profile: Any, *, stream: str, rate_hz: float | None = None,
                      vehicle_type: int | str | None = None, autopilot: int | str | None = None) -> str | None:
    """Why ``profile`` cannot score the stream (a short text), or None when it can.

    Parameters
    ----------
    profile : VehicleProfile (``check_stream``, ``sample_rate_hz``, ``rate_tolerance``).
    stream : name of the state stream (e.g. ``LOCAL_POSITION_NED``), for the message.
    rate_hz : measured state rate (Hz); NaN or None: not judged.
    vehicle_type : MAV_TYPE number or frame name; None: not judged.
    autopilot : MAV_AUTOPILOT number or ``"px4"`` / ``"ardupilot"``; None or unknown: not judged.
    """
    try:  # the autopilot, then the vehicle type (``check_stream`` judges only what it is given)
        profile.check_stream(vehicle_type=vehicle_type, autopilot=autopilot)
    except ProfileMismatchError as exc:
        return f"not scored: {exc}"
    if rate_hz is not None and rate_hz == rate_hz:
        try:
            profile.check_stream(sample_rate_hz=rate_hz)
        except ProfileMismatchError:
            return (f"not scored: {stream} at {rate_hz:.1f} Hz, profile needs {profile.sample_rate_hz:.1f} Hz "
                    f"(state rate within ±{100 * profile.rate_tolerance:.0f}%)")
    return None
