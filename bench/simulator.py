"""Benchmark of the built-in simulator: a 60 s square mission with telemetry output, on one core.

Times ``simulate`` (500 Hz physics, 250 Hz IMU/estimator/controller, 50 Hz telemetry) plus
the MAVLink 2 encoding of the whole flight into a tlog (in a temporary directory), and
prints the real-time factor = simulated seconds / wall seconds.  Run: ``python bench/simulator.py``.
It also prints ``cpu_realtime_factor``, the same over the process's CPU time: on a machine
shared with other jobs the wall figure falls with the load, the CPU figure much less.
Run 0 includes loading the simulator's compiled steps from numba's cache (about 0.3 s of CPU;
on a machine that never ran them, compiling them, about 4.5 s); the figure reported is the median
of the three runs.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from skydrift.sim import simulate
from skydrift.sim.mavlink_out import write_tlog


def main(repeats: int = 3) -> None:
    try:  # one core, as the target says
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    rtfs, cpu_rtfs = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            flight = simulate("square", seed=r, duration_s=60.0)
            t1 = time.perf_counter()
            n = write_tlog(Path(tmp) / "flight.tlog", flight.mavlink_packets())
            t2, c2 = time.perf_counter(), time.process_time()
            cpu_rtfs.append(flight.duration_s / (c2 - c0))
            sim_s, enc_s = t1 - t0, t2 - t1
            rtf = flight.duration_s / (sim_s + enc_s)
            print(f"run {r}: simulate {sim_s:.3f} s, MAVLink encode+write {enc_s:.3f} s ({n} packets), "
                  f"{len(flight.telemetry)} telemetry samples, realtime factor {rtf:.1f}")
            rtfs.append(rtf)
    rtfs.sort()
    cpu_rtfs.sort()
    print(f"best {rtfs[-1]:.1f}, worst {rtfs[0]:.1f}; reported: the median of {repeats} runs")
    print(f"realtime_factor={rtfs[len(rtfs) // 2]:.1f} cpu_realtime_factor={cpu_rtfs[len(cpu_rtfs) // 2]:.1f}")


if __name__ == "__main__":
    main()
