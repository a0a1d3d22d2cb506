"""Benchmark of the stability-drift detector: streaming update and batch path.

Run: ``python bench/detector.py``.  Measures, on one core,
* the streaming update (predict + divergence + window + threshold + warning rule)
  per sample, on pre-built ``Sample`` objects (as the aligner delivers them);
* the batch path (``StabilityDriftDetector.run``) in samples per second.
Last line: ``streaming_us_per_sample=<float> batch_samples_per_s=<float>``
(targets: <= 20 us, >= 1,000,000 samples/s).
"""

from __future__ import annotations

import time

import numpy as np

from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight, with_imu


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    # with an accelerometer and gyro, so the default rule scores every group it has
    nominal = [with_imu(model_flight(3000, seed=s, noise_scale=0.003), seed=s) for s in range(2)]
    profile = calibrate(nominal)
    flight = with_imu(model_flight(20_000, seed=7, noise_scale=0.003), seed=7)
    samples = list(flight)
    det = StabilityDriftDetector(profile)

    def stream() -> None:
        det.reset()
        for s in samples:
            det.update(s)

    t_stream = best_of(stream, 3)
    us_per_sample = t_stream / len(samples) * 1e6

    # batch: a long flight made of the same data repeated (as separate segments)
    big = SampleArrays.concatenate([flight] * 50)
    t_batch = best_of(lambda: det.run(big), 3)
    batch_rate = len(big) / t_batch

    print(f"profile: window={profile.window_samples} samples, rate={profile.sample_rate_hz:.1f} Hz, norm={profile.norm}")
    print(f"streaming: {len(samples)} samples in {t_stream:.3f} s")
    print(f"batch: {len(big)} samples in {t_batch:.3f} s")
    print(f"streaming_us_per_sample={us_per_sample:.2f} batch_samples_per_s={batch_rate:.0f}")


if __name__ == "__main__":
    main()
