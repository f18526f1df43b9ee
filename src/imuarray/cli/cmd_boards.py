"""``imuarray boards [NAME_OR_FILE]``: the built-in boards, or one board's
layout; ``--save FILE.yaml`` writes it as a board file to start a custom
array from.

Every command that takes a board accepts ``--board NAME_OR_FILE``: a
built-in name (listed by ``imuarray boards``) or a board description file
(YAML, see :mod:`imuarray.datasets.board_file`)."""

from __future__ import annotations

__all__ = ["register", "run", "add_board_argument", "board_from_args"]


def add_board_argument(parser, help_text, **kwargs):
    """``--board NAME_OR_FILE`` on a subcommand's parser."""
    parser.add_argument("--board", metavar="NAME_OR_FILE", help=help_text + " (a built-in "
                        "name, see imuarray boards, or a board file .yaml)", **kwargs)


def board_from_args(args):
    """The Board ``--board`` names, or None without it."""
    from imuarray.datasets.board_file import resolve_board

    return None if args.board is None else resolve_board(args.board)


def register(subparsers):
    p = subparsers.add_parser("boards", help="list the built-in boards, show a board, or "
                              "write one as a board file", description=__doc__)
    p.add_argument("board", metavar="NAME_OR_FILE", nargs="?",
                   help="show this board's IMUs (a built-in name or a board file)")
    p.add_argument("--save", metavar="FILE.yaml", help="write the board as a board file")
    p.add_argument("--force", action="store_true", help="overwrite FILE.yaml if it exists")
    p.set_defaults(func=run)


def run(args):
    import numpy as np

    from imuarray.datasets.board_file import BUILTIN_BOARDS, builtin_board, resolve_board

    if args.board is None:
        if args.save:
            raise ValueError("--save needs the board to write: imuarray boards NAME --save FILE")
        print(f"{'name':<27} {'IMUs':>4} {'gyros':>5}  extent (mm)        axis sensing points")
        for name in BUILTIN_BOARDS:
            b = builtin_board(name)
            ext = (b.positions.max(axis=0) - b.positions.min(axis=0)) * 1e3
            points = "measured" if b.has_axis_offsets else "one per IMU"
            print(f"{name:<27} {b.n_accel:>4} {b.n_gyro:>5}  "
                  f"{ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f}     {points}")
        print("\nimuarray boards NAME --save my_board.yaml writes one as a file to edit")
        return 0
    board = resolve_board(args.board)
    print(f"{board.name}: {board.n_accel} IMUs, {board.n_gyro} gyroscopes")
    print(f"{'IMU':>4} {'name':<12} {'x (mm)':>8} {'y (mm)':>8} {'z (mm)':>8}  gyro  rostopic")
    for k in range(board.n_accel):
        spec = None if board.imus is None else board.imus[k]
        x, y, z = board.positions[k] * 1e3
        gyros = ",".join(str(g) for g in np.flatnonzero(board.gyro_imu == k)) or "-"
        print(f"{k:>4} {spec.name if spec else '':<12} {x:8.3f} {y:8.3f} {z:8.3f}  "
              f"{gyros:>4}  {(spec.rostopic or '') if spec else ''}")
    if board.has_axis_offsets:
        print("\nper-axis sensing points, mm from the IMU's position (board frame), "
              "each axis along its own direction:")
        print(f"{'IMU':>4} {'x axis':>8} {'y axis':>8} {'z axis':>8}   largest |δ| (mm)   σ up to (mm)")
        for k in range(board.n_accel):
            d = board.axis_offsets[k] * 1e3
            sd = ("" if board.axis_offset_std is None
                  else f"{board.axis_offset_std[k].max() * 1e3:.3f}")
            print(f"{k:>4} {d[0, 0]:8.3f} {d[1, 1]:8.3f} {d[2, 2]:8.3f}   "
                  f"{np.linalg.norm(d, axis=1).max():16.3f}   {sd:>12}")
    if args.save:
        path = board.save(args.save, overwrite=args.force)
        print(f"wrote {path}")
    return 0
