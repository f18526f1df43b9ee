"""Read-out timing on the real MIMU4444 runs: the default ``calibrate(log,
model="full")`` (read-out timing on where identifiable) against
``timing="off"``, side by side in one process.

For each of the five runs ``../shared/data/mimu4444/exp_{1..5}/data.bin``:
time per run, residual RMS, the fitted lag ``c`` and beat frequencies with
σ; over the runs: the run-to-run std of each of the 21 relative position
coordinates (median, RMS, max), the reported σ (RMS over runs) and σ/scatter,
and the beat frequencies' run-to-run spread after the common per-run shift
(host clock) is removed.

Usage (from the repository root; heavy, run under nice with one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/bench_timing_real.py --json out.json
    ... bench_timing_real.py --trim 2        # both variants with trim=2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))


def scatter(P, S):
    rel = P[:, 1:].reshape(len(P), -1)
    sd = rel.std(axis=0, ddof=1)
    sig = np.sqrt(np.mean(S[:, 1:].reshape(len(S), -1) ** 2, axis=0))
    ratio = sig / sd
    return {"median_um": float(np.median(sd) * 1e6), "rms_um": float(np.sqrt(np.mean(sd ** 2)) * 1e6),
            "max_um": float(sd.max() * 1e6), "sigma_median_um": float(np.median(sig) * 1e6),
            "sigma_over_scatter_median": float(np.median(ratio)),
            "sigma_over_scatter_rms": float(np.sqrt(np.mean(sig ** 2) / np.mean(sd ** 2))),
            "within_2x": int(np.sum((ratio > 0.5) & (ratio < 2))),
            "per_coordinate_um": (sd * 1e6).round(1).tolist()}


def main():
    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--trim", type=float, default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    out = {"machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
           "load_start": os.getloadavg()[0], "trim": a.trim, "runs": {}}
    res = {"off": [], "auto": []}
    for run in a.runs:
        log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        row = {}
        for mode in ("off", "auto"):
            t0 = time.perf_counter()
            cal = calibrate(log_, model="full", trim=a.trim, timing=mode)
            dt = time.perf_counter() - t0
            res[mode].append(cal)
            row[mode] = {"seconds": dt, "accel_rms": float(np.sqrt(np.mean(cal.residual_rms_accel ** 2))),
                         "gyro_rms_deg": float(np.rad2deg(np.sqrt(np.mean(cal.residual_rms_gyro ** 2))))}
            if cal.timing is not None:
                tm = cal.timing
                row[mode].update(lag_ms=tm.lag * 1e3, lag_std_ms=tm.lag_std * 1e3,
                                 beat=tm.beat.tolist(), beat_std=tm.beat_std.tolist(),
                                 phase=tm.phase.tolist(), phase_std=tm.phase_std.tolist(),
                                 remainder_rms_ms=tm.remainder_rms * 1e3, explained=tm.explained)
            print(run, mode, json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                         for k, v in row[mode].items() if k not in ("beat_std", "phase", "phase_std")}),
                  flush=True)
        out["runs"][run] = row
    if len(a.runs) > 1:
        for mode, cals in res.items():
            P = np.stack([c.positions for c in cals])
            S = np.stack([c.position_std for c in cals])
            out[mode] = scatter(P, S)
            print(mode, json.dumps({k: v for k, v in out[mode].items() if k != "per_coordinate_um"}))
        if all(c.timing is not None for c in res["auto"]):
            nu = np.stack([c.timing.beat for c in res["auto"]])
            nsd = np.stack([c.timing.beat_std for c in res["auto"]])
            shift = np.median(nu - np.median(nu, axis=0), axis=1)
            spread = (nu - shift[:, None]).std(axis=0, ddof=1)
            out["beat"] = {"common_shift_hz": shift.tolist(), "spread_after_shift_hz": spread.tolist(),
                           "sigma_rms_hz": np.sqrt(np.mean(nsd ** 2, axis=0)).tolist()}
            lag = np.array([c.timing.lag for c in res["auto"]])
            out["lag"] = {"mean_ms": float(lag.mean() * 1e3), "std_ms": float(lag.std(ddof=1) * 1e3),
                          "sigma_rms_ms": float(np.sqrt(np.mean([c.timing.lag_std ** 2 for c in res["auto"]])) * 1e3)}
            print("beat", json.dumps(out["beat"]), "\nlag", json.dumps(out["lag"]))
    out["load_end"] = os.getloadavg()[0]
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
