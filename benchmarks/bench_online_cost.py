"""CPU per moving sample of the online self-calibrating filter on a real
MIMU4444 run, with its read-out timing and misfit weights (the default),
with the timing and uniform weights, and without the timing, side by side
in one process.

Every ``OnlineCalibrator.update`` call of ``run`` is timed with the process's
CPU clock (BLAS held at one thread by the caller); reported per variant: the
whole run's CPU, the median and mean CPU of an update after the timing lock
(every update with ``timing="off"``), and the longest update (the lock).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_online_cost.py [--run exp_1] [--data DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(posed, timing, weights="auto"):
    """(total CPU s, per-update CPU s after the lock, longest update s, n updates)."""
    from imuarray.fusion import OnlineCalibrator

    f = OnlineCalibrator(posed.board.positions, n_gyro=posed.n_gyro, timing=timing,
                         misfit_weights=weights)
    update, rec = f.update, []

    def timed(*args, **kwargs):
        t0 = time.process_time()
        out = update(*args, **kwargs)
        rec.append((time.process_time() - t0, timing == "off" or f.timing_locked))
        return out

    f.update = timed
    t0 = time.process_time()
    f.run(posed)
    total = time.process_time() - t0
    cpu = np.array([c for c, _ in rec])
    after = np.array([locked for _, locked in rec])
    return total, cpu[after], float(cpu.max()), len(cpu)


def main(argv=None):
    from imuarray.datasets import load_mimu4444, segment_static

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="exp_1")
    ap.add_argument("--data", default=os.environ.get(
        "IMUARRAY_MIMU4444", str(ROOT.parent / "shared" / "data" / "mimu4444")))
    a = ap.parse_args(argv)
    path = Path(a.data) / a.run / "data.bin"
    if not path.exists():
        print(f"MIMU4444 recording absent at {path}; pass --data DIR", file=sys.stderr)
        return 2
    log_ = load_mimu4444(path)
    posed = log_.with_pose(segment_static(log_).pose)
    print(f"{a.run}: {log_.n_samples} samples; load average {os.getloadavg()[0]:.2f}")
    print("| timing | weights | whole run CPU (s) | updates | after the lock: median / mean "
          "CPU (ms) | longest update (s) |")
    print("|---|---|---|---|---|---|")
    for timing, weights in (("auto", "auto"), ("auto", "off"), ("off", "auto")):
        total, after, longest, n = measure(posed, timing, weights)
        print(f"| {timing} | {weights} | {total:.1f} | {n} | {np.median(after) * 1e3:.2f} / "
              f"{after.mean() * 1e3:.2f} | {longest:.1f} |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
