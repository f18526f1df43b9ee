"""``imuarray filter LOG``: stream a recording (MIMU4444 ``data.bin``,
imuarray MCAP or ROS 2 MCAP) through the online self-calibrating filter
and write the motion and the position estimates over time (``-o out.csv``
or ``-o out.mcap``).

With no other argument the filter (``OnlineCalibrator``) starts from the
board's nominal layout, finds the recording's static poses, takes the noise
levels from them and estimates every accelerometer and gyroscope gain and
bias along with the positions. ``--init cal.yaml`` starts from a batch
calibration instead (its positions and their σ as the prior, its intrinsics
as the start); ``--known-intrinsics`` then keeps its intrinsics fixed
(faster, but on real boards the gains differ from run to run by 0.5 %, which
moves positions by tens of µm). A recording without static poses needs
``--accel-std`` and ``--gyro-std`` and is filtered with its intrinsics
taken as ideal (or the calibration's). ``--filter ekf`` runs the
motion-model EKF (``ArrayEKF``) instead.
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
                   help="accelerometer noise σ per sample, m/s² (default: from the static "
                   "poses, or the calibration's)")
    p.add_argument("--gyro-std", type=float,
                   help="gyroscope noise σ per sample, rad/s (default: as --accel-std)")
    p.add_argument("--position-std", type=float, default=1e-3,
                   help="prior σ of the nominal positions without --init, m (default 1e-3)")
    p.add_argument("--jerk-density", type=float, default=1e5,
                   help="--filter ekf: angular jerk spectral density, (rad/s³)²/Hz (default 1e5)")
    p.add_argument("--reference", type=int, default=0,
                   help="IMU index fixed at the origin without --init (default 0)")
    p.add_argument("--filter", choices=("online", "ekf"), default="online",
                   help="online: the self-calibrating filter (default); ekf: the "
                   "motion-model EKF with known intrinsics")
    p.add_argument("--misfit-weights", choices=("auto", "cells", "off"), default="auto",
                   help="online filter: weight each sample by the misfit of its cell of |ω|, "
                        "|ω̇| (cells; the batch's weights, streamed) or not (off); default "
                        "auto: cells, off where the filter runs without the read-out timing")
    p.add_argument("--known-intrinsics", action="store_true",
                   help="with --init: keep the calibration's gains and biases fixed")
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

    src, out = check_paths(args.log, args.output, force=args.force, suffixes=(".csv", ".mcap"))
    if args.decimate < 1:
        raise UserError(f"--decimate must be >= 1; got {args.decimate}")
    log_ = open_recording(src, board=board_from_args(args))
    cal = None
    if args.init:
        from imuarray.calibration import Calibration

        cal = Calibration.load(args.init)
        if np.shape(cal.positions)[0] != log_.n_accel:
            raise UserError(f"{args.init} calibrates {np.shape(cal.positions)[0]} IMUs but "
                            f"{src} has {log_.n_accel}")
    if args.filter == "ekf":
        res, f = _run_ekf(args, log_, cal, UserError)
        _print_summary(res, f[0], f[1])
    else:
        res, f, start = _run_online(args, log_, cal, UserError)
        _print_online_summary(res, f, start)
    if out is not None:
        tmp = out.with_name(out.name + ".part")
        if out.suffix.lower() == ".csv":
            write_estimates_csv(res, tmp)
        else:
            write_estimates_mcap(res, tmp, source=src.name)
        os.replace(tmp, out)  # never leave a half-written OUTPUT behind
        print(f"wrote {res.time.size} estimates to {out}")
    return 0


def _run_online(args, log_, cal, UserError):
    """The self-calibrating filter: static poses found in the recording give
    the noise levels and the intrinsics' prior."""
    from imuarray.datasets import segment_static
    from imuarray.fusion import OnlineCalibrator

    pose = log_.pose if log_.pose is not None else segment_static(log_).pose
    log_ = log_.with_pose(pose)
    n_poses = int(np.unique(np.asarray(pose)[np.asarray(pose) >= 0]).size)
    accel_std, gyro_std = args.accel_std, args.gyro_std
    if n_poses == 0 and cal is not None:
        accel_std = cal.accel_std if accel_std is None else accel_std
        gyro_std = cal.gyro_std if gyro_std is None else gyro_std
    if n_poses == 0 and (accel_std is None or gyro_std is None):
        raise UserError("the recording has no static poses to take the noise levels from: "
                        "give --accel-std (m/s²) and --gyro-std (rad/s), or record the board "
                        "still in a few orientations first")
    intrinsics = "all" if n_poses >= 4 and not args.known_intrinsics else "fixed"
    if intrinsics == "fixed" and cal is None and n_poses < 4:
        print(f"note: {n_poses} static poses (fewer than 4): the gains and biases are taken "
              "as ideal, not estimated")
    if cal is None:
        f = OnlineCalibrator(log_.board.positions, n_gyro=log_.n_gyro, reference=args.reference,
                             position_std=args.position_std, intrinsics=intrinsics,
                             accel_std=accel_std, gyro_std=gyro_std,
                             axis_offsets=getattr(log_.board, "axis_offsets", None),
                             misfit_weights=args.misfit_weights)
    else:
        cov = np.array(cal.position_cov, float)
        cov[cal.reference] = np.eye(3) * 1e-6  # the gauge: not a state
        tm = cal.timing  # its beats hold for the board; its phases are re-acquired
        f = OnlineCalibrator(cal.positions, n_gyro=log_.n_gyro, reference=cal.reference,
                             position_std=cov + 1e-14 * np.eye(3), intrinsics=intrinsics,
                             accel_gain=cal.accel_gain, accel_bias=cal.accel_bias,
                             gyro_gain=cal.gyro_gain, gyro_bias=cal.gyro_bias,
                             accel_std=accel_std, gyro_std=gyro_std,
                             timing_beat=None if tm is None else tm.beat,
                             timing_lag=None if tm is None else tm.lag,
                             axis_offsets=getattr(cal, "axis_offsets", None),
                             misfit_weights=args.misfit_weights)
    start = f.positions
    res = f.run(log_, decimate=args.decimate, progress=not args.no_progress)
    return res, f, start


def _run_ekf(args, log_, cal, UserError):
    from imuarray.fusion import ArrayEKF

    if cal is not None:
        ekf = ArrayEKF.from_calibration(
            cal, accel_std=args.accel_std, gyro_std=args.gyro_std,
            jerk_density=args.jerk_density)
    else:
        if args.accel_std is None or args.gyro_std is None:
            raise UserError("--filter ekf without --init: give the noise levels: --accel-std "
                            "(m/s²) and --gyro-std (rad/s)")
        ekf = ArrayEKF(log_.board.positions, accel_std=args.accel_std,
                       gyro_std=args.gyro_std, position_std=args.position_std,
                       jerk_density=args.jerk_density, reference=args.reference,
                       axis_offsets=getattr(log_.board, "axis_offsets", None))
    start = ekf.positions
    res = ekf.run(log_, progress=not args.no_progress, decimate=args.decimate)
    return res, (start, ekf.reference)


def _print_online_summary(res, f, start):
    K = res.final_positions.shape[0]
    moved = np.linalg.norm(res.final_positions - start, axis=1) * 1e3
    sd = f.position_std() * 1e3
    misfit = f"residuals {np.sqrt(f.white_misfit):.1f}× the static-pose noise"
    if f.misfit_weights == "cells":
        misfit += f", {np.sqrt(res.misfit_scale):.1f}× over the misfit weights"
    print(f"filtered {res.n_samples} samples ({res.n_used} moving samples used, "
          f"{res.n_static_poses} static poses), reference IMU {f.reference}, intrinsics "
          f"{f.intrinsics}; mean NIS/dof {res.mean_nis_dof:.2f}; {misfit}; down-weighted "
          f"{100 * res.downweighted_share:.2f} % of the triads "
          f"({100 * res.nothing_share:.2f} % to nothing)")
    if f.timing_locked:
        print(f"read-out timing: beats {np.array2string(f.readout_beat, precision=3)} Hz, "
              f"accelerometer lag c = {1e3 * f.lag:.3f} ms (readings corrected to each "
              f"sample's instant)")
    elif f.timing != "off":
        print("read-out timing: none found (the readings fit simultaneous sampling)")
    weak = f.not_excited() if res.n_used else [f"r{k}" for k in range(K) if k != f.reference]
    if weak:
        print(f"not yet excited: {', '.join(weak)} — the readings alone do not determine them "
              "to 0.1 mm; their estimate is still the start's. Rotate the board about all "
              "three axes.")
    print(" IMU     x (mm)     y (mm)     z (mm)   moved (mm)   σx (mm)   σy (mm)   σz (mm)")
    for k in range(K):
        x, y, z = res.final_positions[k] * 1e3
        print(f"{k:4d} {x:10.3f} {y:10.3f} {z:10.3f} {moved[k]:12.3f} {sd[k, 0]:9.4f} "
              f"{sd[k, 1]:9.4f} {sd[k, 2]:9.4f}")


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
