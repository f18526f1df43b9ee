"""Benchmark of the per-sample ML motion estimator.

32 accelerometer + 32 gyroscope triads (the MIMU4444 layout), 100,000
samples, run side by side in one process, BLAS held at one thread as the
calibrators run it:

- ``estimate_motion`` as it is, its covariances left unread, and the time to
  read them (``Motion.cov`` is assembled at the first read);
- the estimator of an earlier revision (``--baseline REV``, default the
  revision before the covariances became lazy), loaded from git, which
  computes the covariances every call; and the largest |Δω| between the two,
  and of each against a tight-tolerance run of the earlier one;
- a plain per-sample Python loop of the same algorithm (concentrated
  Gauss–Newton on ω, closed-form s and ω̇), timed on a subset and scaled.

Wall and CPU times are medians over ``--repeat`` runs; the two estimators
alternate within each repeat, so a change of the machine's load hits both.

    nice python benchmarks/bench_motion.py --repeat 7   # full size
    python benchmarks/bench_motion.py --quick           # 10,000 samples
"""

import argparse
import os
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.model import ArrayModel, accel_physical, accel_jacobian_motion, skew
from imuarray.fusion.motion import estimate_motion

#: The revision whose estimator computes the (n, 9, 9) covariances eagerly.
BASELINE = "cb38104"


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


def baseline_module(rev):
    """``fusion/motion.py`` of revision ``rev`` as a module (it imports the
    installed package's helpers), or None where git cannot give it."""
    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:fusion/motion.py"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        print(f"no baseline: git show {rev}:fusion/motion.py failed ({e})")
        return None
    mod = types.ModuleType(f"motion_{rev}")
    sys.modules[mod.__name__] = mod  # dataclasses look their module up
    exec(compile(src, f"{rev}:fusion/motion.py", "exec"), mod.__dict__)
    return mod


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def med(xs):
    return statistics.median(xs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--baseline", default=BASELINE,
                    help="git revision of the estimator to compare with (default %(default)s)")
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
    old = baseline_module(args.baseline)
    new_t, cov_t, old_t = [], [], []
    with one_blas_thread():
        for _ in range(args.repeat):
            est, *t = timed(lambda: estimate_motion(ya, yg, r, accel_std=sa, gyro_std=sg))
            new_t.append(t)
            _, *t = timed(lambda: est.cov)
            cov_t.append(t)
            if old is not None:
                ref, *t = timed(lambda: old.estimate_motion(ya, yg, r, accel_std=sa, gyro_std=sg))
                old_t.append(t)
        n_loop = 300 if args.quick else 1000
        t0 = time.perf_counter()
        w_loop = per_sample_loop(ya[:n_loop], yg[:n_loop], r, sa, sg)
        t_loop = (time.perf_counter() - t0) * n / n_loop
    wall, cpu = (med([t[0] for t in new_t]), med([t[1] for t in new_t]))
    load = os.getloadavg()[0]
    print(f"estimate_motion, 32 accel + 32 gyro triads x {n} samples, one BLAS thread, "
          f"{args.repeat} runs, load average (1 min) at the end {load:.1f}:")
    print(f"  this revision: median {wall:.3f} s wall, {cpu:.3f} s CPU "
          f"(wall min {min(t[0] for t in new_t):.3f}, max {max(t[0] for t in new_t):.3f}); "
          f"{est.iterations} Gauss-Newton iterations; all converged: {bool(est.converged.all())}")
    print(f"  reading Motion.cov afterwards: median {med([t[0] for t in cov_t]):.3f} s wall, "
          f"{med([t[1] for t in cov_t]):.3f} s CPU")
    if old is not None:
        owall, ocpu = med([t[0] for t in old_t]), med([t[1] for t in old_t])
        # Where the two differ by more than rounding, solve each such sample
        # on its own with the earlier estimator run to the end (tol=0).
        dw_max = np.abs(ref.w - est.w).max(axis=1)
        far = np.flatnonzero(dw_max > 1e-13)[:20]
        alone = np.array([old.estimate_motion(ya[i:i + 1], yg[i:i + 1], r, accel_std=sa,
                                              gyro_std=sg, tol=0.0, max_iter=10).w[0]
                          for i in far]).reshape(-1, 3)
        dcov = np.abs(ref.cov - est.cov) / np.sqrt(np.einsum("nii,njj->nij", ref.cov, ref.cov))
        print(f"  revision {args.baseline} (covariances every call): median {owall:.3f} s wall, "
              f"{ocpu:.3f} s CPU; ratio {owall / wall:.2f}x wall, {ocpu / cpu:.2f}x CPU; "
              f"with the covariances read {ocpu / (cpu + med([t[1] for t in cov_t])):.2f}x CPU")
        print(f"  max |Δω| between the two {dw_max.max():.1e} rad/s ({far.size} samples above "
              f"1e-13; the others within {np.sort(dw_max)[-far.size - 1]:.1e}); those samples "
              f"solved alone by {args.baseline} to tol=0: this revision within "
              f"{np.abs(alone - est.w[far]).max(initial=0):.1e}, {args.baseline}'s batch value within "
              f"{np.abs(alone - ref.w[far]).max(initial=0):.1e}; max |Δs| "
              f"{np.abs(ref.s - est.s).max():.1e} m/s², |Δω̇| {np.abs(ref.dw - est.dw).max():.1e} "
              f"rad/s²; covariances: max |Δ|/(σ_i σ_j) {np.nanmax(dcov):.1e}")
    agree = np.abs(w_loop - est.w[:n_loop]).max()
    print(f"per-sample Python loop of the same algorithm: {t_loop:.1f} s for {n} samples "
          f"(timed on {n_loop}, scaled); ratio {t_loop / wall:.0f}x; max |Δω| {agree:.1e} rad/s")


if __name__ == "__main__":
    main()
