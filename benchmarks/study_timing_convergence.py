"""Convergence of the read-out timing passes on the real MIMU4444 runs: does
converging the correct-and-recalibrate passes
(:data:`imuarray.calibration.timing.TIMING_PASSES`) and the per-sample timed
solve's block coordinate descent (:data:`~imuarray.calibration.timing.ESTIMATE_ROUNDS`,
:data:`~imuarray.calibration.timing.READINGS_ROUNDS`) lower the run-to-run
scatter of the default ``calibrate(log, model="full")`` positions, with an
honest σ?

Variants (passes, rounds of every timed solve):

- ``a``: the library's defaults (3 passes, 4 rounds; 3 in ``timed_readings``)
- ``b``: 5 passes, the default rounds
- ``c12``, ``c16``: 3 passes, 12 or 16 rounds
- ``d12``, ``d16``: 5 passes, 12 or 16 rounds

For each variant and each run ``../shared/data/mimu4444/exp_{1..5}/data.bin``:
time, accelerometer and gyroscope residual RMS; over the runs: the run-to-run
std (ddof 1) of the 21 position coordinates relative to IMU 0 (median, RMS,
max), the reported σ (RMS over runs), σ/scatter (median, RMS) and the number
of coordinates whose σ is within 2× of the scatter.

Usage (from the repository root; heavy, run under nice with one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_timing_convergence.py \\
        --variants a c16 b d16 --json out.json
    python benchmarks/study_timing_convergence.py --table out.json   # the table again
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

#: variant → (passes, rounds in estimate_timing, rounds in timed_readings[, Gauss–Newton
#: steps per round, 2 when not given])
VARIANTS = {"a": (3, 4, 3), "b": (5, 4, 3), "c12": (3, 12, 12), "c16": (3, 16, 16),
            "d12": (5, 12, 12), "d16": (5, 16, 16), "p1": (1, 4, 3), "p2": (2, 4, 3),
            "p2s1": (2, 4, 3, 1)}


def scatter(P, S):
    """Run-to-run scatter of the positions ``P`` (runs, K, 3) m relative to
    IMU 0 against their reported σ ``S`` (runs, K, 3)."""
    rel = (P[:, 1:] - P[:, :1]).reshape(len(P), -1)
    sd = rel.std(axis=0, ddof=1)
    sig = np.sqrt(np.mean(S[:, 1:].reshape(len(S), -1) ** 2, axis=0))
    ratio = sig / sd
    return {"median_um": float(np.median(sd) * 1e6),
            "rms_um": float(np.sqrt(np.mean(sd ** 2)) * 1e6),
            "max_um": float(sd.max() * 1e6), "sigma_median_um": float(np.median(sig) * 1e6),
            "sigma_over_scatter_median": float(np.median(ratio)),
            "sigma_over_scatter_rms": float(np.sqrt(np.mean(sig ** 2) / np.mean(sd ** 2))),
            "within_2x": int(np.sum((ratio > 0.5) & (ratio < 2))),
            "per_coordinate_um": (sd * 1e6).round(1).tolist()}


def run_variant(name, runs):
    from imuarray.calibration import calibrate
    from imuarray.calibration import timing as timing_module
    from imuarray.datasets import load_mimu4444

    passes, est, read, *steps = VARIANTS[name]
    timing_module.GAUSS_NEWTON_STEPS = steps[0] if steps else 2
    timing_module.TIMING_PASSES = passes
    timing_module.ESTIMATE_ROUNDS = est
    timing_module.READINGS_ROUNDS = read
    rows, P, S = {}, [], []
    for run in runs:
        log_ = load_mimu4444(DATA / f"exp_{run}" / "data.bin")
        t0 = time.perf_counter()
        cal = calibrate(log_, model="full")
        dt = time.perf_counter() - t0
        P.append(cal.positions)
        S.append(cal.position_std)
        tm = cal.timing
        rows[run] = {"seconds": dt,
                     "accel_rms": float(np.sqrt(np.mean(cal.residual_rms_accel ** 2))),
                     "gyro_rms_deg": float(np.rad2deg(np.sqrt(np.mean(cal.residual_rms_gyro ** 2)))),
                     "timing": tm is not None,
                     "lag_ms": None if tm is None else tm.lag * 1e3,
                     "lag_std_ms": None if tm is None else tm.lag_std * 1e3,
                     "remainder_rms_ms": None if tm is None else tm.remainder_rms * 1e3,
                     "positions": cal.positions.tolist()}
        print(name, run, json.dumps({k: round(v, 4) if isinstance(v, float) else v
                                     for k, v in rows[run].items() if k != "positions"}),
              flush=True)
    out = {"passes": passes, "estimate_rounds": est, "readings_rounds": read, "runs": rows}
    if len(runs) > 1:
        out["scatter"] = scatter(np.stack(P), np.stack(S))
    return out


def table(res):
    lines = ["| variant | passes | rounds | scatter median / RMS / max (µm) | σ median (µm) "
             "| σ/scatter median, RMS | within 2× | time per run, median (s) "
             "| accel RMS (m/s²) | gyro RMS (°/s) | c σ median (ms) | moved from `a` (µm) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base = res["variants"].get("a")
    for name, v in res["variants"].items():
        r = v["runs"].values()
        sec = np.median([x["seconds"] for x in r])
        acc = np.median([x["accel_rms"] for x in r])
        gyr = np.median([x["gyro_rms_deg"] for x in r])
        sc = v.get("scatter")
        if sc is None:
            part = "— | — | — | —"
        else:
            part = (f"{sc['median_um']:.1f} / {sc['rms_um']:.1f} / {sc['max_um']:.1f} | "
                    f"{sc['sigma_median_um']:.1f} | {sc['sigma_over_scatter_median']:.2f}, "
                    f"{sc['sigma_over_scatter_rms']:.2f} | {sc['within_2x']}/21")
        lag_sd = np.median([x["lag_std_ms"] for x in r if x["lag_std_ms"] is not None])
        moved = "—"
        if base is not None:  # RMS over the runs in both and the 21 coordinates
            d = [np.subtract(v["runs"][k]["positions"], base["runs"][k]["positions"])[1:]
                 for k in v["runs"] if k in base["runs"]]
            moved = f"{np.sqrt(np.mean(np.square(d))) * 1e6:.1f}" if d else "—"
        lines.append(f"| {name} | {v['passes']} | {v['estimate_rounds']}"
                     f" ({v['readings_rounds']}) | {part} | {sec:.1f} | {acc:.3f} | {gyr:.3f}"
                     f" | {lag_sd:.3f} | {moved} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="*", default=["a", "c16", "b", "d16"],
                    choices=sorted(VARIANTS))
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--json", default=None, help="results file (written after each variant)")
    ap.add_argument("--table", default=None, help="print the table of a results file and exit")
    a = ap.parse_args()
    if a.table:
        print(table(json.loads(Path(a.table).read_text())))
        return
    res = {"machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
           "load_start": os.getloadavg(), "variants": {}}
    for name in a.variants:
        res["variants"][name] = run_variant(name, a.runs)
        res["load_end"] = os.getloadavg()
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=1))
        sc = res["variants"][name].get("scatter")
        if sc:
            print(name, json.dumps({k: v for k, v in sc.items() if k != "per_coordinate_um"}),
                  flush=True)
    print(table(res))


if __name__ == "__main__":
    main()
