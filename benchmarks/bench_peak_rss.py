"""Peak memory (process max RSS) and time of one calibrate call in a fresh
process, 32 IMUs x 100,000 simulated samples (the speed case of
bench_calibration.py); the max RSS after the simulation is printed too.

Usage::

    python benchmarks/bench_peak_rss.py full|positions
"""

import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_calibration import RATE, _sim  # noqa: E402

from imuarray.calibration import calibrate  # noqa: E402

log_ = _sim(sys.argv[1], False, 100000 / RATE, seed=7)
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
tr = log_.truth
t0 = time.perf_counter()
cal = calibrate(log_, model=sys.argv[1], accel_std=tr.accel_std, gyro_std=tr.gyro_std)
print(sys.argv[1], f"time {time.perf_counter() - t0:.2f} s, iterations {cal.iterations}, converged {cal.converged}, maxrss after simulate {r0:.0f} MB, after calibrate {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
