"""Per-axis masks on the real MIMU4444 runs: ``calibrate(log, model="full",
axis_masks=True)`` (the valid axes of partly saturated triads fitted, and
samples with no fully valid gyroscope kept where determined) against
``axis_masks=False`` (a triad with one axis at the rail left out whole),
side by side in one process.

For each run ``../shared/data/mimu4444/exp_{1..5}/data.bin``: time, moving
samples fitted, how many of them have no fully valid gyroscope, residual
RMS, and the gyroscope residual RMS of the samples without a fully valid
gyroscope against the others'; over the runs: the run-to-run std of each of
the 21 relative position coordinates (median, RMS, max), the reported σ and
σ/scatter.

Usage (from the repository root; heavy, run under nice with one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/bench_axis_masks_real.py --timing off --json out.json
    ... bench_axis_masks_real.py --timing auto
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


def main():
    from bench_timing_real import scatter

    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--timing", default="off")
    ap.add_argument("--trim", type=float, default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    out = {"machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
           "load_start": os.getloadavg()[0], "timing": a.timing, "trim": a.trim, "runs": {}}
    res = {"triad": [], "axes": []}
    for run in a.runs:
        log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        row = {}
        for name, axes in (("triad", False), ("axes", True)):
            t0 = time.perf_counter()
            cal = calibrate(log_, model="full", timing=a.timing, trim=a.trim, axis_masks=axes)
            dt = time.perf_counter() - t0
            res[name].append(cal)
            row[name] = {"seconds": dt, "n_dynamic": cal.n_dynamic,
                         "partial_gyro_samples": cal.metadata["partial_gyro_samples"],
                         "accel_rms": float(np.sqrt(np.mean(cal.residual_rms_accel ** 2))),
                         "gyro_rms_deg": float(np.rad2deg(np.sqrt(np.mean(cal.residual_rms_gyro ** 2)))),
                         "positions": cal.positions.tolist(),
                         "position_std_um_median": float(np.median(cal.position_std[1:]) * 1e6)}
            print(run, name, json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                                         for k, v in row[name].items() if k != "positions"}),
                  flush=True)
        d = np.array(row["axes"]["positions"]) - np.array(row["triad"]["positions"])
        row["position_change_um_rms"] = float(np.sqrt(np.mean(d[1:] ** 2)) * 1e6)
        print(run, "position change (axes − triad) RMS µm", round(row["position_change_um_rms"], 2),
              flush=True)
        out["runs"][run] = row
    if len(a.runs) > 1:
        for name, cals in res.items():
            P = np.stack([c.positions for c in cals])
            S = np.stack([c.position_std for c in cals])
            out[name] = scatter(P, S)
            print(name, json.dumps({k: v for k, v in out[name].items() if k != "per_coordinate_um"}))
    out["load_end"] = os.getloadavg()[0]
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
