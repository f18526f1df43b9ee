"""Benchmark of the streaming EKF: median time per predict + update step,
side by side with filterpy's ExtendedKalmanFilter running the same model
(dense Jacobian from the same Eq. 1 functions) on the same data in the same
process, both with BLAS limited to one thread.

Usage::

    python benchmarks/bench_ekf.py [--steps 2000] [--write benchmarks/RESULTS_ekf.md]

Configurations: the 32-triad MIMU4444 board (32 accel + 32 gyro triads) at
1 kHz, and the 8-IMU board at 62.5 Hz and 1 kHz.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from imuarray.fusion.ekf import ArrayEKF
from imuarray.fusion.model import accel_physical

ACCEL_STD = 0.02
GYRO_STD = np.deg2rad(0.2)


def mimu4444_positions():
    i = np.arange(32)
    d = 6.3e-3
    return np.stack([(i // 8 - 1.5) * d, np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * d,
                     np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)


def make_data(r, n_gyro, rate, n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    f = rng.uniform(0.2, 1.5, (3, 4))
    a = 2.0 * rng.uniform(0.5, 1.5, (3, 4))
    ph = rng.uniform(0, 2 * np.pi, (3, 4))
    arg = 2 * np.pi * f * t[:, None, None] + ph
    w = (a * np.sin(arg)).sum(-1)
    dw = (a * 2 * np.pi * f * np.cos(arg)).sum(-1)
    s = 3.0 * np.sin(2 * np.pi * 0.5 * t[:, None] + rng.uniform(0, 6, 3)) + [0, 0, 9.81]
    accel = accel_physical(s, w, dw, r) + ACCEL_STD * rng.standard_normal((n, len(r), 3))
    gyro = w[:, None] + GYRO_STD * rng.standard_normal((n, n_gyro, 3))
    return t, accel, gyro


def time_ours(r, t, accel, gyro, steps, warmup=200):
    ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD)
    ekf.initialize(accel[0], gyro[0])
    ekf.update(accel[0], gyro[0])
    dts = np.diff(t)
    out = np.empty(steps)
    for i in range(1, warmup + steps + 1):
        t0 = time.perf_counter()
        ekf.predict(dts[i - 1])
        ekf.update(accel[i], gyro[i])
        if i > warmup:
            out[i - warmup - 1] = time.perf_counter() - t0
    return out, ekf


def time_filterpy(r, t, accel, gyro, steps, warmup=50):
    from filterpy.kalman import ExtendedKalmanFilter

    K, G = accel.shape[1], gyro.shape[1]
    ref = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD)  # same prior, same model
    ref.initialize(accel[0], gyro[0])
    fp = ExtendedKalmanFilter(dim_x=ref.n_states, dim_z=3 * K + 3 * G)
    fp.x = ref.x
    fp.P = ref.P
    fp.R = np.diag(np.r_[np.full(3 * K, ACCEL_STD ** 2), np.full(3 * G, GYRO_STD ** 2)])
    n = ref.n_states

    def jac(x):
        ref._x = x  # evaluate Eq. 1 and its Jacobian through the shared model
        return ref.measurement_matrix(G)

    def hx(x):
        ref._x = x
        return np.r_[ref.linearize()[0].ravel(), np.tile(x[3:6], G)]

    # constant rate: F and Q once, outside the timing (as a filterpy user would)
    Phi, Q = ref.discretize(t[1] - t[0])
    fp.F = np.eye(n)
    fp.F[:9, :9] = Phi
    fp.Q = np.zeros((n, n))
    fp.Q[:9, :9] = Q
    out = np.empty(steps)
    for i in range(0, warmup + steps + 1):
        t0 = time.perf_counter()
        if i:
            fp.predict()
        fp.update(np.r_[accel[i].ravel(), gyro[i].ravel()], jac, hx)
        if i > warmup:
            out[i - warmup - 1] = time.perf_counter() - t0
    return out, fp


def machine():
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    blas = ", ".join(f"{i.get('internal_api')} {i.get('version')} ({i.get('num_threads')} threads)"
                     for i in threadpool_info() if i.get("user_api") == "blas")
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy "
            f"{np.__version__}, BLAS {blas}, OPENBLAS_CORETYPE="
            f"{os.environ.get('OPENBLAS_CORETYPE', 'unset')}, load average "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="timed steps of our filter")
    ap.add_argument("--filterpy-steps", type=int, default=400)
    ap.add_argument("--write", metavar="MD", help="also write the table to this file")
    args = ap.parse_args(argv)
    r32 = mimu4444_positions()
    r8 = r32[[2, 3, 4, 5, 26, 27, 28, 29]]
    configs = [("32 accel + 32 gyro, 1 kHz", r32 - r32[0], 32, 1000.0),
               ("8 accel + 8 gyro, 1 kHz", r8 - r8[0], 8, 1000.0),
               ("8 accel + 8 gyro, 62.5 Hz", r8 - r8[0], 8, 62.5)]
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):
        for name, r, G, rate in configs:
            n = max(args.steps, args.filterpy_steps) + 300
            t, accel, gyro = make_data(r, G, rate, n)
            ours, ekf = time_ours(r, t, accel, gyro, args.steps)
            theirs, fp = time_filterpy(r, t, accel, gyro, args.filterpy_steps)
            # the same samples through both filters: how far apart they end
            _, same = time_ours(r, t, accel, gyro, args.filterpy_steps, warmup=50)
            gap = np.abs(same.x[9:] - fp.x[9:]).max()
            m_ours, m_fp = np.median(ours) * 1e6, np.median(theirs) * 1e6
            rows.append((name, ekf.n_states, m_ours, m_fp, m_fp / m_ours,
                         1e6 / rate / m_ours, gap))
            print(f"{name:28s} n={ekf.n_states:3d}  ours {m_ours:7.1f} µs  filterpy "
                  f"{m_fp:8.1f} µs  ×{m_fp / m_ours:4.1f}  real time ×{1e6 / rate / m_ours:6.1f}"
                  f"  |Δr| ours−filterpy {gap:.1e} m", flush=True)
    if args.write:
        with open(args.write, "w") as fh:
            fh.write(_markdown(rows, args))
    return 0


def _markdown(rows, args):
    lines = ["# EKF benchmark results", "",
             "Median wall time per predict + update step, BLAS limited to one thread for "
             "both filters, same data, same process. filterpy's `ExtendedKalmanFilter` "
             "runs the same model with the dense Jacobian (`measurement_matrix`, every "
             "gyro triad a separate 3-row measurement) and the same exact discretisation.",
             "", f"- Machine: {machine()}",
             f"- Command: `python benchmarks/bench_ekf.py --steps {args.steps} "
             f"--filterpy-steps {args.filterpy_steps} --write {args.write}`",
             f"- Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}", "",
             "| configuration | states | ours (µs/step) | filterpy (µs/step) | filterpy / ours "
             "| real-time factor (ours) | max position gap ours vs filterpy (m) |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, n, a, b, ratio, rt, gap in rows:
        lines.append(f"| {name} | {n} | {a:.1f} | {b:.1f} | {ratio:.1f} | {rt:.1f} | {gap:.1e} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
