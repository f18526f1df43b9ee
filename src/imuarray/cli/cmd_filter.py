"""``imuarray filter LOG``: stream a recording (MIMU4444 ``data.bin``,
imuarray MCAP or ROS 2 MCAP) through the streaming EKF whose state holds the
accelerometer positions, and write the motion and the position estimates
over time (``-o out.csv`` or ``-o out.mcap``).

The filter starts from a batch calibration (``--init cal.yaml``: positions,
their covariance, intrinsics and noise levels) or, without one, from the
log's nominal layout with the noise levels given by ``--accel-std`` and
``--gyro-std``; then no gain or bias is removed from the readings, which
suits only an ideal (simulated) array: on real boards, gains off by 0.5 %
during spins of 1000 °/s are errors far above the noise.
"""

from __future__ import annotations

import os

import numpy as np

from imuarray.cli.cmd_boards import add_board_argument, board_from_args

__all__ = ["register", "run"]


def register(subparsers):
    """Add the ``filter`` subcommand to the CLI's subparsers."""
    p = subparsers.add_parser(
        "filter", help="stream a recording through the EKF (motion and sensor positions "
        "over time)", description=__doc__)
    p.add_argument("log", metavar="LOG", help="data.bin, imuarray MCAP or ROS 2 MCAP")
    p.add_argument("-o", "--output", help="write the estimates over time here (.csv or .mcap)")
    p.add_argument("--init", metavar="CAL",
                   help="calibration (.yaml, .yml or .json) to start from")
    p.add_argument("--accel-std", type=float,
                   help="accelerometer noise σ per sample, m/s² (required without --init)")
    p.add_argument("--gyro-std", type=float,
                   help="gyroscope noise σ per sample, rad/s (required without --init)")
    p.add_argument("--position-std", type=float, default=1e-3,
                   help="prior σ of the nominal positions without --init, m (default 1e-3)")
    p.add_argument("--jerk-density", type=float, default=1e5,
                   help="angular jerk spectral density, (rad/s³)²/Hz (default 1e5)")
    p.add_argument("--reference", type=int, default=0,
                   help="IMU index fixed at the origin without --init (default 0)")
    p.add_argument("--decimate", type=int, default=1,
                   help="keep one estimate in N (default 1: every sample)")
    add_board_argument(p, "the board of a CSV or ROS 2 LOG")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args):
    """Execute ``filter``; returns the exit code."""
    from imuarray.cli import UserError, check_paths
    from imuarray.datasets import open_recording, write_estimates_csv, write_estimates_mcap
    from imuarray.fusion import ArrayEKF

    src, out = check_paths(args.log, args.output, force=args.force, suffixes=(".csv", ".mcap"))
    if args.decimate < 1:
        raise UserError(f"--decimate must be >= 1; got {args.decimate}")
    log_ = open_recording(src, board=board_from_args(args))
    if args.init:
        from imuarray.calibration import Calibration

        cal = Calibration.load(args.init)
        if np.shape(cal.positions)[0] != log_.n_accel:
            raise UserError(f"{args.init} calibrates {np.shape(cal.positions)[0]} IMUs but "
                            f"{src} has {log_.n_accel}")
        ekf = ArrayEKF.from_calibration(
            cal, accel_std=args.accel_std, gyro_std=args.gyro_std,
            jerk_density=args.jerk_density)
    else:
        if args.accel_std is None or args.gyro_std is None:
            raise UserError("without --init, give the noise levels: --accel-std (m/s²) and "
                            "--gyro-std (rad/s)")
        ekf = ArrayEKF(log_.board.positions, accel_std=args.accel_std,
                       gyro_std=args.gyro_std, position_std=args.position_std,
                       jerk_density=args.jerk_density, reference=args.reference)
    start = ekf.positions
    res = ekf.run(log_, progress=not args.no_progress, decimate=args.decimate)
    _print_summary(res, start, ekf.reference)
    if out is not None:
        tmp = out.with_name(out.name + ".part")
        if out.suffix.lower() == ".csv":
            write_estimates_csv(res, tmp)
        else:
            write_estimates_mcap(res, tmp, source=src.name)
        os.replace(tmp, out)  # never leave a half-written OUTPUT behind
        print(f"wrote {res.time.size} estimates to {out}")
    return 0


def _print_summary(res, start, reference):
    K = res.final_positions.shape[0]
    moved = np.linalg.norm(res.final_positions - start, axis=1) * 1e3
    sd = np.sqrt(np.trace(res.final_position_cov, axis1=1, axis2=2)) * 1e3
    used = res.dof > 0
    nis = float(np.sum(res.nis[used]) / max(np.sum(res.dof[used]), 1))
    print(f"filtered {res.n_samples} samples ({res.n_skipped} skipped), reference IMU "
          f"{reference}; mean NIS/dof {nis:.2f}; gated accel {int(res.accel_gated.sum())}, "
          f"gyro {int(res.gyro_gated.sum())}")
    if not 0.5 <= nis <= 2.0:
        print(f"warning: mean NIS/dof {nis:.2f} is far from 1: the noise levels, the "
              "jerk density or the intrinsics (--init) do not fit this recording, and the "
              "σ below are not to be trusted")
    print(" IMU     x (mm)     y (mm)     z (mm)   moved (mm)   σ (mm)   gated")
    for k in range(K):
        x, y, z = res.final_positions[k] * 1e3
        print(f"{k:4d} {x:10.3f} {y:10.3f} {z:10.3f} {moved[k]:12.3f} {sd[k]:8.4f} "
              f"{int(res.accel_gated[k]):7d}")
