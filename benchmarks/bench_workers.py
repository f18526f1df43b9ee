"""Worker threads of the positions-model calibration, side by side.

The same simulated 32-IMU log (100,000 moving samples, as the speed case of
``bench_calibration.py``), ``calibrate(..., workers=w)`` for w = 1 and 2 in
alternation, three runs each, BLAS at one thread; prints every time and the
medians.

Usage::

    python benchmarks/bench_workers.py [--runs 3] [--samples 100000]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_calibration import RATE, _sim  # noqa: E402

from imuarray.calibration import calibrate  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--samples", type=int, default=100_000)
    args = ap.parse_args(argv)
    log_ = _sim("positions", False, args.samples / RATE, seed=7)
    tr = log_.truth
    times = {1: [], 2: []}
    load0 = os.getloadavg()[0]
    with threadpool_limits(1):
        for _ in range(args.runs):
            for w in times:
                t0 = time.perf_counter()
                calibrate(log_, model="positions", accel_std=tr.accel_std,
                          gyro_std=tr.gyro_std, workers=w)
                times[w].append(time.perf_counter() - t0)
    for w, ts in times.items():
        print(f"workers={w}: " + ", ".join(f"{t:.2f}" for t in ts)
              + f" s, median {np.median(ts):.2f} s")
    print(f"load average (1 min) at start / end: {load0:.2f} / {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
