"""Per-sample misfit weights on the real MIMU4444 runs: does weighting every
sample by a variance predicted from its motion lower the run-to-run position
scatter of the default ``calibrate(log, model="full")``, with honest σ?

For each of the five runs ``../shared/data/mimu4444/exp_{1..5}/data.bin``:

1. the default calibration (read-out timing on), its passes run here as
   :func:`imuarray.calibration.calibrate` runs them, the last pass's
   timing-corrected log kept;
2. the residuals of that calibration on that log, whitened by each triad's
   white-noise σ, averaged per sample over the valid readings of each kind
   (accelerometers, gyroscopes): ``r²_a,i``, ``r²_g,i``;
3. a variance model per kind fitted to them, ``f_i = E[r²_i]`` in units of
   the white variance:

   - ``poly``: ``f = c₀ + c₁ (|ω|/ω₀)² + c₂ (|ω|/ω₀)⁴ + c₃ (|ω̇|/α₀)² +
     c₄ (|ω|/ω₀)² (|ω̇|/α₀)``, ``c ≥ 0``, a gamma GLM with identity link
     (iteratively reweighted non-negative least squares, weights 1/f²),
     ω₀ = 30 rad/s, α₀ = 300 rad/s²;
   - ``bins``: the mean of ``r²`` in 10 × 10 quantile bins of (|ω|, |ω̇|);

   floored at 1 (the white noise); weights ``1/f`` (``poly@p``: ``1/f^p``,
   tempered);
4. the last pass again on the same corrected log, started from the default
   calibration, every sample's readings weighted by ``1/f_i`` (sandwich σ);
   ``…x2``: the residuals of that fit, the model fitted again, once more.

Over the runs: the std of each of the 21 position coordinates relative to
IMU 0 (median, RMS, max), σ (RMS over runs), σ/scatter and the count within
2× (as ``bench_timing_real.py``), and the time of each variant.

Usage (from the repository root; heavy, run under nice with one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_misfit_weights.py --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

W0, A0 = 30.0, 300.0  # rad/s, rad/s²


def default_calibration(log_):
    """The default full calibration with read-out timing, and the log (timing
    corrected) and keyword arguments of its last pass."""
    from imuarray.calibration.calibrate import PASS_TOL, _calibrate
    from imuarray.calibration.timing import calibrate_with_timing

    kept = {}

    def run(lg, trim_, start=None, final=True, weights=None, segment_seconds=0.5):
        cal = _calibrate(lg, model="full", method="gauss-newton", reference=0, initial=None,
                         accel_std=None, gyro_std=None, max_iter=None,
                         tol=1e-10 if final else max(1e-10, PASS_TOL), progress=False,
                         gravity=9.80665, covariance="sandwich" if final else "white",
                         segment_seconds=segment_seconds, excitation_threshold=1e-3, workers=None,
                         trim=trim_, start=start, axis_masks=False, sample_weights=weights)
        if final and weights is None:
            kept["log"] = lg
        return cal

    first = run(log_, None)
    cal = calibrate_with_timing(log_, first, run, mode="auto", trim=None)
    assert cal is not first and cal.timing is not None, "the timing was not fitted"
    return cal, kept["log"], run


def sample_misfit(lg, cal):
    """Per moving sample of ``lg`` that the calibration fits: indices, |ω|,
    |ω̇| and the mean whitened squared residual of its accelerometer and
    gyroscope readings."""
    from imuarray.calibration.timing import moving_timing_data
    from imuarray.fusion.model import accel_physical

    idx, pb, (s, w, dw) = moving_timing_data(lg, cal, np.asarray(lg.pose))
    ok = np.all(np.isfinite(np.concatenate([s, w, dw], axis=1)), axis=1)
    idx, s, w, dw = idx[ok], s[ok], w[ok], dw[ok]
    av, gv = pb.accel_valid[ok], pb.gyro_valid[ok]
    u = accel_physical(s, w, dw, pb.r)
    ea = pb.accel[ok] - (np.einsum("kij,nkj->nki", pb.Ta, u) + pb.ba[None])
    eg = pb.gyro[ok] - (np.einsum("kij,nj->nki", pb.Tg, w) + pb.bg[None])
    ra = np.where(av, ((ea / pb.sa[None, :, None]) ** 2).mean(-1), 0.0).sum(1) / np.maximum(av.sum(1), 1)
    rg = np.where(gv, ((eg / pb.sg[None, :, None]) ** 2).mean(-1), 0.0).sum(1) / np.maximum(gv.sum(1), 1)
    return idx, np.linalg.norm(w, axis=1), np.linalg.norm(dw, axis=1), ra, rg


def fit_poly(wn, dwn, r2, rounds=6):
    """Gamma GLM, identity link, non-negative coefficients: f (n,) and c (5,)."""
    from scipy.optimize import nnls

    a, b = (wn / W0) ** 2, (dwn / A0)
    X = np.stack([np.ones_like(a), a, a ** 2, b ** 2, a * b], axis=1)
    f = np.full(len(r2), r2.mean())
    for _ in range(rounds):
        sw = 1.0 / f
        c, _ = nnls(X * sw[:, None], r2 * sw)
        f = np.maximum(X @ c, 1e-3)
    return f, c


def fit_bins(wn, dwn, r2, nb=10):
    qa = np.quantile(wn, np.linspace(0, 1, nb + 1)[1:-1])
    qb = np.quantile(dwn, np.linspace(0, 1, nb + 1)[1:-1])
    cell = np.searchsorted(qa, wn) * nb + np.searchsorted(qb, dwn)
    sums = np.bincount(cell, r2, nb * nb)
    cnt = np.bincount(cell, None, nb * nb)
    return (sums / np.maximum(cnt, 1))[cell], None


def fit_none(wn, dwn, r2):
    """No variance model: every sample at the white noise (the default's
    weights; with "/s" only the sandwich's segments change)."""
    return np.ones_like(r2), None


FITS = {"poly": fit_poly, "bins": fit_bins, "none": fit_none}


def weights_for(lg, cal, kind):
    """Weights ``1/f^p`` per sample of ``lg`` (``kind`` "poly", "bins", or
    "poly@p" for a power p ≠ 1: tempered weights; a suffix "/s": the
    sandwich over segments of s seconds, handled by the caller)."""
    kind, _, power = kind.partition("/")[0].partition("@")
    power = float(power) if power else 1.0
    idx, wn, dwn, ra, rg = sample_misfit(lg, cal)
    fa, ca = FITS[kind](wn, dwn, ra)
    fg, cg = FITS[kind](wn, dwn, rg)
    n = lg.n_samples
    wa, wg = np.ones(n), np.ones(n)
    wa[idx] = np.maximum(fa, 1.0) ** -power
    wg[idx] = np.maximum(fg, 1.0) ** -power
    fast = wn > 30.0
    info = {"accel_misfit_share_fast": float(ra[fast].sum() / ra.sum()),
            "gyro_misfit_share_fast": float(rg[fast].sum() / rg.sum()),
            "accel_r2_mean": float(ra.mean()), "gyro_r2_mean": float(rg.mean()),
            "accel_weight_range": [float(wa[idx].min()), float(wa[idx].max())],
            "gyro_weight_range": [float(wg[idx].min()), float(wg[idx].max())]}
    if ca is not None:
        info.update(accel_coef=np.round(ca, 3).tolist(), gyro_coef=np.round(cg, 3).tolist())
    return (wa, wg), info


def main():
    from bench_timing_real import scatter

    from imuarray.datasets import load_mimu4444
    from imuarray.fusion._threads import one_blas_thread

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--kinds", nargs="*", default=["poly", "bins"],
                    help="variance models: poly, bins; @p: weights 1/f^p; /s: sandwich "
                         "segments of s seconds (default 0.5)")
    ap.add_argument("--twice", action="store_true",
                    help="also refit the variance model at the weighted fit, solve again")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    out = {"machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
           "load_start": os.getloadavg()[0], "runs": {}}
    passes = ("", "x2") if a.twice else ("",)
    variants = ["default"] + [k + s for k in a.kinds for s in passes]
    res = {v: [] for v in variants}
    secs = {v: [] for v in variants}
    for run in a.runs:
        log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        row = {}
        with one_blas_thread():
            t0 = time.perf_counter()
            cal, lg, again = default_calibration(log_)
            secs["default"].append(time.perf_counter() - t0)
            res["default"].append(cal)
            for kind in a.kinds:
                prev = cal
                seg = float(kind.partition("/")[2] or 0.5)
                for suffix in passes:
                    t0 = time.perf_counter()
                    weights, info = weights_for(lg, prev, kind)
                    new = again(lg, None, start=prev, final=True, weights=weights,
                                segment_seconds=seg)
                    secs[kind + suffix].append(time.perf_counter() - t0)
                    res[kind + suffix].append(new)
                    row[kind + suffix] = info
                    prev = new
        for v in variants:
            c = res[v][-1]
            row.setdefault(v, {}).update(
                seconds=round(secs[v][-1], 2), iterations=c.iterations,
                position_shift_um=round(float(np.sqrt(np.mean(
                    (c.positions - res["default"][-1].positions) ** 2))) * 1e6, 2))
        out["runs"][run] = row
        print(run, json.dumps(row), flush=True)
    if len(a.runs) > 1:
        for v in variants:
            P = np.stack([c.positions for c in res[v]])
            S = np.stack([c.position_std for c in res[v]])
            out[v] = scatter(P, S)
            out[v]["seconds_median"] = float(np.median(secs[v]))
            out[v]["positions_um"] = (P * 1e6).round(2).tolist()
            out[v]["position_std_um"] = (S * 1e6).round(2).tolist()
            print(v, json.dumps({k: (round(x, 3) if isinstance(x, float) else x)
                                 for k, x in out[v].items()
                                 if k not in ("per_coordinate_um", "positions_um",
                                              "position_std_um")}),
                  flush=True)
    out["load_end"] = os.getloadavg()[0]
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
