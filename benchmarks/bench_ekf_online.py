"""Benchmark of the streaming filters, CPU time per sample, side by side in
one process with BLAS limited to one thread (CPU time: on a loaded machine
wall time measures the other jobs too):

* ``OnlineCalibrator`` (the robust filter for real recordings) with every
  intrinsic online, 8 IMUs at 62.5 Hz (its own recording's rate), and with
  known intrinsics (``intrinsics="fixed"``), 8 + 8 and 32 + 32 triads;
* ``ArrayEKF.run()`` with its defaults against the bare predict + update loop
  on the same data (8 + 8 and 32 + 32 triads at 1 kHz).

Usage::

    python benchmarks/bench_ekf_online.py [--samples 600] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from types import SimpleNamespace

import numpy as np
from threadpoolctl import threadpool_limits

from imuarray.fusion import ArrayEKF
from imuarray.fusion.model import accel_physical
from imuarray.fusion.online import OnlineCalibrator

ACCEL_STD, GYRO_STD = 0.04, np.deg2rad(0.2)


def positions(K):
    i = np.arange(32)
    d = 6.3e-3
    r = np.stack([(i // 8 - 1.5) * d, np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * d,
                  np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)
    return r if K == 32 else r[[2, 3, 4, 5, 26, 27, 28, 29]]


def make_log(K, rate, n, seed=0):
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
    accel = accel_physical(s, w, dw, r - r[0]) + ACCEL_STD * rng.standard_normal((n, K, 3))
    gyro = w[:, None] + GYRO_STD * rng.standard_normal((n, K, 3))
    return SimpleNamespace(time=t, accel=accel, gyro=gyro, accel_valid=np.ones((n, K), bool),
                           gyro_valid=np.ones((n, K), bool), pose=None, r=r - r[0])


def time_online(lg, intrinsics):
    """CPU time per sample (BLAS at one thread: the process's CPU time is the
    filter's, whatever the load of the machine)."""
    f = OnlineCalibrator(lg.r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, n_gyro=lg.gyro.shape[1],
                         intrinsics=intrinsics, initial_misfit=1.0)
    t0 = time.process_time()
    f.run(lg)
    return (time.process_time() - t0) / lg.time.size


def time_ekf(lg, mode):
    ekf = ArrayEKF(lg.r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3)
    samples = [SimpleNamespace(time=lg.time[i], accel=lg.accel[i], gyro=lg.gyro[i],
                               accel_valid=lg.accel_valid[i], gyro_valid=lg.gyro_valid[i])
               for i in range(lg.time.size)]
    if mode == "run":
        t0 = time.process_time()
        ekf.run(samples)
        return (time.process_time() - t0) / len(samples)
    ekf.initialize(samples[0].accel, samples[0].gyro)
    with threadpool_limits(limits=1, user_api="blas"):
        t0 = time.process_time()
        for i, smp in enumerate(samples):
            if i:
                ekf.predict(smp.time - samples[i - 1].time)
            ekf.update(smp.accel, smp.gyro)
        return (time.process_time() - t0) / len(samples)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    cases = [("OnlineCalibrator, all intrinsics online", 8, 62.5, "all"),
             ("OnlineCalibrator, intrinsics fixed", 8, 1000.0, "fixed"),
             ("OnlineCalibrator, intrinsics fixed", 32, 1000.0, "fixed")]
    warm = make_log(8, 1000.0, 20)
    time_ekf(warm, "run"), time_ekf(warm, "step")  # compile the EKF's loops
    print("| filter | triads | rate | CPU µs per sample (median) | runs |")
    print("|---|---|---|---|---|")
    for name, K, rate, intr in cases:
        lg = make_log(K, rate, a.samples)
        ts = [time_online(lg, intr) for _ in range(a.repeats)]
        print(f"| {name} | {K} + {K} | {rate:g} Hz | {1e6 * np.median(ts):.0f} | "
              f"{', '.join(f'{1e6 * t:.0f}' for t in ts)} |")
    for K in (8, 32):
        lg = make_log(K, 1000.0, a.samples)
        run, step = [], []
        for _ in range(a.repeats):  # interleaved, so that load hits both alike
            run.append(time_ekf(lg, "run"))
            step.append(time_ekf(lg, "step"))
        print(f"| ArrayEKF.run() defaults | {K} + {K} | 1 kHz | {1e6 * np.median(run):.0f} | "
              f"{', '.join(f'{1e6 * t:.0f}' for t in run)} |")
        print(f"| ArrayEKF predict + update | {K} + {K} | 1 kHz | {1e6 * np.median(step):.0f} | "
              f"{', '.join(f'{1e6 * t:.0f}' for t in step)} | run/step "
              f"{np.median(run) / np.median(step):.2f}")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
