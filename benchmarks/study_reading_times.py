"""Calibration of a simulated MIMU4444 handheld recording with per-chip
read-out timing, three ways: no timing model, the estimated sawtooth, and
the true reading instants carried as the log's ``reading_time`` (as a ROS 2
recording of separate IMUs stamps them); against the same recording
simulated without read-out timing (the no-timing reference).

Regimes: ``sawtooth`` (the preset's read-out timing: a 1 ms sawtooth per
chip, 0.06 ms jitter, c = 1.5 ms) or ``white`` (separate IMUs: no
sawtooth, 0.3 ms white jitter per reading, c = 1.5 ms).

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/study_reading_times.py
REGIME [duration_s] [seeds...]``; prints one row per seed and the medians.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from imuarray.calibration import calibrate
from imuarray.datasets import mimu4444
from imuarray.datasets.simulator import ReadoutTiming, Regime


def rmse_um(cal, truth):
    """RMS over the coordinates of the position error relative to triad 0, µm."""
    p = cal.positions - cal.positions[0]
    q = truth.positions - truth.positions[0]
    return float(np.sqrt(np.mean((p - q) ** 2)) * 1e6)


def run(duration, seed, kind):
    regime = Regime.preset("mimu4444-handheld")
    if kind == "white":
        regime = dataclasses.replace(regime, timing=ReadoutTiming(period=0.0, jitter=0.3e-3,
                                                                  accel_delay=1.5e-3))
    board = mimu4444(corners=True)
    log = regime.simulate(board, duration=duration, seed=seed)
    still = dataclasses.replace(regime, timing=None).simulate(board, duration=duration,
                                                              seed=seed)
    stamped = log.with_reading_time(log.time[:, None] + log.truth.readout_offset)
    row = {"none_sim": rmse_um(calibrate(still, timing="off"), still.truth)}
    row["off"] = rmse_um(calibrate(log, timing="off"), log.truth)
    cal = calibrate(log, timing="auto")
    row["sawtooth"] = rmse_um(cal, log.truth)
    row["c_saw_ms"] = float("nan") if cal.timing is None else cal.timing.lag * 1e3
    cal = calibrate(stamped, timing="auto")
    row["stamps"] = rmse_um(cal, log.truth)
    row["c_stamps_ms"] = cal.timing.lag * 1e3
    row["c_stamps_std_ms"] = cal.timing.lag_std * 1e3
    return row


if __name__ == "__main__":
    kind = sys.argv[1] if len(sys.argv) > 1 else "sawtooth"
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 60.0
    seeds = [int(s) for s in sys.argv[3:]] or [1, 2, 3, 4, 5]
    rows = []
    for seed in seeds:
        row = run(duration, seed, kind)
        rows.append(row)
        print(seed, " ".join(f"{k}={v:.3g}" for k, v in row.items()), flush=True)
    print("median", " ".join(f"{k}={np.median([r[k] for r in rows]):.3g}" for k in rows[0]))
