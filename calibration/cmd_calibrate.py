"""``imuarray calibrate LOG``: batch self-calibration of one recording
(MIMU4444 ``data.bin``, imuarray MCAP or ROS 2 MCAP); prints the summary
table and, with ``-o``, writes the result as YAML or JSON."""

from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = ["register", "run"]

BOARDS = ("mimu4444", "mimu4444-corners")


def register(subparsers):
    p = subparsers.add_parser("calibrate", help="calibrate the sensor positions (and intrinsics) "
                              "of one recording", description=__doc__)
    p.add_argument("log", metavar="LOG", help="data.bin, imuarray MCAP or ROS 2 MCAP")
    p.add_argument("-o", "--output", help="write the calibration here (.yaml, .yml or .json)")
    p.add_argument("--model", choices=("positions", "full"), default="full",
                   help="positions only, or positions with gains and biases (default: full)")
    p.add_argument("--method", choices=("gauss-newton", "alternating"), default="gauss-newton")
    p.add_argument("--board", choices=BOARDS,
                   help="nominal layout to report deviations against (default: the log's own)")
    p.add_argument("--reference", type=int, default=0, help="IMU index fixed at the origin")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args):
    from imuarray.calibration import calibrate
    from imuarray.calibration.cmd_convert import read_any

    src = Path(args.log)
    if not src.exists():
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(src))
    out = Path(args.output) if args.output else None
    if out is not None:
        if out.exists() and not args.force:
            raise FileExistsError(errno.EEXIST, "output exists", str(out))
        if not out.parent.exists():
            raise FileNotFoundError(errno.ENOENT, "no such directory", str(out.parent))
        if out.suffix.lower() not in (".yaml", ".yml", ".json"):
            raise ValueError(f"{out}: the output must end in .yaml, .yml or .json")
    log_ = read_any(src)
    if args.board:
        log_ = _with_board(log_, args.board)
    cal = calibrate(log_, model=args.model, method=args.method, reference=args.reference,
                    progress=not args.no_progress)
    print(cal)
    if out is not None:
        cal.save(out, overwrite=args.force)
        print(f"wrote {out}")
    return 0 if cal.converged else 1


def _with_board(log_, name):
    from imuarray.datasets import ArrayLog, mimu4444

    board = mimu4444(corners=name == "mimu4444-corners")
    if board.n_accel != log_.n_accel or board.n_gyro != log_.n_gyro:
        raise ValueError(f"--board {name} has {board.n_accel} IMUs but the log has {log_.n_accel}")
    return ArrayLog(log_.time, log_.accel, log_.gyro, board=board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid, pose=log_.pose, truth=log_.truth,
                    metadata=log_.metadata)
