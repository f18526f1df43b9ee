"""Read-out timing estimated on the simulator's MIMU4444 hand-held regime
(``Regime.preset("mimu4444-handheld")``, its own timing truth), given the
true intrinsics and motion.

The simulator's convention is a reading instant ``t + τ`` (gyroscope) and
``t + τ − c`` (accelerometer); the calibration's is an age, ``t − τ``: the
same chips have beat ``−ν`` and phase ``−φ`` there (exactly, mod 1), and the
same ``c``. The truth compared with is the best line through each chip's
true ages over the moving samples.

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_timing_simulated.py [--seed 5] [--duration 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main():
    from imuarray.calibration import timing as tmod
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0)
    a = ap.parse_args()
    log_ = Regime.preset("mimu4444-handheld").simulate(mimu4444(corners=True),
                                                       duration=a.duration, seed=a.seed)
    tr = log_.truth
    r = tr.positions - tr.positions[0]
    moving = tr.pose < 0
    av = np.asarray(log_.accel_valid, bool) & moving[:, None]
    gv = np.asarray(log_.gyro_valid, bool) & moving[:, None]
    pb = tmod.TimingData(
        log_.time, np.where(av[..., None], log_.accel, 0.0), np.where(gv[..., None], log_.gyro, 0.0),
        av, gv, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias, r, tr.accel_std,
        tr.gyro_std)
    t0 = time.perf_counter()
    # the simulator's beats are steady: no allowance for a change between runs
    tm, _, _ = tmod.estimate_timing(pb, (tr.s, tr.w, tr.dw), period=tr.readout_period,
                                    remainder_std=0.06e-3, beat_instability=0.0)
    print(f"{time.perf_counter() - t0:.1f} s; explained {tm.explained:.2f}")
    # the truth: the best line through each chip's true ages over the moving
    # samples (the simulated beats drift a little; ν(0) is also shown)
    P = tr.readout_period
    age = (-tr.readout_offset[moving]) % P
    line = [tmod._fit_tone(log_.time[moving], age[:, k], np.ones(moving.sum()), period=P,
                           lo=-tr.beat_frequency[k] - 0.01, hi=-tr.beat_frequency[k] + 0.01,
                           step=1e-4) for k in range(age.shape[1])]
    beat, phase = np.array([b for b, _ in line]), np.array([p for _, p in line])
    err = tm.beat - beat
    dph = (tm.phase - phase + 0.5) % 1.0 - 0.5
    print("record's line − ν(0) (mHz)", np.round((beat + tr.beat_frequency) * 1e3, 3))
    print("beat error mHz", np.round(err * 1e3, 3), "σ", np.round(tm.beat_std * 1e3, 3))
    print("  relative z", np.round((err - err.mean()) / tm.beat_std, 2))
    print("phase error (cycles)", np.round(dph, 4), "σ", np.round(tm.phase_std, 4))
    print("  z", np.round(dph / tm.phase_std, 2))
    print(f"c {tm.lag * 1e3:.3f} ms (true {tr.accel_delay * 1e3:.3f}), σ {tm.lag_std * 1e3:.3f} ms, "
          f"z {(tm.lag - tr.accel_delay) / tm.lag_std:.2f}")

if __name__ == "__main__":
    main()
