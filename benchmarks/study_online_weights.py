"""Misfit weights on the simulator's hand-held regime: the online filter
with ``misfit_weights="cells"`` and ``"off"``, and the batch calibrator with
``weights="auto"`` and ``"off"``, against the truth (60 s records, 12 static
poses, default read-out timing).

For every seed and estimator: the RMS position error over the 21
non-reference coordinates (in the batch calibrator's gauge), the median σ,
and the RMS of error/σ (1 for an honest σ).

``--bias``: instead, the batch's error against the truth over the seeds
(``--batch-seeds``), weighted and not: its mean over the seeds (a bias
common to the regime's records, which neither σ nor the scatter between
records shows) against the seed-to-seed scatter.

``--real-slice SECONDS...``: instead, exp_1's static poses and first
SECONDS of motion (as in ``tests/test_online_real.py``), the filter weighted
and not, with and without the read-out timing, against the batch of the
same timing: RMS distance and median σ ratio.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/study_online_weights.py --seeds 0 1 2 \\
        [--batch-seeds 0 1 2 3 4] [--json out.json]
    OPENBLAS_NUM_THREADS=1 python benchmarks/study_online_weights.py --bias --batch-seeds 0 1 2 3 4
    OPENBLAS_NUM_THREADS=1 python benchmarks/study_online_weights.py --real-slice 45 90
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
from pathlib import Path

import numpy as np

from imuarray.calibration import calibrate
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import mimu4444
from imuarray.datasets.simulator import Regime
from imuarray.fusion.online import OnlineCalibrator


SHOCK_RATE = None  # --shock-rate: the hand-held motion's shocks per second (None: the preset's)


def _record(seed):
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12)
    if SHOCK_RATE is not None:
        regime = dataclasses.replace(regime, handheld=dataclasses.replace(
            regime.handheld, shock_rate=SHOCK_RATE))
    log = regime.simulate(mimu4444(corners=True), duration=60.0, seed=seed)
    tr = log.truth
    t = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
    return log, t.r


def _figures(r, cov, truth):
    e = (np.asarray(r) - truth)[1:].ravel()
    sd = np.sqrt(np.diag(np.asarray(cov).reshape(21, 21)) if np.size(cov) == 441
                 else np.diagonal(cov, axis1=1, axis2=2)[1:].ravel())
    return {"error_um": float(np.sqrt(np.mean(e ** 2)) * 1e6),
            "sigma_um": float(np.median(sd) * 1e6),
            "z_rms": float(np.sqrt(np.mean((e / sd) ** 2)))}


def _real_slices(seconds, data):
    from imuarray.datasets import ArrayLog, load_mimu4444, segment_static

    log_ = load_mimu4444(Path(data) / "exp_1" / "data.bin")
    seg = segment_static(log_)
    a = seg.dynamic[0]
    for secs in seconds:
        idx = np.r_[np.flatnonzero(seg.pose >= 0), a:a + int(secs * log_.rate)]
        sl = ArrayLog(log_.time[idx], log_.accel[idx], log_.gyro[idx], board=log_.board,
                      accel_valid=log_.accel_valid[idx], gyro_valid=log_.gyro_valid[idx],
                      pose=seg.pose[idx])
        for timing in ("off", "auto"):
            cal = calibrate(sl, model="full", timing=timing)
            sd_b = np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:].ravel()
            for w in ("off", "cells"):
                f = OnlineCalibrator(sl.board.positions, n_gyro=sl.n_gyro, timing=timing,
                                     axis_offsets=sl.board.axis_offsets, misfit_weights=w)
                res = f.run(sl)
                d = (res.final_positions - cal.positions)[1:].ravel()
                sd = np.sqrt(np.diag(res.final_position_cov.reshape(21, 21)))
                print(f"{secs:g} s, timing {timing:4s}, weights {w:5s}: "
                      f"{np.sqrt(np.mean(d ** 2)) * 1e6:5.1f} µm from the batch, σ / batch σ "
                      f"{np.median(sd / sd_b):.2f} [{(sd / sd_b).min():.2f}, "
                      f"{(sd / sd_b).max():.2f}], NIS/dof {res.mean_nis_dof:.2f}", flush=True)


def _bias(seeds):
    errors = {"auto": [], "off": []}
    for seed in seeds:
        log, truth = _record(seed)
        for w in errors:
            cal = calibrate(log, model="full", weights=w)
            errors[w].append((cal.positions - truth)[1:].ravel())
    for w, e in errors.items():
        e = np.array(e) * 1e6
        m, s = e.mean(axis=0), e.std(axis=0, ddof=1)
        print(f"batch weights {w}: error RMS {np.sqrt(np.mean(e ** 2)):.1f} µm; mean over "
              f"{len(seeds)} seeds RMS {np.sqrt(np.mean(m ** 2)):.1f} µm, seed-to-seed std RMS "
              f"{np.sqrt(np.mean(s ** 2)):.1f} µm, mean / its standard error RMS "
              f"{np.sqrt(np.mean((m / (s / np.sqrt(len(seeds)))) ** 2)):.2f}")
        print("  mean error per triad (x, y, z), µm:")
        for k, row in enumerate(m.reshape(-1, 3), start=1):
            print(f"  {k}: {row[0]:6.0f} {row[1]:6.0f} {row[2]:6.0f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--batch-seeds", type=int, nargs="+", default=None,
                    help="seeds of the batch (default: --seeds)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--real-slice", type=float, nargs="+", default=None, metavar="SECONDS")
    ap.add_argument("--bias", action="store_true")
    ap.add_argument("--shock-rate", type=float, default=None,
                    help="shocks per second of the hand-held motion (default: the preset's)")
    ap.add_argument("--data", default=os.environ.get("IMUARRAY_MIMU4444",
                                                     "../shared/data/mimu4444"))
    a = ap.parse_args()
    global SHOCK_RATE
    SHOCK_RATE = a.shock_rate
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, "
          f"{platform.python_version()}; load {os.getloadavg()[0]:.2f}")
    if a.real_slice:
        _real_slices(a.real_slice, a.data)
        return
    if a.bias:
        _bias(a.batch_seeds or a.seeds)
        return
    out = {}
    for seed in sorted(set(a.seeds) | set(a.batch_seeds or a.seeds)):
        log, truth = _record(seed)
        row = {}
        if seed in a.seeds:
            for w in ("cells", "off"):
                f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, misfit_weights=w)
                res = f.run(log)
                row[f"filter {w}"] = _figures(res.final_positions, res.final_position_cov, truth)
        if seed in (a.batch_seeds or a.seeds):
            for w in ("auto", "off"):
                cal = calibrate(log, model="full", weights=w)
                row[f"batch {w}"] = _figures(cal.positions, cal.position_cov, truth)
        out[seed] = row
        for k, v in row.items():
            print(f"seed {seed} {k:12s} error {v['error_um']:6.1f} µm  σ {v['sigma_um']:6.1f} µm"
                  f"  error/σ RMS {v['z_rms']:.2f}", flush=True)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
