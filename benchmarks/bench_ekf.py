"""Benchmark of the streaming EKF: median time per predict + update step of
its two implementations of the per-step loops (compiled with numba, and the
pure-numpy reference), side by side with filterpy's ExtendedKalmanFilter
running the same model (dense Jacobian from the same Eq. 1 functions) on the
same data in the same process, all with BLAS limited to one thread.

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
from threadpoolctl import threadpool_info

from imuarray.fusion._threads import one_blas_thread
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
    def __init__(self, r, accel, gyro, kernels):
        self.ekf = ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, kernels=kernels)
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


def time_all(r, t, accel, gyro, steps, warmup=50, block=50):
    """Alternating blocks of ``block`` samples: the numba filter takes a
    block, then the numpy one, then filterpy the same block, so that all see
    the same load on a shared machine without evicting each other's arrays
    from the cache at every step. Returns the per-step times (s) of the
    three, the largest state differences at the end (filterpy and numpy
    against numba) relative to our σ, and the time of the model calls."""
    fast, ref = _Ours(r, accel, gyro, "numba"), _Ours(r, accel, gyro, "numpy")
    theirs = _FilterPy(r, accel, gyro, t[1] - t[0])
    filters = (fast, ref, theirs)
    n = warmup + steps + 1
    times = {id(f): np.empty(n) for f in filters}
    for start in range(0, n, block):
        for f in filters:
            out = times[id(f)]
            for i in range(start, min(start + block, n)):
                dt = t[i] - t[i - 1] if i else 0.0
                t0 = time.perf_counter()
                f.step(dt, accel[i], gyro[i])
                out[i] = time.perf_counter() - t0
    t_fast, t_ref, t_fp = (times[id(f)][warmup + 1:] for f in filters)
    sd = np.sqrt(np.diagonal(fast.ekf.P))
    gap = np.max(np.abs(fast.x - theirs.x) / sd)
    gap_ref = np.max(np.abs(fast.x - ref.x) / sd)
    # of our step: the call of the shared model (Eq. 1 and its Jacobians at
    # one sample, accel_linearization)
    t_model = np.empty(200)
    for i in range(t_model.size):
        t0 = time.perf_counter()
        fast.ekf.linearize()
        t_model[i] = time.perf_counter() - t0
    return t_fast, t_ref, t_fp, gap, gap_ref, t_model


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
    with one_blas_thread():
        for name, r, G, rate in configs:
            t, accel, gyro = make_data(r, G, rate, args.steps + 100)
            ours, ref, theirs, gap, gap_ref, model = time_all(r, t, accel, gyro, args.steps)
            n = ArrayEKF(r, accel_std=1, gyro_std=1).n_states
            m_o, m_n, m_f = (np.median(x) * 1e6 for x in (ours, ref, theirs))
            p_o, p_n, p_f = (np.percentile(x, 10) * 1e6 for x in (ours, ref, theirs))
            mean_o = np.mean(ours) * 1e6
            m_m = np.median(model) * 1e6
            rows.append((name, n, m_o, p_o, mean_o, m_m, m_n, p_n, m_f, p_f, 1e6 / rate / m_o,
                         gap, gap_ref))
            print(f"{name:26s} n={n:3d}  numba {m_o:6.1f} µs (p10 {p_o:6.1f}, mean "
                  f"{mean_o:6.1f}, model {m_m:5.1f})  numpy {m_n:6.1f} µs (p10 {p_n:6.1f}) "
                  f"×{m_n / m_o:4.1f}  filterpy {m_f:7.1f} µs (p10 {p_f:7.1f}) ×{m_f / m_o:4.1f}"
                  f"  real time ×{1e6 / rate / m_o:6.1f}  max state gap/σ filterpy {gap:.1e}, "
                  f"numpy {gap_ref:.1e}", flush=True)
    args.load = (load0, os.getloadavg()[0])
    if args.write:
        with open(args.write, "w") as fh:
            fh.write(_markdown(rows, args))
    return 0


def _markdown(rows, args):
    lines = ["# EKF benchmark results", "",
             "Time per predict + update step, BLAS limited to one thread for every filter, "
             "same data, same process, in alternating blocks of 50 samples (all see the same "
             "load): our filter with its compiled per-step loops (numba, "
             "`fusion/_ekf_kernels.py`) and with their pure-numpy reference "
             "(`fusion/_ekf_numpy.py`, `ArrayEKF(kernels=\"numpy\")`, the path without numba "
             "or under `NUMBA_DISABLE_JIT=1`), and filterpy. "
             "filterpy's `ExtendedKalmanFilter` runs the same model with the dense Jacobian "
             "(`measurement_matrix`, each gyro triad its own 3 rows) and the same exact "
             "discretisation (F, Q set once). Median and 10th percentile over the timed steps.",
             "", f"- Machine: {machine()}",
             f"- Load average (1 min) at start / end: {args.load[0]:.2f} / {args.load[1]:.2f} "
             "(other jobs share these 2 cores; the p10 column is the less loaded figure)",
             f"- Command: `python benchmarks/bench_ekf.py --steps {args.steps} --write {args.write}`",
             "",
             "| configuration | states | numba median (µs) | numba p10 (µs) | numba mean (µs) | "
             "of which the model call (µs) | numpy median (µs) | numpy p10 (µs) | "
             "numpy / numba (median) | filterpy median (µs) | filterpy p10 (µs) | "
             "filterpy / numba (median) | real-time factor (numba, median) | "
             "max state gap / σ, filterpy | max state gap / σ, numpy |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
             "| ---: | ---: | ---: |"]
    for name, n, m_o, p_o, mean_o, m_m, m_n, p_n, m_f, p_f, rt, gap, gap_ref in rows:
        lines.append(f"| {name} | {n} | {m_o:.1f} | {p_o:.1f} | {mean_o:.1f} | {m_m:.1f} | "
                     f"{m_n:.1f} | {p_n:.1f} | {m_n / m_o:.1f} | {m_f:.1f} | {p_f:.1f} | "
                     f"{m_f / m_o:.1f} | {rt:.1f} | {gap:.1e} | {gap_ref:.1e} |")
    lines += ["", "\"The model call\" is the median of `accel_linearization` (Eq. 1 and both "
              "Jacobians at one sample, what every step evaluates), measured separately "
              "after the run. The mean includes the recovery of the own-position covariance "
              "blocks every 16 updates (see `fusion/ekf.py`). \"max state gap / σ\": "
              "after the same samples, the largest difference between filterpy's (or the "
              "numpy path's) state and the numba path's, in units of our σ (they compute "
              "the same update).",
              "", "The BLAS threads above are the libraries' defaults; all timed loops "
              "run with BLAS at one thread (`fusion/_threads.py`, as the filter's own `run`)."]
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
