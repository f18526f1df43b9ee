"""``imuarray convert INPUT OUTPUT``: between MIMU4444 ``data.bin``, imuarray
MCAP and ROS 2 MCAP (one ``sensor_msgs/msg/Imu`` topic per IMU).

The input kind is recognised from the file's first bytes and, for MCAP,
its schemas; the output kind is ``--to`` (default ``mcap``).
"""

from __future__ import annotations

import errno
import logging
import os
from pathlib import Path

from imuarray.cli.cmd_boards import add_board_argument, board_from_args
from imuarray.datasets import open_recording, write_mcap, write_ros2_mcap

log = logging.getLogger(__name__)

__all__ = ["register", "run"]


def register(subparsers):
    """Add the ``convert`` subcommand to the CLI's subparsers."""
    p = subparsers.add_parser(
        "convert", help="convert a recording (data.bin, MCAP, ROS 2 MCAP) to MCAP or ROS 2 MCAP",
        description="Convert between MIMU4444 data.bin, imuarray MCAP and ROS 2 MCAP (one "
                    "sensor_msgs/msg/Imu topic per IMU). The input kind is recognised from "
                    "the file itself; the output kind is --to (default mcap).")
    p.add_argument("input", metavar="INPUT", help="data.bin, imuarray MCAP or ROS 2 MCAP")
    p.add_argument("output", metavar="OUTPUT", help="file to write")
    p.add_argument("--to", choices=("mcap", "ros2"), default="mcap",
                   help="output form: imuarray MCAP (default) or ROS 2 sensor_msgs/msg/Imu")
    p.add_argument("--topics", default=None,
                   help="ROS 2 input: comma-separated topics, IMU 0 first "
                        "(default: the stored order, else all Imu topics by name)")
    add_board_argument(p, "the board of a CSV or ROS 2 INPUT")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.set_defaults(func=run)


def run(args):
    """Execute ``convert``; returns the exit code."""
    src, dst = Path(args.input), Path(args.output)
    if not src.exists():
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(src))
    if dst.exists() and not args.force:
        raise FileExistsError(errno.EEXIST, "output exists", str(dst))
    if not dst.parent.is_dir():  # say so now, not after reading the whole input
        raise FileNotFoundError(errno.ENOENT, "no such directory", str(dst.parent))
    if dst.exists() and src.resolve() == dst.resolve():
        raise ValueError(f"{dst} is also the input; write to another file")
    topics = args.topics.split(",") if args.topics else None
    array_log = open_recording(src, topics=topics, board=board_from_args(args))
    tmp = dst.with_name(dst.name + ".part")
    if args.to == "ros2":
        write_ros2_mcap(array_log, tmp)
    else:
        write_mcap(array_log, tmp)
    os.replace(tmp, dst)  # never leave a half-written OUTPUT behind
    print(f"wrote {array_log.n_samples} samples of {array_log.n_accel} IMUs "
          f"({array_log.board.name}) to {dst} [{args.to}]")
    return 0
