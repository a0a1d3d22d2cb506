"""Exceptions raised by skydrift.

Every error subclasses a built-in so callers can catch what they already know
(``ValueError`` for bad data, ``RuntimeError`` for misuse), or ``SkydriftError``
for anything of ours.
"""

from __future__ import annotations


class SkydriftError(Exception):
    """Base class of all skydrift errors."""


class TelemetryError(SkydriftError, ValueError):
    """Telemetry or a log that cannot be used (missing streams, unreadable file, bad values)."""


class NoAirborneError(TelemetryError):
    """A log read and aligned, but with no airborne stretch to score; ``data`` is what was read (``LogData``)."""

    def __init__(self, message: str, data: object) -> None:
        super().__init__(message)
        self.data = data


class SampleError(SkydriftError, ValueError):
    """Aligned samples with wrong shapes, non-finite values or non-increasing time."""


class NotCalibratedError(SkydriftError, RuntimeError):
    """A detector or model used before it was fitted / given a profile."""


class ProfileMismatchError(SkydriftError, ValueError):
    """A vehicle profile applied to a stream of another rate, vehicle type or format version."""
