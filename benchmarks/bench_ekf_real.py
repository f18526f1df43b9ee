"""The online self-calibrating filter on the five real MIMU4444 runs against
the batch full-model calibration of each run: the acceptance figures of
``OnlineCalibrator`` started from the nominal layout (noise levels from the
recording's static poses, no other argument) and from the next run's
calibration (``--init``).

The batch is the default, timing-aware ``calibrate(log, model="full")``
(per-chip read-out timing estimated); the RMS to the timing-free batch
(``timing="off"``) is printed alongside. The batch with timing takes about a
minute of CPU per run: ``--cache DIR`` keeps each run's two calibrations
there (YAML, outside the repository) and reuses them.

Usage::

    python benchmarks/bench_ekf_real.py [--data ../shared/data/mimu4444] [--runs 1 2 3 4 5]
        [--cache DIR] [--timing auto|off] [--starts nominal init]
        [--axis-offsets FILE [--offsets-form exact|corrected]]

``--axis-offsets FILE``: each start is run twice, without and with every
accelerometer axis's sensing point (``OnlineCalibrator(axis_offsets=)``),
the offsets ``real.delta_mean_um`` of ``benchmarks/study_size_effect.py
--json FILE`` (K, 3, 3) µm. ``--offsets-form corrected`` leaves the
offsets' term out of the motion Jacobian (the readings corrected at each
sample's iterated motion; ``bench_axis_offsets_sim.py``) to compare with
the exact term.

Per run and start: RMS and max distance of the 21 non-reference position
coordinates to the batch, reported σ over the batch σ (median, min, max),
mean NIS/dof, the share of triad updates down-weighted and down-weighted to
nothing (weight < 0.01), the misfit scale κ, the CPU time per moving sample
(the whole run's, acquisition and replay included), whether the read-out
timing locked, the RMS of the online beats' differences to the batch's (their
common shift removed) and the lag ``c``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import platform
import time
from pathlib import Path

import numpy as np

from imuarray.calibration import Calibration, calibrate
from imuarray.datasets import load_mimu4444, segment_static
from imuarray.fusion.online import OnlineCalibrator


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = Path(__file__).resolve().parents[1]
    ap.add_argument("--data", default=os.environ.get("IMUARRAY_MIMU4444",
                                                     here.parent / "shared" / "data" / "mimu4444"))
    ap.add_argument("--runs", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--cache", default=None, help="directory for the batch calibrations")
    ap.add_argument("--timing", default="auto", choices=["auto", "off"],
                    help="the online filter's timing (default auto)")
    ap.add_argument("--starts", nargs="+", default=["nominal", "init"],
                    choices=["nominal", "init"])
    ap.add_argument("--axis-offsets", type=Path, default=None,
                    help="study_size_effect.py's JSON: also run with its five-run mean offsets")
    ap.add_argument("--board-offsets", action="store_true",
                    help="the online filter with the log's board offsets only (the loader's "
                         "measured board; the batch uses them by default)")
    ap.add_argument("--offsets-form", default="exact", choices=["exact", "corrected"])
    ap.add_argument("--misfit-weights", default="auto", choices=["auto", "off", "cells"],
                    help="the online filter's misfit_weights (default auto, the library's)")
    ap.add_argument("--offsets-only", action="store_true",
                    help="with --axis-offsets: only the runs with them")
    ap.add_argument("--json", type=Path, default=None,
                    help="write every run's final positions (m) there")
    a = ap.parse_args(argv)
    variants = [] if a.offsets_only and a.axis_offsets is not None else [None]
    if a.board_offsets:
        variants = ["board"]
    stack = contextlib.ExitStack()
    if a.axis_offsets is not None:
        import json

        variants.append(np.array(json.loads(a.axis_offsets.read_text())["real"]["delta_mean_um"])
                        * 1e-6)
        if a.offsets_form == "corrected":
            from bench_axis_offsets_sim import offset_jacobian_left_out

            stack.enter_context(offset_jacobian_left_out())  # for the whole run
    print(f"machine: {platform.node()}, {os.cpu_count()} cores, {platform.python_version()}; "
          f"load average {os.getloadavg()[0]:.2f}")
    logs, cals, offs = {}, {}, {}
    for n in a.runs:
        lg = load_mimu4444(Path(a.data) / f"exp_{n}" / "data.bin")
        logs[n] = lg.with_pose(segment_static(lg).pose)
        for timing, store in (("auto", cals), ("off", offs)):
            path = None if a.cache is None else Path(a.cache) / f"exp_{n}_{timing}.yaml"
            if path is not None and path.exists():
                store[n] = Calibration.load(path)
            else:
                store[n] = calibrate(logs[n], model="full", timing=timing)
                if path is not None:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    store[n].save(path)
    finals = {}  # (start kind, offsets) -> {run: final positions}
    print("| run | start | offsets | RMS vs batch (µm) | max (µm) | RMS vs timing-off batch (µm) | "
          "σ / batch σ median [min, max] | NIS/dof | down-weighted | to nothing | κ | "
          "ms per moving sample (CPU) | locked | beats vs batch RMS (Hz) | c (ms) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for i, n in enumerate(a.runs):
        other = a.runs[(i + 1) % len(a.runs)]
        starts = [s for s in (("nominal", None), (f"init exp_{other}", other))
                  if s[0].split()[0] in a.starts]
        for (label, init), delta in ((s, d) for s in starts for d in variants):
            lg, cal = logs[n], cals[n]
            if isinstance(delta, str):
                delta = lg.board.axis_offsets
            if init is None:
                f = OnlineCalibrator(lg.board.positions, n_gyro=lg.n_gyro, timing=a.timing,
                                     axis_offsets=delta, misfit_weights=a.misfit_weights)
            else:
                c = cals[init]
                tm = c.timing
                f = OnlineCalibrator(c.positions, n_gyro=lg.n_gyro, position_std=c.position_cov,
                                     accel_gain=c.accel_gain, accel_bias=c.accel_bias,
                                     gyro_gain=c.gyro_gain, gyro_bias=c.gyro_bias, timing=a.timing,
                                     timing_beat=None if tm is None else tm.beat,
                                     timing_lag=None if tm is None else tm.lag,
                                     axis_offsets=delta, misfit_weights=a.misfit_weights)
            t0 = time.process_time()
            res = f.run(lg)
            cpu = time.process_time() - t0
            d = (res.final_positions - cal.positions)[1:].ravel() * 1e6
            d_off = (res.final_positions - offs[n].positions)[1:].ravel() * 1e6
            finals.setdefault((label.split()[0], delta is not None), {})[n] = res.final_positions
            sd = np.sqrt(np.diag(res.final_position_cov.reshape(21, 21)))
            r = sd / np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:].ravel()
            beats, lag = "—", "—"
            if f.timing_locked and cal.timing is not None:
                db = f.readout_beat - cal.timing.beat
                beats = f"{np.sqrt(np.mean((db - db.mean()) ** 2)):.4f} (shift {db.mean():+.4f})"
                lag = f"{1e3 * f.lag:.3f} (batch {1e3 * cal.timing.lag:.3f})"
            form = "—" if delta is None else a.offsets_form
            print(f"| {n} | {label} | {form} | {np.sqrt(np.mean(d ** 2)):.1f} | {np.abs(d).max():.0f} | "
                  f"{np.sqrt(np.mean(d_off ** 2)):.1f} | "
                  f"{np.median(r):.2f} [{r.min():.2f}, {r.max():.2f}] | {res.mean_nis_dof:.2f} | "
                  f"{100 * res.downweighted_share:.2f} % | {100 * res.nothing_share:.2f} % | "
                  f"{res.misfit_scale:.0f} | {1e3 * cpu / max(res.n_used, 1):.2f} | "
                  f"{'yes' if f.timing_locked else 'no'} | {beats} | {lag} |", flush=True)
    summarise(finals, {n: cals[n].positions for n in a.runs}, a.offsets_form)
    if a.json is not None:
        import json

        a.json.write_text(json.dumps({f"{k[0]} {'offsets' if k[1] else 'none'}":
                                      {str(n): p.tolist() for n, p in v.items()}
                                      for k, v in finals.items()}, indent=1))
    print(f"load average at the end {os.getloadavg()[0]:.2f}")


def summarise(finals, batch, form):
    """Run-to-run scatter of the final positions (std over the runs, RMS over
    the 21 non-reference coordinates), the batch's alongside, and the RMS
    over the coordinates of the mean shift that the offsets make."""
    def scatter(P):
        return float(np.sqrt(np.mean(np.std(np.stack(P)[:, 1:], axis=0, ddof=1) ** 2)) * 1e6)

    if len(batch) > 1:
        print(f"run-to-run scatter, RMS over the coordinates: batch {scatter(list(batch.values())):.1f} µm")
    for (start, with_d), v in finals.items():
        if len(v) > 1:
            print(f"  online from {start}, offsets {form if with_d else 'none'}: "
                  f"{scatter(list(v.values())):.1f} µm")
        plain = finals.get((start, False)) if with_d else None
        if plain:
            common = [n for n in v if n in plain]
            d = np.mean([v[n] - plain[n] for n in common], axis=0)[1:]
            print(f"  from {start}: mean shift with the offsets, RMS over the coordinates "
                  f"{np.sqrt(np.mean(d ** 2)) * 1e6:.1f} µm ({len(common)} runs)")


if __name__ == "__main__":
    main()
