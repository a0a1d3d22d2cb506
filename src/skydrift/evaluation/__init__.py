"""Evaluation: the paper's protocol, baseline detectors, scoring and reports.

* ``protocol`` -- the run list (scenarios, attacks, intensities, seeds; calibration /
  held-out split);
* ``runner`` -- parallel simulation, calibration on nominal flights only, scoring;
* ``metrics`` -- pure scoring functions (delay, lead time, false alarms; ``nan`` when undefined);
* ``baselines`` -- innovation-ratio (PX4 residual), tracking-error, CUSUM (SAVIOR) and EWMA detectors;
* ``report`` / ``figures`` -- summary.md/.csv/.json and the paper-like figures;
* ``logs`` -- the same scoring on recorded flights with sidecar JSON.

``skydrift evaluate`` (``commands/evaluate.py``) drives it; docs/evaluation.md defines
every number.
"""

from .baselines import CusumDetector, EwmaDetector, InnovationRatioDetector, TrackingErrorDetector
from .metrics import DEFAULT_INSTABILITY, InstabilityDefinition
from .protocol import Protocol, RunSpec, build_protocol

__all__ = [
    "CusumDetector", "EwmaDetector", "InnovationRatioDetector", "TrackingErrorDetector",
    "DEFAULT_INSTABILITY", "InstabilityDefinition", "Protocol", "RunSpec", "build_protocol",
]
