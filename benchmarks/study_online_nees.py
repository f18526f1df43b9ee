"""The online filter's position NEES on the simulator's hand-held regime, on
records as long as the CI test's or shaped like the real runs.

The filter (:class:`~imuarray.fusion.online.OnlineCalibrator`, default
arguments but ``misfit_weights``) runs from the nominal layout over a
``mimu4444-handheld`` record of the 8-IMU corner board with 12 static poses
first. Every 2 s of motion, once every coordinate is excited, the NEES of
the 21 relative positions against the truth (in the batch calibrator's
gauge) is taken by ``tests/conftest.py``'s ``handheld_checkpoints``, the
CI test's own runs; the report gives the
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
import os
import platform
import sys
from pathlib import Path

import numpy as np
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import handheld_checkpoints  # noqa: E402  (the CI test's own runs)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", nargs="+", default=["off", "cells"], choices=("off", "cells"))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    p.add_argument("--duration", type=float, default=60.0, help="s, the whole record")
    p.add_argument("--pose-seconds", type=float, default=None)
    p.add_argument("--transition-seconds", type=float, default=None)
    a = p.parse_args(argv)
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
            run = handheld_checkpoints(seed, duration=a.duration, pose_duration=a.pose_seconds,
                                       transition_duration=a.transition_seconds,
                                       misfit_weights=w)
            log_, truth, f, nees = run["log"], run["truth"], run["filter"], run["nees"]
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
