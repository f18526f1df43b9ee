"""CSV recordings of an array: one row per sample frame.

Column convention (comma-separated, one header row; lines starting with
``#`` are comments)::

    time, <imu0>_ax, <imu0>_ay, <imu0>_az, <imu0>_gx, <imu0>_gy, <imu0>_gz, <imu1>_ax, ...
    [, <imu0>_dt, <imu1>_dt, ...]

- ``time``: the sample time in s (``[ms]``, ``[us]`` or ``[ns]`` after the
  name say otherwise), strictly increasing;
- then, IMU by IMU in the board's order, the accelerometer ``ax ay az``
  and, for an IMU that has a gyroscope, ``gx gy gz``. Any prefix names the
  IMU (:func:`write_csv` writes the board's IMU names); the suffixes are
  checked, so a shifted or missing column is refused instead of misread.
- Units: a column name may end in its unit in brackets, ``imu0_ax[g]``,
  ``imu0_gx[deg/s]``. Accelerometers take ``m/s^2`` (also ``m/s2``,
  ``m/s²``) or ``g`` (9.80665 m/s²); gyroscopes ``rad/s`` or ``deg/s``
  (also ``°/s``, ``dps``). All accelerometer columns share one unit, as do
  all gyroscope columns. Without a unit in the header the ``accel_unit`` /
  ``gyro_unit`` arguments apply (default SI), and readings that look like
  g or °/s are warned about as :class:`~imuarray.datasets.ArrayLog` does.
- An empty cell (or ``nan``) means missing: the whole triad is masked in
  that sample.
- Readings are in the board frame, or each IMU's own axes with
  ``frame="sensor"`` (rotated into the board frame by the board's
  ``C_board_*``).
- Optionally, after all the reading columns, one column per IMU in the
  board's order, ``<imu>_dt``: the instant that IMU's readings of the frame
  were taken minus ``time`` (``ArrayLog.reading_time − time``, as field 9
  of the imuarray MCAP frames), in s unless a unit in brackets says
  otherwise (``[ms]``, ``[us]``, ``[ns]``; one unit for all of them).
  :func:`write_csv` writes them, as integer ``[ns]``, for logs that carry
  reading instants and only for those; an empty cell means the frame's
  time. A file without these columns reads with ``reading_time = None``.
  In ns the offsets come back exactly to the nanosecond, for frame times
  within 2**23 s (97 days) of zero, where float64 seconds still resolve a
  nanosecond (ROS 2 epoch stamps, ≈ 1.7e9 s, resolve 0.24 µs).

The board is not in the file: :func:`read_csv` takes it (e.g. from a board
file, :meth:`Board.load <imuarray.datasets.Board.load>`). Pose labels and
truth are not stored.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

from imuarray.datasets._layout import gyro_of_imu
from imuarray.datasets.board import Board
from imuarray.datasets.log import ArrayLog
from imuarray.errors import FormatError

__all__ = ["read_csv", "write_csv", "csv_columns", "ACCEL_UNITS", "GYRO_UNITS", "TIME_UNITS"]

#: Accelerometer unit names -> factor to m/s².
ACCEL_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": 9.80665}
#: Gyroscope unit names -> factor to rad/s.
GYRO_UNITS = {"rad/s": 1.0, "deg/s": np.pi / 180.0, "°/s": np.pi / 180.0,
              "dps": np.pi / 180.0}
#: Time unit names -> factor to s.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9}

_UNIT = re.compile(r"^\s*(.*?)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


def _gyro_of_imu(board):
    return gyro_of_imu(board, "the CSV convention has one gx gy gz per IMU")


def _names(board):
    return ([s.name for s in board.imus] if board.imus is not None
            else [f"imu{k}" for k in range(board.n_accel)])


def csv_columns(board, *, reading_times=False):
    """The column suffixes the convention expects for ``board`` (without
    units): ``["time", "ax", "ay", "az", "gx", ...]``, and the IMU each
    reading column belongs to (-1 for time).

    Parameters
    ----------
    board : Board
    reading_times : bool, keyword-only
        With the reading-instant columns ``dt`` (one per IMU, after all the
        readings).

    Examples
    --------
    >>> from imuarray.datasets import Board
    >>> csv_columns(Board.from_positions([[0.0, 0, 0]]))[0]
    ['time', 'ax', 'ay', 'az', 'gx', 'gy', 'gz']
    >>> csv_columns(Board.from_positions([[0.0, 0, 0], [0.01, 0, 0]]), reading_times=True)[0][-2:]
    ['dt', 'dt']
    """
    g_of = _gyro_of_imu(board)
    cols, owner = ["time"], [-1]
    for k in range(board.n_accel):
        axes = ["ax", "ay", "az"] + (["gx", "gy", "gz"] if g_of[k] >= 0 else [])
        cols += axes
        owner += [k] * len(axes)
    if reading_times:
        cols += ["dt"] * board.n_accel
        owner += list(range(board.n_accel))
    return cols, owner


def _offset_unit(units, source):
    """The one unit of the reading-instant columns and its factor to s."""
    given = sorted(set(u or "s" for u in units))
    if len(given) > 1:
        raise FormatError(f"{source}: the reading-instant columns (*_dt) declare different "
                          f"units {given}; give them all one unit, e.g. [ns]")
    unit = given[0] if given else "s"
    if unit not in TIME_UNITS:
        raise FormatError(f"{source}: unknown reading-instant unit {unit!r}; use one of "
                          f"{', '.join(TIME_UNITS)}")
    return unit, TIME_UNITS[unit]


def _declared(units, kind, table, option, source):
    """The one unit of a kind of column (header or option) and its factor."""
    given = sorted(set(u for u in units if u is not None))
    missing = any(u is None for u in units)
    if len(given) > 1 or (given and missing):
        raise FormatError(f"{source}: {kind} columns declare different units "
                          f"{given + (['none'] if missing else [])}; give every {kind} column "
                          f"the same unit, or none and pass {kind}_unit=")
    unit = given[0] if given else None
    if unit is not None and option is not None and unit != option:
        raise ValueError(f"{source}: the header says {kind} in {unit} but {kind}_unit="
                         f"{option!r}; drop the option or fix the header")
    unit = unit or option
    if unit is None:
        return None, 1.0
    if unit not in table:
        raise FormatError(f"{source}: unknown {kind} unit {unit!r}; use one of "
                          f"{', '.join(table)}")
    return unit, table[unit]


def read_csv(path, board, *, accel_unit=None, gyro_unit=None, frame="board"):
    """Read a CSV recording (see the module docstring) into an ArrayLog.

    Parameters
    ----------
    path : str or os.PathLike
    board : Board
        The array the file was recorded on; at most one gyroscope per IMU.
    accel_unit : {"m/s^2", "g"}, optional, keyword-only
        Unit of the accelerometer columns when the header does not say
        (default m/s²); refused if the header says otherwise.
    gyro_unit : {"rad/s", "deg/s"}, optional, keyword-only
        The same for the gyroscope columns (default rad/s).
    frame : {"board", "sensor"}, keyword-only
        Frame of the readings in the file.

    Returns
    -------
    ArrayLog
        SI units, board frame; ``metadata["csv"]`` records the source and
        the units read. ``reading_time`` (n, K), s, from the ``dt``
        columns; None in a file without them.

    Raises
    ------
    FormatError
        Columns that do not follow the convention for this board (named),
        unknown units, cells that are not numbers.

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import Board
    >>> path = os.path.join(tempfile.mkdtemp(), "two.csv")
    >>> _ = open(path, "w").write(
    ...     "time,a_ax[g],a_ay[g],a_az[g],a_gx[deg/s],a_gy[deg/s],a_gz[deg/s],b_ax[g],b_ay[g],"
    ...     "b_az[g],b_gx[deg/s],b_gy[deg/s],b_gz[deg/s]\\n"
    ...     "0.00,0,0,1,0,0,90,0,0,1,0,0,90\\n"
    ...     "0.01,0,0,1,0,0,90,,,,0,0,90\\n")
    >>> log = read_csv(path, Board.from_positions([[0.0, 0, 0], [0.01, 0, 0]]))
    >>> log.accel[0, 0].tolist(), round(float(log.gyro[0, 0, 2]), 6)
    ([0.0, 0.0, 9.80665], 1.570796)
    >>> log.accel_valid.tolist()
    [[True, True], [True, False]]
    """
    if not isinstance(board, Board):
        raise ValueError(f"read_csv needs the Board the file was recorded on; got "
                         f"{type(board).__name__} (e.g. Board.load('board.yaml'))")
    if frame not in ("board", "sensor"):
        raise ValueError(f"frame must be 'board' or 'sensor'; got {frame!r}")
    path = Path(os.fspath(path))
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a CSV text file (not UTF-8)") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise FormatError(f"{path}: no header row; the first row names the columns "
                          f"(time, then ax ay az gx gy gz per IMU)")
    header = [c for c in lines[0].split(",")]
    parsed = [_UNIT.match(c).groups() for c in header]
    names = [n for n, _ in parsed]
    units = [u if u else None for _, u in parsed]
    expected, owner = csv_columns(board)
    has_rt = len(names) == len(expected) + board.n_accel
    if has_rt:
        expected, owner = csv_columns(board, reading_times=True)
    if len(names) != len(expected):
        raise FormatError(
            f"{path}: {len(names)} columns for a board of {board.n_accel} IMUs and "
            f"{board.n_gyro} gyroscopes, which needs {len(expected)} (time, then ax ay az "
            f"and, with a gyroscope, gx gy gz per IMU), or {len(expected) + board.n_accel} "
            f"with a reading-instant column dt per IMU after them")
    for c, (name, want, k) in enumerate(zip(names, expected, owner)):
        if not name.lower().endswith(want):
            where = "" if k < 0 else f" (IMU {k})"
            raise FormatError(f"{path}: column {c + 1} is {header[c].strip()!r} where the "
                              f"convention has *{want}{where}; columns: time, then ax ay az "
                              f"gx gy gz per IMU in the board's order (then dt per IMU)")
    is_a = np.array([e.startswith("a") for e in expected])
    is_g = np.array([e.startswith("g") for e in expected])
    a_unit, a_scale = _declared([u for u, m in zip(units, is_a) if m], "accel", ACCEL_UNITS,
                                accel_unit, path)
    g_unit, g_scale = _declared([u for u, m in zip(units, is_g) if m], "gyro", GYRO_UNITS,
                                gyro_unit, path)
    is_dt = np.array([e == "dt" for e in expected])
    dt_unit, dt_scale = _offset_unit([u for u, m in zip(units, is_dt) if m], path) \
        if has_rt else (None, 1.0)
    t_unit = units[0] or "s"
    if t_unit not in TIME_UNITS:
        raise FormatError(f"{path}: unknown time unit {t_unit!r}; use one of "
                          f"{', '.join(TIME_UNITS)}")

    body = "\n".join(lines[1:])
    # an empty cell is a missing reading: make it a NaN that loadtxt parses
    body = re.sub(r"(?:(?<=,)|^)[ \t]*(?=,|$)", "nan", body, flags=re.M)
    try:
        table = np.loadtxt(io.StringIO(body), delimiter=",", dtype=float, ndmin=2)
    except ValueError as exc:
        raise FormatError(f"{path}: a cell is not a number ({exc}); cells hold numbers or "
                          f"nothing (missing)") from None
    if table.size == 0:
        table = np.zeros((0, len(expected)))
    n = table.shape[0]
    g_of = _gyro_of_imu(board)
    a_cols = np.flatnonzero(is_a).reshape(board.n_accel, 3)
    accel = table[:, a_cols] * a_scale
    gyro = np.full((n, board.n_gyro, 3), np.nan)
    g_cols = np.flatnonzero(is_g).reshape(-1, 3)
    has_g = np.flatnonzero(g_of >= 0)
    gyro[:, g_of[has_g]] = table[:, g_cols] * g_scale
    if frame == "sensor":
        accel = np.einsum("kij,nkj->nki", board.C_board_accel, accel)
        gyro = np.einsum("kij,nkj->nki", board.C_board_gyro, gyro)
    accel_valid = np.isfinite(accel).all(axis=-1)
    gyro_valid = np.isfinite(gyro).all(axis=-1)
    metadata = {"csv": {"source": str(path), "accel_unit": a_unit or "m/s^2 (not declared)",
                        "gyro_unit": g_unit or "rad/s (not declared)", "frame": frame}}
    time = table[:, 0] * TIME_UNITS[t_unit]
    reading_time = None
    if has_rt:
        metadata["csv"]["reading_offset_unit"] = dt_unit
        offset = table[:, is_dt]
        # an empty cell: the reading at its frame's time
        reading_time = time[:, None] + np.where(np.isfinite(offset), offset, 0.0) * dt_scale
    return ArrayLog(time, accel, gyro, board=board, accel_valid=accel_valid,
                    gyro_valid=gyro_valid, metadata=metadata, reading_time=reading_time)


def write_csv(log, path, *, accel_unit="m/s^2", gyro_unit="rad/s", frame="board"):
    """Write an array log as CSV in the convention of :func:`read_csv`.

    Numbers are written with 17 significant digits, so :func:`read_csv`
    gives back every reading bit for bit (in SI units; other units round
    once in the conversion); invalid readings become empty cells. A log
    with reading instants (``log.reading_time``) gets a ``<imu>_dt[ns]``
    column per IMU after the readings: each reading instant minus the
    frame's time, rounded to the nanosecond.

    Parameters
    ----------
    log : ArrayLog
        At most one gyroscope per IMU.
    path : str or os.PathLike
        Overwritten if it exists.
    accel_unit, gyro_unit : str, keyword-only
        Units to write in (declared in the header).
    frame : {"board", "sensor"}, keyword-only

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import os, tempfile
    >>> from imuarray.datasets import mimu4444, simulate
    >>> log = simulate(mimu4444(corners=True), duration=0.2, rate=50.0, seed=0, n_poses=0)
    >>> path = write_csv(log, os.path.join(tempfile.mkdtemp(), "log.csv"))
    >>> back = read_csv(path, log.board)
    >>> bool((back.accel == log.accel).all() and (back.time == log.time).all())
    True
    """
    if not isinstance(log, ArrayLog):
        raise ValueError(f"write_csv needs an ArrayLog; got {type(log).__name__}")
    if frame not in ("board", "sensor"):
        raise ValueError(f"frame must be 'board' or 'sensor'; got {frame!r}")
    for unit, table, kind in ((accel_unit, ACCEL_UNITS, "accel"), (gyro_unit, GYRO_UNITS, "gyro")):
        if unit not in table:
            raise ValueError(f"{kind}_unit must be one of {', '.join(table)}; got {unit!r}")
    board = log.board
    g_of = _gyro_of_imu(board)
    accel, gyro = log.accel, log.gyro
    if frame == "sensor":
        accel = np.einsum("kji,nkj->nki", board.C_board_accel, accel)
        gyro = np.einsum("kji,nkj->nki", board.C_board_gyro, gyro)
    accel = np.where(log.accel_valid[..., None], accel, np.nan) / ACCEL_UNITS[accel_unit]
    gyro = np.where(log.gyro_valid[..., None], gyro, np.nan) / GYRO_UNITS[gyro_unit]
    names = [re.sub(r"[,\[\]\s]+", "_", n) for n in _names(board)]
    header, blocks = ["time[s]"], [log.time[:, None]]
    for k in range(board.n_accel):
        header += [f"{names[k]}_a{c}[{accel_unit}]" for c in "xyz"]
        blocks.append(accel[:, k])
        if g_of[k] >= 0:
            header += [f"{names[k]}_g{c}[{gyro_unit}]" for c in "xyz"]
            blocks.append(gyro[:, g_of[k]])
    table = np.concatenate(blocks, axis=1)
    fmt = ["%.17g"] * table.shape[1]
    note = ""
    if log.reading_time is not None:
        # each IMU's reading instant less the frame's time, integer ns: the
        # difference of two floats this close is exact, so only its rounding
        # to the ns is lost
        header += [f"{names[k]}_dt[ns]" for k in range(board.n_accel)]
        offset_ns = np.round((log.reading_time - log.time[:, None]) * 1e9)
        table = np.concatenate([table, offset_ns], axis=1)
        fmt += ["%d"] * board.n_accel
        note = "; *_dt: each IMU's reading instant minus time"
    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", fmt=fmt)
    body = re.sub(r"(?:(?<=,)|^)nan(?=,|$)", "", buf.getvalue(), flags=re.M)
    path = Path(os.fspath(path))
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(f"# imuarray CSV: board {board.name}, {board.n_accel} IMUs, frame {frame}"
                f"{note}\n")
        f.write(",".join(header) + "\n")
        f.write(body)
    return path
