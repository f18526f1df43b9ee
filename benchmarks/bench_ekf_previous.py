"""The EKF against its previous, covariance-form revision, side by side.

The previous ``fusion/ekf.py`` (commit ``ab97c71``, read with ``git show``
into a temporary module that imports the current shared model) and the
current one filter the same simulated samples of ``bench_ekf.py``'s data in
alternating blocks of 50 steps, BLAS at one thread; prints the median time
per predict + update of each, their ratio, and the largest state difference
at the end in units of the previous filter's σ.

Usage::

    python benchmarks/bench_ekf_previous.py [--imus 32] [--steps 6000]
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_ekf import ACCEL_STD, GYRO_STD, make_data, mimu4444_positions  # noqa: E402

from imuarray.fusion.ekf import ArrayEKF  # noqa: E402

PREVIOUS = "ab97c71"


def previous_filter_class():
    src = subprocess.run(["git", "show", f"{PREVIOUS}:fusion/ekf.py"], cwd=HERE.parent,
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "ekf_previous.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("ekf_previous", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ekf_previous"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.ArrayEKF


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--imus", type=int, default=32)
    ap.add_argument("--steps", type=int, default=6000)
    args = ap.parse_args(argv)
    r = mimu4444_positions()[:args.imus]
    n = args.steps
    _, accel, gyro = make_data(r, args.imus, 1000.0, n)
    filters = {"current": ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD),
               "previous": previous_filter_class()(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD)}
    for f in filters.values():
        f.initialize(accel[0], gyro[0])
    times = {k: [] for k in filters}
    with threadpool_limits(1):
        for start in range(1, n, 50):
            for k, f in filters.items():
                for i in range(start, min(start + 50, n)):
                    t0 = time.perf_counter()
                    f.predict(1e-3)
                    f.update(accel[i], gyro[i])
                    times[k].append(time.perf_counter() - t0)
    med = {k: 1e6 * np.median(v[500:]) for k, v in times.items()}
    gap = np.max(np.abs(filters["current"].x - filters["previous"].x)
                 / np.sqrt(np.diagonal(filters["previous"].P)))
    print(f"{args.imus} accel + {args.imus} gyro triads, 1 kHz: median current "
          f"{med['current']:.1f} µs, previous {med['previous']:.1f} µs, previous / current "
          f"{med['previous'] / med['current']:.2f}; state gap {gap:.1e} σ")
    return 0


if __name__ == "__main__":
    sys.exit(main())
