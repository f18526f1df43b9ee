"""``imuarray calibrate LOG...``: batch self-calibration of recordings
(MIMU4444 ``data.bin``, imuarray MCAP or ROS 2 MCAP).

One LOG: prints the summary table and, with ``-o``, writes the result as
YAML or JSON. Several LOGs (one per board), or ``--summary``: calibrates
them on a local process pool (``--workers``) or a Dask cluster
(``--scheduler``), writes one result file per board next to the summary CSV
and judges every board against ``--threshold``; a rerun skips the boards
already done."""

from __future__ import annotations

import errno
from contextlib import contextmanager
from pathlib import Path

from imuarray.cli.cmd_boards import add_board_argument, board_from_args

__all__ = ["register", "run", "add_executor_arguments", "executor_from_args"]

def register(subparsers):
    p = subparsers.add_parser("calibrate", help="calibrate the sensor positions (and intrinsics) "
                              "of one recording or of a fleet of boards", description=__doc__)
    p.add_argument("log", metavar="LOG", nargs="+",
                   help="data.bin, imuarray MCAP or ROS 2 MCAP; several: one per board")
    p.add_argument("-o", "--output", help="one LOG: write the calibration here "
                   "(.yaml, .yml or .json)")
    p.add_argument("--summary", metavar="FLEET.csv",
                   help="fleet run: the summary table; every board's result goes next to it "
                        "as <board>.yaml (needed with several LOGs)")
    p.add_argument("--threshold", type=float, metavar="MM",
                   help="a board passes when every IMU is within MM millimetres of its "
                        "nominal position (and the fit converged)")
    p.add_argument("--model", choices=("positions", "full"), default="full",
                   help="positions only, or positions with gains and biases (default: full)")
    p.add_argument("--method", choices=("gauss-newton", "alternating"), default="gauss-newton")
    add_board_argument(p, "nominal layout to report deviations against, and the board of a "
                       "CSV or ROS 2 LOG (default: the log's own)")
    p.add_argument("--reference", type=int, default=0, help="IMU index fixed at the origin")
    p.add_argument("--trim", type=float, metavar="C",
                   help="robust second pass (off by default): leave out the moving "
                        "accelerometer readings whose residual exceeds C times their triad's "
                        "residual RMS on any axis and solve again (C > 1; 2 or 3 on the real "
                        "recordings); one LOG only")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists; fleet "
                   "run: calibrate every board again, replacing its result")
    add_executor_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def add_executor_arguments(parser):
    """``--workers N | --scheduler ADDRESS`` (see :func:`executor_from_args`)."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, metavar="N",
                   help="local worker processes (default: one per core; 1: in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster, e.g. tcp://10.0.0.5:8786 (needs "
                        "pip install 'imuarray[dask]'; recordings must be readable by "
                        "every worker at the same path)")


@contextmanager
def executor_from_args(args):
    """The executor that ``--workers`` / ``--scheduler`` ask for (None: the
    library's default pool), shut down or disconnected at the end."""
    from imuarray.calibration.fleet import SerialExecutor

    if args.scheduler:
        try:
            from dask.distributed import Client
        except ImportError:
            raise ValueError("--scheduler needs dask.distributed; pip install "
                             "'imuarray[dask]'") from None
        try:
            client = Client(args.scheduler, timeout="10s")
        except (OSError, ValueError) as exc:
            raise OSError(f"cannot reach the Dask scheduler {args.scheduler}: {exc}") from None
        try:
            yield client.get_executor()
        finally:
            client.close()
    elif args.workers is None:
        yield None
    elif args.workers < 1:
        raise ValueError(f"--workers must be at least 1; got {args.workers}")
    elif args.workers == 1:
        yield SerialExecutor()
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.workers) as pool:
            yield pool


def run(args):
    if len(args.log) > 1 or args.summary:
        return run_fleet(args)
    if args.workers is not None or args.scheduler:
        raise ValueError("--workers and --scheduler are for a fleet run (several LOGs, or "
                         "--summary FLEET.csv)")
    from imuarray.calibration._trim import check_trim

    check_trim(args.trim)  # a bad --trim is refused before the log is read
    from imuarray.calibration import calibrate
    from imuarray.datasets import open_recording

    threshold = _threshold_m(args)
    from imuarray.cli import check_paths

    src, out = check_paths(args.log[0], args.output, force=args.force,
                           suffixes=(".yaml", ".yml", ".json"))
    board = board_from_args(args)
    log_ = open_recording(src, board=board)
    if board is not None:
        from imuarray.calibration.fleet import with_board

        log_ = with_board(log_, board, f"--board {args.board}")
    cal = calibrate(log_, model=args.model, method=args.method, reference=args.reference,
                    progress=not args.no_progress, trim=args.trim)
    print(cal)
    if args.trim is not None:
        m = cal.metadata
        print(f"\ntrim {args.trim:g}: {m['trimmed_accel_readings']} moving accelerometer readings "
              f"left out, {m['trimmed_samples']} samples dropped")
    passed = True
    if threshold is not None:
        passed = _print_judgement(cal, threshold)
    if out is not None:
        cal.save(out, overwrite=args.force)
        print(f"wrote {out}")
    return 0 if cal.converged and passed is not False else 1


def _threshold_m(args):
    if args.threshold is None:
        return None
    if not args.threshold > 0:
        raise ValueError(f"--threshold must be a positive number of millimetres; "
                         f"got {args.threshold:g}")
    return args.threshold * 1e-3


def _print_judgement(cal, threshold):
    from imuarray.calibration.fleet import judge

    passed, max_dev, worst, reason = judge(cal, threshold)
    verdict = {True: "PASS", False: "FAIL", None: "not judged"}[passed]
    where = "" if max_dev is None else (f": largest deviation from nominal {max_dev * 1e3:.3f} mm "
                                        f"(IMU {worst})")
    print(f"\n{verdict}{where}; threshold {threshold * 1e3:g} mm" + (f"; {reason}" if reason else ""))
    return passed


def run_fleet(args):
    """Several LOGs: :func:`imuarray.calibration.fleet.calibrate_many`."""
    from imuarray.calibration.fleet import calibrate_many

    if args.output:
        raise ValueError("-o/--output is for one LOG; with several, every board's result goes "
                         "next to --summary FLEET.csv")
    if not args.summary:
        raise ValueError("several LOGs need --summary FLEET.csv (every board's result is "
                         "written next to it)")
    summary = Path(args.summary)
    if summary.suffix.lower() != ".csv":
        raise ValueError(f"{summary}: the summary must end in .csv")
    out_dir = summary.parent if str(summary.parent) else Path(".")
    if not out_dir.is_dir():
        raise FileNotFoundError(errno.ENOENT, "no such directory", str(out_dir))
    board = board_from_args(args)
    threshold = _threshold_m(args)
    with executor_from_args(args) as executor:
        rows = calibrate_many(args.log, output_dir=out_dir, summary=summary.name,
                              executor=executor, threshold=threshold, board=board,
                              overwrite=args.force, progress=not args.no_progress,
                              model=args.model, method=args.method, reference=args.reference,
                              trim=args.trim)
    width = max(len(r.board) for r in rows)
    print(f"{'board':<{width}}  {'status':<13} {'pass':<4}  {'max dev mm':>10} {'IMU':>4}  "
          f"{'accel rms m/s²':>14}  reason")
    for r in rows:
        verdict = "" if r.passed is None else ("pass" if r.passed else "FAIL")
        dev = "" if r.max_deviation is None else f"{r.max_deviation * 1e3:10.3f}"
        imu = "" if r.worst_imu is None else str(r.worst_imu)
        rms = "" if r.residual_rms_accel is None else f"{r.residual_rms_accel:14.4f}"
        status = r.status + (" (earlier)" if r.reused else "")
        print(f"{r.board:<{width}}  {status:<13} {verdict:<4}  {dev:>10} {imu:>4}  {rms:>14}  "
              f"{r.reason}")
    n_ok = sum(r.status == "ok" for r in rows)
    n_fail = sum(r.status == "failed" for r in rows)
    n_pass = sum(r.passed is True for r in rows)
    judged = f", {n_pass} passed {threshold * 1e3:g} mm" if threshold is not None else ""
    print(f"\n{len(rows)} boards: {n_ok} calibrated, {n_fail} failed"
          f"{judged}; wrote {summary}")
    good = all(r.status == "ok" and r.passed is not False for r in rows)
    return 0 if good else 1
