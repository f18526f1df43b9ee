"""The fused ω on the real MIMU4444 runs: how far the sensors spread about
it with the nominal layout and with a calibration.

For every run: calibrate (full model), then fuse the run with the nominal
layout (no gains, no biases, design positions, the calibration's noise
levels) and with a calibration, and measure how far every corrected
gyroscope reading lies from the fused ω, and every accelerometer reading
from what the fused motion predicts for it
(``imuarray.calibration.fuse.residual_spread``), over the static poses and
over the dynamic phase, as RMS and as robust σ (median |e| / 0.6745).
"own" applies a run's own calibration, with its read-out timing (the
default ``fuse``: readings brought to each frame's instant, the sawtooth
estimated again on the recording, ``calibration.fuse.frame_readings``);
"own-off" the same calibration with ``timing="off"`` (readings as recorded);
"next" applies the calibration of the next run (cyclically), with timing:
the runs are independent recordings of the same board, so "next" is a
held-out figure. The spreads are those of the readings that were fused. "Δω" is the RMS difference between
the fused ω with the calibration and with the nominal layout.

    python benchmarks/bench_fuse_real.py [--data DIR] [--runs exp_1 exp_2 ...] [-o out.json]

The data folder defaults to ``$IMUARRAY_MIMU4444`` or ``../shared/data/mimu4444``
from the repository root; the script exits with a message when it is absent.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from imuarray.calibration import calibrate, fuse
from imuarray.calibration.fuse import frame_readings, nominal_calibration, residual_spread
from imuarray.datasets import ArrayLog, load_mimu4444, segment_static

REPO = Path(__file__).resolve().parents[1]
CASES = ("nominal", "own-off", "own", "next")


def data_dir(arg):
    if arg:
        return Path(arg)
    env = os.environ.get("IMUARRAY_MIMU4444")
    return Path(env) if env else REPO.parent / "shared" / "data" / "mimu4444"


def with_readings(log, accel, gyro):
    """``log`` with other readings (same masks, poses and times)."""
    return ArrayLog(log.time, accel, gyro, board=log.board, accel_valid=log.accel_valid,
                    gyro_valid=log.gyro_valid, pose=log.pose, metadata=log.metadata)


def measure(log, cals):
    """Per phase and case: gyro spread °/s and accel spread m/s², RMS and
    robust; and Δω (°/s RMS) of each calibration against the nominal."""
    seg = segment_static(log)
    out = {}
    static_idx = np.concatenate([np.arange(s, e) for s, e in seg.static])
    parts = {"static": static_idx, "dynamic": np.arange(*seg.dynamic)}
    timing = {c: "off" if c == "own-off" else "auto" for c in cals}
    readings = {c: frame_readings(log, cal, timing=timing[c])[:2] for c, cal in cals.items()}
    # what fuse(log, cal, timing=...) does, with the readings corrected once
    fused = {c: fuse(with_readings(log, *readings[c]), cal, timing="off") for c, cal in cals.items()}
    for phase, idx in parts.items():
        pick = np.zeros(log.n_samples, bool)
        pick[idx] = True
        for case, cal in cals.items():
            masked = dataclasses.replace(fused[case], valid=fused[case].valid & pick)
            g_rms, a_rms = residual_spread(log, cal, masked, readings=readings[case])
            g_rob, a_rob = residual_spread(log, cal, masked, statistic="robust",
                                           readings=readings[case])
            out[f"{phase}/{case}"] = {"gyro_rms_dps": np.rad2deg(g_rms),
                                      "gyro_robust_dps": np.rad2deg(g_rob),
                                      "accel_rms": a_rms, "accel_robust": a_rob}
        for case in ("own", "next"):
            if case in fused:
                ok = fused[case].valid[idx] & fused["nominal"].valid[idx]
                dw = (fused[case].omega - fused["nominal"].omega)[idx][ok]
                out[f"{phase}/{case}"]["delta_omega_dps"] = float(
                    np.rad2deg(np.sqrt(np.mean(dw ** 2))))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data")
    p.add_argument("--runs", nargs="+", default=[f"exp_{i}" for i in range(1, 6)])
    p.add_argument("-o", "--output", help="write the figures as JSON here")
    args = p.parse_args(argv)
    d = data_dir(args.data)
    if not (d / args.runs[0] / "data.bin").exists():
        print(f"MIMU4444 recordings absent at {d}; pass --data DIR", file=sys.stderr)
        return 2
    logs, cals = {}, {}
    for run in args.runs:
        t0 = time.perf_counter()
        logs[run] = load_mimu4444(d / run / "data.bin")
        cals[run] = calibrate(logs[run], model="full", progress=False)
        print(f"{run}: calibrated in {time.perf_counter() - t0:.1f} s "
              f"({logs[run].n_samples} samples, converged={cals[run].converged})",
              file=sys.stderr)
    rows = {}
    for i, run in enumerate(args.runs):
        cal = cals[run]
        use = {"nominal": nominal_calibration(logs[run].board, accel_std=cal.accel_std,
                                              gyro_std=cal.gyro_std), "own-off": cal,
               "own": cal}
        nxt = args.runs[(i + 1) % len(args.runs)]
        if nxt != run:
            use["next"] = cals[nxt]
        rows[run] = measure(logs[run], use)
    for phase in ("static", "dynamic"):
        print(f"\n{phase} samples: gyroscope spread about the fused ω (°/s) and accelerometer "
              f"spread about the fused motion (m/s²), RMS (robust σ)\n")
        print("| run | gyro nominal | gyro own, timing off | gyro own | gyro next | accel nominal "
              "| accel own, timing off | accel own | accel next | Δω own °/s |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for run in list(args.runs) + ["median"]:
            if run == "median":
                get = lambda c, k: float(np.median([rows[r][f"{phase}/{c}"][k]  # noqa: E731
                                                    for r in args.runs
                                                    if f"{phase}/{c}" in rows[r]]))
            else:
                get = lambda c, k: rows[run].get(f"{phase}/{c}", {}).get(k, np.nan)  # noqa: E731
            cells = [f"{get(c, 'gyro_rms_dps'):.3f} ({get(c, 'gyro_robust_dps'):.3f})"
                     for c in CASES]
            cells += [f"{get(c, 'accel_rms'):.4f} ({get(c, 'accel_robust'):.4f})" for c in CASES]
            cells.append(f"{get('own', 'delta_omega_dps'):.3f}")
            print(f"| {run} | " + " | ".join(cells) + " |")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    print(f"\nmachine: {machine}; load average {os.getloadavg()[0]:.2f}")
    if args.output:
        Path(args.output).write_text(json.dumps({"rows": rows, "machine": machine},
                                                indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
