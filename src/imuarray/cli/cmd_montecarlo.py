"""``imuarray montecarlo``: the accuracy study. Simulates ``--trials``
seeded recordings of a board (seeds ``--seed``, ``--seed`` + 1, ...),
calibrates each and compares the position errors with the Cramér–Rao
bound; on a local process pool (``--workers``) or a Dask cluster
(``--scheduler``), with identical results seed for seed."""

from __future__ import annotations

import errno
import time
from pathlib import Path

import numpy as np

from imuarray.cli.cmd_boards import add_board_argument, board_from_args
from imuarray.cli.cmd_calibrate import add_executor_arguments, executor_from_args

__all__ = ["register", "run", "TRIAL_COLUMNS"]

#: Columns of ``--output``: one row per trial; µm, s.
TRIAL_COLUMNS = ("seed", "converged", "iterations", "error_rms_um", "reported_std_rms_um",
                 "crb_std_rms_um", "seconds", "reason")


def register(subparsers):
    p = subparsers.add_parser("montecarlo", help="accuracy study: seeded simulate-and-calibrate "
                              "runs against the Cramér–Rao bound", description=__doc__)
    p.add_argument("--trials", type=int, default=100, help="number of trials (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first trial (default 0)")
    add_board_argument(p, "simulated layout (default: mimu4444-corners, the 8 corner IMUs)",
                       default="mimu4444-corners")
    p.add_argument("--motion", type=float, default=2.0, help="seconds of motion (default 2)")
    p.add_argument("--rate", type=float, default=100.0, help="sample rate, Hz (default 100)")
    p.add_argument("--model", choices=("positions", "full"), default="positions",
                   help="positions only (perfect intrinsics, no static poses), or positions "
                        "with gains and biases after 20 static poses (default: positions)")
    p.add_argument("--method", choices=("gauss-newton", "alternating"), default="gauss-newton")
    p.add_argument("-o", "--output", metavar="TRIALS.csv", help="write one row per trial here")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    add_executor_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def run(args):
    from imuarray.calibration.fleet import AccuracyTrial, monte_carlo

    if args.trials < 1:
        raise ValueError(f"--trials must be at least 1; got {args.trials}")
    if not (args.motion > 0 and args.rate > 0):
        raise ValueError("--motion and --rate must be positive")
    out = Path(args.output) if args.output else None
    if out is not None:
        if out.exists() and not args.force:
            raise FileExistsError(errno.EEXIST, "output exists", str(out))
        if not (out.parent if str(out.parent) else Path(".")).is_dir():
            raise FileNotFoundError(errno.ENOENT, "no such directory", str(out.parent))
    board = board_from_args(args)
    trial = AccuracyTrial(board, motion=args.motion, model=args.model, method=args.method,
                          rate=args.rate)
    seeds = range(args.seed, args.seed + args.trials)
    t0 = time.perf_counter()
    with executor_from_args(args) as executor:
        results = monte_carlo(trial, seeds, executor=executor, progress=not args.no_progress)
    wall = time.perf_counter() - t0

    ok = [r for r in results if r.converged]
    print(f"accuracy study: {len(results)} trials (seeds {seeds.start}..{seeds.stop - 1}), "
          f"{board.name} ({board.n_accel} IMUs), {args.motion:g} s of motion at {args.rate:g} Hz, "
          f"{args.model} model, {args.method}")
    print(f"converged {len(ok)}/{len(results)}; wall time {wall:.1f} s, median "
          f"{np.median([r.seconds for r in results]):.3f} s per calibration")
    if ok:
        err = np.array([r.error[1:] for r in ok])  # the reference is exact
        crb = np.array([r.crb_std[1:] for r in ok])
        rep = np.array([r.reported_std[1:] for r in ok])
        rmse, bound, reported = _rms(err), _rms(crb), _rms(rep)
        floor = " (a floor: it knows the intrinsics)" if args.model == "full" else ""
        print(f"position error RMS {rmse * 1e6:.2f} µm; CRB σ RMS {bound * 1e6:.2f} µm{floor}; "
              f"ratio {rmse / bound:.3f} (1 = efficient); reported σ RMS {reported * 1e6:.2f} µm")
        print("\n IMU   error RMS (µm)  x      y      z     CRB σ (µm)  x      y      z")
        per_err = np.sqrt(np.mean(np.array([r.error for r in ok]) ** 2, axis=0)) * 1e6
        per_crb = np.sqrt(np.mean(np.array([r.crb_std for r in ok]) ** 2, axis=0)) * 1e6
        for k in range(board.n_accel):
            e, c = per_err[k], per_crb[k]
            mark = "  (reference)" if k == 0 else ""
            print(f"{k:4d}            {e[0]:6.2f} {e[1]:6.2f} {e[2]:6.2f}             "
                  f"{c[0]:6.2f} {c[1]:6.2f} {c[2]:6.2f}{mark}")
    for r in results:
        if r.reason:
            print(f"seed {r.seed}: {r.reason}")
    if out is not None:
        _write_trials(results, out, overwrite=args.force)
        print(f"wrote {out}")
    return 0


def _write_trials(results, path, *, overwrite):
    import csv
    import io

    from imuarray._atomic import atomic_write

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TRIAL_COLUMNS)
    for r in results:
        w.writerow([r.seed, str(r.converged).lower(), r.iterations,
                    repr(_rms(r.error[1:]) * 1e6), repr(_rms(r.reported_std[1:]) * 1e6),
                    repr(_rms(r.crb_std[1:]) * 1e6), repr(r.seconds), r.reason])
    atomic_write(path, buf.getvalue(), overwrite=overwrite)
