"""Beyond the first-order read-out timing model: extra terms, dropping
readings, and other rotation gauges, on the simulator and the real runs.

The library's timed model (``imuarray.fusion.timed_motion``) expands each
chip's reading about the sample's instant to first order in its read-out age
``τ_k``::

    accel_k = T_k (s + C r_k − τ_k (ṡ + J_ω(ω, r_k) ω̇)) + b_k
    gyro_k  = T_k (ω + (c − τ_k) ω̇_g) + b_k

(C r = ω×(ω×r) + ω̇×r; the notation of H. Carlsson, I. Skog, J. Jaldén,
"Self-Calibration of Inertial Sensor Arrays", IEEE Sensors Journal 21(6),
2021, for Eq. 1). This study measures what the following variants do to the
calibrated positions. The library is not changed: each variant is applied
for the duration of one ``calibrate`` call by replacing functions of
:mod:`imuarray.calibration.timing` (its ``timed_motion``, ``_residuals``,
``timing_corrections`` and ``_replace_readings``) with the study's own, in
a context manager (``benchmarks/timing_terms.py``: the model with its
terms, its dense per-sample solver and the variants), so the study does not
depend on how :mod:`imuarray.fusion.timed_motion` is organised inside.

Variants (``--variants``; ``+`` combines terms):

``default``
    the library as it is (``calibrate(log, model="full")``).
``dense``
    the library's first-order model, solved by this study's dense per-sample
    Gauss–Newton (a check of the study's solver: it should reproduce
    ``default``).
``jerk``
    adds the first-order term the library leaves out, ``−τ_k ω̈×r_k`` (the
    rate of ``ω̇×r_k``), with a free per-sample ω̈ (3 more unknowns).
``sdd``, ``gyro2``
    second-order terms ``½τ_k² s̈`` at the accelerometers and
    ``½(c − τ_k)² ω̈_g`` at the gyroscopes, each with its own free per-sample
    unknown (use as ``jerk+sdd``, ``jerk+gyro2``, ``jerk+sdd+gyro2``).
``drop=X``
    on the last correct-and-recalibrate pass, masks every accelerometer
    reading whose first-order timing correction exceeds X m/s² on any axis
    (``max_axis |T_k (timed − simultaneous model)|``), i.e. leaves out the
    readings where the expansion is least trustworthy.

``--gauge`` adds, for every variant, the positions re-expressed in other
rotation gauges after the fact (positions only; the calibration's own gauge
fixes the reference accelerometer's gain upper triangular): the mean
gyroscope frame and the mean accelerometer frame (the rotation that makes
the mean gain symmetric), the rotation that best aligns the layout to the
board's nominal layout (orthogonal Procrustes), and that rotation with a
scale. On the simulator the truth is expressed in the same gauge (built from
its own gains and layout) before the comparison.

Measured quantities: on ``sim``, the RMS over the 21 non-reference
coordinates of the position error against the truth in the calibration's
gauge (:func:`imuarray.calibration.solvers.truth_in_gauge`, relative to
triad 0) and the RMS of the reported σ over the same coordinates; on
``real``, the run-to-run std of each of the 21 coordinates over the five
runs (``../shared/data/mimu4444/exp_{1..5}`` or ``$IMUARRAY_MIMU4444``),
its median and RMS, σ / scatter, and the common shift of each variant
against the first one listed (RMS over coordinates of the mean difference).

Usage (from the repository root; heavy: run under nice with one BLAS
thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_timing_terms.py sim \\
        --seeds 1 2 3 --variants default jerk drop=0.5 drop=2 --json sim.json
    ... study_timing_terms.py sim --seeds 1 2 --no-shocks
    ... study_timing_terms.py sim --seeds 1 2 --shock-band 60 80
    ... study_timing_terms.py sim --seeds 1 --no-timing     # readings simultaneous
    ... study_timing_terms.py real --variants default jerk drop=2 --gauge --json real.json
    ... study_timing_terms.py check   # the study's Jacobians against finite
                                      # differences, and dense against the library

The real data are not in the repository; without them ``real`` prints why
and exits with status 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from timing_terms import calibrate_variant, check, parse_variant  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))


# ---------------------------------------------------------------------------
# gauges (post hoc, positions only)
# ---------------------------------------------------------------------------

def _polar(M):
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def _procrustes(A, B, scale):
    """A (K, 3) rotated (and scaled) onto B in least squares."""
    U, _, Vt = np.linalg.svd(B.T @ A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    out = A @ (U @ D @ Vt).T
    return out * (np.sum(B * out) / np.sum(out * out)) if scale else out


GAUGES = ("reference accelerometer", "mean gyroscope frame", "mean accelerometer frame",
          "layout rotation", "layout rotation + scale")


def in_gauges(r, Ta, Tg, nominal):
    """Positions (K, 3) relative to triad 0 in each of :data:`GAUGES`."""
    A = np.asarray(r) - r[0]
    B = np.asarray(nominal) - nominal[0]
    return {GAUGES[0]: A, GAUGES[1]: A @ _polar(np.mean(Tg, axis=0)).T,
            GAUGES[2]: A @ _polar(np.mean(Ta, axis=0)).T,
            GAUGES[3]: _procrustes(A, B, False), GAUGES[4]: _procrustes(A, B, True)}


# ---------------------------------------------------------------------------
# sim and real
# ---------------------------------------------------------------------------

def _rms_um(x):
    return float(np.sqrt(np.mean(np.square(x))) * 1e6)


def run_sim(a, out):
    from imuarray.calibration.solvers import truth_in_gauge
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    regime = Regime.preset("mimu4444-handheld")
    if a.no_shocks:
        regime = dataclasses.replace(regime, handheld=dataclasses.replace(regime.handheld,
                                                                          shock_rate=0.0))
    if a.shock_band:
        regime = dataclasses.replace(regime, handheld=dataclasses.replace(
            regime.handheld, shock_frequency=tuple(a.shock_band)))
    if a.no_timing:
        regime = dataclasses.replace(regime, timing=None)
    board = mimu4444(corners=True)
    out["regime"] = {"preset": "mimu4444-handheld", "no_shocks": a.no_shocks,
                     "shock_band_hz": a.shock_band, "no_timing": a.no_timing,
                     "duration_s": a.duration}
    rows = out.setdefault("rows", [])
    print(f"{'variant':18s} {'seed':>4s} {'error µm':>9s} {'σ µm':>7s} {'c ms':>6s} "
          f"{'accel res':>9s} {'dropped':>8s} {'time s':>7s}" + (
              "  " + " | ".join(GAUGES[1:]) if a.gauge else ""), flush=True)
    for seed in a.seeds:
        log_ = regime.simulate(board, duration=a.duration, seed=seed)
        tr = log_.truth
        g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
        truth_g = in_gauges(g.r, g.Ta, g.Tg, board.positions)
        for name in a.variants:
            cal, dt, st = calibrate_variant(log_, name)
            est_g = in_gauges(cal.positions, cal.accel_gain, cal.gyro_gain, board.positions)
            err = {k: _rms_um((est_g[k] - truth_g[k])[1:]) for k in GAUGES}
            row = {"variant": name, "seed": seed, "error_um": err[GAUGES[0]],
                   "sigma_um": _rms_um(cal.position_std[1:]),
                   "lag_ms": cal.timing.lag * 1e3 if cal.timing else None,
                   "accel_residual": float(np.mean(cal.residual_rms_accel)), "time_s": dt,
                   "dropped_share": (st["dropped"] / st["moving_readings"]) if st else None,
                   "gauge_error_um": err}
            rows.append(row)
            lag = f"{row['lag_ms']:6.3f}" if row["lag_ms"] is not None else "   off"
            drp = f"{100 * row['dropped_share']:7.1f}%" if st else "       -"
            print(f"{name:18s} {seed:4d} {row['error_um']:9.1f} {row['sigma_um']:7.1f} {lag} "
                  f"{row['accel_residual']:9.3f} {drp} {dt:7.1f}" + (
                      "  " + " | ".join(f"{err[k]:.1f}" for k in GAUGES[1:]) if a.gauge else ""),
                  flush=True)
    print("medians over seeds:")
    med = out.setdefault("medians", {})
    for name in a.variants:
        rs = [r for r in rows if r["variant"] == name]
        med[name] = {"error_um": float(np.median([r["error_um"] for r in rs])),
                     "sigma_um": float(np.median([r["sigma_um"] for r in rs])),
                     "gauge_error_um": {k: float(np.median([r["gauge_error_um"][k] for r in rs]))
                                        for k in GAUGES}}
        print(f"  {name:18s} error {med[name]['error_um']:7.1f} µm  σ {med[name]['sigma_um']:6.1f}"
              f" µm" + ("  gauges " + ", ".join(f"{k} {v:.1f}" for k, v in
                                                 med[name]["gauge_error_um"].items())
                        if a.gauge else ""), flush=True)


def scatter(P, S):
    """Run-to-run std of the 21 non-reference coordinates (P, S: (runs, K, 3), m)."""
    rel = (P[:, 1:] - P[:, :1]).reshape(len(P), -1)
    sd = rel.std(axis=0, ddof=1)
    sig = np.sqrt(np.mean(S[:, 1:].reshape(len(S), -1) ** 2, axis=0))
    ratio = sig / sd
    return {"median_um": float(np.median(sd) * 1e6), "rms_um": _rms_um(sd),
            "max_um": float(sd.max() * 1e6), "sigma_over_scatter_median": float(np.median(ratio)),
            "within_2x": int(np.sum((ratio > 0.5) & (ratio < 2)))}


def run_real(a, out):
    from imuarray.datasets import load_mimu4444

    files = [DATA / f"exp_{k}" / "data.bin" for k in a.runs]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        print(f"real: skipped, the MIMU4444 recordings are not here ({', '.join(missing)}); "
              f"set IMUARRAY_MIMU4444 to their directory")
        out["skipped"] = missing
        return
    per = {name: {"P": [], "S": [], "G": [], "rows": []} for name in a.variants}
    for run, f in zip(a.runs, files):
        log_ = load_mimu4444(f)
        for name in a.variants:
            cal, dt, st = calibrate_variant(log_, name)
            d = per[name]
            d["P"].append(cal.positions)
            d["S"].append(cal.position_std)
            d["G"].append(in_gauges(cal.positions, cal.accel_gain, cal.gyro_gain,
                                    log_.board.positions))
            row = {"run": run, "time_s": dt,
                   "lag_ms": cal.timing.lag * 1e3 if cal.timing else None,
                   "accel_residual": float(np.mean(cal.residual_rms_accel)),
                   "x_span_mm": float(np.ptp(cal.positions[:, 0]) * 1e3),
                   "dropped_share": (st["dropped"] / st["moving_readings"]) if st else None}
            d["rows"].append(row)
            print(f"{name:18s} exp_{run} {dt:6.1f} s  accel res {row['accel_residual']:.3f} m/s²"
                  f"  c {row['lag_ms'] if row['lag_ms'] is None else round(row['lag_ms'], 3)} ms"
                  f"  x-span {row['x_span_mm']:.3f} mm" + (
                      f"  dropped {100 * row['dropped_share']:.1f} %" if st else ""), flush=True)
    first = a.variants[0]
    res = out.setdefault("variants", {})
    for name in a.variants:
        d = per[name]
        P, S = np.array(d["P"]), np.array(d["S"])
        sc = scatter(P, S)
        P0 = np.array(per[first]["P"])
        sc["shift_vs_first_um"] = _rms_um(((P - P[:, :1]) - (P0 - P0[:, :1])).mean(axis=0)[1:])
        sc["gauges"] = {}
        for k in GAUGES:
            rel = np.array([g[k][1:] for g in d["G"]]).reshape(len(P), -1)
            sd = rel.std(axis=0, ddof=1)
            sc["gauges"][k] = {"median_um": float(np.median(sd) * 1e6), "rms_um": _rms_um(sd)}
        sc["rows"] = d["rows"]
        res[name] = sc
        print(f"{name:18s} scatter median {sc['median_um']:.1f} µm, RMS {sc['rms_um']:.1f} µm, "
              f"max {sc['max_um']:.1f}; σ/scatter median {sc['sigma_over_scatter_median']:.2f}, "
              f"{sc['within_2x']}/21 within 2×; shift against {first} "
              f"{sc['shift_vs_first_um']:.1f} µm RMS", flush=True)
        if a.gauge:
            for k, v in sc["gauges"].items():
                print(f"    gauge {k:28s} median {v['median_um']:5.1f}  RMS {v['rms_um']:5.1f} µm")


def run_check(out):
    out["check"] = c = check()
    print(f"check: Jacobians against central differences, worst relative error "
          f"{c['jacobian_rel_error']:.1e}; first-order model against the library's timed "
          f"residuals {c['first_order_vs_library_rel']:.1e}")
    if c["jacobian_rel_error"] > 1e-5 or c["first_order_vs_library_rel"] > 1e-9:
        raise SystemExit("check failed: the study's model no longer matches the library")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("where", choices=("sim", "real", "check"))
    ap.add_argument("--variants", nargs="+", default=["default", "jerk"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    ap.add_argument("--no-shocks", action="store_true", help="hand-held motion without shocks")
    ap.add_argument("--shock-band", type=float, nargs=2, metavar=("LO", "HI"),
                    help="shock ring frequencies, Hz")
    ap.add_argument("--no-timing", action="store_true", help="simulate simultaneous readings")
    ap.add_argument("--runs", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--gauge", action="store_true", help="also report other rotation gauges")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    for v in a.variants:
        parse_variant(v)
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = None
    out = {"argv": sys.argv[1:], "commit": commit, "load_start": os.getloadavg()[0],
           "utc_start": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
           "machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}"}
    {"sim": run_sim, "real": run_real, "check": lambda a_, o: run_check(o)}[a.where](a, out)
    out["load_end"] = os.getloadavg()[0]
    out["utc_end"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    print(f"load {out['load_start']:.1f} -> {out['load_end']:.1f}; {out['utc_start']} -> "
          f"{out['utc_end']} UTC; commit {commit}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
