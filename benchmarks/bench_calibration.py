"""Benchmarks of the batch calibrator on simulated data.

Sections (``--only`` picks some; default all):

``efficiency``
    Seeded Monte Carlo: {positions, full} × {32-IMU MIMU4444, 8 corner IMUs}
    × {2 s, 20 s of motion} at 100 Hz. Position RMSE over the runs and the
    non-reference coordinates, divided by √(mean bound): the CRB of
    :func:`position_crb` over the moving samples for the positions model;
    for the full model the white-noise σ that ``calibrate`` reports at the
    estimate (``metadata["white_position_std_m"]``, mean variance over the
    runs), with the positions-model CRB over the same moving samples as a
    lower floor. Convergence fraction, median time per calibration.
    Positions model: ``n_poses=0`` and perfect intrinsics; full model:
    ``n_poses=20``, ``pose_duration=1`` s (transitions 0.5 s, static phase
    30 s) before the motion, default MPU-9150-class intrinsic errors. The
    true noise levels are passed to ``calibrate``.
``sigma``
    The same simulations: error/σ RMS, √mean(error²/σ²) over the runs and
    the non-reference coordinates, of the σ ``calibrate`` reports by default
    (the sandwich, leverage-corrected), of the plain sandwich
    (``metadata["uncorrected_sandwich_position_std_m"]``) and of the
    white-noise σ, with 95 % bootstrap intervals over the runs.
``alternating``
    Positions model, 8 corner IMUs, 2 s: alternating (``max_iter=1500``,
    ``tol=1e-14``) against Gauss–Newton (``tol=1e-14``) from the same
    closed-form start; agreement of the optima in CRB σ, iterations and
    time to bring the cost excess (cost − final GN cost) below 10 % of its
    initial value.
``speed``
    Positions model 32 IMUs × 100 000 moving samples; full model 32 IMUs ×
    5 000, 20 000 and 100 000 moving samples (+ 20 poses), and 8 IMUs ×
    100 000; tracemalloc peak during ``calibrate`` and the process's
    ``ru_maxrss``.
``scipy``
    Positions model 8 IMUs × 500 samples: our Gauss–Newton against
    ``scipy.optimize.least_squares(method="trf", jac_sparsity=...)`` (finite
    differences on the sparsity pattern) from the same start, in one process.

Usage::

    python benchmarks/bench_calibration.py --quick
    python benchmarks/bench_calibration.py --runs 50 --workers 2 --json-dir benchmarks
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import time
import tracemalloc
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

RATE = 100.0  # Hz
PERFECT = dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0, gyro_bias_std=0.0)
N_POSES, POSE_S, STATIC_S = 20, 1.0, 30.0  # 20 × (1 s + 0.5 s transition)


# ------------------------------------------------------------------ helpers
def _sim(model, corners, motion_s, seed, rate=RATE):
    from imuarray.datasets import mimu4444, simulate

    board = mimu4444(corners=corners)
    if model == "positions":
        return simulate(board, duration=motion_s, rate=rate, seed=seed, n_poses=0, **PERFECT)
    return simulate(board, duration=motion_s + STATIC_S, rate=rate, seed=seed, n_poses=N_POSES,
                    pose_duration=POSE_S)


def _truth_positions(model, tr):
    if model == "positions":
        return tr.positions - tr.positions[0]
    from imuarray.calibration.solvers import truth_in_gauge

    return truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias,
                          reference=0).r


def _crb_diag(log_):
    from imuarray.calibration import position_crb

    tr = log_.truth
    dyn = log_.pose < 0
    crb = position_crb(tr.w[dyn], tr.dw[dyn], tr.positions, accel_std=tr.accel_std,
                       gyro_std=tr.gyro_std, n_gyro=log_.n_gyro)
    return np.diagonal(crb, axis1=1, axis2=2)  # (K, 3) m²


def _limit_blas():
    from threadpoolctl import threadpool_limits

    global _LIMIT
    _LIMIT = threadpool_limits(1)  # kept alive for the worker's lifetime


def _md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# ------------------------------------------------------------- efficiency
def efficiency_trial(args):
    model, corners, motion_s, seed, deadline = args
    if deadline is not None and time.time() > deadline:
        return dict(model=model, corners=corners, motion_s=motion_s, seed=seed, skipped=True)
    from imuarray.calibration import calibrate

    log_ = _sim(model, corners, motion_s, seed)
    tr = log_.truth
    out = dict(model=model, corners=corners, motion_s=motion_s, seed=seed,
               n_moving=int((log_.pose < 0).sum()),
               n_masked=int((~log_.accel_valid).sum() + (~log_.gyro_valid).sum()))
    t0 = time.perf_counter()
    try:
        cal = calibrate(log_, model=model, accel_std=tr.accel_std, gyro_std=tr.gyro_std)
    except Exception as exc:
        out.update(time_s=time.perf_counter() - t0, error=f"{type(exc).__name__}: {exc}",
                   converged=False)
        return out
    out["time_s"] = time.perf_counter() - t0
    err = np.asarray(cal.positions) - _truth_positions(model, tr)
    out.update(converged=bool(cal.converged), iterations=int(cal.iterations),
               err=err.tolist(), crb=_crb_diag(log_).tolist(),
               white_var=(np.asarray(cal.metadata["white_position_std_m"]) ** 2).tolist(),
               sandwich_var=(np.asarray(cal.position_std) ** 2).tolist(),
               plain_var=(np.asarray(cal.metadata.get("uncorrected_sandwich_position_std_m",
                                                      np.full(err.shape, np.nan))) ** 2).tolist(),
               sigma_text=cal.sigma)
    return out


def _ratio(err2, var, rng, n_boot=2000):
    """√(mean err²)/√(mean var) over runs × coordinates, and a bootstrap 95 %
    interval over runs."""
    r = np.sqrt(err2.mean() / var.mean())
    idx = rng.integers(0, err2.shape[0], size=(n_boot, err2.shape[0]))
    b = np.sqrt(err2[idx].mean(axis=(1, 2)) / var[idx].mean(axis=(1, 2)))
    return r, np.percentile(b, 2.5), np.percentile(b, 97.5)


def run_efficiency(runs, workers, quick, deadline=None, json_path=None):
    # cheap configurations first; with a deadline, trials not started by then are skipped
    configs = []
    for model in ("positions", "full"):
        for corners in (True, False):
            for motion_s in ((2.0,) if quick else (2.0, 20.0)):
                if quick and (model == "full" and not corners):
                    continue
                configs.append((model, corners, motion_s))
    t0 = time.perf_counter()
    results = []
    ex = ProcessPoolExecutor(workers, initializer=_limit_blas) if workers > 1 else None
    if ex is None:
        _limit_blas()
    try:
        for cfg in configs:
            tasks = [cfg + (seed, deadline) for seed in range(runs)]
            got = list(ex.map(efficiency_trial, tasks, chunksize=1)) if ex else [efficiency_trial(t) for t in tasks]
            results += [r for r in got if not r.get("skipped")]
            n_done = sum(not r.get("skipped") for r in got)
            print(f"  efficiency {cfg}: {n_done} runs done, {time.perf_counter() - t0:.0f} s", flush=True)
            if json_path:
                Path(json_path).write_text(json.dumps(dict(raw=results, partial=True)))
    finally:
        if ex is not None:
            ex.shutdown()
    wall = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    rows, summary = [], []
    for (m, c, T) in configs:
        rs = [r for r in results if (r["model"], r["corners"], r["motion_s"]) == (m, c, T)]
        if not rs:
            rows.append([m, 8 if c else 32, T, "", 0, "not run (deadline)", "", "", "", "", "", "", ""])
            continue
        ok = [r for r in rs if "error" not in r]
        conv = [r for r in ok if r["converged"]]
        errors = sorted({r["error"] for r in rs if "error" in r})
        K = 8 if c else 32
        entry = dict(model=m, K=K, motion_s=T, runs=len(rs), converged=len(conv),
                     failed=len(rs) - len(ok), errors=errors,
                     median_time_s=float(np.median([r["time_s"] for r in rs])),
                     median_iterations=float(np.median([r["iterations"] for r in ok])) if ok else None,
                     n_moving=rs[0]["n_moving"], n_masked_max=max(r["n_masked"] for r in rs))
        if ok:
            err2 = np.array([r["err"] for r in ok])[:, 1:] ** 2
            crb = np.array([r["crb"] for r in ok])[:, 1:]
            white = np.array([r["white_var"] for r in ok])[:, 1:]
            sand = np.array([r["sandwich_var"] for r in ok])[:, 1:]
            rc = _ratio(err2, crb, rng)
            rw = _ratio(err2, white, rng)
            entry.update(rmse_um=float(np.sqrt(err2.mean()) * 1e6),
                         crb_sigma_um=float(np.sqrt(crb.mean()) * 1e6),
                         white_sigma_um=float(np.sqrt(white.mean()) * 1e6),
                         sandwich_sigma_um=float(np.sqrt(sand.mean()) * 1e6),
                         ratio_crb=list(map(float, rc)), ratio_white=list(map(float, rw)),
                         worst_imu_ratio=float(np.sqrt(err2.mean(axis=(0, 2)) /
                                                       (crb if m == "positions" else white).mean(axis=(0, 2))).max()))
        summary.append(entry)
        if not ok:
            rows.append([m, K, T, entry["n_moving"], len(rs), "0 (all failed)", "", "", "", "", "",
                         f"{entry['median_time_s']:.2f}", ""])
            continue
        bound = "CRB" if m == "positions" else "white σ"
        main = entry["ratio_crb"] if m == "positions" else entry["ratio_white"]
        target = 1.10 if m == "positions" else 1.20
        rows.append([m, K, T, entry["n_moving"], len(rs), f"{len(conv)}/{len(rs)}",
                     f"{entry['rmse_um']:.2f}", f"{entry['crb_sigma_um']:.2f}",
                     f"{entry['white_sigma_um']:.2f}",
                     f"**{main[0]:.3f}** [{main[1]:.3f}, {main[2]:.3f}] vs {bound} (≤ {target:.2f})",
                     f"{entry['ratio_crb'][0]:.3f}" if m == "full" else "—",
                     f"{entry['median_time_s']:.2f}", f"{entry['worst_imu_ratio']:.3f}"])
    table = _md_table(["model", "IMUs", "motion s", "moving samples", "runs", "converged",
                       "RMSE µm", "√mean CRB µm", "√mean white σ² µm",
                       "RMSE/√bound [95 % bootstrap]", "full: RMSE/√CRB(positions, floor)",
                       "median time s", "worst IMU ratio"], rows)
    return table, dict(configs=summary, wall_s=wall, runs=runs, workers=workers, raw=results)


# ------------------------------------------------------------------ sigma
def _z_rms(err2, var, rng, n_boot=2000):
    """√mean(err²/σ²) over runs × non-reference coordinates, and a bootstrap
    95 % interval over runs."""
    z2 = (err2 / var).mean(axis=(1, 2))  # per run
    idx = rng.integers(0, z2.size, size=(n_boot, z2.size))
    b = np.sqrt(z2[idx].mean(axis=1))
    return np.sqrt(z2.mean()), np.percentile(b, 2.5), np.percentile(b, 97.5)


def run_sigma(runs, workers, quick, only_configs=None):
    """error/σ RMS of the σ ``calibrate`` reports by default (the sandwich,
    leverage-corrected where its budget allows), of the plain sandwich and of
    the white-noise σ, over the efficiency configurations."""
    configs = []
    for model in ("positions", "full"):
        for corners in (True, False):
            for motion_s in ((2.0,) if quick else (2.0, 20.0)):
                if quick and not corners:
                    continue
                configs.append((model, corners, motion_s))
    if only_configs:  # "model:K:seconds"
        want = {(m, int(k) == 8, float(t)) for m, k, t in (c.split(":") for c in only_configs)}
        configs = [c for c in configs if c in want]
    ex = ProcessPoolExecutor(workers, initializer=_limit_blas) if workers > 1 else None
    if ex is None:
        _limit_blas()
    rng = np.random.default_rng(0)
    rows, raw = [], []
    t0 = time.perf_counter()
    try:
        for cfg in configs:
            tasks = [cfg + (seed, None) for seed in range(runs)]
            got = list(ex.map(efficiency_trial, tasks, chunksize=1)) if ex else [efficiency_trial(t) for t in tasks]
            ok = [r for r in got if "error" not in r]
            raw += got
            err2 = np.array([r["err"] for r in ok])[:, 1:] ** 2
            cols = []
            for key in ("sandwich_var", "plain_var", "white_var"):
                v = np.array([r[key] for r in ok])[:, 1:]
                z = _z_rms(err2, v, rng)
                cols.append(f"{z[0]:.3f} [{z[1]:.2f}, {z[2]:.2f}]")
            corrected = sum("leverage-corrected (CR3" in r["sigma_text"] for r in ok)
            m, c, T = cfg
            rows.append([m, 8 if c else 32, T, len(ok), f"{corrected}/{len(ok)}", *cols,
                         f"{np.median([r['time_s'] for r in ok]):.2f}"])
            print(f"  sigma {cfg}: {len(ok)} runs, {time.perf_counter() - t0:.0f} s", flush=True)
    finally:
        if ex is not None:
            ex.shutdown()
    table = _md_table(["model", "IMUs", "motion s", "runs", "corrected", "default σ: error/σ RMS "
                       "[95 % bootstrap]", "plain sandwich", "white σ", "median time s"], rows)
    return table, raw


# ------------------------------------------------------------ alternating
class _Recorder:
    """Stands in for the tqdm bar of ``calibrate(progress=True)``: records
    the time of every iteration's callback."""

    def __init__(self):
        self.t = []

    def update(self, n=1):
        self.t.append(time.perf_counter())

    def set_postfix(self, **kw):
        pass

    def close(self):
        pass


def _timed_calibrate(log_, **kw):
    """``calibrate`` with per-iteration timestamps (through its progress hook)."""
    mod = sys.modules["imuarray.calibration.calibrate"]
    rec = _Recorder()
    orig = mod._progress
    mod._progress = lambda progress, total, method: rec
    try:
        t0 = time.perf_counter()
        cal = mod.calibrate(log_, progress=True, **kw)
        t1 = time.perf_counter()
    finally:
        mod._progress = orig
    return cal, t0, t1, np.array(rec.t)


def _to_fraction(cal, t0, ts, final, frac=0.1):
    """Iterations and seconds until the excess over ``final`` is ≤ frac of
    the initial excess (iteration 0 = the start, cost_history[0])."""
    c = np.asarray(cal.cost_history)
    ex = (c - final) / (c[0] - final)
    hit = np.flatnonzero(ex <= frac)
    if hit.size == 0:
        return None, None
    i = int(hit[0])
    return i, (ts[i - 1] - t0) if i > 0 else 0.0


def run_alternating(seeds, motion_s, max_iter, K_corners=True):
    from threadpoolctl import threadpool_limits

    rows, raw = [], []
    with threadpool_limits(1):
        for seed in seeds:
            log_ = _sim("positions", K_corners, motion_s, seed)
            tr = log_.truth
            sd = np.sqrt(_crb_diag(log_))[1:]
            kw = dict(accel_std=tr.accel_std, gyro_std=tr.gyro_std, tol=1e-14)
            gn, g0, g1, gts = _timed_calibrate(log_, method="gauss-newton", max_iter=100, **kw)
            al, a0, a1, ats = _timed_calibrate(log_, method="alternating", max_iter=max_iter, **kw)
            final = gn.cost_history[-1]
            gi, gt = _to_fraction(gn, g0, gts, final)
            ai, at = _to_fraction(al, a0, ats, final)
            # also to 1e-3 and 1e-6 of the initial excess
            ai3, at3 = _to_fraction(al, a0, ats, final, 1e-3)
            ai6, at6 = _to_fraction(al, a0, ats, final, 1e-6)
            diff = np.abs(np.asarray(al.positions) - np.asarray(gn.positions))[1:] / sd
            d = dict(seed=seed, gn_iter=gn.iterations, gn_time=g1 - g0, gn_conv=gn.converged,
                     al_iter=al.iterations, al_time=a1 - a0, al_conv=al.converged,
                     gn_final=final, al_final=al.cost_history[-1], cost0=gn.cost_history[0],
                     al_cost0=al.cost_history[0], gn_to10=(gi, gt), al_to10=(ai, at),
                     al_to1e3=(ai3, at3), al_to1e6=(ai6, at6),
                     max_diff_crb_sigma=float(diff.max()), median_diff_crb_sigma=float(np.median(diff)),
                     al_reason=al.metadata.get("solver"))
            raw.append(d)
            f = lambda v, fmt: "not reached" if v is None else format(v, fmt)
            rows.append([seed, f"{gn.iterations} / {g1 - g0:.2f}",
                         f"{gi} / {f(gt, '.3f')}",
                         f"{al.iterations} ({'conv' if al.converged else 'max_iter'}) / {a1 - a0:.1f}",
                         f"{ai} / {f(at, '.2f')}", f"{ai3} / {f(at3, '.2f')}", f"{ai6} / {f(at6, '.2f')}",
                         f"{(al.cost_history[-1] - final):.3g}", f"{diff.max():.2e}"])
    table = _md_table(["seed", "GN total it / s", "GN to 10 % excess it / s",
                       "alt total it / s", "alt to 10 % it / s", "alt to 1e-3 it / s",
                       "alt to 1e-6 it / s", "alt final − GN final cost", "max |Δr| / CRB σ"], rows)
    return table, raw


# ------------------------------------------------------------------ speed
def _time_calibrate(log_, model, repeats, trace=True, **kw):
    from imuarray.calibration import calibrate

    tr = log_.truth
    ts, cal = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        cal = calibrate(log_, model=model, accel_std=tr.accel_std, gyro_std=tr.gyro_std, **kw)
        ts.append(time.perf_counter() - t0)
    peak = float("nan")
    if trace:  # one more call under tracemalloc (slower), for its peak
        tracemalloc.start()
        calibrate(log_, model=model, accel_std=tr.accel_std, gyro_std=tr.gyro_std, **kw)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return ts, peak, cal


def run_speed(quick, repeats, only_cases=None):
    from threadpoolctl import threadpool_limits

    cases = ([("positions", False, 5000), ("full", True, 2000)] if quick else
             [("positions", False, 20000), ("positions", False, 100_000), ("full", False, 5000),
              ("full", False, 20000), ("full", False, 100_000), ("full", True, 100_000)])
    if only_cases:  # "model:K:n", e.g. positions:32:100000
        cases = [(m, int(k) == 8, int(n)) for m, k, n in (c.split(":") for c in only_cases)]
    rows, raw = [], []
    for model, corners, n in cases:
        log_ = _sim(model, corners, n / RATE, seed=7)
        n_moving = int((log_.pose < 0).sum())
        # both models' passes are structured now: repeats and both BLAS
        # settings where asked for, or where a run is short
        short = n <= 20000 or bool(only_cases)
        reps = repeats if short else 1
        for blas in (1, 2):
            if blas == 2 and not quick and not short:
                continue  # one BLAS setting where a run is long
            with threadpool_limits(blas):
                ts, peak, cal = _time_calibrate(log_, model, reps, trace=quick or n <= 5000 or short)
            d = dict(model=model, K=log_.n_accel, n_dynamic_phase=n, n_moving=n_moving,
                     n_poses=int(log_.pose.max()) + 1, blas_threads=blas, times_s=ts,
                     median_s=float(np.median(ts)), iterations=int(cal.iterations),
                     converged=bool(cal.converged), tracemalloc_peak_mb=peak / 2**20,
                     ru_maxrss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
            raw.append(d)
            rows.append([model, d["K"], n, n_moving, blas, len(ts),
                         " ".join(f"{t:.1f}" for t in ts), f"**{d['median_s']:.1f}**",
                         d["iterations"], f"{d['tracemalloc_peak_mb']:.0f}", f"{d['ru_maxrss_mb']:.0f}"])
            print("  speed:", rows[-1], flush=True)
    table = _md_table(["model", "IMUs", "dynamic-phase samples", "moving samples (incl. transitions)",
                       "BLAS threads", "repeats", "times s", "median s", "iterations",
                       "tracemalloc peak MB", "process ru_maxrss MB"], rows)
    return table, raw


# ------------------------------------------------------------------ scipy
def run_scipy(n, repeats, budget_s):
    import scipy.optimize
    import scipy.sparse
    from threadpoolctl import threadpool_limits

    from imuarray.calibration import solvers
    from imuarray.calibration.problem import Data, Params
    from imuarray.fusion.model import accel_physical

    log_ = _sim("positions", True, n / RATE, seed=3)
    tr = log_.truth
    K, G = log_.n_accel, log_.n_gyro
    aw = 1.0 / np.asarray(tr.accel_std)
    gw = 1.0 / np.asarray(tr.gyro_std)
    ya, yg = np.asarray(log_.accel), np.asarray(log_.gyro)

    def residuals(z):
        r = np.vstack([np.zeros(3), z[:3 * (K - 1)].reshape(K - 1, 3)])
        x = z[3 * (K - 1):].reshape(n, 9)
        ea = (ya - accel_physical(x[:, 0:3], x[:, 3:6], x[:, 6:9], r)) * aw[None, :, None]
        eg = (yg - x[:, None, 3:6]) * gw[None, :, None]
        return np.concatenate([ea.reshape(n, -1), eg.reshape(n, -1)], axis=1).ravel()

    m_row = 3 * K + 3 * G
    rows_i = np.arange(n * m_row)
    samp = rows_i // m_row
    P = 3 * (K - 1)
    sp = scipy.sparse.lil_matrix((n * m_row, P + 9 * n), dtype=int)
    sp[:, :P] = 1  # every residual row depends on the positions …
    for j in range(9):  # … and on its own sample's motion
        sp[rows_i, P + 9 * samp + j] = 1
    sp = sp.tocsr()

    out = {}
    with threadpool_limits(1):
        # the same start as calibrate: closed-form positions, ML motion
        data = Data(ya, yg, np.asarray(log_.accel_valid), np.asarray(log_.gyro_valid),
                    np.asarray(tr.accel_std, float), np.asarray(tr.gyro_std, float))
        r0 = solvers.closed_form_positions(ya, yg, np.asarray(log_.time), data.accel_valid,
                                           data.gyro_valid, reference=0)
        _, x0 = solvers.motion_given_params(data, Params.identity(r0, G))
        z0 = np.concatenate([r0[1:].ravel(), x0.ravel()])
        gn_t, gn_cal = [], None
        for _ in range(repeats):
            gn_cal, t0, t1, gts = _timed_calibrate(log_, accel_std=tr.accel_std, gyro_std=tr.gyro_std,
                                                   tol=1e-14, max_iter=100)
            gn_t.append((t1 - t0, gts - t0))
        c_gn = np.asarray(gn_cal.cost_history)
        sc_runs = []

        class _Budget(Exception):
            pass

        variants = [{}, {"x_scale": "jac"}]
        for variant in variants:
            hist = []
            t_start = time.perf_counter()

            def fun(z):
                e = residuals(z)
                now = time.perf_counter()
                hist.append((now, float(e @ e), z.copy() if False else None))
                if now - t_start > budget_s:
                    raise _Budget
                return e

            res = None
            try:
                res = scipy.optimize.least_squares(fun, z0, method="trf", jac_sparsity=sp,
                                                   ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=100000,
                                                   **variant)
                status, msg, cost_final, xr = res.status, res.message, 2 * res.cost, res.x
            except _Budget:
                status, msg = "budget", f"stopped by the {budget_s:g} s time budget"
                cost_final, xr = min(h[1] for h in hist), None
            t1 = time.perf_counter()
            h = np.array([(a, b) for a, b, _ in hist])
            sc_runs.append((t1 - t_start, status, msg, cost_final, xr, h, res))
            print(f"  scipy {variant}: {t1 - t_start:.1f} s, {msg}, cost {cost_final:.9g}", flush=True)
        best = c_gn[-1]
        start = float(residuals(z0) @ residuals(z0))
        tgt = best + 1e-6 * (start - best)  # within 1e-6 of the initial excess

        tgt10 = best + 0.1 * (start - best)

        def first(tc, target=None):
            hit = np.flatnonzero(tc[:, 1] <= (tgt if target is None else target))
            return None if hit.size == 0 else hit[0]

        def times_to(target):
            """Time each GN run and each scipy run needed to reach ``target``."""
            gn = []
            for _total, rel in gn_t:
                i = np.flatnonzero(c_gn <= target)
                gn.append(None if i.size == 0 else (rel[i[0] - 1] if i[0] > 0 else 0.0))
            sc = []
            for _total, _st, _m, _c, _x, h, _r in sc_runs:
                i = first(h, target)
                sc.append(None if i is None else h[i, 0] - h[0, 0])
            return gn, sc

        gn_to10, sc_to10 = times_to(tgt10)
        gn_to, sc_to = times_to(tgt)
        sd = np.sqrt(_crb_diag(log_))[1:]
        xr = sc_runs[0][4]
        dpos = None
        if xr is not None:
            r_sc = np.vstack([np.zeros(3), xr[:P].reshape(K - 1, 3)])
            dpos = float((np.abs(r_sc - np.asarray(gn_cal.positions))[1:] / sd).max())
        med = lambda v: float(np.median([x for x in v if x is not None])) if any(x is not None for x in v) else None
        out = dict(n=n, K=K, unknowns=P + 9 * n, residuals=n * m_row, start_cost=start,
                   gn_final_cost=float(c_gn[-1]), scipy_final_cost=float(sc_runs[0][3]),
                   scipy_cost_trace=[(float(a - sc_runs[0][5][0, 0]), float(b)) for a, b in sc_runs[0][5][::max(1, len(sc_runs[0][5]) // 200)]],
                   budget_s=budget_s,
                   target_cost=tgt, gn_total_s=[t for t, _ in gn_t], gn_iterations=gn_cal.iterations,
                   gn_to_target_s=gn_to, scipy_total_s=[r[0] for r in sc_runs],
                   scipy_fun_calls=len(sc_runs[0][5]),
                   scipy_status=sc_runs[0][1], scipy_message=sc_runs[0][2],
                   scipy_to_target_s=sc_to, max_position_diff_crb_sigma=dpos,
                   gn_to_10pct_s=gn_to10, scipy_to_10pct_s=sc_to10)
    gt, st = med(out["gn_to_target_s"]), med(out["scipy_to_target_s"])
    g10 = med(gn_to10)
    nr = lambda v, fmt: "not reached" if v is None else format(v, fmt)
    rows = [["ours: Gauss–Newton (calibrate, whole call)", f"{np.median(out['gn_total_s']):.3f}",
             f"{out['gn_iterations']} it", f"{out['gn_final_cost']:.9g}", nr(g10, ".3f"),
             nr(gt, ".3f")],
            ]
    for v, r, a10, a in zip(variants, sc_runs, sc_to10, sc_to):
        rows.append([f"scipy least_squares trf, jac_sparsity (FD), lsmr {v or ''}", f"{r[0]:.2f} ({r[1]})",
                     f"{len(r[5])} fun calls (incl. FD)", f"{r[3]:.9g}", nr(a10, ".2f"), nr(a, ".2f")])
    out["scipy_variants"] = [dict(variant=v, total_s=r[0], status=r[1], message=r[2], final_cost=r[3],
                                  fun_calls=len(r[5]), to_10pct_s=a10, to_target_s=a)
                             for v, r, a10, a in zip(variants, sc_runs, sc_to10, sc_to)]
    table = _md_table(["solver", "median total s", "work", "final cost (Σ whitened e²)",
                       "median s to excess ≤ 10 % of initial", "median s to excess ≤ 1e-6 of initial"], rows)
    table += (f"\n\n{K} IMUs × {n} samples: {out['unknowns']} unknowns, {out['residuals']} residuals; "
              f"start cost {start:.9g}; "
              f"max |r_scipy − r_GN| = {'n/a' if dpos is None else format(dpos, '.2e')} CRB σ; "
              f"excess = cost − GN final cost; GN times include calibrate's closed-form start and "
              f"initial motion, scipy's start from the same point (computed before its clock starts). "
              + (f"time ratio scipy/GN to the same cost: **{st / gt:.0f}×**." if gt and st else
                 "scipy did not reach GN's cost within its budget."))
    return table, out


# ------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes, < 1 min")
    ap.add_argument("--only", nargs="*", default=None,
                    choices=["efficiency", "sigma", "alternating", "speed", "scipy"])
    ap.add_argument("--runs", type=int, default=None, help="Monte Carlo runs per configuration (default 50; quick 3)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=None, help="timing repeats (default 3; quick 1)")
    ap.add_argument("--json-dir", default=None, help="write raw results as JSON here")
    ap.add_argument("--speed-cases", nargs="*", default=None,
                    help="speed: only these cases, each model:K:n (K 8 or 32), e.g. positions:32:100000")
    ap.add_argument("--sigma-configs", nargs="*", default=None,
                    help="sigma: only these configurations, each model:K:seconds, e.g. full:8:2")
    ap.add_argument("--deadline", type=float, default=None,
                    help="efficiency: Unix time after which no new Monte Carlo trial starts")
    args = ap.parse_args(argv)
    only = args.only or ["efficiency", "alternating", "speed", "scipy"]
    runs = args.runs or (3 if args.quick else 50)
    repeats = args.repeats or (1 if args.quick else 3)
    import numpy

    print(f"python {platform.python_version()}, numpy {numpy.__version__}, argv {sys.argv[1:]}", flush=True)
    suffix = "_quick" if args.quick else ""

    def dump(name, obj):
        if args.json_dir:
            tag = "_rerun" if (name == "speed" and args.speed_cases) else ""
            p = Path(args.json_dir) / f"calibration_{name}{suffix}{tag}.json"
            p.write_text(json.dumps(obj, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))

    if "efficiency" in only:
        t0 = time.perf_counter()
        jp = Path(args.json_dir) / f"calibration_efficiency{suffix}.json" if args.json_dir else None
        table, raw = run_efficiency(runs, args.workers, args.quick, args.deadline, jp)
        print(f"\n## Statistical efficiency ({runs} seeded runs per row, {args.workers} worker(s), "
              f"BLAS 1 thread per worker, {time.perf_counter() - t0:.0f} s)\n{table}", flush=True)
        dump("efficiency", raw)
    if "sigma" in only:
        t0 = time.perf_counter()
        table, raw = run_sigma(runs, args.workers, args.quick, args.sigma_configs)
        print(f"\n## error/σ RMS ({runs} seeded runs per row, {args.workers} worker(s), "
              f"{time.perf_counter() - t0:.0f} s)\n{table}", flush=True)
        dump("sigma", raw)
    if "alternating" in only:
        seeds = [0] if args.quick else [0, 1, 2]
        motion_s = 1.0 if args.quick else 2.0
        max_iter = 100 if args.quick else 1500
        table, raw = run_alternating(seeds, motion_s, max_iter)
        print(f"\n## Alternating (max_iter={max_iter}, tol=1e-14) vs Gauss–Newton (positions model, "
              f"8 IMUs, {motion_s:g} s at {RATE:g} Hz, BLAS 1 thread)\n{table}", flush=True)
        dump("alternating", raw)
    if "scipy" in only:
        n = 200 if args.quick else 500
        table, raw = run_scipy(n, repeats, 5.0 if args.quick else 90.0)
        print(f"\n## Gauss–Newton vs scipy.optimize.least_squares (positions model, BLAS 1 thread, "
              f"GN {repeats} repeat(s), each scipy variant once with a time budget)\n{table}", flush=True)
        dump("scipy", raw)
    if "speed" in only:
        table, raw = run_speed(args.quick, repeats, args.speed_cases)
        print(f"\n## Speed and memory\n{table}", flush=True)
        dump("speed", raw)
    return 0


if __name__ == "__main__":
    sys.exit(main())
