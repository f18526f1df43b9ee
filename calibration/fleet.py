"""Scale out: seeded Monte Carlo studies and the calibration of a fleet of
boards, on any :class:`concurrent.futures.Executor`.

Both functions hand independent tasks to an executor and gather what comes
back; there is no cluster code here. The executor is

- ``None``: a local :class:`~concurrent.futures.ProcessPoolExecutor` with
  ``os.cpu_count()`` workers (fewer when there are fewer tasks), started and
  shut down by the call;
- :class:`SerialExecutor`: every task in the calling process, in order
  (debuggers and profilers work; nothing is pickled);
- any other executor, e.g. a Dask cluster's
  ``dask.distributed.Client(address).get_executor()``; the caller owns it.

Every task runs with one BLAS thread (``threadpoolctl``, set inside the
task, restored after it) and one calibration thread (``calibrate(...,
workers=1)`` unless ``calibrate_args`` says otherwise): workers do not fight
over cores, and a result does
not depend on how many threads BLAS had, so the same seed gives bit-identical
numbers in every executor (on machines of one CPU family; BLAS kernels differ
between instruction sets).

What a process or Dask worker runs must be picklable: a module-level
function or a callable object such as :class:`AccuracyTrial`. The local pool
uses the platform's start method: with ``fork`` (Linux, Python < 3.14) a
function defined in a notebook cell works; with ``forkserver`` or ``spawn``
(Python >= 3.14, macOS, Windows) define it in a module the workers can
import. Dask ships functions with cloudpickle, so notebook functions work
there too. On a cluster the recordings given to
:func:`calibrate_many` must be readable at the same paths from every worker;
the result files and the summary are written by the calling process only.
"""

from __future__ import annotations

import csv
import dataclasses
import inspect
import io
import logging
import math
import os
import queue
import re
import time
from collections import Counter
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from imuarray.calibration.calibrate import calibrate
from imuarray.calibration.result import Calibration, _atomic_write
from imuarray.fusion._threads import one_blas_thread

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


# ---------------------------------------------------------------- executors
class SerialExecutor(Executor):
    """Run every submitted call at once in the calling thread.

    For debugging and for small jobs: no process is started and nothing is
    pickled. ``submit`` returns a finished future (holding the result or the
    exception).

    Examples
    --------
    >>> SerialExecutor().submit(pow, 2, 10).result()
    1024
    """

    def submit(self, fn, /, *args, **kwargs):
        future = Future()
        future.set_running_or_notify_cancel()
        try:
            result = fn(*args, **kwargs)
        except Exception as exc:  # handed to the caller through the future
            future.set_exception(exc)
        else:
            future.set_result(result)
        return future


@contextmanager
def _executor_for(executor, n_tasks):
    """The caller's executor, or a process pool owned (and shut down) here."""
    if executor is not None:
        if not isinstance(executor, Executor):
            raise TypeError(f"executor must be a concurrent.futures.Executor (or None for a "
                            f"local process pool); got {type(executor).__name__}")
        yield executor
        return
    workers = max(1, min(os.cpu_count() or 1, n_tasks))
    pool = ProcessPoolExecutor(max_workers=workers)
    log.info("local process pool with %d workers", workers)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _drive(executor, fn, tasks, handle):
    """Submit ``fn(*task)`` for every task and call ``handle(i, future)`` in
    this thread as each finishes (also between submissions, so a serial
    executor reports as it goes). Whatever is still pending when ``handle``
    raises (or on KeyboardInterrupt) is cancelled."""
    done = queue.SimpleQueue()
    futures = []
    handled = 0
    try:
        for i, task in enumerate(tasks):
            future = executor.submit(fn, *task)
            futures.append(future)
            future.add_done_callback(lambda _, i=i: done.put(i))
            while True:  # handle what has finished meanwhile
                try:
                    j = done.get_nowait()
                except queue.Empty:
                    break
                handle(j, futures[j])
                handled += 1
        while handled < len(futures):
            try:
                j = done.get(timeout=0.2)  # a timeout keeps Ctrl-C responsive
            except queue.Empty:
                continue
            handle(j, futures[j])
            handled += 1
    finally:
        for future in futures:
            future.cancel()


def _bar(progress, total, desc, unit):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, leave=False)


# -------------------------------------------------------------- monte carlo
def _run_trial(trial, seed):
    with one_blas_thread():
        return trial(seed)


def monte_carlo(trial, seeds, *, executor=None, progress=False):
    """Run ``trial(seed)`` for every seed and return the results in seed order.

    Parameters
    ----------
    trial : callable
        ``trial(seed) -> result``; everything random in it must come from
        ``np.random.default_rng(seed)`` (or ``simulate(..., seed=seed)``), so
        that a result depends on its seed only. Picklable for a process or
        Dask executor (see the module docstring).
    seeds : iterable of int
        One trial per seed, in this order; a seed may repeat.
    executor : concurrent.futures.Executor, keyword-only, optional
        Default: a local process pool with one worker per core.
    progress : bool, keyword-only
        A progress bar over the trials on stderr.

    Returns
    -------
    list
        ``results[i] = trial(seeds[i])``, whichever executor ran it and in
        whatever order the trials finished.

    Raises
    ------
    Exception
        The first exception a trial raised, with a note naming its seed
        (logged instead before Python 3.11); the trials not yet started are
        cancelled. (Catch expected failures inside
        the trial and return them, as :class:`AccuracyTrial` does.)

    Examples
    --------
    >>> import numpy as np
    >>> def trial(seed):
    ...     return float(np.random.default_rng(seed).normal())
    >>> a = monte_carlo(trial, [3, 1, 2], executor=SerialExecutor())
    >>> a == [trial(3), trial(1), trial(2)]
    True
    """
    seeds = list(seeds)
    if not callable(trial):
        raise TypeError(f"trial must be callable as trial(seed); got {type(trial).__name__}")
    results = [None] * len(seeds)
    if not seeds:
        return results

    with _executor_for(executor, len(seeds)) as ex, \
            _bar(progress, len(seeds), "montecarlo", "trial") as bar:
        def handle(i, future):
            exc = future.exception()
            if exc is not None:
                note = f"monte_carlo: raised by the trial of seed {seeds[i]!r} (index {i})"
                if hasattr(exc, "add_note"):  # Python >= 3.11
                    exc.add_note(note)
                else:  # pragma: no cover
                    log.error(note)
                raise exc
            results[i] = future.result()
            bar.update(1)

        _drive(ex, _run_trial, [(trial, s) for s in seeds], handle)
    return results


# ------------------------------------------------------- accuracy study trial
@dataclass(frozen=True)
class TrialResult:
    """What one :class:`AccuracyTrial` found.

    Attributes
    ----------
    seed : int
    converged : bool
        False also when the calibration raised (then ``reason`` says why and
        the arrays are NaN).
    iterations : int
    positions : ndarray, shape (K, 3)
        Estimated positions, m, relative to the reference (index 0).
    error : ndarray, shape (K, 3)
        ``positions`` − truth in the calibration's gauge, m.
    reported_std : ndarray, shape (K, 3)
        σ the calibration reports, m.
    crb_std : ndarray, shape (K, 3)
        √diag of the positions-model Cramér–Rao bound at the true motion and
        positions, m (for the full model a floor: it knows the intrinsics).
    seconds : float
        Wall time of the calibration (not of the simulation), s.
    reason : str
        Empty, or why the calibration failed.
    """

    seed: int
    converged: bool
    iterations: int
    positions: np.ndarray
    error: np.ndarray
    reported_std: np.ndarray
    crb_std: np.ndarray
    seconds: float
    reason: str = ""


@dataclass(frozen=True)
class AccuracyTrial:
    """One seeded simulate-and-calibrate run of the accuracy study
    (``imuarray montecarlo``); pass it to :func:`monte_carlo`.

    Parameters
    ----------
    board : imuarray.datasets.Board
        Nominal layout; the true positions are drawn around it.
    motion : float
        Seconds of motion, s.
    model : {"positions", "full"}
        ``"positions"``: no static phase and perfect intrinsics.
        ``"full"``: 20 static poses of 1 s (0.5 s transitions) before the
        motion and the simulator's default intrinsic errors.
    method : {"gauss-newton", "alternating"}
    rate : float
        Sample rate, Hz.

    Examples
    --------
    >>> from imuarray.datasets import mimu4444
    >>> trial = AccuracyTrial(mimu4444(corners=True), motion=2.0)
    >>> r = trial(1)
    >>> r.converged, r.error.shape, bool(abs(r.error).max() < 1e-3)
    (True, (8, 3), True)
    """

    board: Board
    motion: float = 2.0
    model: str = "positions"
    method: str = "gauss-newton"
    rate: float = 100.0

    def __call__(self, seed):
        from imuarray.calibration import position_crb
        from imuarray.calibration.result import CalibrationError
        from imuarray.calibration.solvers import truth_in_gauge
        from imuarray.datasets import simulate

        if self.model == "positions":
            log_ = simulate(self.board, duration=self.motion, rate=self.rate, seed=seed,
                            n_poses=0, accel_gain_std=0.0, accel_bias_std=0.0,
                            gyro_gain_std=0.0, gyro_bias_std=0.0)
        else:
            log_ = simulate(self.board, duration=self.motion + 30.0, rate=self.rate, seed=seed,
                            n_poses=20, pose_duration=1.0, transition_duration=0.5)
        tr = log_.truth
        moving = log_.pose < 0
        crb = position_crb(tr.w[moving], tr.dw[moving], tr.positions, accel_std=tr.accel_std,
                           gyro_std=tr.gyro_std, n_gyro=log_.n_gyro)
        crb_std = np.sqrt(np.diagonal(crb, axis1=1, axis2=2))
        truth = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                               tr.gyro_bias).r
        t0 = time.perf_counter()
        try:
            cal = calibrate(log_, model=self.model, method=self.method,
                            accel_std=tr.accel_std, gyro_std=tr.gyro_std, workers=1)
        except CalibrationError as exc:
            nan = np.full(truth.shape, np.nan)
            return TrialResult(int(seed), False, 0, nan, nan, nan, crb_std,
                               time.perf_counter() - t0, _reason(exc))
        seconds = time.perf_counter() - t0
        return TrialResult(int(seed), cal.converged, cal.iterations, np.array(cal.positions),
                           cal.positions - truth, cal.position_std, crb_std, seconds)


# ------------------------------------------------------------------- fleet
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


def _reason(exc):
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text}"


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
                    metadata=log_.metadata)


def _calibrate_board(path, board, calibrate_args):
    """The worker's part: read, calibrate; a Calibration or a _Failure."""
    from imuarray.datasets import open_recording

    with one_blas_thread():
        try:
            log_ = open_recording(path)
            if board is not None:
                log_ = with_board(log_, board, f"board {board.name!r}")
            return calibrate(log_, **{"workers": 1, **calibrate_args})
        except Exception as exc:  # recorded in the summary; the other boards go on
            return _Failure(_reason(exc))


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


def _check_calibrate_args(calibrate_args):
    params = inspect.signature(calibrate).parameters
    for name in calibrate_args:
        if name not in params or name == "log_":
            raise TypeError(f"calibrate_many got {name!r}, which is not an argument of "
                            f"calibrate ({', '.join(p for p in params if p != 'log_')})")
    if "progress" in calibrate_args:
        raise TypeError("pass progress to calibrate_many itself (a bar over the boards); the "
                        "per-iteration bar of calibrate is off in a fleet run")
    defaults = {name: params[name].default for name in ("model", "method", "reference")}
    return {**defaults, **calibrate_args}


def _reusable(result, log_path, args):
    """The earlier result, if it is this recording's with the same model,
    method, reference and trim; None to redo it. Raises if the file belongs to
    another recording (it is not ours to overwrite)."""
    try:
        cal = Calibration.load(result)
    except (OSError, ValueError) as exc:
        log.warning("%s does not load (%s); calibrating again", result, _reason(exc))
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
    if trim != args.get("trim"):
        log.warning("%s was made with trim=%r, not %r; calibrating again", result, trim,
                    args.get("trim"))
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
    _atomic_write(Path(path), buf.getvalue(), overwrite=True)


def calibrate_many(paths, *, output_dir, executor=None, threshold=None, summary="summary.csv",
                   board=None, overwrite=False, progress=False, **calibrate_args):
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
    **calibrate_args
        Passed to :func:`calibrate` for every board (``model``, ``method``,
        ``reference``, ``accel_std``, ...); checked before anything runs.

    Returns
    -------
    list of BoardResult
        In the order of ``paths``.

    Raises
    ------
    TypeError
        A keyword that :func:`calibrate` does not take.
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
    args = _check_calibrate_args(calibrate_args)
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
                                              reason=_reason(exc))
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
            got = _Failure(_reason(exc))
        if isinstance(got, Calibration):
            cal = dataclasses.replace(got, metadata={**got.metadata, "log": row.log})
            try:
                cal.save(row.result, overwrite=True)
            except (OSError, ValueError) as exc:
                got = _Failure(f"could not write the result: {_reason(exc)}")
            else:
                rows[i] = _row(row.board, row.log, row.result, cal, threshold, reused=False)
        if isinstance(got, _Failure):
            rows[i] = dataclasses.replace(row, result="", status="failed", passed=False,
                                          reason=got.reason)
            log.warning("board %s (%s) failed: %s", row.board, row.log, got.reason)
        bar.update(1)
        flush()

    with _bar(progress, len(rows), "calibrate", "board") as bar:
        bar.update(len(rows) - len(todo))
        try:
            flush(force=True)
            if todo:
                with _executor_for(executor, len(todo)) as ex:
                    _drive(ex, _calibrate_board, [(rows[i].log, board, args) for i in todo],
                           handle)
        finally:
            flush(force=True)
    return rows
