"""``Calibration.apply`` on a simulated MIMU4444 handheld recording that
carries each IMU's true reading instant (``reading_time``, as a ROS 2
recording of separate IMUs stamps them): how close the corrected readings
come to the frame-instant truth, three ways, with the one calibration
(``calibrate`` of the stamped log: its timing from the known ages):

- **no-op**: the calibration without its timing (intrinsics only);
- **sawtooth**: the readings brought to the sample's instant by the
  sawtooth fitted to the ages (what ``apply`` does on the same recording
  without its reading instants);
- **known ages**: ``apply`` on the stamped log (the readings brought to
  each frame's time at the log's own ages).

Error: the corrected readings ``T⁻¹ (y − b)`` against Eq. 1 at the true
positions and the true motion at the frame's time, RMS over the axes of the
moving samples with every reading valid; accelerometers m/s², gyroscopes
°/s.

Regimes as in ``study_reading_times.py``: ``sawtooth`` (the preset: 1 ms
sawtooth per chip, 0.06 ms jitter, c = 1.5 ms) or ``white`` (separate
IMUs: 0.3 ms white jitter per reading, c = 1.5 ms).

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/study_apply_reading_times.py
REGIME [duration_s] [seeds...]``; prints one row per seed and the medians.
``variants`` as the REGIME's prefix (``variants-white``) prints instead, per
seed, the known-ages path with the true ``c``, with 1 and 6 rounds of the
per-sample solve, and expanded about ``t_i − c`` and about the
accelerometers' mean instant (``centred_ages``), against the frame's time.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from imuarray.calibration import calibrate
from imuarray.datasets import ArrayLog, mimu4444
from imuarray.datasets.simulator import ReadoutTiming, Regime
from imuarray.fusion.model import accel_physical, remove_intrinsics


def simulated(kind, duration, seed):
    """The stamped simulated log of a regime."""
    regime = Regime.preset("mimu4444-handheld")
    if kind == "white":
        regime = dataclasses.replace(regime, timing=ReadoutTiming(period=0.0, jitter=0.3e-3,
                                                                  accel_delay=1.5e-3))
    log = regime.simulate(mimu4444(corners=True), duration=duration, seed=seed)
    return log.with_reading_time(log.time[:, None] + log.truth.readout_offset)


def frame_errors(applied, truth):
    """RMS error of the corrected readings of ``applied`` (an applied log)
    against the frame-instant truth: (accel m/s², gyro rad/s)."""
    r = truth.positions - truth.positions[0]
    ua = accel_physical(truth.s, truth.w, truth.dw, r)
    ok = (truth.pose < 0) & applied.accel_valid.all(1) & applied.gyro_valid.all(1)
    ea = np.sqrt(np.mean((applied.accel - ua)[ok] ** 2))
    eg = np.sqrt(np.mean((applied.gyro - truth.w[:, None, :])[ok] ** 2))
    return float(ea), float(eg)


def three_ways(stamped, cal):
    """Frame-instant errors of the no-op, sawtooth and known-ages paths."""
    tr = stamped.truth
    return {"noop": frame_errors(dataclasses.replace(cal, timing=None).apply(stamped), tr),
            "sawtooth": frame_errors(cal.apply(stamped.with_reading_time(None)), tr),
            "known": frame_errors(cal.apply(stamped), tr)}


def variants(stamped, cal):
    """Frame-instant errors of variants of the known-ages path."""
    from imuarray.calibration.reading_times import centred_ages, known_age_readings, known_ages

    tr, ages = stamped.truth, known_ages(stamped)
    true_c = dataclasses.replace(cal, timing=dataclasses.replace(cal.timing,
                                                                 lag=tr.accel_delay))
    ways = {"known": (cal, ages, None), "true c": (true_c, ages, None),
            "1 round": (cal, ages, 1), "6 rounds": (cal, ages, 6),
            "about t_i - c": (cal, ages - cal.timing.lag, None),
            "centred": (cal, centred_ages(ages, stamped.gyro_valid) - cal.timing.lag, None)}
    out = {}
    av, gv = stamped.accel_valid[..., None], stamped.gyro_valid[..., None]
    for name, (c, a, rounds) in ways.items():
        accel, gyro = known_age_readings(stamped, c, a, motion_rounds=rounds)
        corrected = ArrayLog(
            stamped.time, remove_intrinsics(np.where(av, accel, 0.0), c.accel_gain, c.accel_bias),
            remove_intrinsics(np.where(gv, gyro, 0.0), c.gyro_gain, c.gyro_bias),
            board=stamped.board, accel_valid=stamped.accel_valid,
            gyro_valid=stamped.gyro_valid)
        out[name] = frame_errors(corrected, tr)
    return out


if __name__ == "__main__":
    kind = sys.argv[1] if len(sys.argv) > 1 else "white"
    if kind.startswith("variants-"):
        duration = float(sys.argv[2]) if len(sys.argv) > 2 else 20.0
        for seed in [int(s) for s in sys.argv[3:]] or [1]:
            stamped = simulated(kind.split("-", 1)[1], duration, seed)
            cal = calibrate(stamped)
            print(f"seed {seed}, c = {cal.timing.lag * 1e3:.3f} ms")
            for name, (ea, eg) in variants(stamped, cal).items():
                print(f"  {name:14s} accel {ea:7.3f} m/s²  gyro {np.rad2deg(eg):7.3f} °/s")
        sys.exit(0)
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 20.0
    seeds = [int(s) for s in sys.argv[3:]] or [1, 2, 3, 4, 5]
    rows = []
    print(f"{kind}, {duration:g} s: accel m/s² | gyro °/s")
    print("seed  no-op  sawtooth  known |  no-op  sawtooth  known | known/saw a g | noop/saw a g")
    for seed in seeds:
        stamped = simulated(kind, duration, seed)
        e = three_ways(stamped, calibrate(stamped))
        row = [e["noop"][0], e["sawtooth"][0], e["known"][0],
               *np.rad2deg([e["noop"][1], e["sawtooth"][1], e["known"][1]])]
        row += [row[2] / row[1], row[5] / row[4], row[0] / row[1], row[3] / row[4]]
        rows.append(row)
        print(f"{seed:4d} " + " ".join(f"{v:7.3f}" for v in row), flush=True)
    print("median " + " ".join(f"{v:7.3f}" for v in np.median(rows, axis=0)))
