"""The ``imuarray`` command line.

Each subcommand lives in its own module ``imuarray.cli.cmd_<name>``
that defines ``register(subparsers)``; the parser it adds sets ``func`` to a
function taking the parsed arguments and returning the exit code. Errors the
user can fix (bad input, an unidentifiable problem, a file that exists) end
the program with exit code 2 and a one-line reason on stderr, never a
traceback. Printing and progress bars belong here, not in the library.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from imuarray.errors import ImuArrayError

#: Subcommand modules, in the order ``imuarray --help`` lists them.
COMMAND_MODULES = [
    "imuarray.cli.cmd_demo",
    "imuarray.cli.cmd_calibrate",
    "imuarray.cli.cmd_convert",
    "imuarray.cli.cmd_filter",
    "imuarray.cli.cmd_montecarlo",
    "imuarray.cli.cmd_fuse",
    "imuarray.cli.cmd_boards",
]


class UserError(Exception):
    """An error whose message is the whole story for the user (exit 2)."""


def check_paths(src, output, *, force, suffixes):
    """The checks every command makes before any work: the input exists,
    the output (if any) does not exist unless ``force``, its directory does,
    it has one of ``suffixes`` and is not the input. Returns (Path, Path or
    None)."""
    import errno
    import os
    from pathlib import Path

    src = Path(src)
    if not src.exists():
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), str(src))
    out = Path(output) if output else None
    if out is not None:
        if out.exists() and not force:
            raise FileExistsError(errno.EEXIST, "output exists", str(out))
        if not out.parent.exists():
            raise FileNotFoundError(errno.ENOENT, "no such directory", str(out.parent))
        if out.suffix.lower() not in suffixes:
            raise UserError(f"{out}: the output must end in {', '.join(suffixes[:-1])}"
                            f"{' or ' if len(suffixes) > 1 else ''}{suffixes[-1]}")
        if out.exists() and out.resolve() == src.resolve():
            raise UserError(f"{out} is also the input; write to another file")
    return src, out


def build_parser():
    parser = argparse.ArgumentParser(
        prog="imuarray",
        description="Self-calibration and fusion of inertial sensor arrays.")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log more (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that subcommand is not part of this build
                continue
            raise
        module.register(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.captureWarnings(True)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("imuarray: interrupted", file=sys.stderr)
        return 130
    except (UserError, ImuArrayError, ValueError, OSError) as exc:
        print(f"imuarray: error: {_one_line(exc)}", file=sys.stderr)
        return 2


def _one_line(exc):
    text = str(exc) or type(exc).__name__
    if isinstance(exc, FileNotFoundError) and exc.filename:
        text = f"no such file: {exc.filename}"
    elif isinstance(exc, FileExistsError) and exc.filename:
        text = f"{exc.filename} exists; pass --force to overwrite it"
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
