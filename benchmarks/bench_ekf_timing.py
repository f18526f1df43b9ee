"""The streaming filter ``ArrayEKF.from_calibration(cal)`` on the real MIMU4444
runs, with the calibration's read-out timing (default ``timing="auto"``)
and without it (``timing=False``), against the batch calibration ``cal``
itself (the default, timing-aware ``calibrate(log, model="full")``).

Per run: the filter on the recording the calibration was estimated on (its
sawtooth kept, ``"auto"`` deciding so from the acquired phases), and with
``--cross`` also on that run with the next run's calibration (the beats and
``c`` of the board, the phases acquired from the log and tracked).

Figures per run and filter: RMS and max distance of the 21 non-reference
final position coordinates to the batch's, µm; the final σ over the batch
σ (median over the coordinates); the mean NIS/dof; the share of valid
accelerometer and gyroscope triad updates the gate left out; the CPU time
per sample of the whole ``run()`` (the readings' correction included), of
the correction alone, and of the correction of one sample at a time (as
``update(..., time=)`` does it; 300 moving samples); where the phases came from and their largest
distance to the calibration's, cycles.

The batch takes about 20 s of CPU per run: ``--cache DIR`` keeps each
run's calibration there (YAML, outside the repository) and reuses it.

Usage::

    python benchmarks/bench_ekf_timing.py [--data ../shared/data/mimu4444] [--runs 1]
        [--cache DIR] [--cross]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from imuarray.calibration import Calibration, calibrate
from imuarray.datasets import load_mimu4444, segment_static
from imuarray.fusion.ekf import ArrayEKF


def _calibration(n, log_, cache):
    path = None if cache is None else Path(cache) / f"exp_{n}_auto.yaml"
    if path is not None and path.exists():
        return Calibration.load(path)
    cal = calibrate(log_, model="full")
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        cal.save(path)
    return cal


def _figures(cal, log_, timing, batch):
    ekf = ArrayEKF.from_calibration(cal, timing=timing)
    c0 = time.process_time()
    res = ekf.run(log_)
    cpu = time.process_time() - c0
    corr_cpu = one_us = float("nan")
    if ekf.readout is not None:
        again = ArrayEKF.from_calibration(cal, timing=timing).readout
        c0 = time.process_time()
        again.correct_log(log_.time, log_.accel, log_.gyro, log_.accel_valid, log_.gyro_valid)
        corr_cpu = time.process_time() - c0
        # one sample at a time (update(..., time=)): 300 moving samples
        one = ArrayEKF.from_calibration(cal, timing="recording").readout
        rows = np.flatnonzero(np.asarray(log_.pose) < 0)[:300]
        c0 = time.process_time()
        for i in rows:
            one.correct_sample(log_.time[i], log_.accel[i], log_.gyro[i], log_.accel_valid[i],
                               log_.gyro_valid[i])
        one_us = 1e6 * (time.process_time() - c0) / rows.size
    K = log_.n_accel
    nonref = [k for k in range(K) if k != batch.reference]
    d = (res.final_positions - batch.positions)[nonref].ravel() * 1e6
    sd = np.sqrt(np.diagonal(res.final_position_cov, axis1=1, axis2=2))[nonref].ravel()
    sd_batch = np.asarray(batch.position_std)[nonref].ravel()
    ok = res.dof > 0
    n = log_.n_samples
    ro = ekf.readout
    return dict(rms=float(np.sqrt(np.mean(d ** 2))), max=float(np.max(np.abs(d))),
                sigma_ratio=float(np.median(sd / sd_batch)),
                nis=float(np.mean(res.nis[ok] / res.dof[ok])),
                gated_a=float(res.accel_gated.sum() / max(np.asarray(log_.accel_valid).sum(), 1)),
                gated_g=float(res.gyro_gated.sum() / max(np.asarray(log_.gyro_valid).sum(), 1)),
                cpu_us=1e6 * cpu / n, corr_us=1e6 * corr_cpu / n, one_us=one_us,
                source="—" if ro is None else ro.source,
                distance=float("nan") if ro is None else ro.phase_distance)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parents[1]
    ap.add_argument("--data", default=os.environ.get("IMUARRAY_MIMU4444",
                                                     here.parent / "shared" / "data" / "mimu4444"))
    ap.add_argument("--runs", type=int, nargs="+", default=[1])
    ap.add_argument("--cache", default=None, help="directory for the batch calibrations")
    ap.add_argument("--cross", action="store_true",
                    help="also each run with the next run's calibration")
    a = ap.parse_args(argv)
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {platform.python_version()}; "
          f"load average {os.getloadavg()[0]:.2f}")
    logs, cals = {}, {}
    need = set(a.runs)
    if a.cross:
        need |= {a.runs[(i + 1) % len(a.runs)] if len(a.runs) > 1 else (n % 5) + 1
                 for i, n in enumerate(a.runs)}
    for n in sorted(need):
        lg = load_mimu4444(Path(a.data) / f"exp_{n}" / "data.bin")
        logs[n] = lg.with_pose(segment_static(lg).pose)
        cals[n] = _calibration(n, logs[n], a.cache)
    print("| run | calibration of | timing | RMS to batch µm | max µm | σ / batch σ | NIS/dof "
          "| accel gated | gyro gated | CPU µs/sample | of it correction | one sample alone µs "
          "| phases | distance cycles |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for i, n in enumerate(a.runs):
        pairs = [(n, n)]
        if a.cross:
            m = a.runs[(i + 1) % len(a.runs)] if len(a.runs) > 1 else (n % 5) + 1
            pairs.append((n, m))
        for run, of in pairs:
            for timing in ("auto", False):
                f = _figures(cals[of], logs[run], timing, cals[run])
                print(f"| {run} | {of} | {timing} | {f['rms']:.1f} | {f['max']:.1f} | "
                      f"{f['sigma_ratio']:.3g} | {f['nis']:.3g} | {f['gated_a']:.3f} | "
                      f"{f['gated_g']:.3f} | {f['cpu_us']:.1f} | {f['corr_us']:.1f} | "
                      f"{f['one_us']:.0f} | "
                      f"{f['source']} | {f['distance']:.3f} |", flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
