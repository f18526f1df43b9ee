"""``imuarray fuse LOG --init cal.yaml -o fused.mcap``: the calibrated array
as one better IMU. Writes, per sample, the array's estimate of the angular
velocity ω, the angular acceleration ω̇ and the specific force at a point
(the reference IMU, or ``--point x,y,z`` in m on the board), each with its
covariance:

- ``.mcap`` with ``--to ros2`` (default): ``sensor_msgs/msg/Imu`` on
  ``--topic`` (default ``/imu/data``), covariances filled in, for
  ``ros2 bag play`` and any ROS 2 consumer (ω̇ has no field there);
- ``.mcap`` with ``--to mcap``: imuarray's ``/imuarray/fused`` topic with ω̇,
  JSON with its schema embedded (plots in generic MCAP viewers);
- ``.csv``: one row per sample.

By default every sample is estimated on its own (maximum likelihood, no
motion model); ``--filter`` runs the streaming filter instead. A calibration
with read-out timing has the readings brought to each frame's instant first
(the log's own reading instants where it has them, else every chip's
sawtooth estimated again on this recording); ``--timing off`` fuses them as
recorded."""

from __future__ import annotations

import argparse
import os

import numpy as np

from imuarray.cli.cmd_boards import add_board_argument, board_from_args

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser("fuse", help="the calibrated array as one IMU: ω, ω̇ and "
                              "specific force with covariances (ROS 2 MCAP, MCAP or CSV)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", metavar="LOG", help="data.bin, imuarray MCAP, ROS 2 MCAP or CSV")
    p.add_argument("--init", metavar="CAL", required=True,
                   help="calibration (.yaml, .yml or .json) of this board")
    p.add_argument("-o", "--output", required=True, help="write here (.mcap or .csv)")
    p.add_argument("--to", choices=("ros2", "mcap"), default="ros2",
                   help=".mcap output: ROS 2 sensor_msgs/msg/Imu (default) or imuarray's "
                        "topic with ω̇")
    p.add_argument("--point", metavar="X,Y,Z",
                   help="where to give the specific force, m, board frame (default: the "
                        "reference IMU)")
    p.add_argument("--filter", action="store_true",
                   help="the streaming filter instead of the per-sample estimate")
    p.add_argument("--timing", choices=("auto", "off"), default="auto",
                   help="read-out timing of a calibration that has it: readings brought to "
                        "each frame's instant (auto, default) or as recorded (off)")
    p.add_argument("--topic", help="output topic (default /imu/data for ROS 2, "
                   "/imuarray/fused for imuarray MCAP)")
    p.add_argument("--frame-id", default="board", help="header.frame_id (default board)")
    add_board_argument(p, "the board of a CSV or ROS 2 LOG")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.set_defaults(func=run)


def _point(text):
    from imuarray.cli import UserError

    try:
        p = np.array([float(v) for v in text.split(",")])
    except ValueError:
        p = np.zeros(0)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise UserError(f"--point must be three numbers in m, x,y,z; got {text!r}")
    return p


def run(args):
    """Execute ``fuse``; returns the exit code."""
    from imuarray.calibration import Calibration, fuse
    from imuarray.cli import check_paths
    from imuarray.datasets import open_recording
    from imuarray.datasets.fused_io import (FUSED_TOPIC, ROS2_TOPIC, write_fused_csv,
                                            write_fused_mcap, write_fused_ros2)

    src, out = check_paths(args.log, args.output, force=args.force, suffixes=(".mcap", ".csv"))
    point = None if args.point is None else _point(args.point)
    cal = Calibration.load(args.init)
    log_ = open_recording(src, board=board_from_args(args))
    method = "ekf" if args.filter else "ml"
    if cal.timing is not None and args.timing == "auto":
        import sys

        print("bringing the readings to each frame's instant with the calibration's read-out "
              "timing (the sawtooth is estimated on this recording; about a minute for 10 "
              "minutes of 8 IMUs) ...", file=sys.stderr, flush=True)
    fused = fuse(log_, cal, point=point, method=method, timing=args.timing)
    meta = {"method": method, "calibration": str(args.init), "board": log_.board.name,
            "timing": args.timing if cal.timing is not None else "none"}
    tmp = out.with_name(out.name + ".part")
    if out.suffix.lower() == ".csv":
        _, count = write_fused_csv(fused, tmp)
        kind = "CSV"
    elif args.to == "ros2":
        topic = args.topic or ROS2_TOPIC
        _, count = write_fused_ros2(fused, tmp, topic=topic, frame_id=args.frame_id,
                                    source=src.name, metadata=meta)
        kind = f"ROS 2 sensor_msgs/msg/Imu on {topic}"
    else:
        topic = args.topic or FUSED_TOPIC
        _, count = write_fused_mcap(fused, tmp, topic=topic, frame_id=args.frame_id,
                                    source=src.name, metadata=meta)
        kind = f"imuarray.FusedImu on {topic}"
    os.replace(tmp, out)  # never leave a half-written OUTPUT behind
    ok = fused.valid
    sd_w = np.sqrt(np.trace(fused.omega_cov[ok], axis1=1, axis2=2) / 3)
    sd_f = np.sqrt(np.trace(fused.specific_force_cov[ok], axis1=1, axis2=2) / 3)
    p = (fused.point + log_.board.positions[cal.reference]) * 1e3
    print(f"fused {ok.sum()} of {fused.n_samples} samples of {log_.board.name} "
          f"({'filter' if args.filter else 'per-sample ML'}); point "
          f"[{p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}] mm on the board")
    if ok.any():
        print(f"median σ per axis: ω {np.rad2deg(np.median(sd_w)):.4f} °/s, specific force "
              f"{np.median(sd_f) * 1e3:.2f} mm/s²")
    print(f"wrote {count} {'rows' if kind == 'CSV' else 'messages'} to {out} [{kind}]")
    return 0
