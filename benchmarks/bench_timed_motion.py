"""Benchmark of the per-sample motion estimator with read-out timing.

32 accelerometer + 32 gyroscope triads (a chip each, the MIMU4444 layout),
100,000 samples of the timed model (a sawtooth age per chip spanning 1 ms,
an accelerometer lag of 1.45 ms, a rate of the specific force per sample),
run side by side in one process with BLAS held at one thread:

- ``estimate_motion`` without timing (its covariances left unread);
- ``estimate_motion(..., delay=τ, lag=c)`` with the ages as given
  (``remainder_std=None``) and with a remainder per age
  (``remainder_std=0.06 ms``), ``timed_iterations`` rounds each; the timed
  estimate starts from the one without timing, whose time it includes.

Wall and CPU times are medians over ``--repeat`` runs; the variants
alternate within each repeat, so a change of the machine's load hits all.
Also: the RMS error of ω̇ against the truth for each variant.

    nice python benchmarks/bench_timed_motion.py --repeat 3   # full size
    python benchmarks/bench_timed_motion.py --quick           # 10,000 samples
"""

import argparse
import os
import statistics
import time

import numpy as np

from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.model import accel_timed, gyro_timed, readout_delay
from imuarray.fusion.motion import estimate_motion


def layout32():
    i = np.arange(32)
    d = 6.3e-3
    return np.stack([(i // 8 - 1.5) * d, np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * d,
                     np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=4, help="timed_iterations")
    args = ap.parse_args()
    n = 10_000 if args.quick else 100_000
    rng = np.random.default_rng(0)
    r = layout32()
    K = r.shape[0]
    sa, sg, lag = 0.04, np.deg2rad(0.2), 1.45e-3
    w = rng.normal(size=(n, 3))
    w *= np.deg2rad(rng.uniform(10, 2000, size=(n, 1))) / np.linalg.norm(w, axis=1, keepdims=True)
    dw, s = 300 * rng.normal(size=(n, 3)), 10 * rng.normal(size=(n, 3))
    sd, dwg = 2000 * rng.normal(size=(n, 3)), dw + 100 * rng.normal(size=(n, 3))
    t = np.arange(n) / 62.5
    tau = readout_delay(t, rng.uniform(0, 1, K), rng.uniform(-2.6, 1.1, K), period=1e-3)
    eps = rng.normal(0, 0.06e-3, (n, K))
    ya = accel_timed(s, w, dw, sd, r, tau + eps) + sa * rng.normal(size=(n, K, 3))
    yg = gyro_timed(w, dwg, tau + eps, lag) + sg * rng.normal(size=(n, K, 3))
    variants = {
        "without timing": lambda: estimate_motion(ya, yg, r, accel_std=sa, gyro_std=sg),
        "timing, ages as given": lambda: estimate_motion(
            ya, yg, r, accel_std=sa, gyro_std=sg, delay=tau, lag=lag, remainder_std=None,
            timed_iterations=args.iterations),
        "timing, remainder 0.06 ms": lambda: estimate_motion(
            ya, yg, r, accel_std=sa, gyro_std=sg, delay=tau, lag=lag, remainder_std=0.06e-3,
            timed_iterations=args.iterations),
    }
    times = {k: [] for k in variants}
    out = {}
    with one_blas_thread():
        for _ in range(args.repeat):
            for k, fn in variants.items():
                out[k], *tt = timed(fn)
                times[k].append(tt)
    load = os.getloadavg()[0]
    print(f"estimate_motion, {K} accel + {K} gyro triads x {n} samples, one BLAS thread, "
          f"{args.repeat} runs, timed_iterations={args.iterations}, load average (1 min) at "
          f"the end {load:.1f}:")
    base_w = statistics.median(t[0] for t in times["without timing"])
    base_c = statistics.median(t[1] for t in times["without timing"])
    for k in variants:
        wall = statistics.median(t[0] for t in times[k])
        cpu = statistics.median(t[1] for t in times[k])
        err = np.sqrt(np.nanmean((out[k].dw - dw) ** 2))
        print(f"  {k:28s} median {wall:6.3f} s wall ({wall / base_w:5.2f}x), {cpu:6.3f} s CPU "
              f"({cpu / base_c:5.2f}x); RMS error of ω̇ {err:7.2f} rad/s²")


if __name__ == "__main__":
    main()
