"""Benchmark of the per-sample ML motion estimator.

32 accelerometer + 32 gyroscope triads (the MIMU4444 layout), 100,000
samples: the vectorised estimator against a plain per-sample Python loop of
the same algorithm (concentrated Gauss–Newton on ω, closed-form s and ω̇),
run side by side in one process. The loop is timed on a subset and scaled.

    python benchmarks/bench_motion.py            # full size
    python benchmarks/bench_motion.py --quick    # 10,000 samples
"""

import argparse
import statistics
import time

import numpy as np

from imuarray.fusion.model import ArrayModel, accel_physical, accel_jacobian_motion, skew
from imuarray.fusion.motion import estimate_motion


def layout32():
    i = np.arange(32)
    d = 6.3e-3
    return np.stack([(i // 8 - 1.5) * d, np.array([0.5, 1.5, -1.5, -0.5])[(i // 2) % 4] * d,
                     np.where(i % 2 == 0, 1e-3, -1e-3)], axis=1)


def per_sample_loop(ya, yg, r, sa, sg, max_iter=30, tol=1e-12):
    """The same estimator, one sample at a time (the baseline)."""
    K, G = r.shape[0], yg.shape[1]
    H = np.concatenate([np.tile(np.eye(3), (K, 1)), -skew(r).reshape(3 * K, 3)], axis=1) / sa
    pinv_solve = np.linalg.lstsq
    out = np.empty((ya.shape[0], 3))
    for i in range(ya.shape[0]):
        w = yg[i].mean(axis=0)
        for _ in range(max_iter):
            c = accel_physical(np.zeros((1, 3)), w[None], np.zeros((1, 3)), r)[0].ravel() / sa
            res = ya[i].ravel() / sa - c
            x, *_ = pinv_solve(H, res, rcond=None)
            e = res - H @ x
            J = accel_jacobian_motion(w[None], r)[0][:, :, 3:6].reshape(3 * K, 3) / sa
            Jp = J - H @ pinv_solve(H, J, rcond=None)[0]
            A = np.concatenate([Jp, np.tile(np.eye(3), (G, 1)) / sg])
            b = np.concatenate([e, (yg[i] - w).ravel() / sg])
            step = np.linalg.solve(A.T @ A, A.T @ b)
            w = w + step
            if np.linalg.norm(step) <= tol * (1 + np.linalg.norm(w)):
                break
        out[i] = w
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n = 10_000 if args.quick else 100_000
    rng = np.random.default_rng(0)
    r = layout32()
    sa, sg = 0.04, np.deg2rad(0.2)
    w = rng.normal(size=(n, 3))
    w *= np.deg2rad(rng.uniform(10, 2000, size=(n, 1))) / np.linalg.norm(w, axis=1, keepdims=True)
    dw, s = 100 * rng.normal(size=(n, 3)), 10 * rng.normal(size=(n, 3))
    m = ArrayModel(r)
    ya = m.accel(s, w, dw) + sa * rng.normal(size=(n, 32, 3))
    yg = m.gyro(w, 32) + sg * rng.normal(size=(n, 32, 3))
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        est = estimate_motion(ya, yg, r, accel_std=sa, gyro_std=sg)
        times.append(time.perf_counter() - t0)
    n_loop = 300 if args.quick else 1000
    t0 = time.perf_counter()
    w_loop = per_sample_loop(ya[:n_loop], yg[:n_loop], r, sa, sg)
    t_loop = (time.perf_counter() - t0) * n / n_loop
    agree = np.abs(w_loop - est.w[:n_loop]).max()
    med = statistics.median(times)
    print(f"estimate_motion, 32 accel + 32 gyro triads x {n} samples: median {med:.3f} s "
          f"over {args.repeat} runs (min {min(times):.3f}, max {max(times):.3f}); "
          f"{est.iterations} Gauss-Newton iterations; all converged: {bool(est.converged.all())}")
    print(f"per-sample Python loop of the same algorithm: {t_loop:.1f} s for {n} samples "
          f"(timed on {n_loop}, scaled); ratio {t_loop / med:.0f}x; max |Δω| {agree:.1e} rad/s")


if __name__ == "__main__":
    main()
