"""Misfit of the samples without a fully valid gyroscope on the real
MIMU4444 runs: after ``calibrate(log, model="full", timing="off")`` (per-axis
masks on), the accelerometer and gyroscope residual RMS of those samples
against the samples with a whole gyroscope, and the same for the fastest
samples with a whole gyroscope (|ω| above the median |ω| of the partial
ones), so that speed and partial gyroscopes can be told apart.

With ``--drop-fast RATE``: instead, every run calibrated (triad masks, the
default) with and without the moving samples whose mean gyroscope rate
exceeds RATE rad/s, and the common part of that position change over the
runs correlated with the common change the axis masks make (from
``bench_axis_masks_real.py --json``, given as ``--axes-json``).

Usage (from the repository root; heavy)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_axis_masks_misfit.py --runs 1 3
    ... study_axis_masks_misfit.py --runs 1 2 3 4 5 --drop-fast 30 --axes-json out.json
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))


def main():
    from imuarray.calibration import calibrate
    from imuarray.calibration._motion_blocks import motion_from_partial_gyros
    from imuarray.calibration.problem import Data, Params, dynamic_residuals
    from imuarray.calibration.solvers import motion_given_params
    from imuarray.datasets import load_mimu4444, segment_static

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 3])
    ap.add_argument("--drop-fast", type=float, default=None)
    ap.add_argument("--axes-json", default=None)
    a = ap.parse_args()
    if a.drop_fast is not None:
        return drop_fast(a.runs, a.drop_fast, a.axes_json)
    for run in a.runs:
        lg = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        cal = calibrate(lg, model="full", timing="off")
        mv = segment_static(lg).pose < 0
        av, gv, gx = lg.accel_valid, lg.gyro_valid, lg.gyro_axis_valid
        use = mv & (av.sum(axis=1) >= 3) & av[:, 0] & gx.any(axis=(1, 2))
        idx = np.flatnonzero(use)
        data = Data(lg.accel[idx], lg.gyro[idx], av[idx], gv[idx], cal.accel_std, cal.gyro_std,
                    gyro_axis_valid=gx[idx])
        prm = Params(cal.positions, cal.accel_gain, cal.accel_bias, cal.gyro_gain, cal.gyro_bias)
        _, x = motion_given_params(data, prm)
        part = ~np.all(np.isfinite(x), axis=1)
        xp, det = motion_from_partial_gyros(data, prm, np.flatnonzero(part))
        x[part] = xp
        ok = np.all(np.isfinite(x), axis=1)
        ok[np.flatnonzero(part)[~det]] = False
        ea, eg, _ = dynamic_residuals(prm, x, data, slice(None))
        ea = ea * cal.accel_std[None, :, None]
        eg = eg * cal.gyro_std[None, :, None]
        na = data.accel_axes().sum(axis=(1, 2))
        ng = data.gyro_axes().sum(axis=(1, 2))
        wn = np.linalg.norm(x[:, 3:6], axis=1)
        fast = ok & ~part & (wn > np.median(wn[ok & part]))

        def rms(sel):
            return {"n": int(sel.sum()),
                    "accel_rms": float(np.sqrt((ea[sel] ** 2).sum() / na[sel].sum())),
                    "gyro_rms_deg": float(np.rad2deg(np.sqrt((eg[sel] ** 2).sum() / ng[sel].sum()))),
                    "median_rate_rad_s": float(np.median(wn[sel]))}

        print(run, json.dumps({"whole gyroscope": rms(ok & ~part), "no whole gyroscope": rms(ok & part),
                               "whole, as fast": rms(fast)}), flush=True)


def drop_fast(runs, rate, axes_json):
    from imuarray.calibration import calibrate
    from imuarray.datasets import ArrayLog, load_mimu4444

    base, fast_cal = [], []
    for run in runs:
        lg = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        cnt = lg.gyro_valid.sum(axis=1)
        mean = np.einsum("ng,ngi->ni", lg.gyro_valid, np.where(lg.gyro_valid[..., None], lg.gyro, 0.0))
        fast = np.linalg.norm(mean / np.maximum(cnt, 1)[:, None], axis=1) > rate
        slow = ArrayLog(lg.time, lg.accel, lg.gyro, board=lg.board, accel_valid=lg.accel_valid,
                        gyro_valid=lg.gyro_valid & ~fast[:, None], metadata=lg.metadata)
        b = calibrate(lg, model="full", timing="off").positions
        f = calibrate(slow, model="full", timing="off").positions
        base.append(b)
        fast_cal.append(f)
        print(run, json.dumps({"fast_samples_dropped": int((fast & lg.gyro_valid.any(axis=1)).sum()),
                               "position_change_um_rms": float(np.sqrt(np.mean((f - b)[1:] ** 2)) * 1e6)}),
              flush=True)
    cf = (np.stack(fast_cal) - np.stack(base))[:, 1:].mean(axis=0).ravel()
    out = {"common_change_um_rms": float(np.sqrt(np.mean(cf ** 2)) * 1e6)}
    if axes_json:
        d = json.loads(Path(axes_json).read_text())
        A = np.stack([np.array(d["runs"][str(r)]["axes"]["positions"]) for r in runs])
        T = np.stack([np.array(d["runs"][str(r)]["triad"]["positions"]) for r in runs])
        ca = (A - T)[:, 1:].mean(axis=0).ravel()
        out["correlation_with_axes_common_change"] = float(np.corrcoef(ca, cf)[0, 1])
    print(json.dumps(out))


if __name__ == "__main__":
    main()
