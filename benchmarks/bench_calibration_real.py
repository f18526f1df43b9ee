"""Real-data repeatability of the full-model calibration.

The five MIMU4444 runs in ``../shared/data/mimu4444/exp_{1..5}/data.bin``
(relative to the repository root), each calibrated on its own with
``calibrate(load_mimu4444(path), model="full")`` (noise levels from the
static poses, Gauss–Newton, sandwich σ). Reports, per position coordinate,
the run-to-run standard deviation, the mean reported σ (sandwich), the mean
white-noise σ (and, in the summary, the sandwich σ without its leverage
correction) and the mean deviation from the nominal layout; per run the
time, iterations, convergence, poses found and residual RMS. A run that
fails is reported with its exception text.

Usage::

    python benchmarks/bench_calibration_real.py            # all five runs
    python benchmarks/bench_calibration_real.py --quick    # run 1, first 12 000 samples
    python benchmarks/bench_calibration_real.py --json out.json
    python benchmarks/bench_calibration_real.py --trim 2    # calibrate(..., trim=2)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "mimu4444"
AXES = "xyz"


def _truncate(log_, n):
    """The first ``n`` samples of a log (quick mode)."""
    from imuarray.datasets import ArrayLog

    return ArrayLog(log_.time[:n], log_.accel[:n], log_.gyro[:n], board=log_.board,
                    accel_valid=log_.accel_valid[:n], gyro_valid=log_.gyro_valid[:n],
                    metadata=log_.metadata)


def run_one(path, *, quick, trim=None):
    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444

    out = {"path": str(path)}
    t0 = time.perf_counter()
    log_ = load_mimu4444(path)
    out["load_s"] = time.perf_counter() - t0
    if quick:
        log_ = _truncate(log_, 12000)
    out["n_samples"] = int(log_.n_samples)
    t0 = time.perf_counter()
    try:
        cal = calibrate(log_, model="full", trim=trim)
    except Exception as exc:  # reported verbatim, the benchmark goes on
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc()
        out["time_s"] = time.perf_counter() - t0
        return out
    out["time_s"] = time.perf_counter() - t0
    out.update(
        iterations=int(cal.iterations), converged=bool(cal.converged),
        n_poses=int(cal.n_poses), n_dynamic=int(cal.n_dynamic),
        positions=np.asarray(cal.positions).tolist(),
        sandwich_std=np.asarray(cal.position_std).tolist(),
        white_std=list(cal.metadata["white_position_std_m"]),
        plain_sandwich_std=list(cal.metadata.get("uncorrected_sandwich_position_std_m",
                                                 cal.metadata["white_position_std_m"])),
        nominal=None if cal.nominal_positions is None else np.asarray(cal.nominal_positions).tolist(),
        residual_rms_accel=np.asarray(cal.residual_rms_accel).tolist(),
        residual_rms_gyro=np.asarray(cal.residual_rms_gyro).tolist(),
        accel_std=np.asarray(cal.accel_std).tolist(), gyro_std=np.asarray(cal.gyro_std).tolist(),
        sigma=cal.sigma, solver=cal.metadata.get("solver"),
        cost_history=list(cal.cost_history),
        trimmed_accel_readings=cal.metadata.get("trimmed_accel_readings"),
        trimmed_samples=cal.metadata.get("trimmed_samples"))
    return out


def gyro_misfit(path):
    """Where the misfit comes from (one run): the intrinsics-corrected
    gyroscopes of the moving samples against their array mean. A per-IMU
    sampling-time offset τ would show as d_j ≈ τ_j · dω̄/dt; the deviation is
    also binned by |ω̄|."""
    from imuarray.calibration import calibrate
    from imuarray.datasets import load_mimu4444, segment_static

    log_ = load_mimu4444(path)
    cal = calibrate(log_, model="full")
    cor = cal.apply(log_)
    moving = segment_static(log_).pose < 0
    u, gv = np.asarray(cor.gyro), np.asarray(cor.gyro_valid)
    sel = gv.all(axis=1) & moving
    wbar = u.mean(axis=1)
    dwbar = np.gradient(wbar, np.asarray(log_.time), axis=0)
    d = u - wbar[:, None]
    lines = [f"Gyroscope misfit, {Path(path).parent.name}: {int(sel.sum())} moving samples with every gyro valid; "
             f"intrinsics-corrected gyro minus the array mean, RMS {np.rad2deg(np.sqrt((d[sel] ** 2).mean())):.2f} °/s "
             f"(noise used: {np.rad2deg(np.median(cal.gyro_std)):.3f} °/s); |deviation| percentiles 50/90/99 % "
             f"{np.round(np.rad2deg(np.percentile(np.abs(d[sel]), [50, 90, 99])), 2).tolist()} °/s",
             "| gyro | fitted time offset τ ms | RMS before °/s | RMS after removing τ·dω̄/dt °/s |",
             "|---|---|---|---|"]
    for j in range(u.shape[1]):
        A, y = dwbar[sel].ravel(), d[sel, j].ravel()
        tau = float(A @ y / (A @ A))
        lines.append(f"| {j} | {tau * 1e3:+.4f} | {np.rad2deg(np.sqrt((y ** 2).mean())):.3f} "
                     f"| {np.rad2deg(np.sqrt(((y - tau * A) ** 2).mean())):.3f} |")
    mag = np.rad2deg(np.linalg.norm(wbar, axis=1))
    lines += ["", "| |ω̄| band °/s | samples | deviation RMS °/s |", "|---|---|---|"]
    for lo, hi in [(0, 250), (250, 500), (500, 1000), (1000, 1500), (1500, 1e9)]:
        b = sel & (mag >= lo) & (mag < hi)
        rms = np.rad2deg(np.sqrt((d[b] ** 2).mean())) if b.any() else float("nan")
        lines.append(f"| {lo:g}–{'∞' if hi > 1e8 else f'{hi:g}'} | {int(b.sum())} | {rms:.2f} |")
    return "\n".join(lines)


def _trimmed(r):
    """'readings / samples' left out by the trim pass, or — without one."""
    if r.get("trimmed_accel_readings") is None:
        return "—"
    return f"{r['trimmed_accel_readings']} / {r['trimmed_samples']}"


def summarise(runs):
    ok = [r for r in runs if "error" not in r]
    lines = []
    lines.append("Per run")
    lines.append("| run | samples | load s | calibrate s | iterations | converged | poses | moving samples "
                 "| accel resid RMS m/s² (mean over triads) | gyro resid RMS °/s (mean) | noise used accel m/s² / gyro °/s (median) "
                 "| trimmed accel readings / samples |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        name = Path(r["path"]).parent.name
        if "error" in r:
            lines.append(f"| {name} | {r['n_samples']} | {r['load_s']:.2f} | {r['time_s']:.1f} "
                         f"| FAILED: `{r['error']}` | | | | | | | |")
            continue
        lines.append(
            f"| {name} | {r['n_samples']} | {r['load_s']:.2f} | {r['time_s']:.1f} | {r['iterations']} "
            f"| {r['converged']} | {r['n_poses']} | {r['n_dynamic']} "
            f"| {np.mean(r['residual_rms_accel']):.4f} | {np.rad2deg(np.mean(r['residual_rms_gyro'])):.3f} "
            f"| {np.median(r['accel_std']):.4f} / {np.rad2deg(np.median(r['gyro_std'])):.3f} "
            f"| {_trimmed(r)} |")
    if len(ok) < 2:
        lines.append("")
        lines.append(f"{len(ok)} run(s) succeeded: no run-to-run statistics.")
        return "\n".join(lines), None
    P = np.array([r["positions"] for r in ok])  # (R, K, 3)
    S = np.array([r["sandwich_std"] for r in ok])
    W = np.array([r["white_std"] for r in ok])
    U = np.array([r.get("plain_sandwich_std", r["sandwich_std"]) for r in ok])
    nom = np.array(ok[0]["nominal"]) if ok[0]["nominal"] is not None else None
    scatter = P.std(axis=0, ddof=1)  # run-to-run std
    mean_s = np.sqrt((S ** 2).mean(axis=0))  # RMS over runs of the reported σ
    mean_w = np.sqrt((W ** 2).mean(axis=0))
    dev = (P - nom[None]).mean(axis=0) if nom is not None else np.full(P.shape[1:], np.nan)
    lines.append("")
    lines.append(f"Per position coordinate, {len(ok)} runs (µm; positions relative to IMU 0, "
                 "calibration gauge; σ averaged over runs as RMS)")
    lines.append("| IMU | axis | mean position mm | run-to-run std µm | mean sandwich σ µm | sandwich σ / scatter "
                 "| mean white σ µm | white σ / scatter | mean deviation from nominal µm |")
    lines.append("|---|---|---|---|---|---|---|---|---|")
    K = P.shape[1]
    for k in range(1, K):
        for a in range(3):
            lines.append(
                f"| {k} | {AXES[a]} | {P[:, k, a].mean() * 1e3:.3f} | {scatter[k, a] * 1e6:.1f} "
                f"| {mean_s[k, a] * 1e6:.1f} | {mean_s[k, a] / scatter[k, a]:.2f} "
                f"| {mean_w[k, a] * 1e6:.2f} | {mean_w[k, a] / scatter[k, a]:.3f} | {dev[k, a] * 1e6:+.0f} |")
    sc = scatter[1:].ravel()
    ra = (mean_s[1:] / scatter[1:]).ravel()
    rw = (mean_w[1:] / scatter[1:]).ravel()
    ru = (np.sqrt((U ** 2).mean(axis=0))[1:] / scatter[1:]).ravel()
    times = np.array([r["time_s"] for r in ok])
    agg = dict(n_runs=len(ok), time_median_s=float(np.median(times)), time_max_s=float(times.max()), scatter_median_um=float(np.median(sc) * 1e6),
               scatter_max_um=float(sc.max() * 1e6),
               n_coords_scatter_below_20um=int((sc < 20e-6).sum()), n_coords=int(sc.size),
               sandwich_over_scatter_median=float(np.median(ra)),
               sandwich_over_scatter_min=float(ra.min()), sandwich_over_scatter_max=float(ra.max()),
               n_coords_sandwich_within_2x=int(((ra >= 0.5) & (ra <= 2.0)).sum()),
               white_over_scatter_median=float(np.median(rw)),
               plain_sandwich_over_scatter_median=float(np.median(ru)),
               n_coords_plain_sandwich_within_2x=int(((ru >= 0.5) & (ru <= 2.0)).sum()),
               abs_deviation_median_um=float(np.median(np.abs(dev[1:])) * 1e6))
    lines.append("")
    lines.append(
        f"Summary: run-to-run std median {agg['scatter_median_um']:.1f} µm, max {agg['scatter_max_um']:.1f} µm "
        f"({agg['n_coords_scatter_below_20um']}/{agg['n_coords']} coordinates below the 20 µm target); "
        f"sandwich σ / scatter median {agg['sandwich_over_scatter_median']:.2f} "
        f"(range {agg['sandwich_over_scatter_min']:.2f}–{agg['sandwich_over_scatter_max']:.2f}; "
        f"{agg['n_coords_sandwich_within_2x']}/{agg['n_coords']} within a factor 2); "
        f"without the leverage correction {agg['plain_sandwich_over_scatter_median']:.2f} "
        f"({agg['n_coords_plain_sandwich_within_2x']}/{agg['n_coords']} within 2×); "
        f"white σ / scatter median {agg['white_over_scatter_median']:.3f}; "
        f"|mean deviation from nominal| median {agg['abs_deviation_median_um']:.0f} µm; "
        f"calibrate {agg['time_median_s']:.1f} s median ({agg['time_max_s']:.1f} s max) a run.")
    return "\n".join(lines), agg


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="run 1 only, first 12 000 samples (< 1 min)")
    ap.add_argument("--json", default=None, help="write the raw results here")
    ap.add_argument("--data", default=str(DATA), help="folder holding exp_1 … exp_5")
    ap.add_argument("--trim", type=float, default=None, metavar="C",
                    help="calibrate(..., trim=C): the robust second pass (default off)")
    ap.add_argument("--diagnose", action="store_true",
                    help="only the gyroscope-misfit diagnostic on the first run")
    args = ap.parse_args(argv)
    data = Path(args.data)
    paths = [data / f"exp_{i}" / "data.bin" for i in range(1, 6)]
    present = [p for p in paths if p.exists()]
    if not present:
        print(f"SKIP: no MIMU4444 recordings under {data} (expected exp_1..exp_5/data.bin)")
        return 0
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        print(f"missing, skipped: {missing}")
    if args.diagnose:
        print(gyro_misfit(present[0]))
        return 0
    if args.quick:
        present = present[:1]
    print(f"python {platform.python_version()}, numpy {np.__version__}; {len(present)} run(s); "
          f"trim={args.trim}; load average {os.getloadavg()}", flush=True)
    runs = []
    for p in present:
        r = run_one(p, quick=args.quick, trim=args.trim)
        runs.append(r)
        msg = (f"FAILED {r['error']}" if "error" in r else
               f"{r['time_s']:.1f} s, {r['iterations']} it, converged={r['converged']}, {r['n_poses']} poses")
        print(f"{p.parent.name}: {msg}", flush=True)
    table, agg = summarise(runs)
    print(table)
    print(f"load average {os.getloadavg()}")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "summary": agg, "quick": args.quick,
                                               "trim": args.trim, "argv": sys.argv}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
