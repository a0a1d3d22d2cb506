"""skydrift: early warning of slow degradation attacks on multicopters.

Stability drift (Ganiuly et al.): predict the next state with a simplified
quadrotor model, measure the divergence from the state that arrives, average it
over a sliding window and warn when it exceeds a threshold learned from nominal
flights.
"""

from __future__ import annotations

__version__ = "0.2.0.dev0"
