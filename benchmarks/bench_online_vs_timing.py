"""The online self-calibration, with its read-out timing off and on (its
default, ``timing="auto"``), against the batch full-model calibration of the
same real run, with the read-out timing estimated (the default,
``timing="auto"``) and without it (``timing="off"``).

Usage: ``python benchmarks/bench_online_vs_timing.py [RUN ...]`` (default
runs 1 and 3), data in ``../shared/data/mimu4444`` or ``$IMUARRAY_MIMU4444``.
Prints, per run and filter, the RMS distance over the non-reference
coordinates. ``benchmarks/bench_ekf_real.py`` has the full acceptance
figures (and caches the batch).
"""

import os
import sys
import time
from pathlib import Path

import numpy as np

from imuarray.calibration import calibrate
from imuarray.datasets import load_mimu4444, segment_static
from imuarray.fusion.online import OnlineCalibrator


def _rms_um(a, b):
    d = (np.asarray(a) - np.asarray(b))[1:]
    return float(np.sqrt((d ** 2).mean()) * 1e6)


def main(argv=None):
    runs = (argv if argv is not None else sys.argv[1:]) or ["1", "3"]
    root = Path(os.environ.get("IMUARRAY_MIMU4444",
                               Path(__file__).resolve().parents[1].parent / "shared/data/mimu4444"))
    print(f"load average {os.getloadavg()[0]:.2f}")
    for n in runs:
        lg = load_mimu4444(root / f"exp_{n}" / "data.bin")
        lg = lg.with_pose(segment_static(lg).pose)
        t = time.process_time()
        on = calibrate(lg, model="full")
        t_on = time.process_time() - t
        off = calibrate(lg, model="full", timing="off")
        for timing in ("off", "auto"):
            res = OnlineCalibrator(lg.board.positions, n_gyro=lg.n_gyro, timing=timing).run(lg)
            p = res.final_positions
            print(f"exp_{n}: batch timing {'on' if on.timing is not None else 'off'} "
                  f"({t_on:.0f} s CPU); online timing {timing}: vs default batch "
                  f"{_rms_um(p, on.positions):.1f} µm RMS, vs timing-off batch "
                  f"{_rms_um(p, off.positions):.1f} µm; the two batches "
                  f"{_rms_um(on.positions, off.positions):.1f} µm", flush=True)


if __name__ == "__main__":
    main()
