"""The real board's per-axis sensing points as board data: measure them over
the five shared MIMU4444 runs, and check on each run, calibrated with the
*other* runs' offsets (leave one out), what the default
``calibrate(log, model="full")`` gives.

1. **Per run, round 1**: ``calibrate(log, model="full", axis_offsets="off",
   weights="off")`` and :func:`imuarray.calibration.axis_points.estimate_axis_offsets`
   (one Gauss–Newton step in the offsets, every sample's timed motion
   eliminated).
2. **Round 2** (``--rounds 2``, the default): from a base (the mean of round 1
   over a set of runs), each run calibrated with the base removed and the
   offsets' increment fitted again (the one-step fit finds only part of an
   offset: the increments of round 2 are 80–140 µm on the bottom triads'
   along-axis offsets). For the leave-one-out check the base of run ``j``
   is the mean over the other runs only, and so are its round-2 fits: no
   number that run ``j``'s positions use comes from run ``j``.
3. **The board's offsets**: the mean over all runs and, as σ, the std of the
   mean (:func:`~imuarray.calibration.axis_points.board_axis_offsets`);
   ``--board-out`` writes them into a board file.
4. **Leave one out**: every run calibrated by the default ``calibrate``
   with its board carrying the other runs' offsets and σ; the run-to-run
   scatter (std over the runs of each of the 21 coordinates relative to the
   reference triad: median, RMS, max), σ, the systematic σ the offsets'
   uncertainty adds (``metadata["axis_offset_position_std_m"]``), and the
   scatter those predict: the leave-one-out offsets differ between runs by
   ``1/(runs − 1)`` of the runs' spread, so the prediction per coordinate
   is ``√(σ² + (σ_sys / √(runs − 1))²)``. Variants: without the offsets
   (``axis_offsets="off"``), without the misfit weights (``weights="off"``),
   neither (the calibration without either). The CPU time of the default
   and of ``axis_offsets="off", weights="off"`` side by side.

Usage (from the repository root; about 12 minutes on the 2-core development
machine)::

    OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/bench_axis_offsets_real.py \\
        --json axis_offsets.json --board-out mimu4444-corners-measured.yaml
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _fit(log_, base):
    """One run's offsets: calibrated with ``base`` removed (None: none), the
    increment fitted; the total."""
    from imuarray.calibration import calibrate
    from imuarray.calibration.axis_points import estimate_axis_offsets

    cal = calibrate(log_, model="full", axis_offsets="off" if base is None else base,
                    weights="off")
    return estimate_axis_offsets(log_, cal, offsets=base)


def measure(logs, rounds):
    """Round-1 fits of every run, and the round-``rounds`` fits from the
    mean of every set of runs that leaves one out (and of all runs)."""
    from imuarray.calibration.axis_points import board_axis_offsets

    n = len(logs)
    first = []
    for j, lg in enumerate(logs):
        t0 = time.perf_counter()
        first.append(_fit(lg, None))
        print(f"round 1, run {j + 1}: removes {first[-1].removed_share:.1%} of the "
              f"accelerometer cost, {time.perf_counter() - t0:.0f} s", flush=True)
    D1 = np.stack([f.offsets for f in first])
    sets = {"all": list(range(n)), **{j: [k for k in range(n) if k != j] for j in range(n)}}
    fits = {key: {k: first[k] for k in members} for key, members in sets.items()}
    for r in range(2, rounds + 1):
        for key, members in sets.items():
            base = board_axis_offsets([fits[key][k] for k in members])[0]
            for k in members:
                t0 = time.perf_counter()
                fits[key][k] = _fit(logs[k], base)
                print(f"round {r}, set {key}, run {k + 1}: "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)
    boards = {key: board_axis_offsets([fits[key][k] for k in members])
              for key, members in sets.items()}
    return D1, fits, boards


def leave_one_out(logs, boards):
    """Every run calibrated by the default with its board carrying the other
    runs' offsets (and the variants); positions, σ, systematic σ, CPU s."""
    from imuarray.calibration import calibrate

    variants = {"default": {}, "no weights": {"weights": "off"},
                "no offsets": {"axis_offsets": "off"},
                "neither": {"axis_offsets": "off", "weights": "off"}}
    res = {v: [] for v in variants}
    for j, lg in enumerate(logs):
        d, sd = boards[j]
        lgj = lg.with_board(lg.board.with_axis_offsets(d, sd))
        for v, kw in variants.items():
            t0 = time.process_time()
            c = calibrate(lgj, model="full", **kw)
            sys_ = c.metadata.get("axis_offset_position_std_m")
            res[v].append((c.positions, c.position_std,
                           np.zeros_like(c.positions) if sys_ is None else np.asarray(sys_),
                           time.process_time() - t0))
        print(f"leave one out, run {j + 1}: " + ", ".join(
            f"{v} {res[v][-1][3]:.1f} s CPU" for v in variants), flush=True)
    return res


def summarise(res):
    from bench_timing_real import scatter

    out = {}
    P0 = np.stack([r[0] for r in res["neither"]])
    for v, rows in res.items():
        P, S, Y = (np.stack([r[i] for r in rows]) for i in range(3))
        sc = {k: x for k, x in scatter(P, S).items()}
        d = (P - P[:, :1]) - (P0 - P0[:, :1])
        sc["common_shift_um"] = float(np.sqrt(np.mean(d.mean(axis=0)[1:] ** 2)) * 1e6)
        sc["systematic_sigma_median_um"] = float(np.median(Y[:, 1:]) * 1e6)
        sc["systematic_sigma_max_um"] = float(Y[:, 1:].max() * 1e6)
        if Y.any():
            sd = np.asarray(sc["per_coordinate_um"]) * 1e-6
            pred = np.sqrt(np.mean(S[:, 1:] ** 2 + Y[:, 1:] ** 2 / (len(P) - 1), axis=0)).ravel()
            sc["predicted_scatter_rms_um"] = float(np.sqrt(np.mean(pred ** 2)) * 1e6)
            sc["scatter_over_predicted_median"] = float(np.median(sd / pred))
        sc["cpu_median_s"] = float(np.median([r[3] for r in rows]))
        out[v] = sc
        print(f"{v:10s} scatter median {sc['median_um']:.1f} / RMS {sc['rms_um']:.1f} / max "
              f"{sc['max_um']:.1f} µm; σ median {sc['sigma_median_um']:.1f} µm, σ/scatter "
              f"{sc['sigma_over_scatter_median']:.2f} / {sc['sigma_over_scatter_rms']:.2f}, "
              f"{sc['within_2x']}/21 within 2×; systematic σ median "
              f"{sc['systematic_sigma_median_um']:.1f} µm; shift {sc['common_shift_um']:.1f} µm; "
              f"CPU {sc['cpu_median_s']:.1f} s"
              + (f"; scatter / predicted {sc['scatter_over_predicted_median']:.2f}"
                 if "scatter_over_predicted_median" in sc else ""), flush=True)
    t = np.array([r[3] for r in res["default"]]) / np.array([r[3] for r in res["neither"]])
    out["cpu_ratio_default_over_neither"] = {"median": float(np.median(t)),
                                             "range": [float(t.min()), float(t.max())]}
    print(f"CPU default / neither: median {np.median(t):.2f} ({t.min():.2f}–{t.max():.2f})")
    return out


def simulated(seeds, duration, along=5e-4):
    """The hand-held preset with the bottom triads' x and y axes ``along`` m
    further along their own axis: RMS error of the 21 coordinates against
    the truth, the default calibration with the true offsets and without,
    with and without the weights, and σ."""
    import dataclasses

    from imuarray.calibration import calibrate
    from imuarray.calibration.solvers import truth_in_gauge
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    board = mimu4444(corners=True)
    d = np.zeros((board.n_accel, 3, 3))
    d[1::2, 0, 0] = d[1::2, 1, 1] = along
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), axis_offsets=d)
    out = []
    for seed in seeds:
        lg = regime.simulate(board, duration=duration, seed=seed)
        tr = lg.truth
        g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
        true = g.r[1:] - g.r[:1]
        row = {"seed": seed}
        for w in ("auto", "off"):
            for name, off in (("offsets", d), ("no offsets", "off")):
                c = calibrate(lg, model="full", axis_offsets=off, weights=w)
                err = (c.positions[1:] - c.positions[:1]) - true
                row[f"{name}, weights {w}"] = {
                    "error_rms_um": float(np.sqrt(np.mean(err ** 2)) * 1e6),
                    "sigma_rms_um": float(np.sqrt(np.mean(c.position_std[1:] ** 2)) * 1e6)}
        out.append(row)
        print("simulated", json.dumps(row), flush=True)
    return out


def main():
    from imuarray.datasets import load_mimu4444

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--board-out", type=Path,
                    help="write the board (8 corner IMUs) with the offsets over all runs")
    ap.add_argument("--boards-from", type=Path,
                    help="take the boards of each leave-one-out set from an earlier --json "
                         "and only calibrate")
    ap.add_argument("--sim-seeds", type=int, nargs="*", default=[],
                    help="instead: the simulator's hand-held preset with offsets, these seeds")
    ap.add_argument("--duration", type=float, default=90.0, help="simulated seconds")
    a = ap.parse_args()
    if a.sim_seeds:
        res = simulated(a.sim_seeds, a.duration)
        if a.json:
            a.json.write_text(json.dumps(res, indent=1))
        return
    if not DATA.is_dir():
        raise SystemExit(f"no real data at {DATA}: set IMUARRAY_MIMU4444")
    out = {"machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}",
           "load_start": os.getloadavg()[0], "rounds": a.rounds}
    logs = [load_mimu4444(DATA / f"exp_{r}" / "data.bin") for r in a.runs]
    # the logs' own board without offsets: what is measured here
    logs = [lg.with_board(lg.board.with_axis_offsets(None)) for lg in logs]
    if a.boards_from:
        saved = json.loads(a.boards_from.read_text())
        boards = {(k if k == "all" else int(k)): (np.asarray(v[0]) * 1e-6, np.asarray(v[1]) * 1e-6)
                  for k, v in saved["boards_um"].items()}
        out["boards_from"] = str(a.boards_from)
        out["leave_one_out"] = summarise(leave_one_out(logs, boards))
        out["load_end"] = os.getloadavg()[0]
        if a.json:
            a.json.write_text(json.dumps(out, indent=1))
        return
    D1, fits, boards = measure(logs, a.rounds)
    out["boards_um"] = {str(k): ((v[0] * 1e6).tolist(), (v[1] * 1e6).tolist())
                        for k, v in boards.items()}
    d, sd = boards["all"]
    out["round1_offsets_um"] = (D1 * 1e6).round(1).tolist()
    out["offsets_um"] = (np.stack([fits["all"][k].offsets for k in range(len(logs))])
                         * 1e6).round(1).tolist()
    out["board_offsets_um"], out["board_offset_std_um"] = ((d * 1e6).round(1).tolist(),
                                                           (sd * 1e6).round(1).tolist())
    np.set_printoptions(precision=0, suppress=True, linewidth=150)
    print("board offsets, µm [triad][board axis][xyz]\n", d * 1e6, "\nσ\n", sd * 1e6)
    if a.board_out:
        b = logs[0].board.with_axis_offsets(d, sd)
        b.save(a.board_out, overwrite=True)
        print(f"wrote {a.board_out}")
    out["leave_one_out"] = summarise(leave_one_out(logs, boards))
    out["load_end"] = os.getloadavg()[0]
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
