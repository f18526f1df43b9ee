"""When the online filter's read-out timing locks: on the real MIMU4444 runs
and on the simulator's hand-held regime, the default
:class:`~imuarray.fusion.online.OnlineCalibrator` from the nominal layout is
run up to its lock, and the report gives the lock's time, the moving and
fast (``|ω̇| > 200 rad/s²``) samples buffered, the span of the middle 80 %
of the fast ones (10th to 90th percentile of their times),
and where the rule without the span (400 fast samples or 4000 moving)
would have locked (where that is earlier, the span changed the result).

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/study_online_lock.py \\
        [--runs 1 2 3 4 5] [--seeds 0 1 2 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
from pathlib import Path

import imuarray.fusion._online_timed as online_timed
from imuarray.datasets import load_mimu4444, mimu4444, segment_static
from imuarray.datasets.simulator import Regime
from imuarray.fusion.online import OnlineCalibrator


class _Locked(Exception):
    pass


class _Probe(OnlineCalibrator):
    """The default filter, stopped at its lock; where the rule without the
    span would have locked first, that point is kept too."""

    def _timing_update(self, ya, yg, t, av, gv):
        if self._t_state not in ("acquire", "warmup"):
            return super()._timing_update(ya, yg, t, av, gv)
        n_move = 1 + sum(1 for e in self._t_buf if e[0] == "move")
        times = list(self._t_fast_times)
        out = super()._timing_update(ya, yg, t, av, gv)
        if self._t_state not in ("acquire", "warmup"):
            times.append(t)  # the fast sample that locked (unless 4000 moving samples did)
            raise _Locked(dict(time=t, moving=n_move, fast=len(times) - 1,
                               span=online_timed.fast_span(times),
                               without_span=getattr(self, "_probe_first", None)))
        n_fast = len(self._t_fast_times)
        if n_fast >= online_timed.ACQUIRE_FAST and not hasattr(self, "_probe_first"):
            self._probe_first = (f"{t:.1f} s, {n_fast} fast, middle 80 % over "
                                 f"{online_timed.fast_span(self._t_fast_times):.1f} s")
        return out


def _lock(log_):
    f = _Probe(log_.board.positions, n_gyro=log_.n_gyro,
               axis_offsets=getattr(log_.board, "axis_offsets", None))
    try:
        f.run(log_)
    except _Locked as e:
        return e.args[0]
    return None


def _row(name, r):
    if r is None:
        return f"| {name} | no lock | | | | |"
    return (f"| {name} | {r['time']:.1f} | {r['moving']} | {r['fast']} | {r['span']:.1f} | "
            f"{r['without_span'] or 'the same sample'} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3])
    ap.add_argument("--data", default=os.environ.get("IMUARRAY_MIMU4444",
                                                     "../shared/data/mimu4444"))
    a = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    print("| record | lock at (s) | moving buffered | fast | middle 80 % of the fast (s) | "
          "the rule without the span would lock at |")
    print("|---|---|---|---|---|---|")
    for k in a.runs:
        path = Path(a.data) / f"exp_{k}" / "data.bin"
        if not path.exists():
            print(f"| exp_{k} | absent ({path}) | | | | |")
            continue
        lg = load_mimu4444(path)
        print(_row(f"exp_{k}", _lock(lg.with_pose(segment_static(lg).pose))), flush=True)
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12)
    for seed in a.seeds:
        lg = regime.simulate(mimu4444(corners=True), duration=60.0, seed=seed)
        print(_row(f"hand-held seed {seed}", _lock(lg)), flush=True)


if __name__ == "__main__":
    main()
