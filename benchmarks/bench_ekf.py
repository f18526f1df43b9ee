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


class _Ours:
    def __init__(self, r, accel, gyro):
        self.ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD)
        self.ekf.initialize(accel[0], gyro[0])

    def step(self, dt, accel, gyro):
        if dt:
            self.ekf.predict(dt)
        self.ekf.update(accel, gyro)

    @property
    def x(self):
        return self.ekf.x


class _FilterPy:
    """filterpy's ExtendedKalmanFilter with the same model, prior and exact
    discretisation; the dense Jacobian comes from the same Eq. 1 functions
    (``measurement_matrix``), every gyroscope triad is its own 3 rows."""

    def __init__(self, r, accel, gyro, dt):
        from filterpy.kalman import ExtendedKalmanFilter

        K, G = accel.shape[1], gyro.shape[1]
        self.ref = ref = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD)
        ref.initialize(accel[0], gyro[0])
        n = ref.n_states
        self.fp = fp = ExtendedKalmanFilter(dim_x=n, dim_z=3 * K + 3 * G)
        fp.x, fp.P = ref.x, ref.P
        fp.R = np.diag(np.r_[np.full(3 * K, ACCEL_STD ** 2), np.full(3 * G, GYRO_STD ** 2)])
        # constant rate: F and Q once, outside the timing (as a filterpy user would)
        Phi, Q = ref.discretize(dt)
        fp.F = np.eye(n)
        fp.F[:9, :9] = Phi
        fp.Q = np.zeros((n, n))
        fp.Q[:9, :9] = Q
        self.G = G

    def _jac(self, x):
        self.ref._x = x
        return self.ref.measurement_matrix(self.G)

    def _hx(self, x):
        self.ref._x = x
        return np.r_[self.ref.linearize()[0].ravel(), np.tile(x[3:6], self.G)]

    def step(self, dt, accel, gyro):
        if dt:
            self.fp.predict()
        self.fp.update(np.r_[accel.ravel(), gyro.ravel()], self._jac, self._hx)

    @property
    def x(self):
        return self.fp.x


def time_both(r, t, accel, gyro, steps, warmup=50, block=50):
    """Alternating blocks of ``block`` samples: ours takes a block, then
    filterpy takes the same block, so that both see the same load on a
    shared machine without evicting each other's arrays from the cache at
    every step. Returns the per-step times (s) of ours and of filterpy, the
    largest state difference at the end relative to our σ and the time of
    the model calls."""
    ours, theirs = _Ours(r, accel, gyro), _FilterPy(r, accel, gyro, t[1] - t[0])
    n = warmup + steps + 1
    times = {id(ours): np.empty(n), id(theirs): np.empty(n)}
    for start in range(0, n, block):
        for f in (ours, theirs):
            out = times[id(f)]
            for i in range(start, min(start + block, n)):
                dt = t[i] - t[i - 1] if i else 0.0
                t0 = time.perf_counter()
                f.step(dt, accel[i], gyro[i])
                out[i] = time.perf_counter() - t0
    t_ours, t_fp = times[id(ours)][warmup + 1:], times[id(theirs)][warmup + 1:]
    gap = np.max(np.abs(ours.x - theirs.x) / np.sqrt(np.diagonal(ours.ekf.P)))
    # of our step: the call of the shared model (Eq. 1 and its Jacobians at
    # one sample, accel_linearization)
    t_model = np.empty(200)
    for i in range(t_model.size):
        t0 = time.perf_counter()
        ours.ekf.linearize()
        t_model[i] = time.perf_counter() - t0
    return t_ours, t_fp, gap, t_model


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
    ap.add_argument("--steps", type=int, default=600, help="timed steps per configuration")
    ap.add_argument("--write", metavar="MD", help="also write the table to this file")
    args = ap.parse_args(argv)
    r32 = mimu4444_positions()
    r8 = r32[[2, 3, 4, 5, 26, 27, 28, 29]]
    configs = [("32 accel + 32 gyro, 1 kHz", r32 - r32[0], 32, 1000.0),
               ("8 accel + 8 gyro, 1 kHz", r8 - r8[0], 8, 1000.0),
               ("8 accel + 8 gyro, 62.5 Hz", r8 - r8[0], 8, 62.5)]
    rows = []
    load0 = os.getloadavg()[0]
    with threadpool_limits(limits=1, user_api="blas"):
        for name, r, G, rate in configs:
            t, accel, gyro = make_data(r, G, rate, args.steps + 100)
            ours, theirs, gap, model = time_both(r, t, accel, gyro, args.steps)
            n = ArrayEKF(r, accel_std=1, gyro_std=1).n_states
            m_o, m_f = np.median(ours) * 1e6, np.median(theirs) * 1e6
            p_o, p_f = np.percentile(ours, 10) * 1e6, np.percentile(theirs, 10) * 1e6
            mean_o = np.mean(ours) * 1e6
            m_m = np.median(model) * 1e6
            rows.append((name, n, m_o, p_o, mean_o, m_m, m_f, p_f, 1e6 / rate / m_o, gap))
            print(f"{name:26s} n={n:3d}  ours {m_o:6.1f} µs (p10 {p_o:6.1f}, mean {mean_o:6.1f}, "
                  f"model {m_m:5.1f})  filterpy "
                  f"{m_f:7.1f} µs (p10 {p_f:7.1f})  ×{m_f / m_o:4.1f}  real time "
                  f"×{1e6 / rate / m_o:6.1f}  max |x_ours − x_filterpy|/σ {gap:.1e}", flush=True)
    args.load = (load0, os.getloadavg()[0])
    if args.write:
        with open(args.write, "w") as fh:
            fh.write(_markdown(rows, args))
    return 0


def _markdown(rows, args):
    lines = ["# EKF benchmark results", "",
             "Time per predict + update step, BLAS limited to one thread for both filters, "
             "same data, same process, in alternating blocks of 50 samples (both see the same "
             "load). "
             "filterpy's `ExtendedKalmanFilter` runs the same model with the dense Jacobian "
             "(`measurement_matrix`, each gyro triad its own 3 rows) and the same exact "
             "discretisation (F, Q set once). Median and 10th percentile over the timed steps.",
             "", f"- Machine: {machine()}",
             f"- Load average (1 min) at start / end: {args.load[0]:.2f} / {args.load[1]:.2f} "
             "(other sessions share these 2 cores; the p10 column is the less loaded figure)",
             f"- Command: `python benchmarks/bench_ekf.py --steps {args.steps} --write {args.write}`",
             f"- Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}", "",
             "| configuration | states | ours median (µs) | ours p10 (µs) | ours mean (µs) | "
             "of which the model call (µs) | filterpy median (µs) | filterpy p10 (µs) | "
             "filterpy / ours (median) | real-time factor (ours, median) | max state gap / σ |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, n, m_o, p_o, mean_o, m_m, m_f, p_f, rt, gap in rows:
        lines.append(f"| {name} | {n} | {m_o:.1f} | {p_o:.1f} | {mean_o:.1f} | {m_m:.1f} | "
                     f"{m_f:.1f} | {p_f:.1f} | {m_f / m_o:.1f} | {rt:.1f} | {gap:.1e} |")
    lines += ["", "\"The model call\" is the median of `accel_linearization` (Eq. 1 and both "
              "Jacobians at one sample, what every step evaluates), measured separately "
              "after the run. The mean includes the recovery of the own-position covariance "
              "blocks every 16 updates (see `fusion/ekf.py`). \"max state gap / σ\": "
              "after the same samples, the largest difference between the two filters' "
              "states in units of our σ (the two compute the same update).",
              "", "The BLAS threads above are the libraries' defaults; both timed loops "
              "run under `threadpool_limits(1)`."]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
