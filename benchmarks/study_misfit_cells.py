"""Where in the motion the misfit lies: the default calibration's per-sample
misfit, by cell of ``|ω|`` and ``|ω̇|``, on the real MIMU4444 runs and on the
simulator's ``mimu4444-handheld`` regime.

The misfit of a moving sample is the mean squared residual of its
accelerometer (gyroscope) readings in units of their white-noise variance,
after the default ``calibrate(log, model="full")``: the readings of its last
pass (corrected for the read-out timing) at its timed motion, the quantity
the batch calibrator's misfit weights are made of
(:func:`imuarray.calibration.axis_points.misfit_weights`, which this script
listens to). The report gives the mean misfit and the share of the moving
samples in each cell.

Simulated records: 130 s, 12 static poses of 1.75 s with 0.75 s transitions
(101 s of motion, as the real runs' hundred-odd seconds), the 8-IMU corner
board; ``--shock-rate-power`` sets ``HandheldMotion.shock_rate_power``
(default: the preset's).

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 python benchmarks/study_misfit_cells.py \\
        [--runs exp_1 exp_3] [--seeds 0] [--shock-rate-power P]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
from pathlib import Path

import numpy as np

import imuarray.calibration.timing as timing_module
from imuarray.calibration import calibrate
from imuarray.datasets import load_mimu4444, mimu4444
from imuarray.datasets.simulator import Regime
from imuarray.fusion.model import accel_physical

RATE_EDGES = [0.0, 2.0, 5.0, 10.0, 20.0, 40.0, np.inf]  # rad/s
ACCEL_EDGES = [0.0, 50.0, 200.0, 800.0, 3000.0, np.inf]  # rad/s²

_seen = {}


def _listen(weights):
    """``misfit_weights`` that also keeps each sample's misfit and motion."""

    def listened(idx, pb, motion, n, **kw):
        s, w, dw = motion
        ea = pb.accel - (np.einsum("kij,nkj->nki", pb.Ta, accel_physical(s, w, dw, pb.r))
                         + pb.ba[None])
        eg = pb.gyro - (np.einsum("kij,nj->nki", pb.Tg, w) + pb.bg[None])
        ra = np.where(pb.accel_valid, ((ea / pb.sa[None, :, None]) ** 2).mean(-1), np.nan)
        rg = np.where(pb.gyro_valid, ((eg / pb.sg[None, :, None]) ** 2).mean(-1), np.nan)
        _seen.update(accel=np.nanmean(ra, axis=1), gyro=np.nanmean(rg, axis=1),
                     rate=np.linalg.norm(w, axis=1), accel_rate=np.linalg.norm(dw, axis=1))
        return weights(idx, pb, motion, n, **kw)

    return listened


_by_rate = {}  # name -> (accel, gyro) mean misfit per |ω| band


def _table(name):
    rate, acc = _seen["rate"], _seen["accel_rate"]
    _by_rate[name] = [[np.nanmean(_seen[k][(rate >= lo) & (rate < hi)]) for lo, hi in
                       zip(RATE_EDGES[:-1], RATE_EDGES[1:])] for k in ("accel", "gyro")]
    print(f"\n{name}: {rate.size} moving samples; mean misfit: accelerometers "
          f"{np.nanmean(_seen['accel']):.1f}, gyroscopes {np.nanmean(_seen['gyro']):.1f}")
    head = " | ".join(f"\\|ω̇\\| {lo:g}–{hi:g}" for lo, hi in zip(ACCEL_EDGES[:-1],
                                                              ACCEL_EDGES[1:]))
    for sensor in ("accel", "gyro"):
        r = _seen[sensor]
        print(f"\n{sensor} misfit (share of the moving samples, %); rows |ω| rad/s, "
              "columns |ω̇| rad/s²\n")
        print(f"| \\|ω\\| | {head} |")
        print("|---" * len(ACCEL_EDGES) + "|")
        for lo, hi in zip(RATE_EDGES[:-1], RATE_EDGES[1:]):
            cells = []
            for alo, ahi in zip(ACCEL_EDGES[:-1], ACCEL_EDGES[1:]):
                m = (rate >= lo) & (rate < hi) & (acc >= alo) & (acc < ahi)
                cells.append(f"{np.nanmean(r[m]):.1f} ({100 * m.mean():.1f})" if m.sum() > 10
                             else "–")
            print(f"| {lo:g}–{hi:g} | " + " | ".join(cells) + " |")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="*", default=["exp_1", "exp_3"])
    p.add_argument("--seeds", nargs="*", type=int, default=[0])
    p.add_argument("--shock-rate-power", type=float, default=None)
    p.add_argument("--data", default=os.environ.get("IMUARRAY_MIMU4444",
                                                    "../shared/data/mimu4444"))
    a = p.parse_args(argv)
    print(f"# {platform.node()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"numpy {np.__version__}")
    timing_module.misfit_weights = _listen(timing_module.misfit_weights)
    for run in a.runs:
        path = Path(a.data) / run / "data.bin"
        if not path.exists():
            print(f"\n{run}: {path} absent, skipped")
            continue
        calibrate(load_mimu4444(path), model="full")
        _table(f"real {run}")
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12,
                                 pose_duration=1.75, transition_duration=0.75)
    if a.shock_rate_power is not None:
        regime = dataclasses.replace(regime, handheld=dataclasses.replace(
            regime.handheld, shock_rate_power=a.shock_rate_power))
    for seed in a.seeds:
        calibrate(regime.simulate(mimu4444(corners=True), duration=130.0, seed=seed),
                  model="full")
        _table(f"simulated, seed {seed}, shock_rate_power "
               f"{regime.handheld.shock_rate_power:g}")
    bands = " | ".join(f"{lo:g}–{hi:g}" for lo, hi in zip(RATE_EDGES[:-1], RATE_EDGES[1:]))
    print(f"\nmean misfit by |ω| (rad/s), accelerometers / gyroscopes\n\n| | {bands} |")
    print("|---" * len(RATE_EDGES) + "|")
    for name, (ra, rg) in _by_rate.items():
        print(f"| {name} | " + " | ".join(f"{x:.1f} / {y:.1f}" for x, y in zip(ra, rg)) + " |")


if __name__ == "__main__":
    main()
