"""The calibration of a fleet of boards, one recording each, on any
:class:`concurrent.futures.Executor` (see :mod:`.executors`): one result
file per board and a summary table, rewritten as boards finish.

On a cluster the recordings given to :func:`calibrate_many` must be
readable at the same paths from every worker; the result files and the
summary are written by the calling process only. :func:`monte_carlo`,
:class:`AccuracyTrial`, :class:`TrialResult` (:mod:`.montecarlo`) and
:class:`SerialExecutor` (:mod:`.executors`) are importable from here too.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import logging
import math
import os
import re
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from imuarray._atomic import atomic_write
from imuarray.calibration.calibrate import calibrate
from imuarray.fusion._threads import one_blas_thread
from imuarray.calibration.executors import (SerialExecutor, drive,
                                            executor_for, progress_bar, failure_reason)
from imuarray.calibration.montecarlo import AccuracyTrial, TrialResult, monte_carlo
from imuarray.calibration.problem import GRAVITY
from imuarray.calibration.result import Calibration

if TYPE_CHECKING:
    from imuarray.datasets import Board

log = logging.getLogger(__name__)

__all__ = ["monte_carlo", "calibrate_many", "BoardResult", "SUMMARY_COLUMNS", "AccuracyTrial",
           "TrialResult", "SerialExecutor", "judge", "board_names", "write_summary"]

#: Columns of the fleet summary CSV, in order. Numbers in SI units (the
#: suffix names the unit), ``pass`` is ``pass``/``fail`` or empty (no
#: threshold, or no nominal layout to judge against).
SUMMARY_COLUMNS = ("board", "status", "pass", "max_deviation_m", "worst_imu",
                   "residual_rms_accel_m_s2", "residual_rms_gyro_rad_s", "converged",
                   "iterations", "reused", "reason", "result", "log")


@dataclass(frozen=True)
class BoardResult:
    """One row of the fleet summary (see :data:`SUMMARY_COLUMNS`).

    Attributes
    ----------
    board : str
        The board's name: the recording's file stem, with as many parent
        folders as make it unique among the recordings (``exp_1_data``).
    log : str
        The recording, absolute path.
    result : str
        The result file (``<output_dir>/<board>.yaml``), or empty.
    status : {"ok", "not converged", "failed", "pending"}
        ``pending``: not finished when the summary was written (an
        interrupted run).
    passed : bool or None
        Converged and every IMU within ``threshold`` of its nominal
        position; None when not judged (no threshold, no nominal layout, or
        pending).
    max_deviation : float or None
        Largest ``|positions[k] − nominal_positions[k]|`` over the IMUs, m.
    worst_imu : int or None
        The IMU where it is.
    residual_rms_accel : float or None
        RMS of the accelerometer residuals over every triad, m/s².
    residual_rms_gyro : float or None
        RMS of the gyroscope residuals over every triad, rad/s.
    converged : bool or None
    iterations : int or None
    reused : bool
        The result file was there from an earlier run and was not redone.
    reason : str
        Why the board failed or did not pass; empty otherwise.
    """

    board: str
    log: str
    result: str = ""
    status: str = "pending"
    passed: bool | None = None
    max_deviation: float | None = None
    worst_imu: int | None = None
    residual_rms_accel: float | None = None
    residual_rms_gyro: float | None = None
    converged: bool | None = None
    iterations: int | None = None
    reused: bool = False
    reason: str = ""

    def csv_row(self):
        """The row as strings, in :data:`SUMMARY_COLUMNS` order."""
        def num(v):
            return "" if v is None else repr(float(v))

        def opt(v):
            return "" if v is None else str(v).lower() if isinstance(v, bool) else str(v)

        return [self.board, self.status,
                "" if self.passed is None else ("pass" if self.passed else "fail"),
                num(self.max_deviation), opt(self.worst_imu), num(self.residual_rms_accel),
                num(self.residual_rms_gyro), opt(self.converged), opt(self.iterations),
                opt(self.reused), self.reason, self.result, self.log]


def judge(cal, threshold):
    """Deviation from nominal and pass/fail of one calibration.

    Parameters
    ----------
    cal : Calibration
    threshold : float or None
        Largest allowed distance of any IMU from its nominal position, m.

    Returns
    -------
    passed : bool or None
        None when not judged (no threshold or no nominal layout).
    max_deviation : float or None
        m.
    worst_imu : int or None
    reason : str
        Why it did not pass, else empty.
    """
    dev = cal.deviation
    max_dev = worst = None
    if dev is not None:
        norm = np.linalg.norm(dev, axis=1)
        worst = int(np.argmax(norm))
        max_dev = float(norm[worst])
    if not cal.converged:
        return False, max_dev, worst, f"not converged after {cal.iterations} iterations"
    if threshold is None:
        return None, max_dev, worst, ""
    if max_dev is None:
        return None, None, None, "no nominal layout to judge against"
    if max_dev > threshold:
        return False, max_dev, worst, (f"IMU {worst} is {max_dev * 1e3:.3f} mm from its nominal "
                                       f"position (threshold {threshold * 1e3:g} mm)")
    return True, max_dev, worst, ""


def _row(name, path, result, cal, threshold, *, reused):
    passed, max_dev, worst, reason = judge(cal, threshold)
    rms = lambda a: float(np.sqrt(np.mean(np.square(a))))  # noqa: E731 - over the triads
    return BoardResult(name, path, result, "ok" if cal.converged else "not converged", passed,
                       max_dev, worst, rms(cal.residual_rms_accel), rms(cal.residual_rms_gyro),
                       cal.converged, cal.iterations, reused, reason)


class _Failure:
    """What a worker returns instead of raising (the exception itself may
    not pickle)."""

    def __init__(self, reason):
        self.reason = reason


def with_board(log_, board, what):
    """``log_`` with another nominal layout ``board`` of as many IMUs;
    ``what`` names the board in the error (e.g. ``"--board mimu4444"``)."""
    from imuarray.datasets import ArrayLog

    if board.n_accel != log_.n_accel or board.n_gyro != log_.n_gyro:
        raise ValueError(f"{what} has {board.n_accel} IMUs but the log has {log_.n_accel}")
    return ArrayLog(log_.time, log_.accel, log_.gyro, board=board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid, pose=log_.pose, truth=log_.truth,
                    metadata=log_.metadata, accel_axis_valid=log_.accel_axis_valid,
                    gyro_axis_valid=log_.gyro_axis_valid, reading_time=log_.reading_time)


def _calibrate_board(path, board, calibrate_args):
    """The worker's part: read, calibrate; a Calibration or a _Failure."""
    from imuarray.datasets import open_recording

    with one_blas_thread():
        try:
            log_ = open_recording(path, board=board)
            if board is not None:
                log_ = with_board(log_, board, f"board {board.name!r}")
            return calibrate(log_, **calibrate_args)
        except Exception as exc:  # recorded in the summary; the other boards go on
            return _Failure(failure_reason(exc))


def board_names(paths):
    """A unique file-name-safe name per recording: the file stem, with as
    many parent folders (joined by ``_``) as it takes to tell them apart.

    Examples
    --------
    >>> board_names(["runs/exp_1/data.bin", "runs/exp_2/data.bin", "SN7.mcap"])
    ['exp_1_data', 'exp_2_data', 'SN7']
    """
    parts = [Path(os.path.abspath(p)).with_suffix("").parts for p in paths]
    depth = [1] * len(parts)
    while True:
        names = [re.sub(r"[^\w.-]+", "_", "_".join(q[-k:])).strip("_") or "board"
                 for q, k in zip(parts, depth)]
        count = Counter(names)
        grow = [i for i, n in enumerate(names) if count[n] > 1 and depth[i] < len(parts[i])]
        if not grow:
            break
        for i in grow:
            depth[i] += 1
    if len(count) < len(names):
        raise ValueError(f"recordings {[p for p, n in zip(paths, names) if count[n] > 1]} "
                         f"give the same board name; rename one")
    return names


def _reusable(result, log_path, args):
    """The earlier result, if it is this recording's with the same model,
    method, reference and trim; None to redo it. Raises if the file belongs to
    another recording (it is not ours to overwrite)."""
    try:
        cal = Calibration.load(result)
    except (OSError, ValueError) as exc:
        log.warning("%s does not load (%s); calibrating again", result, failure_reason(exc))
        return None
    source = cal.metadata.get("log")
    if source is not None and source != log_path:
        raise FileExistsError(f"{result} holds the result of {source}, not of {log_path}; "
                              f"use another output directory")
    for key in ("model", "method", "reference"):
        if getattr(cal, key) != args[key]:
            log.warning("%s was made with %s=%r, not %r; calibrating again", result, key,
                        getattr(cal, key), args[key])
            return None
    trim = cal.metadata.get("trim")  # recorded only when trimming was on
    if trim != args["trim"]:
        log.warning("%s was made with trim=%r, not %r; calibrating again", result, trim,
                    args["trim"])
        return None
    return cal


def write_summary(rows, path):
    """Write the fleet summary CSV atomically (a reader sees the old table or
    the new one, never half of one).

    Parameters
    ----------
    rows : sequence of BoardResult
    path : str or os.PathLike
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    writer.writerows(r.csv_row() for r in rows)
    atomic_write(Path(path), buf.getvalue(), overwrite=True)


def calibrate_many(paths: Sequence[str | os.PathLike], *, output_dir: str | os.PathLike,
                   executor: Executor | None = None, threshold: float | None = None,
                   summary: str = "summary.csv", board: Board | None = None,
                   overwrite: bool = False, progress: bool = False,
                   model: str = "positions", method: str = "gauss-newton", reference: int = 0,
                   initial: np.ndarray | None = None,
                   accel_std: float | np.ndarray | None = None,
                   gyro_std: float | np.ndarray | None = None, max_iter: int | None = None,
                   tol: float = 1e-10, gravity: float = GRAVITY, covariance: str = "sandwich",
                   segment_seconds: float = 0.5, excitation_threshold: float = 1e-3,
                   workers: int = 1, trim: float | None = None) -> list[BoardResult]:
    """Calibrate one recording per board; one result file per board and a
    summary table.

    Every board gets ``<output_dir>/<name>.yaml`` (see :func:`board_names`;
    written atomically by :meth:`Calibration.save`, with the recording's path
    in ``metadata["log"]``) and a row in ``<output_dir>/<summary>``. A board
    that fails (unreadable file, unidentifiable motion, a worker that died)
    gets ``status=failed`` and the reason; the others go on. A second run
    with the same recordings and output directory reuses every result file
    that loads and was made with the same model, method and reference, and
    redoes the rest: rerun after an interruption or a fix.

    The summary is rewritten (atomically) as boards finish, at most once a
    second and when the run ends, also by an exception or Ctrl-C: it always
    lists every board, ``pending`` for those not finished, and no board is
    ``ok`` in it whose result file is not complete.

    Parameters
    ----------
    paths : sequence of str or os.PathLike
        Recordings (MIMU4444 ``data.bin``, imuarray MCAP or ROS 2 MCAP), one
        per board; readable from every worker.
    output_dir : str or os.PathLike, keyword-only
        Existing directory for the result files and the summary.
    executor : concurrent.futures.Executor, keyword-only, optional
        Default: a local process pool with one worker per core.
    threshold : float, keyword-only, optional
        A board passes when it converged and every IMU is within this
        distance of its nominal position, m. None: not judged.
    summary : str, keyword-only
        File name of the summary CSV inside ``output_dir``.
    board : imuarray.datasets.Board, keyword-only, optional
        Nominal layout to judge against, for every recording (default: each
        log's own).
    overwrite : bool, keyword-only
        Redo every board, replacing its result file.
    progress : bool, keyword-only
        A progress bar over the boards on stderr.
    model, method, reference, initial, accel_std, gyro_std, max_iter, tol, gravity, covariance, segment_seconds, excitation_threshold, trim
        Passed to :func:`.calibrate.calibrate` for every board; see there.
        The per-iteration progress bar of ``calibrate`` is off in a fleet run.
    workers : int, keyword-only
        Threads of each board's calibration; default 1 (the boards already
        run in parallel).

    Returns
    -------
    list of BoardResult
        In the order of ``paths``.

    Raises
    ------
    ValueError
        A recording given twice, or a bad threshold.
    FileNotFoundError
        ``output_dir`` does not exist.

    Examples
    --------
    >>> import tempfile, os
    >>> from imuarray.datasets import mimu4444, simulate, write_mcap
    >>> d = tempfile.mkdtemp()
    >>> for seed in (1, 2):
    ...     _ = write_mcap(simulate(mimu4444(corners=True), duration=3.0, rate=100.0, seed=seed,
    ...                             n_poses=0), os.path.join(d, f"SN{seed}.mcap"))
    >>> rows = calibrate_many([os.path.join(d, "SN1.mcap"), os.path.join(d, "SN2.mcap"),
    ...                        os.path.join(d, "SN3.mcap")], output_dir=d,
    ...                       executor=SerialExecutor(), threshold=5e-3)
    >>> [(r.board, r.status, r.passed) for r in rows]
    [('SN1', 'ok', True), ('SN2', 'ok', True), ('SN3', 'failed', False)]
    >>> sorted(f for f in os.listdir(d) if not f.endswith(".mcap"))
    ['SN1.yaml', 'SN2.yaml', 'summary.csv']
    """
    args = dict(model=model, method=method, reference=reference, initial=initial,
                accel_std=accel_std, gyro_std=gyro_std, max_iter=max_iter, tol=tol,
                gravity=gravity, covariance=covariance, segment_seconds=segment_seconds,
                excitation_threshold=excitation_threshold, workers=workers, trim=trim)
    if threshold is not None and not (math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a positive distance in metres; got {threshold!r}")
    out = Path(output_dir)
    if not out.is_dir():
        raise FileNotFoundError(2, f"output directory {str(out)!r} does not exist; create it "
                                f"first", str(out))
    logs = [os.path.abspath(p) for p in paths]
    seen = {}
    for i, p in enumerate(logs):
        if p in seen:
            raise ValueError(f"recording {p} is given twice (positions {seen[p]} and {i})")
        seen[p] = i
    names = board_names(logs)
    summary_path = out / summary
    rows = [BoardResult(n, p, str(out / f"{n}.yaml")) for n, p in zip(names, logs)]

    todo = []
    for i, row in enumerate(rows):
        if not overwrite and os.path.exists(row.result):
            try:
                cal = _reusable(row.result, row.log, args)
            except FileExistsError as exc:
                rows[i] = dataclasses.replace(row, result="", status="failed", passed=False,
                                              reason=failure_reason(exc))
                continue
            if cal is not None:
                rows[i] = _row(row.board, row.log, row.result, cal, threshold, reused=True)
                continue
        todo.append(i)
    log.info("calibrate_many: %d boards, %d from earlier results, %d to calibrate",
             len(rows), len(rows) - len(todo), len(todo))

    last_write = [0.0]

    def flush(force=False):
        now = time.monotonic()
        if force or now - last_write[0] >= 1.0:
            write_summary(rows, summary_path)
            last_write[0] = now

    def handle(j, future):
        i = todo[j]
        row = rows[i]
        try:
            got = future.result()
        except Exception as exc:  # the worker itself died, or the task could not be sent
            got = _Failure(failure_reason(exc))
        if isinstance(got, Calibration):
            cal = dataclasses.replace(got, metadata={**got.metadata, "log": row.log})
            try:
                cal.save(row.result, overwrite=True)
            except (OSError, ValueError) as exc:
                got = _Failure(f"could not write the result: {failure_reason(exc)}")
            else:
                rows[i] = _row(row.board, row.log, row.result, cal, threshold, reused=False)
        if isinstance(got, _Failure):
            rows[i] = dataclasses.replace(row, result="", status="failed", passed=False,
                                          reason=got.reason)
            log.warning("board %s (%s) failed: %s", row.board, row.log, got.reason)
        bar.update(1)
        flush()

    with progress_bar(progress, len(rows), "calibrate", "board") as bar:
        bar.update(len(rows) - len(todo))
        try:
            flush(force=True)
            if todo:
                with executor_for(executor, len(todo)) as ex:
                    drive(ex, _calibrate_board, [(rows[i].log, board, args) for i in todo],
                           handle)
        finally:
            flush(force=True)
    return rows
