"""Benchmark of scale-out: one Monte Carlo study on 1 worker,
2 workers and a 2-worker Dask LocalCluster.

The study: ``--trials`` (default 200) :class:`AccuracyTrial` runs, the 8
corner IMUs of the MIMU4444 board, 2 s of motion at 100 Hz, positions model
(simulate, CRB, calibrate). Executors, each timed ``--repeats`` times in
turn (the best wall time is reported; the machine is shared):

``inline``   :class:`SerialExecutor`, the trials in this process (no pickling)
``pool-1``   ``ProcessPoolExecutor(1)``
``pool-2``   ``ProcessPoolExecutor(2)``
``dask-2``   ``LocalCluster(n_workers=2, threads_per_worker=1, processes=True)``

Pool start-up is inside the wall time of the pools (``monte_carlo`` starts
them); the Dask cluster is started once, outside, and its start-up time is
reported separately. Reported per executor: wall time, speed-up against
``pool-1``, the overhead per task in worker time, ``(workers × wall − Σ
trial time) / trials`` (scheduling, pickling, transfer and idle workers at
the end), and, from ``--noop`` empty tasks, the bare round trip per task.
Every executor's positions are checked bit-identical to ``inline``'s.

Usage::

    python benchmarks/bench_fleet.py                 # 200 trials, ~4 minutes on 2 cores
    python benchmarks/bench_fleet.py --trials 40 --repeats 1 --json fleet.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


class Timed:
    """``trial(seed)`` and the seconds it took inside the worker."""

    def __init__(self, trial):
        self.trial = trial

    def __call__(self, seed):
        t0 = time.perf_counter()
        out = self.trial(seed)
        return out, time.perf_counter() - t0


def noop(seed):
    return seed


def _run(name, make, trial, seeds, noops):
    from imuarray.calibration.fleet import monte_carlo

    with make() as ex:
        t0 = time.perf_counter()
        out = monte_carlo(Timed(trial), seeds, executor=ex)
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        monte_carlo(noop, range(noops), executor=ex)
        noop_wall = time.perf_counter() - t0
    return dict(name=name, wall_s=wall, busy_s=float(sum(t for _, t in out)),
                noop_per_task_ms=noop_wall / noops * 1e3, results=[r for r, _ in out])


class _Pool:
    """A process pool started inside the timing (as monte_carlo's default)."""

    def __init__(self, n):
        self.n = n

    def __enter__(self):
        self.pool = ProcessPoolExecutor(self.n)
        return self.pool

    def __exit__(self, *exc):
        self.pool.shutdown(wait=True)


class _Given:
    def __init__(self, ex):
        self.ex = ex

    def __enter__(self):
        return self.ex

    def __exit__(self, *exc):
        return False


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--noop", type=int, default=500, help="empty tasks for the round trip")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)

    from dask.distributed import Client, LocalCluster

    from imuarray.calibration.fleet import AccuracyTrial, SerialExecutor
    from imuarray.datasets import mimu4444

    trial = AccuracyTrial(mimu4444(corners=True), motion=2.0, model="positions")
    seeds = list(range(args.trials))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    dask_start = time.perf_counter() - t0
    configs = [("inline", 1, lambda: _Given(SerialExecutor())), ("pool-1", 1, lambda: _Pool(1)),
               ("pool-2", 2, lambda: _Pool(2)), ("dask-2", 2, lambda: _Given(client.get_executor()))]
    best = {}
    try:
        for rep in range(args.repeats):
            for name, workers, make in configs:
                r = _run(name, make, trial, seeds, args.noop)
                r["workers"] = workers
                print(f"repeat {rep}: {name:7s} {r['wall_s']:6.1f} s  busy {r['busy_s']:6.1f} s  "
                      f"noop {r['noop_per_task_ms']:.2f} ms/task", flush=True)
                if name not in best or r["wall_s"] < best[name]["wall_s"]:
                    best[name] = r
    finally:
        client.close()
        cluster.close()
    load1 = os.getloadavg()

    ref = best["inline"]["results"]
    identical = {name: all(np.array_equal(a.positions, b.positions)
                           for a, b in zip(ref, r["results"])) for name, r in best.items()}
    base = best["pool-1"]["wall_s"]
    rows = []
    for name, r in best.items():
        over = (r["workers"] * r["wall_s"] - r["busy_s"]) / args.trials * 1e3
        rows.append(dict(executor=name, workers=r["workers"], wall_s=round(r["wall_s"], 2),
                         speedup_vs_pool1=round(base / r["wall_s"], 2),
                         trial_ms=round(r["busy_s"] / args.trials * 1e3, 1),
                         overhead_per_task_ms=round(over, 1),
                         noop_round_trip_ms=round(r["noop_per_task_ms"], 2),
                         identical_to_inline=identical[name]))
    ok = [t for t in best["inline"]["results"] if t.converged]
    err = np.array([t.error[1:] for t in ok])
    crb = np.array([t.crb_std[1:] for t in ok])
    info = dict(trials=args.trials, repeats=args.repeats, cpu_count=os.cpu_count(),
                machine=platform.machine(), python=platform.python_version(),
                dask_cluster_start_s=round(dask_start, 2),
                loadavg_start=[round(x, 2) for x in load0], loadavg_end=[round(x, 2) for x in load1],
                converged=len(ok), rmse_over_crb=round(float(np.sqrt(np.mean(err ** 2)
                                                                       / np.mean(crb ** 2))), 3))
    keys = list(rows[0])
    print("\n| " + " | ".join(keys) + " |\n|" + "---|" * len(keys))
    for row in rows:
        print("| " + " | ".join(str(row[k]) for k in keys) + " |")
    print("\n" + json.dumps(info))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(info=info, rows=rows), f, indent=1)
    return 0 if all(identical.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
