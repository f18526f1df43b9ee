"""The online filter's position NEES on the simulator's hand-held regime, on
records as long as the CI test's or shaped like the real runs.

The filter (:class:`~imuarray.fusion.online.OnlineCalibrator`, default
arguments but ``misfit_weights``) runs from the nominal layout over a
``mimu4444-handheld`` record of the 8-IMU corner board with 12 static poses
first. Every 2 s of motion, once every coordinate is excited, the NEES of
the 21 relative positions against the truth (in the batch calibrator's
gauge) is taken, as ``tests/test_online.py`` does; the report gives the
share inside the 95 % χ²(21) band, seed by seed and pooled, the median
NEES, and at the end of the record the RMS error, the median σ and the
error/σ RMS.

The CI test's records are 60 s with the poses' default length (30 s of
motion). The real runs hold about 100 s of hand-held motion after their
poses; ``--duration 130 --pose-seconds 1.75 --transition-seconds 0.75``
gives 101 s of motion after 29 s of poses.

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/study_online_nees.py \\
        [--weights off cells] [--seeds 0 1 2 3] [--duration 60] \\
        [--pose-seconds S --transition-seconds S]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform

import numpy as np
from scipy.stats import chi2

from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import mimu4444
from imuarray.datasets.simulator import Regime
from imuarray.fusion._threads import one_blas_thread
from imuarray.fusion.online import OnlineCalibrator
from imuarray.fusion.online_run import add_pose

CHECK_EVERY = 2.0  # s of motion between checkpoints, as the CI test


def checkpoints(log_, truth, weights):
    """The filter over ``log_``; its NEES at every checkpoint and the filter."""
    f = OnlineCalibrator(log_.board.positions, n_gyro=log_.n_gyro, misfit_weights=weights)
    nees, last, i = [], None, 0
    with one_blas_thread():
        while i < log_.n_samples:
            if log_.pose[i] >= 0:
                j = i
                while j < log_.n_samples and log_.pose[j] == log_.pose[i]:
                    j += 1
                add_pose(f, log_.accel[i:j], log_.gyro[i:j], log_.accel_valid[i:j],
                         log_.gyro_valid[i:j])
                i = j
                continue
            if f.noise_levels_known:
                f.update(log_.accel[i], log_.gyro[i], time=log_.time[i],
                         accel_valid=log_.accel_valid[i], gyro_valid=log_.gyro_valid[i])
                if (f.n_used and (last is None or log_.time[i] - last >= CHECK_EVERY)
                        and not f.not_excited()):
                    last = log_.time[i]
                    e = (f.positions - truth.r)[1:].ravel()
                    nees.append(float(e @ np.linalg.solve(f.position_cov.reshape(21, 21), e)))
            i += 1
    return np.array(nees), f


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", nargs="+", default=["off", "cells"], choices=("off", "cells"))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    p.add_argument("--duration", type=float, default=60.0, help="s, the whole record")
    p.add_argument("--pose-seconds", type=float, default=None)
    p.add_argument("--transition-seconds", type=float, default=None)
    a = p.parse_args(argv)
    kw = dict(n_poses=12)
    if a.pose_seconds is not None:
        kw["pose_duration"] = a.pose_seconds
    if a.transition_seconds is not None:
        kw["transition_duration"] = a.transition_seconds
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), **kw)
    lo, hi = chi2.ppf([0.025, 0.975], 21)
    print(f"# {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}; {a.duration:g} s records, 12 poses "
          f"({a.pose_seconds or 'default'} s, transitions {a.transition_seconds or 'default'} s)")
    print("| weights | seed | motion s | inside | below, above | median NEES | error µm | σ µm "
          "| error/σ |")
    print("|---|---|---|---|---|---|---|---|---|")
    for w in a.weights:
        pooled, raw = [], []
        for seed in a.seeds:
            log_ = regime.simulate(mimu4444(corners=True), duration=a.duration, seed=seed)
            tr = log_.truth
            truth = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                                   tr.gyro_bias)
            nees, f = checkpoints(log_, truth, w)
            inside = (nees > lo) & (nees < hi)
            pooled.append(inside)
            raw.append(nees)
            e = (f.positions - truth.r)[1:].ravel()
            sd = np.sqrt(np.diag(f.position_cov.reshape(21, 21)))
            motion = log_.time[-1] - log_.time[np.flatnonzero(log_.pose >= 0).max()]
            print(f"| {w} | {seed} | {motion:.0f} | {inside.sum()}/{inside.size} | "
                  f"{(nees <= lo).sum()}, {(nees >= hi).sum()} | {np.median(nees):.1f} | "
                  f"{1e6 * np.sqrt(np.mean(e ** 2)):.1f} | {1e6 * np.median(sd):.1f} | "
                  f"{np.sqrt(np.mean((e / sd) ** 2)):.2f} |",
                  flush=True)
        pooled, raw = np.concatenate(pooled), np.concatenate(raw)
        print(f"| {w} | all | | {pooled.sum()}/{pooled.size} ({100 * pooled.mean():.1f} %) "
              f"| | {np.median(raw):.1f} | | | |", flush=True)
        # what the band makes of a σ 20 % off (NEES × 1.44 or / 1.44)
        for label, k in (("σ / 1.2", 1.44), ("σ × 1.2", 1 / 1.44)):
            ins = (k * raw > lo) & (k * raw < hi)
            print(f"|   {w}, {label} | all | | {ins.sum()}/{ins.size} ({100 * ins.mean():.1f} %) "
                  "| | | | | |", flush=True)


if __name__ == "__main__":
    main()
