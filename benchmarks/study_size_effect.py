"""Does each accelerometer axis sense at its own point? A per-axis sensing
point ("size effect"), fitted to the timed model's residuals, on the real
runs and on the simulator.

The library's model gives each accelerometer triad k one sensing point r_k:
every axis a of it reads ``e_aᵀ (s + ω̇×r_k + ω×(ω×r_k))`` (Eq. 1 of
H. Carlsson, I. Skog, J. Jaldén, "Self-Calibration of Inertial Sensor
Arrays", IEEE Sensors Journal 21(6), 2021). In a MEMS chip the three axes are
separate proof masses, and a triad whose axes sit at different points has an
"accelerometer size effect" (P. G. Savage, "Strapdown Analytics", Strapdown
Associates, 2000, ch. 7 on accelerometer size-effect compensation in
strapdown systems). This study asks whether the real board shows one and what
it does to the positions.

For every run it calibrates with the library's default
(``calibrate(log, model="full")``, read-out timing estimated), solves the
per-sample timed motion ``z = [s, ω, ω̇, ṡ, ω̇_g]`` and the age remainders as
:func:`imuarray.calibration.timing.timed_readings` does, and then fits one
offset ``δ_ka`` (3-vector, m, board frame) per triad k and board axis a, so
that axis a of triad k reads at ``r_k + δ_ka``. The fit is one Gauss–Newton
step of the whitened accelerometer and gyroscope residuals in ``δ`` with
every sample's ``z`` eliminated (its Schur complement; the age remainders,
gains, biases and timing held at the calibration's values). A common offset
of one axis over all triads is the per-sample ``s`` of that axis, so the
reference triad's offsets are fixed to zero: every ``δ_ka`` is relative to
the reference triad's point for the same axis, which is also where the
calibration puts it.

Printed and written (``--json``): per run, the share of the accelerometer
part of the cost that the offsets remove; the offsets' mean over the runs
and their run-to-run std; the run-to-run scatter (std over the runs, median
and RMS over the 21 non-reference coordinates) of the triads' points r_k and
of each axis's point ``r_k + δ_ka``. ``--rounds N`` alternates N times
between calibrating the readings with the offsets found so far removed and
fitting the offsets again (the offsets trade with the per-sample ``ṡ``
times each chip's age, so one step finds only part of them). With
``--sim-seeds`` the same on the
simulator's hand-held regime (``Regime.preset("mimu4444-handheld")``), which
has one sensing point per triad: the control, where the offsets must come
out at the noise and remove almost nothing; with ``--inject-um`` the simulator reads the bottom
triads' x and y axes at offset points like the real board's
(``simulate(axis_offsets=)``), which the fit must find.

Run::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_size_effect.py \
        --sim-seeds 0 1 --json size_effect.json
    python benchmarks/study_size_effect.py --runs --sim-seeds 3 --duration 300 \
        --inject-um 500 --rounds 3
    python benchmarks/study_size_effect.py --weights

(about 40 s a real run and about a minute a simulated 600 s log on the 2-core
development machine; the real runs are read from ``../shared/data/mimu4444``
or ``$IMUARRAY_MIMU4444``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from imuarray.calibration import calibrate
from imuarray.calibration.axis_points import estimate_axis_offsets
from imuarray.calibration.timing import determined_timing_data
from imuarray.fusion.model import axis_offset_accel


def _data_dir():
    env = os.environ.get("IMUARRAY_MIMU4444")
    return Path(env) if env else Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "mimu4444"


def axis_point_offsets(log_, cal):
    """The per-axis sensing-point offsets of ``cal`` on ``log_``
    (:func:`imuarray.calibration.axis_points.estimate_axis_offsets`, the
    module docstring's fit).

    Returns a dict: ``delta`` (K, 3, 3) m, ``[triad, board axis, xyz]``,
    the reference triad's zero; ``sigma`` (K, 3, 3) m, the misfit-scaled
    white-noise σ (read the run-to-run std instead); ``removed_share`` (of
    the accelerometer cost), ``n`` samples; and the motion the offsets'
    terms are evaluated at (``idx``, ``w``, ``dw``, ``Ta``).
    """
    fit = estimate_axis_offsets(log_, cal)
    idx, pb, (s, w, dw) = determined_timing_data(log_, cal)
    return dict(delta=fit.offsets, sigma=fit.std, removed_share=fit.removed_share,
                n=fit.n_samples, idx=idx, w=w, dw=dw, Ta=pb.Ta)


def with_offsets_removed(log_, fit, delta):
    """``log_`` with the accelerometer readings that the offsets ``delta``
    (K, 3, 3) m add at the motion of ``fit`` subtracted (the samples whose
    motion the calibration determines; at rest the offsets add nothing)."""
    from imuarray.datasets import ArrayLog

    u = axis_offset_accel(fit["w"], fit["dw"], delta)
    accel = np.array(log_.accel, dtype=float)
    accel[fit["idx"]] -= np.einsum("kij,nkj->nki", fit["Ta"], u) * log_.accel_valid[fit["idx"], :, None]
    return ArrayLog(log_.time, accel, log_.gyro, board=log_.board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid, pose=log_.pose, truth=log_.truth,
                    metadata=log_.metadata, accel_axis_valid=log_.accel_axis_valid,
                    gyro_axis_valid=log_.gyro_axis_valid, reading_time=log_.reading_time)


def joint_fit(log_, rounds):
    """Alternate ``rounds`` times: calibrate the readings with the offsets
    found so far removed, then fit the offsets' increment at that
    calibration. Returns ``(cal, fit, delta)`` of the last round, ``fit``
    the first round's (its ``removed`` share is the one-step figure)."""
    cal = calibrate(log_, model="full", progress=False, axis_offsets="off", weights="off")
    fit = first = axis_point_offsets(log_, cal)
    delta = fit["delta"].copy()
    for _ in range(rounds - 1):
        lg = with_offsets_removed(log_, fit, delta)
        cal = calibrate(lg, model="full", progress=False, axis_offsets="off", weights="off")
        fit = axis_point_offsets(lg, cal)
        delta = delta + fit["delta"]
    return cal, first, fit, delta


def injected_offsets(K, along):
    """Offsets (K, 3, 3) m that put the x and y axes of the bottom-side
    triads (odd indices) ``along`` m further along their own axis, as the
    real board shows."""
    delta = np.zeros((K, 3, 3))
    delta[1::2, 0, 0] = delta[1::2, 1, 1] = along
    return delta


def _scatter_um(points):
    """Run-to-run std (µm) of each non-reference coordinate of ``points``
    (runs, K, 3), relative to the reference triad."""
    rel = points - points[:, :1]
    return rel[:, 1:].std(axis=0, ddof=1).ravel() * 1e6


def _summary(name, x):
    return f"{name}: median {np.median(x):.1f} µm, RMS {np.sqrt(np.mean(x ** 2)):.1f} µm"


def study(logs, label, rounds=1):
    rows = []
    for name, log_ in logs:
        t0 = time.perf_counter()
        cal, fit, last, delta = joint_fit(log_, rounds)
        if rounds > 1:
            print(f"{label} {name}: round {rounds} removes a further "
                  f"{last['removed_share']:.1%} of its accelerometer cost", flush=True)
        fit = dict(fit, delta=delta, sigma=last["sigma"])
        fit["positions"] = cal.positions
        if log_.truth is not None:
            from imuarray.calibration.solvers import truth_in_gauge

            tr = log_.truth
            g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                               tr.gyro_bias)
            est = cal.positions[:, None, :] + delta
            true = g.r[:, None, :] + (0.0 if tr.axis_offsets is None else tr.axis_offsets)
            fit["point_error"] = (est - est[:1]) - (true - true[:1])
        rows.append((name, fit))
        print(f"{label} {name}: {fit['n']} samples, the offsets remove "
              f"{fit['removed_share']:.1%} of the accelerometer cost, "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    return rows


def report(rows, label):
    D = np.array([f["delta"] for _, f in rows])
    S = np.array([f["sigma"] for _, f in rows])
    np.set_printoptions(suppress=True, precision=0, linewidth=140)
    print(f"\n{label}: offsets δ_ka, µm, [triad][board axis x, y, z][x y z], mean over the runs")
    print(D.mean(axis=0) * 1e6)
    out = dict(delta_um=(D * 1e6).tolist(), sigma_um=(S * 1e6).tolist(),
               delta_mean_um=(D.mean(axis=0) * 1e6).tolist(),
               removed_share_accel=[f["removed_share"] for _, f in rows],
               sigma_misfit_scaled_median_um=float(np.median(S[:, 1:]) * 1e6))
    if len(rows) > 1:
        print(f"{label}: their run-to-run std, µm")
        print(D.std(axis=0, ddof=1) * 1e6)
        R = np.array([f["positions"] for _, f in rows])
        sc = {"triad": _scatter_um(R)}
        for a, ax in enumerate("xyz"):
            sc[f"axis {ax}"] = _scatter_um(R + D[:, :, a])
        for k, v in sc.items():
            print(f"{label}: scatter of the {k} points, " + _summary("", v)[2:])
        out["delta_std_um"] = (D.std(axis=0, ddof=1) * 1e6).tolist()
        out["scatter_median_um"] = {k: float(np.median(v)) for k, v in sc.items()}
        out["scatter_rms_um"] = {k: float(np.sqrt(np.mean(v ** 2))) for k, v in sc.items()}
    if "point_error" in rows[0][1]:
        E = np.array([f["point_error"] for _, f in rows])
        print(f"{label}: error of each axis's point against the truth (relative to the "
              f"reference triad), µm, mean over the runs")
        print(E.mean(axis=0) * 1e6)
        z = E[:, 1:] / S[:, 1:]
        xy = E[:, 1:, :2]
        print(f"{label}: x and y axes' points: RMS error {np.sqrt(np.mean(xy ** 2)) * 1e6:.1f} µm, "
              f"RMS error/σ {np.sqrt(np.mean(z[:, :, :2] ** 2)):.2f}")
        out["xy_point_error_rms_um"] = float(np.sqrt(np.mean(xy ** 2)) * 1e6)
        out["xy_point_error_over_sigma_rms"] = float(np.sqrt(np.mean(z[:, :, :2] ** 2)))
    print(f"{label}: misfit-scaled white-noise σ of δ, µm, median over the runs")
    print(np.median(S, axis=0) * 1e6)
    return out


def with_misfit_weights(logs, axes="xyz", kind="bins"):
    """On each real run, the default calibration's last pass solved again
    on its timing-corrected log: with the run's own one-step offsets removed
    from the readings (``size``), with the mean offsets of the *other* runs
    removed (``size, others'``: the offsets as a property of the board,
    measured on other recordings, leave-one-out), with the per-sample misfit
    weights of ``benchmarks/study_misfit_weights.py`` (``bins``: the mean
    squared residual in 10 × 10 quantile bins of |ω|, |ω̇|), and with the
    offsets and the weights together. The scatter of each over the runs and
    its common shift from the default (RMS over the coordinates of the mean
    difference). ``axes``: the board axes whose offsets are removed (the
    others' offsets are taken as zero); ``kind``: the variance model of the
    weights (``study_misfit_weights.weights_for``: "bins", "poly",
    "bins@0.5", ...)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_timing_real import scatter
    from study_misfit_weights import default_calibration, weights_for

    from imuarray.fusion._threads import one_blas_thread

    keep = np.array([ax in axes for ax in "xyz"], dtype=float)[None, :, None]
    runs = []
    for name, log_ in logs:
        t0 = time.perf_counter()
        with one_blas_thread():
            cal, lg, again = default_calibration(log_)
            fit = axis_point_offsets(log_, cal)
        runs.append((cal, lg, again, fit))
        print(f"weights {name}: default and offsets, {time.perf_counter() - t0:.0f} s", flush=True)
    D = np.array([r[3]["delta"] for r in runs]) * keep
    names = ("default", "size", "size, others'", kind, f"size + {kind}", f"size, others' + {kind}")
    res = {k: [] for k in names}
    for j, (cal, lg, again, fit) in enumerate(runs):
        t0 = time.perf_counter()
        with one_blas_thread():
            lg_own = with_offsets_removed(lg, fit, D[j])
            lg_loo = with_offsets_removed(lg, fit, np.delete(D, j, axis=0).mean(axis=0))
            c_own = again(lg_own, None, start=cal, final=True)
            c_loo = again(lg_loo, None, start=cal, final=True)
            out = [cal, c_own, c_loo]
            for lg_, start in ((lg, cal), (lg_own, c_own), (lg_loo, c_loo)):
                out.append(again(lg_, None, start=start, final=True,
                                 weights=weights_for(lg_, start, kind)[0]))
        for k, c in zip(names, out):
            res[k].append((c.positions, c.position_std))
        print(f"weights run {j + 1} of {len(runs)}: variants, {time.perf_counter() - t0:.0f} s",
              flush=True)
    P0 = np.stack([p for p, _ in res["default"]])
    out = {}
    for k, v in res.items():
        P, S = np.stack([p for p, _ in v]), np.stack([q for _, q in v])
        sc = scatter(P, S)
        d = (P - P[:, :1]) - (P0 - P0[:, :1])
        sc["common_shift_um"] = float(np.sqrt(np.mean(d.mean(axis=0)[1:] ** 2)) * 1e6)
        out[k] = sc
        print(f"{k:22s} scatter median {sc['median_um']:.1f} µm, RMS {sc['rms_um']:.1f}, max "
              f"{sc['max_um']:.1f}; σ median {sc['sigma_median_um']:.1f} µm, σ/scatter "
              f"{sc['sigma_over_scatter_median']:.2f} (median), {sc['sigma_over_scatter_rms']:.2f} "
              f"(RMS), {sc['within_2x']}/21 within 2×; common shift {sc['common_shift_um']:.1f} µm",
              flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--sim-seeds", type=int, nargs="*", default=[])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds")
    ap.add_argument("--rounds", type=int, default=1,
                    help="alternate calibrate and the offsets' fit this many times")
    ap.add_argument("--inject-um", type=float, default=0.0,
                    help="on the simulator, add this along-axis offset (µm) to the x and y "
                         "axes of the bottom-side triads (odd indices), as the real board shows")
    ap.add_argument("--weights", action="store_true",
                    help="on the real runs, the offsets with and without per-sample misfit "
                         "weights (benchmarks/study_misfit_weights.py) instead of the report")
    ap.add_argument("--axes", default="xyz",
                    help="with --weights: the board axes whose offsets are removed")
    ap.add_argument("--kind", default="bins",
                    help="with --weights: the weights' variance model (study_misfit_weights)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    out = {"machine": os.uname().nodename, "load_start": os.getloadavg()[0]}
    if a.runs:
        from imuarray.datasets import load_mimu4444

        root = _data_dir()
        if not root.is_dir():
            raise SystemExit(f"no real data at {root}: set IMUARRAY_MIMU4444 or pass --runs")
        logs = ((f"exp_{r}", load_mimu4444(root / f"exp_{r}" / "data.bin")) for r in a.runs)
        if a.weights:
            out["weights"] = with_misfit_weights(logs, a.axes, a.kind)
        else:
            out["real"] = report(study(logs, "real", a.rounds), "real")
    if a.sim_seeds:
        from imuarray.datasets import mimu4444
        from imuarray.datasets.simulator import Regime

        import dataclasses

        regime, board = Regime.preset("mimu4444-handheld"), mimu4444(corners=True)
        if a.inject_um:
            regime = dataclasses.replace(
                regime, axis_offsets=injected_offsets(board.n_accel, a.inject_um * 1e-6))
        logs = ((f"seed {s}", regime.simulate(board, duration=a.duration, seed=s))
                for s in a.sim_seeds)
        out["sim"] = report(study(logs, "sim", a.rounds), "sim")
    out["load_end"] = os.getloadavg()[0]
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
