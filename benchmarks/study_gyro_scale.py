"""Is a common gyroscope scale α observable through the continuous-time link
``ω̇ = dω/dt`` on the real MIMU4444 runs?

Under the full model's gauge (mean gyro gain 1) a common gyro sensitivity
error α gives ω̂ = αω from the gyroscopes but ω̇̂ = α²ω̇ from the
accelerometers (through r/α²), so ``ω̇_acc = α · d(ω_gyro)/dt``. Per run, on
consecutive moving triples of the ML motion at ``calibrate(log,
model="full", timing="off")``: ``y = (ω̇_{i−1} + 4ω̇_i + ω̇_{i+1})/6`` against
``x = (ω_{i+1} − ω_{i−1})/(2Δt)`` (Simpson's rule, exact to O(f⁴)), weighted by
the per-sample motion covariances; prints α̂, its white-noise bound, its
sandwich σ over 0.5 s segments, and the misfit of the link.

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_gyro_scale.py
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))


def main():
    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444, segment_static
    from imuarray.fusion.motion import estimate_motion

    for run in (1, 2, 3, 4, 5):
        log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        pose = segment_static(log_).pose
        cal = calibrate(log_.with_pose(pose), model="full", timing="off")
        av, gv = log_.accel_valid, log_.gyro_valid
        idx = np.flatnonzero((pose < 0) & gv.any(axis=1) & (av.sum(axis=1) >= 3) & av[:, 0])
        m = estimate_motion(log_.accel[idx], log_.gyro[idx], cal.positions,
                            accel_std=cal.accel_std, gyro_std=cal.gyro_std,
                            accel_valid=av[idx], gyro_valid=gv[idx], accel_gain=cal.accel_gain,
                            accel_bias=cal.accel_bias, gyro_gain=cal.gyro_gain,
                            gyro_bias=cal.gyro_bias)
        dt = float(np.median(np.diff(log_.time)))
        ok = (np.diff(idx)[:-1] == 1) & (np.diff(idx)[1:] == 1)
        i = np.flatnonzero(ok) + 1
        fin = np.all(np.isfinite(m.w[i - 1]) & np.isfinite(m.w[i + 1]) & np.isfinite(m.dw[i])
                     & np.isfinite(m.dw[i - 1]) & np.isfinite(m.dw[i + 1]), axis=1)
        i = i[fin]
        y = (m.dw[i - 1] + 4 * m.dw[i] + m.dw[i + 1]) / 6
        x = (m.w[i + 1] - m.w[i - 1]) / (2 * dt)
        Cd, Cw = m.cov[:, 6:9, 6:9], m.cov[:, 3:6, 3:6]
        V = (Cd[i - 1] + 16 * Cd[i] + Cd[i + 1]) / 36 + (Cw[i + 1] + Cw[i - 1]) / (4 * dt ** 2)
        Vx = np.linalg.solve(V, x[..., None])[..., 0]
        info = float(np.sum(x * Vx))
        a_hat = float(np.sum(y * Vx)) / info
        e = y - a_hat * x
        score = np.sum(Vx * e, axis=1)
        seg = np.floor(log_.time[idx][i] / 0.5).astype(int)
        _, inv = np.unique(seg, return_inverse=True)
        sand = float(np.sqrt(np.sum(np.bincount(inv.reshape(-1), score) ** 2)) / info)
        print(f"run {run}: {len(i)} triples, alpha {a_hat:.4f}, white-noise bound "
              f"{1 / np.sqrt(info):.2e}, sandwich sigma {sand:.2e}, link misfit RMS "
              f"{np.sqrt(np.mean(e ** 2)):.0f} rad/s^2 against {np.sqrt(np.mean(x ** 2)):.0f}")


if __name__ == "__main__":
    main()
