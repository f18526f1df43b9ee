"""Misfit of the samples without a fully valid gyroscope on the real
MIMU4444 runs: after ``calibrate(log, model="full", timing="off")`` (per-axis
masks on), the accelerometer and gyroscope residual RMS of those samples
against the samples with a whole gyroscope, and the same for the fastest
samples with a whole gyroscope (|ω| above the median |ω| of the partial
ones), so that speed and partial gyroscopes can be told apart.

Usage (from the repository root; heavy)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_axis_masks_misfit.py --runs 1 3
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
    a = ap.parse_args()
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


if __name__ == "__main__":
    main()
