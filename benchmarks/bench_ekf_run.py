"""Benchmark of ``ArrayEKF.run()`` against the bare predict + update loop,
side by side in one process on the same data.

For each board (8 + 8 and 32 + 32 triads at 1 kHz) and each repeat, the two
are timed one after the other on the same ``ArrayLog``:

* **bare**: ``initialize`` on the first sample, then ``predict(dt)`` and
  ``update(accel, gyro)`` for every sample, inside ``one_blas_thread()``
  (what ``run`` sets), nothing kept;
* **run**: ``ArrayEKF.run(log)`` with its defaults (every state kept, the
  position σ at one kept state in 100, the final covariance exact), called
  as a user calls it: no BLAS limit held around it.

Both get a new filter built from the same arguments. The figure is the
whole call's time over the number of samples (so it includes the
occasional covariance recoveries), wall clock and the process's CPU time
(the CPU time counts every thread of the process: BLAS worker threads that
spin after a multithreaded call are counted too). The median over the
repeats is quoted, with the load average before and after.

Usage::

    python benchmarks/bench_ekf_run.py [--samples 2000] [--repeats 5] [--profile K]

``--profile K`` prints a cProfile of one ``run()`` of the K-triad board
(8 or 32) instead.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time

import numpy as np

from imuarray.datasets import ArrayLog, Board
from imuarray.fusion import ArrayEKF
from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.model import accel_physical

ACCEL_STD, GYRO_STD = 0.04, np.deg2rad(0.2)


def positions(K):
    """The 32-triad MIMU4444 layout, or 8 of its triads, relative to triad 0, m."""
    i = np.arange(32)
    d = 6.3e-3
    r = np.stack([(i // 8 - 1.5) * d, np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * d,
                  np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)
    r = r if K == 32 else r[[2, 3, 4, 5, 26, 27, 28, 29]]
    return r - r[0]


def make_log(K, rate, n, seed=0):
    """Smooth multi-sine rotation (|ω| to ~15 rad/s) and specific force, readings
    through Eq. 1 with white noise, one gyroscope per accelerometer."""
    rng = np.random.default_rng(seed)
    r = positions(K)
    t = np.arange(n) / rate
    f = rng.uniform(0.2, 1.5, (3, 4))
    a = 3.0 * rng.uniform(0.5, 1.5, (3, 4))
    ph = rng.uniform(0, 2 * np.pi, (3, 4))
    arg = 2 * np.pi * f * t[:, None, None] + ph
    w = (a * np.sin(arg)).sum(-1)
    dw = (a * 2 * np.pi * f * np.cos(arg)).sum(-1)
    s = 3.0 * np.sin(2 * np.pi * 0.5 * t[:, None] + rng.uniform(0, 6, 3)) + [0, 0, 9.81]
    accel = accel_physical(s, w, dw, r) + ACCEL_STD * rng.standard_normal((n, K, 3))
    gyro = w[:, None] + GYRO_STD * rng.standard_normal((n, K, 3))
    return ArrayLog(t, accel, gyro, board=Board.from_positions(r))


def new_filter(log):
    return ArrayEKF(log.board.positions, accel_std=ACCEL_STD, gyro_std=GYRO_STD)


def bare(log):
    ekf = new_filter(log)
    t, accel, gyro = log.time, log.accel, log.gyro
    with one_blas_thread():
        ekf.initialize(accel[0], gyro[0])
        ekf.update(accel[0], gyro[0])
        for i in range(1, t.size):
            ekf.predict(t[i] - t[i - 1])
            ekf.update(accel[i], gyro[i])
    return ekf


def run(log):
    ekf = new_filter(log)
    ekf.run(log)
    return ekf


def timed(fn, log):
    c0, w0 = time.process_time(), time.perf_counter()
    fn(log)
    w1, c1 = time.perf_counter(), time.process_time()
    return (w1 - w0) / log.time.size, (c1 - c0) / log.time.size


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", type=int, choices=(8, 32))
    a = ap.parse_args(argv)
    if a.profile:
        log = make_log(a.profile, 1000.0, a.samples)
        run(make_log(a.profile, 1000.0, 50))  # compile outside the profile
        prof = cProfile.Profile()
        prof.runcall(run, log)
        pstats.Stats(prof).sort_stats("tottime").print_stats(20)
        return 0
    load0 = os.getloadavg()
    print(f"{os.cpu_count()} cores; load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}; "
          f"{a.samples} samples at 1 kHz, {a.repeats} repeats", flush=True)
    warm = make_log(8, 1000.0, 30)
    bare(warm), run(warm)  # compile the filter's loops (cached on disk after the first time)
    print("| triads | bare wall µs/sample | run() wall µs/sample | run/bare wall | "
          "bare CPU µs/sample | run() CPU µs/sample | run/bare CPU | repeats, CPU bare / run | "
          "least CPU bare / run |")
    print("|---|---:|---:|---:|---:|---:|---:|---|---|")
    for K in (8, 32):
        log = make_log(K, 1000.0, a.samples)
        # identical results: the same states and covariance at the end
        e_bare, e_run = bare(log), run(log)
        with one_blas_thread():  # as run() recovers its final covariance
            same = (np.array_equal(e_bare.x, e_run.x)
                    and np.array_equal(e_bare.position_cov, e_run.position_cov))
        tb, tr = [], []
        for i in range(a.repeats):  # interleaved, in turn first, so that the load hits both alike
            for fn in ((bare, run) if i % 2 == 0 else (run, bare)):
                (tb if fn is bare else tr).append(timed(fn, log))
        tb, tr = np.array(tb) * 1e6, np.array(tr) * 1e6
        mb, mr = np.median(tb, axis=0), np.median(tr, axis=0)
        print(f"| {K} + {K} | {mb[0]:.1f} | {mr[0]:.1f} | {mr[0] / mb[0]:.2f} | {mb[1]:.1f} | "
              f"{mr[1]:.1f} | {mr[1] / mb[1]:.2f} | {', '.join(f'{x:.0f}/{y:.0f}' for x, y in zip(tb[:, 1], tr[:, 1]))} | "
              f"{tb[:, 1].min():.1f} / {tr[:, 1].min():.1f} |"
              f"{'' if same else ' final state differs from the bare loop!'}", flush=True)
    load1 = os.getloadavg()
    print(f"load average at the end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
