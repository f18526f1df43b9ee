"""Study (real data): does leaving out the badly fitting samples
reduce the run-to-run scatter of the full-model calibration?

The five MIMU4444 runs ``../shared/data/mimu4444/exp_{1..5}/data.bin`` are
each calibrated on their own with ``calibrate(log, model="full")`` (public
API only), once as they are (baseline) and once per variant with some moving
samples (or single readings) marked invalid in ``accel_valid`` /
``gyro_valid``; ``calibrate`` then leaves them out everywhere. The static
poses are found once per run on the unmodified log (``segment_static``) and
attached with ``ArrayLog(..., pose=...)``, and no static-pose sample is ever
masked, so the poses that fix gains and biases are the same in every variant.

Variants (thresholds on the moving samples only):

- ``dw<X``: keep the samples whose |ω̇| < X rad/s², ω̇ from the per-sample ML
  motion estimate (``estimate_motion``) at the baseline calibration;
- ``dwg<X``: the same with ω̇ the smoothed derivative of the array-mean
  gyroscope (model-free: no first pass needed);
- ``w<X``: keep |ω| < X rad/s (ML estimate at the baseline);
- ``a<X``: mask single accelerometer readings whose norm |y_k| ≥ X m/s²
  (model-free; gyroscopes and the other triads of the sample are kept);
- ``trim-r<k>``: iterative trimming by the residual of the previous pass:
  a reading (one triad at one sample) whose residual exceeds 3 × that
  triad's residual RMS on any axis is masked, then recalibrated; ``k``
  passes (the residuals and RMS are recomputed from all readings each pass,
  so a reading can come back);
- ``trim-s<k>``: the same, but a sample with any such reading is masked
  whole; ``trim-a<k>`` / ``trim-g<k>``: only the accelerometer / only the
  gyroscope readings are trimmed; a suffix ``@x`` sets the threshold to x
  times the RMS (default 3), e.g. ``trim-r1@2.5``;
- ``resid-std``: nothing masked; ``accel_std``/``gyro_std`` set to the
  baseline's per-triad residual RMS (re-weights accelerometers against
  gyroscopes as a misfit-level noise would).

For each variant: per position coordinate the run-to-run std (ddof 1), the
reported sandwich σ (RMS over runs) and its ratio to the scatter, the paired
ratio of the scatter to the baseline's, samples kept per run, identifiability
(``CalibrationError`` is caught and reported), and the run-to-run std of the
accelerometer and gyroscope biases and gain diagonals with the median |change|
from the baseline (are the intrinsics from the static poses affected?).

Usage (from the repository root; heavy, run under nice with one BLAS thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_real_excitation.py
    ... study_real_excitation.py --quick        # runs 1-2, 3 variants (~1 min)
    ... study_real_excitation.py --variants base 'dw<1000' trim-a1@2 --json /tmp/out.json
    ... study_real_excitation.py --runs 1 3 --variants 'a<70' trim-s1@2.5   # any threshold

All variants on all five runs take about 35 min on a quiet 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "mimu4444"
AXES = "xyz"

DW_THRESHOLDS = (50, 100, 200, 500, 1000, 1500, 2000)  # rad/s²
W_THRESHOLDS = (10, 20, 26, 30)  # rad/s (26 rad/s ≈ 1500 °/s)
A_THRESHOLDS = (40, 60, 80)  # m/s², |accelerometer reading| (range ±157)
ALL_VARIANTS = (["base"] + [f"dw<{x}" for x in DW_THRESHOLDS]
                + [f"dwg<{x}" for x in (200, 500, 1000, 1500)]
                + [f"w<{x}" for x in W_THRESHOLDS] + [f"a<{x}" for x in A_THRESHOLDS]
                + ["trim-r1", "trim-r2", "trim-s1", "trim-s2", "resid-std"]
                + ["trim-a1", "trim-g1", "trim-r1@2", "trim-r1@2.5", "trim-r1@4", "trim-r3@2.5",
                   "trim-a1@2", "trim-a1@1.5", "trim-r1@1.5", "trim-a2@2"])
QUICK_VARIANTS = ["base", "dw<1000", "trim-a1@2"]
#: what --variants accepts: the names above with any threshold
VARIANT = re.compile(r"base|resid-std|(dw|dwg|w|a)<\d+(\.\d*)?|trim-[rsag]\d+(@\d+(\.\d*)?)?")
TRIM_K = 3.0  # residual threshold in units of the triad's residual RMS


# ------------------------------------------------------------ the quantities
def gyro_rate_derivative(log_):
    """ω̇ from the gyroscopes alone: the array mean of the valid gyroscopes
    (gaps, e.g. saturation, bridged by linear interpolation), its central
    difference, smoothed over three samples.

    Returns
    -------
    ndarray, shape (n, 3) — rad/s², board frame
    """
    t, gv = np.asarray(log_.time), np.asarray(log_.gyro_valid)
    cnt = gv.sum(axis=1)
    w = np.where(gv[..., None], log_.gyro, 0.0).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    ok = cnt > 0
    for i in range(3):
        w[:, i] = np.interp(t, t[ok], w[ok, i])
    dw = np.gradient(w, t, axis=0)
    kernel = np.ones(3) / 3
    return np.stack([np.convolve(dw[:, i], kernel, mode="same") for i in range(3)], axis=1)


def motion_and_residuals(log_, cal):
    """Per-sample ML motion at a calibration and the residuals of every
    reading, ``y − (T u + b)`` (public API: ``estimate_motion`` and
    ``accel_physical``; the same residuals the calibrator minimises).

    Returns
    -------
    motion : imuarray.fusion.Motion
    ea : ndarray, shape (n, K, 3) — accelerometer residuals, m/s² (NaN where
        the motion is undetermined)
    eg : ndarray, shape (n, G, 3) — gyroscope residuals, rad/s
    """
    from imuarray.fusion import accel_physical, estimate_motion

    m = estimate_motion(log_.accel, log_.gyro, cal.positions, accel_std=cal.accel_std,
                        gyro_std=cal.gyro_std, accel_valid=log_.accel_valid,
                        gyro_valid=log_.gyro_valid, reference=cal.reference,
                        accel_gain=cal.accel_gain, accel_bias=cal.accel_bias,
                        gyro_gain=cal.gyro_gain, gyro_bias=cal.gyro_bias)
    u = accel_physical(m.s, m.w, m.dw, cal.positions)
    ya = (cal.accel_gain[None] @ u[..., None])[..., 0] + cal.accel_bias[None]
    yg = (cal.gyro_gain[None] @ m.w[:, None, :, None])[..., 0] + cal.gyro_bias[None]
    return m, log_.accel - ya, log_.gyro - yg


def trim_masks(log_, moving, ea, eg, k=TRIM_K):
    """Readings to keep: a moving reading whose residual exceeds ``k`` times
    its triad's residual RMS (over the currently valid moving readings) on
    any axis is dropped.

    Returns
    -------
    keep_a : ndarray of bool, shape (n, K)
    keep_g : ndarray of bool, shape (n, G)
    """
    out = []
    for e, valid in ((ea, log_.accel_valid), (eg, log_.gyro_valid)):
        v = valid & moving[:, None] & np.isfinite(e).all(axis=-1)
        e0 = np.where(v[..., None], e, 0.0)
        rms = np.sqrt((e0 ** 2).sum(axis=(0, 2)) / (3 * np.maximum(v.sum(axis=0), 1)))
        bad = v & (np.abs(e0).max(axis=-1) > k * rms[None])
        out.append(~bad)
    return out[0], out[1]


# ----------------------------------------------------------------- one run
def masked_log(log_, keep_a=None, keep_g=None):
    """The log with readings marked invalid where ``keep_*`` is False
    (shapes (n, K) / (n, G); None keeps all). Pose labels, board and
    metadata are kept."""
    from imuarray.datasets import ArrayLog

    av = log_.accel_valid if keep_a is None else log_.accel_valid & keep_a
    gv = log_.gyro_valid if keep_g is None else log_.gyro_valid & keep_g
    return ArrayLog(log_.time, log_.accel, log_.gyro, board=log_.board, accel_valid=av,
                    gyro_valid=gv, pose=log_.pose, metadata=log_.metadata)


def _record(cal, seconds):
    diag = lambda T: np.diagonal(np.asarray(T), axis1=1, axis2=2).tolist()  # noqa: E731
    return dict(
        time_s=seconds, iterations=int(cal.iterations), converged=bool(cal.converged),
        n_dynamic=int(cal.n_dynamic), n_poses=int(cal.n_poses),
        positions=np.asarray(cal.positions).tolist(),
        sandwich_std=np.asarray(cal.position_std).tolist(),
        white_std=list(cal.metadata["white_position_std_m"]),
        nominal=None if cal.nominal_positions is None else np.asarray(cal.nominal_positions).tolist(),
        accel_bias=np.asarray(cal.accel_bias).tolist(), gyro_bias=np.asarray(cal.gyro_bias).tolist(),
        accel_gain_diag=diag(cal.accel_gain), gyro_gain_diag=diag(cal.gyro_gain),
        residual_rms_accel=np.asarray(cal.residual_rms_accel).tolist(),
        residual_rms_gyro=np.asarray(cal.residual_rms_gyro).tolist())


def _calibrate(log_, **kw):
    from imuarray.calibration import CalibrationError, calibrate

    t0 = time.perf_counter()
    try:
        cal = calibrate(log_, model="full", **kw)
    except CalibrationError as exc:
        return None, {"error": f"CalibrationError: {exc}", "time_s": time.perf_counter() - t0}
    return cal, _record(cal, time.perf_counter() - t0)


def run_variants(path, variants, *, verbose=True):
    """Calibrate one recording in every variant.

    Returns
    -------
    dict
        ``{variant: record}``; a record holds the estimates or ``error``,
        plus ``kept_moving`` (moving samples with a valid reference
        accelerometer and at least one valid gyroscope after masking).
    """
    from imuarray.datasets import load_mimu4444, segment_static

    raw = load_mimu4444(path)
    pose = segment_static(raw).pose
    log_ = raw.with_pose(pose)
    moving = pose < 0
    out = {"_n_samples": int(log_.n_samples), "_n_moving": int(moving.sum())}

    def usable(lg):
        return int((moving & lg.gyro_valid.any(axis=1) & lg.accel_valid[:, 0]).sum())

    def done(name, lg, rec):
        rec["kept_moving"] = usable(lg)
        rec["masked_readings"] = int((log_.accel_valid & ~lg.accel_valid).sum()
                                     + (log_.gyro_valid & ~lg.gyro_valid).sum())
        out[name] = rec
        if verbose:
            msg = rec.get("error", f"{rec['time_s']:.1f} s, {rec['iterations']} it, "
                                   f"converged={rec['converged']}")
            print(f"  {Path(path).parent.name} {name}: kept {rec['kept_moving']} moving; {msg}",
                  flush=True)

    base, rec = _calibrate(log_)
    done("base", log_, rec)
    if base is None:
        return out
    m, ea, eg = motion_and_residuals(log_, base)
    dw_ml = np.linalg.norm(m.dw, axis=1)
    w_ml = np.linalg.norm(m.w, axis=1)
    dw_g = np.linalg.norm(gyro_rate_derivative(log_), axis=1)
    K, G = log_.n_accel, log_.n_gyro

    def sample_mask(keep):
        keep = keep | ~moving  # static samples are never masked
        return (np.repeat(keep[:, None], K, axis=1), np.repeat(keep[:, None], G, axis=1))

    for name in variants:
        if name == "base":
            continue
        kind, _, thr = name.partition("<")
        if kind == "a":  # accelerometer readings only, per triad: |y_k| < X m/s²
            with np.errstate(invalid="ignore"):
                keep_a = (np.linalg.norm(log_.accel, axis=-1) < float(thr)) | ~moving[:, None]
            lg = masked_log(log_, keep_a)
            done(name, lg, _calibrate(lg)[1])
        elif kind in ("dw", "dwg", "w"):
            q = {"dw": dw_ml, "dwg": dw_g, "w": w_ml}[kind]
            with np.errstate(invalid="ignore"):
                lg = masked_log(log_, *sample_mask(q < float(thr)))  # NaN (undetermined) → masked
            done(name, lg, _calibrate(lg)[1])
        elif name.startswith("trim-"):
            spec, _, k = name[5:].partition("@")
            how, passes, k = spec[0], int(spec[1:]), float(k or TRIM_K)
            cal, e_a, e_g = base, ea, eg
            for _ in range(passes):
                ka, kg = trim_masks(log_, moving, e_a, e_g, k)
                if how == "s":
                    lg = masked_log(log_, *sample_mask(ka.all(axis=1) & kg.all(axis=1)))
                else:  # r: both sensors' readings, a: accelerometers only, g: gyroscopes only
                    lg = masked_log(log_, None if how == "g" else ka, None if how == "a" else kg)
                cal, rec = _calibrate(lg)
                if cal is None:
                    break
                _, e_a, e_g = motion_and_residuals(log_, cal)
            done(name, lg, rec)
        elif name == "resid-std":
            done(name, log_, _calibrate(log_, accel_std=base.residual_rms_accel,
                                        gyro_std=base.residual_rms_gyro)[1])
        else:
            raise ValueError(f"unknown variant {name!r}; choose from {ALL_VARIANTS}")
    # are the static poses the same when the masked log is segmented again?
    lg = masked_log(log_, *sample_mask(dw_ml < 1000))
    out["_pose_resegmented_equal"] = bool(
        np.array_equal(segment_static(masked_log(lg).with_pose(None)).pose, pose))
    return out


# ----------------------------------------------------------------- summary
def summarise(runs, variants):
    """Tables (markdown) and the aggregate figures per variant."""
    names = [Path(r["_path"]).parent.name for r in runs]
    lines = ["Samples kept (moving samples usable by the calibration) per run, and errors",
             "| variant | " + " | ".join(names) + " | converged |",
             "|---|" + "---|" * len(names) + "---|"]
    for v in variants:
        cells, conv = [], []
        for r in runs:
            rec = r.get(v)
            if rec is None:
                cells.append("—")
            elif "error" in rec:
                cells.append(f"{rec['kept_moving']} **fails**")
            else:
                cells.append(str(rec["kept_moving"]))
                conv.append(rec["converged"])
        lines.append(f"| {v} | " + " | ".join(cells) + f" | {sum(conv)}/{len(conv)} |")
    errors = sorted({(v, r[v]["error"]) for r in runs for v in variants
                     if v in r and "error" in r[v]})
    for v, e in errors[:12]:
        lines.append(f"\n`{v}`: {e[:400]}")

    def stack(v, key):
        return np.array([r[v][key] for r in runs if v in r and "error" not in r[v]])

    P0 = stack("base", "positions")
    sc0 = P0.std(axis=0, ddof=1)[1:].ravel() if len(P0) >= 2 else None
    aggs = {}
    lines += ["", "Per variant (positions: 21 coordinates relative to IMU 0, µm; σ = RMS over "
              "runs of the reported sandwich σ; paired = this variant's per-coordinate scatter "
              "over the baseline's)",
              "| variant | runs ok | kept moving (mean) | scatter median µm | scatter max µm "
              "| coords < 20 µm | sandwich σ median µm | σ/scatter median | within 2× "
              "| white σ/scatter | paired scatter ratio median | coords improved "
              "| accel bias std mm/s² | gyro bias std °/s | accel gain diag std ppm "
              "| gyro gain diag std ppm | median abs Δ accel bias vs base mm/s² | median abs Δ gyro bias vs base °/s |",
              "|---|" + "---|" * 17]
    for v in variants:
        P = stack(v, "positions")
        if len(P) < 2:
            lines.append(f"| {v} | {len(P)} |" + " |" * 16)
            continue
        S, W = stack(v, "sandwich_std"), stack(v, "white_std")
        sc = P.std(axis=0, ddof=1)[1:].ravel()
        ms = np.sqrt((S ** 2).mean(axis=0))[1:].ravel()
        mw = np.sqrt((W ** 2).mean(axis=0))[1:].ravel()
        ra = ms / sc
        intr = {k: stack(v, k) for k in ("accel_bias", "gyro_bias", "accel_gain_diag",
                                          "gyro_gain_diag")}
        std = {k: float(np.median(x.std(axis=0, ddof=1))) for k, x in intr.items()}
        same = [i for i, r in enumerate(runs) if v in r and "error" not in r[v]
                and "error" not in r["base"]]
        d_ab = np.median([np.abs(np.subtract(runs[i][v]["accel_bias"], runs[i]["base"]["accel_bias"]))
                          for i in same])
        d_gb = np.median([np.abs(np.subtract(runs[i][v]["gyro_bias"], runs[i]["base"]["gyro_bias"]))
                          for i in same])
        paired = sc / sc0 if sc0 is not None and len(P) == len(P0) else None
        kept = np.mean([r[v]["kept_moving"] for r in runs if v in r and "error" not in r[v]])
        agg = dict(runs_ok=len(P), kept_moving_mean=float(kept),
                   scatter_median_um=float(np.median(sc) * 1e6), scatter_max_um=float(sc.max() * 1e6),
                   n_below_20um=int((sc < 20e-6).sum()), sandwich_median_um=float(np.median(ms) * 1e6),
                   ratio_median=float(np.median(ra)), n_within_2x=int(((ra >= .5) & (ra <= 2)).sum()),
                   white_ratio_median=float(np.median(mw / sc)),
                   paired_ratio_median=None if paired is None else float(np.median(paired)),
                   n_improved=None if paired is None else int((paired < 1).sum()),
                   accel_bias_std=std["accel_bias"], gyro_bias_std=std["gyro_bias"],
                   accel_gain_std=std["accel_gain_diag"], gyro_gain_std=std["gyro_gain_diag"],
                   d_accel_bias=float(d_ab), d_gyro_bias=float(d_gb),
                   scatter_um=(sc * 1e6).tolist(), sandwich_um=(ms * 1e6).tolist())
        aggs[v] = agg
        pr = "—" if paired is None else f"{agg['paired_ratio_median']:.2f}"
        ni = "—" if paired is None else f"{agg['n_improved']}/21"
        lines.append(
            f"| {v} | {len(P)} | {kept:.0f} | {agg['scatter_median_um']:.1f} | {agg['scatter_max_um']:.1f} "
            f"| {agg['n_below_20um']}/21 | {agg['sandwich_median_um']:.1f} | {agg['ratio_median']:.2f} "
            f"| {agg['n_within_2x']}/21 | {agg['white_ratio_median']:.3f} | {pr} | {ni} "
            f"| {std['accel_bias'] * 1e3:.2f} | {np.rad2deg(std['gyro_bias']):.4f} "
            f"| {std['accel_gain_diag'] * 1e6:.0f} | {std['gyro_gain_diag'] * 1e6:.0f} "
            f"| {d_ab * 1e3:.2f} | {np.rad2deg(d_gb):.4f} |")
    lines += ["", "Fit of the kept samples and cost (mean over runs)",
              "| variant | accel residual RMS m/s² | gyro residual RMS °/s | iterations | calibrate s |",
              "|---|---|---|---|---|"]
    for v in aggs:
        ok = [r[v] for r in runs if v in r and "error" not in r[v]]
        lines.append(f"| {v} | {np.mean([x['residual_rms_accel'] for x in ok]):.3f} "
                     f"| {np.rad2deg(np.mean([x['residual_rms_gyro'] for x in ok])):.2f} "
                     f"| {np.mean([x['iterations'] for x in ok]):.1f} "
                     f"| {np.mean([x['time_s'] for x in ok]):.1f} |")
    lines += ["", "Per coordinate scatter, µm (run-to-run std)",
              "| variant | " + " | ".join(f"{k}{AXES[a]}" for k in range(1, 8) for a in range(3)) + " |",
              "|---|" + "---|" * 21]
    for v, a in aggs.items():
        lines.append(f"| {v} | " + " | ".join(f"{x:.0f}" for x in a["scatter_um"]) + " |")
    eq = [r.get("_pose_resegmented_equal") for r in runs]
    lines += ["", f"Static poses found again by segment_static on a log with |ω̇| ≥ 1000 rad/s² "
              f"masked (no pose labels attached) equal the original labels: {eq}"]
    return "\n".join(lines), aggs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"runs 1-2, variants {' '.join(QUICK_VARIANTS)} only")
    ap.add_argument("--variants", nargs="+", default=None, help=f"any of {' '.join(ALL_VARIANTS)}")
    ap.add_argument("--runs", nargs="+", type=int, default=None, help="which exp_N (default 1..5)")
    ap.add_argument("--json", default=None, help="write the raw results here")
    ap.add_argument("--data", default=str(DATA), help="folder holding exp_1 … exp_5")
    args = ap.parse_args(argv)
    variants = args.variants or (QUICK_VARIANTS if args.quick else list(ALL_VARIANTS))
    if "base" not in variants:
        variants = ["base"] + variants
    unknown = [v for v in variants if not VARIANT.fullmatch(v)]
    if unknown:
        ap.error(f"unknown variant(s) {unknown}; e.g. {' '.join(ALL_VARIANTS)} (any threshold)")
    numbers = args.runs or ([1, 2] if args.quick else [1, 2, 3, 4, 5])
    paths = [Path(args.data) / f"exp_{i}" / "data.bin" for i in numbers]
    present = [p for p in paths if p.exists()]
    if not present:
        print(f"SKIP: no MIMU4444 recordings under {args.data}")
        return 0
    import scipy

    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}; "
          f"load average {os.getloadavg()}; {len(present)} run(s), {len(variants)} variants",
          flush=True)
    t0 = time.perf_counter()
    runs = []
    for p in present:
        r = run_variants(p, variants)
        r["_path"] = str(p)
        runs.append(r)
    table, aggs = summarise(runs, variants)
    print(table)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s; load average {os.getloadavg()}")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "summary": aggs, "argv": sys.argv},
                                              indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
