"""Seeded Monte Carlo studies on any executor (:mod:`.executors`), and the
accuracy study's trial: simulate a board, calibrate it, compare with the
truth and the Cramér–Rao bound.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from imuarray.calibration.calibrate import calibrate
from imuarray.calibration.executors import (ONE_BLAS_THREAD, drive, executor_for, progress_bar,
                                            failure_reason)

if TYPE_CHECKING:
    from imuarray.datasets import Board

log = logging.getLogger(__name__)

__all__ = ["monte_carlo", "TrialResult", "AccuracyTrial"]


def _run_trial(trial, seed):
    with ONE_BLAS_THREAD:
        return trial(seed)


def monte_carlo(trial, seeds, *, executor=None, progress=False):
    """Run ``trial(seed)`` for every seed and return the results in seed order.

    Parameters
    ----------
    trial : callable
        ``trial(seed) -> result``; everything random in it must come from
        ``np.random.default_rng(seed)`` (or ``simulate(..., seed=seed)``), so
        that a result depends on its seed only. Picklable for a process or
        Dask executor (see :mod:`.executors`).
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
    >>> from imuarray.calibration import SerialExecutor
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

    with executor_for(executor, len(seeds)) as ex, \
            progress_bar(progress, len(seeds), "montecarlo", "trial") as bar:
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

        drive(ex, _run_trial, [(trial, s) for s in seeds], handle)
    return results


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
                               time.perf_counter() - t0, failure_reason(exc))
        seconds = time.perf_counter() - t0
        return TrialResult(int(seed), cal.converged, cal.iterations, np.array(cal.positions),
                           cal.positions - truth, cal.position_std, crb_std, seconds)
