"""Benchmark of the stability-drift detector: streaming update and batch path.

Run: ``python bench/detector.py``.  Measures, on one core,
* the streaming update (predict + divergence + window + threshold + warning rule)
  per sample, on pre-built ``Sample`` objects (as the aligner delivers them);
* the batch path (``StabilityDriftDetector.run``) in samples per second.
Last line: ``streaming_us_per_sample=<float> batch_samples_per_s=<float>``
(targets: <= 20 us, >= 1,000,000 samples/s), from wall-clock time (best of 3).  The line
before it gives the same figures from the process's CPU time, which a shared machine's
load inflates less, and the load average.  The detector's arithmetic is
compiled by numba on first use (``skydrift.kernel``); calibration and a first streaming
update compile it before anything is timed.
"""

from __future__ import annotations

import os
import time

from skydrift.calibration import calibrate
from skydrift.detector import StabilityDriftDetector
from skydrift.samples import SampleArrays
from skydrift.synthetic import model_flight, with_imu


def best_of(fn, repeats: int) -> tuple[float, float]:
    """Best wall-clock and best CPU time (s) of ``repeats`` calls."""
    best, best_cpu = float("inf"), float("inf")
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu


def main() -> None:
    # with an accelerometer and gyro, so the default rule scores every group it has
    nominal = [with_imu(model_flight(3000, seed=s, noise_scale=0.003), seed=s) for s in range(2)]
    profile = calibrate(nominal)
    flight = with_imu(model_flight(20_000, seed=7, noise_scale=0.003), seed=7)
    samples = list(flight)
    det = StabilityDriftDetector(profile)
    det.update(samples[0])
    det.update(samples[1])  # the streaming step compiled (or loaded from numba's cache) before timing

    def stream() -> None:
        det.reset()
        for s in samples:
            det.update(s)

    t_stream, c_stream = best_of(stream, 3)
    us_per_sample = t_stream / len(samples) * 1e6

    # batch: a long flight made of the same data repeated (as separate segments)
    big = SampleArrays.concatenate([flight] * 50)
    t_batch, c_batch = best_of(lambda: det.run(big), 3)
    batch_rate = len(big) / t_batch

    print(f"profile: window={profile.window_samples} samples, rate={profile.sample_rate_hz:.1f} Hz, norm={profile.norm}")
    print(f"streaming: {len(samples)} samples in {t_stream:.3f} s")
    print(f"batch: {len(big)} samples in {t_batch:.3f} s")
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"cpu time: streaming_us_per_sample={c_stream / len(samples) * 1e6:.2f} "
          f"batch_samples_per_s={len(big) / c_batch:.0f} (load average {load})")
    print(f"streaming_us_per_sample={us_per_sample:.2f} batch_samples_per_s={batch_rate:.0f}")


if __name__ == "__main__":
    main()
