"""Efficiency of the default calibration on simulated data *with* read-out
timing, against a Cramér–Rao bound that includes the timing.

The efficiency configurations of ``bench_calibration.py`` (positions model:
no static poses, perfect intrinsics, 100 Hz random motion; 8 corner IMUs and
the 32-IMU MIMU4444; 2 s and 20 s), simulated with every chip's sawtooth
read-out and the accelerometer–gyroscope lag
(``simulate(..., timing=ReadoutTiming())``: 1 ms period, beats in −2.6…1.1
Hz, lag 1.5 ms, remainder 0.06 ms). Each run is calibrated with the
defaults (``calibrate(log, model="positions")``, ``timing="auto"``) and,
side by side, with ``timing="off"``.

Bounds, all at the true motion and timing, over the samples the calibration
fits:

* ``timed``: :func:`imuarray.calibration.timed_position_crb`, every chip's
  phase and beat and the lag unknown, the remainder with its prior, the
  per-sample ``ṡ`` and gyroscope-instant ``ω̇`` unknown (the model the
  timed calibration fits);
* ``known``: the same with the phases, beats and lag known;
* ``plain``: :func:`imuarray.calibration.position_crb`, readings simultaneous.

Efficiency: √(mean error²) / √(mean bound) over the runs and the
non-reference coordinates, with a 95 % bootstrap interval over the runs;
err/σ: √mean((error/σ)²) of the σ the calibration reports.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_timing_efficiency.py --runs 20 --workers 2
    python benchmarks/bench_timing_efficiency.py --runs 4 --configs 8:20
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

RATE = 100.0
PERFECT = dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0, gyro_bias_std=0.0)
CONFIGS = ((8, 2.0), (8, 20.0), (32, 2.0), (32, 20.0))


def simulate_timed(K, motion_s, seed):
    from imuarray.datasets import mimu4444, simulate
    from imuarray.datasets.readout import ReadoutTiming

    return simulate(mimu4444(corners=K == 8), duration=motion_s, rate=RATE, seed=seed,
                    n_poses=0, timing=ReadoutTiming(), **PERFECT)


def timed_bounds(log_):
    """(K, 3) variances of the ``timed``, ``known`` and ``plain`` bounds of
    a simulated log (see the module docstring)."""
    from imuarray.calibration import position_crb, simulated_timed_crb

    tr = log_.truth
    out = {name: np.diagonal(simulated_timed_crb(log_, known=known), axis1=1, axis2=2)
           for name, known in (("timed", ()), ("known", ("phase", "beat", "lag")))}
    C = position_crb(tr.w, tr.dw, tr.positions, accel_std=tr.accel_std, gyro_std=tr.gyro_std,
                     n_gyro=log_.n_gyro, accel_valid=log_.accel_valid,
                     gyro_axis_valid=log_.gyro_axis_valid)
    out["plain"] = np.diagonal(C, axis1=1, axis2=2)
    return out


def trial(args):
    K, motion_s, seed = args
    from imuarray.calibration import calibrate

    log_ = simulate_timed(K, motion_s, seed)
    tr = log_.truth
    truth = tr.positions - tr.positions[0]
    out = dict(K=K, motion_s=motion_s, seed=seed)
    for mode in ("auto", "off"):
        t0 = time.process_time()
        cal = calibrate(log_, model="positions", accel_std=tr.accel_std, gyro_std=tr.gyro_std,
                        timing=mode)
        out[mode] = dict(err=(np.asarray(cal.positions) - truth).tolist(),
                         std=np.asarray(cal.position_std).tolist(),
                         timing=cal.timing is not None, cpu_s=time.process_time() - t0)
        if cal.timing is not None:
            out[mode].update(lag=float(cal.timing.lag), lag_std=float(cal.timing.lag_std),
                             beat_err=(np.asarray(cal.timing.beat)
                                       + np.asarray(tr.beat_frequency)).tolist(),
                             beat_std=np.asarray(cal.timing.beat_std).tolist())
    out["bounds"] = {k: v.tolist() for k, v in timed_bounds(log_).items()}
    return out


def _ratio(err2, var, rng, n_boot=2000):
    r = np.sqrt(err2.mean() / var.mean())
    idx = rng.integers(0, err2.shape[0], size=(n_boot, err2.shape[0]))
    b = np.sqrt(err2[idx].mean(axis=(1, 2)) / var[idx].mean(axis=(1, 2)))
    return float(r), float(np.percentile(b, 2.5)), float(np.percentile(b, 97.5))


def summarise(results):
    rng = np.random.default_rng(0)
    rows = []
    for K, T in sorted({(r["K"], r["motion_s"]) for r in results}):
        rs = [r for r in results if (r["K"], r["motion_s"]) == (K, T)]
        row = dict(K=K, motion_s=T, runs=len(rs))
        bounds = {b: np.array([r["bounds"][b] for r in rs])[:, 1:] for b in rs[0]["bounds"]}
        row.update({f"{b}_sigma_um": float(np.sqrt(v.mean()) * 1e6) for b, v in bounds.items()})
        for mode in ("auto", "off"):
            err2 = np.array([r[mode]["err"] for r in rs])[:, 1:] ** 2
            std = np.array([r[mode]["std"] for r in rs])[:, 1:]
            row[mode] = dict(
                rmse_um=float(np.sqrt(err2.mean()) * 1e6),
                timing_on=sum(r[mode]["timing"] for r in rs),
                eff_timed=_ratio(err2, bounds["timed"], rng),
                eff_plain=_ratio(err2, bounds["plain"], rng),
                err_over_sigma=float(np.sqrt((err2 / std ** 2).mean())),
                median_cpu_s=float(np.median([r[mode]["cpu_s"] for r in rs])))
            z = [np.array(r[mode]["beat_err"]) / np.array(r[mode]["beat_std"])
                 for r in rs if r[mode]["timing"]]
            if z:
                row[mode]["beat_z_rms"] = float(np.sqrt(np.mean(np.concatenate(z) ** 2)))
        rows.append(row)
    return rows


def table(rows):
    out = ["| IMUs | motion s | runs | √bound µm: timed / known / plain | default: timing on | "
           "RMSE µm | RMSE/√timed bound [95 %] | err/σ | beats err/σ RMS | `timing=\"off\"`: "
           "RMSE µm | RMSE/√timed bound | CPU s default / off |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a, o = r["auto"], r["off"]
        e = a["eff_timed"]
        out.append(
            f"| {r['K']} | {r['motion_s']:g} | {r['runs']} | {r['timed_sigma_um']:.2f} / "
            f"{r['known_sigma_um']:.2f} / {r['plain_sigma_um']:.2f} | {a['timing_on']}/{r['runs']} | "
            f"{a['rmse_um']:.2f} | **{e[0]:.3f}** [{e[1]:.3f}, {e[2]:.3f}] | "
            f"{a['err_over_sigma']:.3f} | {a.get('beat_z_rms', float('nan')):.2f} | "
            f"{o['rmse_um']:.2f} | {o['eff_timed'][0]:.3f} | "
            f"{a['median_cpu_s']:.2f} / {o['median_cpu_s']:.2f} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--configs", nargs="*", default=None,
                    help="K:seconds, e.g. 8:20 32:2 (default all four)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    configs = CONFIGS if not a.configs else tuple(
        (int(c.split(":")[0]), float(c.split(":")[1])) for c in a.configs)
    tasks = [(K, T, seed) for K, T in configs for seed in range(a.runs)]
    t0 = time.perf_counter()
    print(f"# {platform.node()} {platform.python_version()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}, {len(tasks)} runs", flush=True)
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as ex:
            results = []
            for i, r in enumerate(ex.map(trial, tasks, chunksize=1)):
                results.append(r)
                print(f"  {i + 1}/{len(tasks)} done, {time.perf_counter() - t0:.0f} s", flush=True)
    else:
        results = [trial(t) for t in tasks]
    rows = summarise(results)
    print(table(rows))
    print(f"# wall {time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(dict(rows=rows, raw=results), f)


if __name__ == "__main__":
    main()
