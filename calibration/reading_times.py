"""Read-out timing when the recording carries each reading's own instant.

A log whose IMUs stamp their own readings (``ArrayLog.reading_time``: a
ROS 2 recording of separate IMUs keeps every message's header stamp) gives
the age of every reading directly, ``τ_k(i) = t_i − reading_time[i, k]``:
chip ``k``'s gyroscope reading of frame ``i`` was taken at ``t_i − τ_k(i)``,
its accelerometer reading at ``t_i − τ_k(i) − c``, the convention of
:class:`~imuarray.calibration.timing.TimingEstimate`. There is then no
sawtooth to estimate: the first-order timed model of
:mod:`imuarray.calibration.timing` (:func:`~imuarray.fusion.model.accel_timed`,
:func:`~imuarray.fusion.model.gyro_timed`) is evaluated at the known ages,
with no per-sample remainder (the ages are measured; a remainder would only
absorb what the first-order expansion leaves), and only the accelerometer
lag ``c`` is estimated, from the concentrated cost, as with estimated ages.

The :class:`~imuarray.calibration.timing.TimingEstimate` reported holds
``c`` and its σ, and, for reporting and for later use on the same board
without stamps (``apply``, the online filter), a sawtooth fitted to the
known ages: ``phase`` and ``beat`` the peak of each chip's weighted tone
periodogram of its ages, ``remainder_rms`` the RMS of the ages about that
sawtooth (``remainder_std`` the same value, as the prior a later use of the
sawtooth needs). The sawtooth does not enter the correction; ``phase_std``,
``beat_std`` and ``explained`` are NaN (no residual was fitted).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from imuarray.calibration.axis_points import axis_offset_terms
from imuarray.calibration.timed_crb import timing_sigma_factor, with_timing_sigma
from imuarray.calibration.timing import (SIGMA_FACTOR_SAMPLES, TimingEstimate,
                                         moving_timing_data, readings_at_ages,
                                         without_offsets,
                                         timed_motion, timing_corrections, tone_periodogram)
from imuarray.fusion.model import readout_delay
from imuarray.fusion.timed_motion import remainder, timed_operators, timed_residuals

log = logging.getLogger(__name__)

__all__ = ["known_ages", "centred_ages", "estimate_lag_known_ages",
           "calibrate_with_reading_times", "known_age_readings", "ages_source"]


def known_ages(log_):
    """Ages of the readings of ``log_`` that its reading instants give, for
    the timed model: ``time[:, None] − reading_time``, s, shape (n, K).

    None when the log carries no reading instants, when they all equal the
    frame times (readings simultaneous: nothing to correct), or when the
    board has not one gyroscope per IMU in IMU order (the timed model reads
    chip ``k``'s accelerometer and gyroscope at one age).

    Examples
    --------
    >>> import numpy as np
    >>> from imuarray.datasets import ArrayLog, Board
    >>> board = Board.from_positions(np.zeros((2, 3)))
    >>> lg = ArrayLog([0.0, 0.01], np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), board=board,
    ...               reading_time=[[0.0, 0.0], [0.01, 0.01]])
    >>> known_ages(lg) is None
    True
    """
    ages = log_.reading_ages()
    if ages is None or not np.any(ages):
        return None
    if log_.n_gyro != log_.n_accel or not np.array_equal(log_.board.gyro_imu,
                                                        np.arange(log_.n_accel)):
        log.info("reading instants left out: the timed model needs one gyroscope per IMU, "
                 "in IMU order (the board has %d accelerometers and %d gyroscopes)",
                 log_.n_accel, log_.n_gyro)
        return None
    return ages


def centred_ages(ages, valid):
    """The ages less their mean over the record (over the ``valid`` (n, K)
    readings): the motion of every sample then refers to the mean instant of
    its accelerometer readings, so the first-order expansion of the specific
    force, whose aliased shock content the expansion fits worst, is taken
    about the accelerometers' instants; the gyroscopes read ``c`` after them,
    which the angular acceleration at their instant ``ω̇_g``, free per sample,
    takes up. A shift of every age alike only moves the instant the motion
    refers to, so the physics is the same.

    Measured (``benchmarks/RESULTS_reading_times.md``): against ages of mean
    ``c/2`` (the motion midway between accelerometers and gyroscopes), per
    sample or over the record, this lowers the position error by 6–40 %
    (three seeds of the simulated MIMU4444 handheld regime, 60 s); the
    first-order model's ``c`` then lies 0.15–0.3 ms below the simulated lag
    (0.1–0.25 ms above it with ages of mean ``c/2``): the expansion point
    trades with ``c`` beyond its σ.
    """
    mean = ages[valid].mean() if valid.any() else 0.0
    return ages - mean


def _sawtooth_of(time, ages, weight, *, period, beat_range=(-3.0, 3.0)):
    """Phase and beat of the sawtooth nearest each chip's known ages (the
    peak of the weighted tone periodogram, grid then refined), and the RMS
    of the ages about it, s."""
    K = ages.shape[1]
    phase, beat = np.zeros(K), np.zeros(K)
    for k in range(K):
        for lo, hi, step in ((beat_range[0], beat_range[1], 2e-3), (None, None, 2e-5)):
            if lo is None:
                lo, hi = beat[k] - 2e-3, beat[k] + 2e-3
            nus = np.arange(lo, hi + step / 2, step)
            p = tone_periodogram(time, ages[:, k], weight[:, k], nus, period=period)
            j = int(np.argmax(np.abs(p)))
            beat[k], phase[k] = nus[j], (np.angle(p[j]) / (2 * np.pi)) % 1.0
    saw = readout_delay(time, phase, beat, period=period)
    w = weight.sum()
    rms = float(np.sqrt((weight * remainder(ages - saw, period) ** 2).sum() / w)) if w else np.nan
    return phase, beat, rms


def estimate_lag_known_ages(pb, motion, ages, *, period, lag0=1.5e-3, segment_seconds=10.0,
                            max_steps=6, remainder_std=None):
    """Accelerometer lag ``c`` and the per-sample motion of the timed model
    at known read-out ages.

    Parameters
    ----------
    pb : TimingData — the moving samples and the calibration
    motion : tuple (s, w, dw) of ndarrays (n, 3) — the ML motion without timing
    ages : ndarray, shape (n, K) — read-out age of every chip's reading, s
    period : float — register period for the reported sawtooth, s
    lag0 : float — starting ``c``, s
    segment_seconds : float — segment length of the sandwich σ of ``c``, s
    max_steps : int — Newton steps on the concentrated cost's parabola

    Returns
    -------
    timing : TimingEstimate — see the module's notes
    z : ndarray, shape (n, 15) — per-sample [s, ω, ω̇, ṡ, ω̇_g]
    ages : ndarray, shape (n, K) — the ages the model used, s
    """
    s, w, dw = motion
    t = pb.time
    n, K = ages.shape
    z = np.concatenate([s, w, dw, np.zeros_like(s), dw], axis=1)
    z = np.where(np.isfinite(z), z, 0.0)
    eps = np.zeros((n, K))
    lag = float(lag0)
    z, eps, J = timed_motion(pb, z, eps, ages, lag, remainder_std, period=period, iterations=4)
    h, curv = 0.1e-3, np.nan
    for _ in range(max_steps):
        Js = [timed_motion(pb, z, eps, ages, c, remainder_std, period=period, iterations=2)[2]
              for c in (lag - h, lag, lag + h)]
        curv = (Js[2] + Js[0] - 2 * Js[1]) / h ** 2
        if not curv > 0:
            break
        step = float(np.clip(-(Js[2] - Js[0]) / (2 * h) / curv, -1e-3, 1e-3))
        lag += step
        if abs(step) < 1e-7:
            break
    z, eps, J = timed_motion(pb, z, eps, ages, lag, remainder_std, period=period, iterations=4)
    # σ of c: the sandwich of the concentrated cost over time segments
    ops = timed_operators(pb.r, pb.Ta, pb.sa, pb.Tg, pb.sg)
    r, _, Dc = timed_residuals(pb.accel, pb.gyro, z=z, delay=ages + eps, lag=lag, jac=True, ops=ops,
                               accel_valid=pb.accel_valid, gyro_valid=pb.gyro_valid,
                               accel_bias=pb.ba, gyro_bias=pb.bg, accel_std=pb.sa,
                               gyro_std=pb.sg)
    span = float(t[-1] - t[0]) if n else 0.0
    seg = np.floor((t - t[0]) / max(min(segment_seconds, span / 20), 1e-9)).astype(int)
    score = -2.0 * (r * Dc).sum(1)
    _, inv = np.unique(seg, return_inverse=True)
    sc = np.bincount(inv.reshape(-1), weights=score)
    sc = sc - sc.mean()
    lag_std = float(np.sqrt((sc ** 2).sum()) / curv) if curv > 0 else float("nan")
    phase, beat, rms = _sawtooth_of(t, ages, pb.gyro_valid.astype(float), period=period)
    nan = np.full(K, np.nan)
    timing = TimingEstimate(period=period, phase=phase, phase_std=nan, beat=beat, beat_std=nan,
                            lag=lag, lag_std=lag_std, remainder_std=rms, remainder_rms=rms)
    log.info("read-out timing from the reading instants: c = %.3f ± %.3f ms, ages about "
             "the fitted sawtooth %.3f ms RMS", lag * 1e3, lag_std * 1e3, rms * 1e3)
    return timing, z, ages + eps


def _with_readings(log_, accel, gyro):
    from imuarray.datasets import ArrayLog

    return ArrayLog(log_.time, accel, gyro, board=log_.board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid, accel_axis_valid=log_.accel_axis_valid,
                    gyro_axis_valid=log_.gyro_axis_valid, reading_time=log_.reading_time,
                    pose=log_.pose, truth=log_.truth, metadata=log_.metadata)


def calibrate_with_reading_times(log_, first, recalibrate, ages, *, trim, period=1e-3,
                                 iterations=3, lag0=1.5e-3, remainder_std=None,
                                 axis_offsets=None):
    """The calibration ``first`` (without timing) refined with the known
    read-out ages ``ages`` (n, K) s (:func:`known_ages`): estimate ``c`` and
    the timed per-sample motion, subtract the timing terms from the readings
    (first order), calibrate again; ``iterations`` times, each ``c`` started
    from the one before. ``recalibrate(log, trim, start=, final=)`` as in
    :func:`~imuarray.calibration.timing.calibrate_with_timing`, and
    ``axis_offsets`` (K, 3, 3) m as there: their terms removed with the
    timing's.

    Returns
    -------
    Calibration — with ``timing`` as the module's notes describe and
    ``metadata["timing"]["ages"] = "reading_time"``
    """
    from imuarray.datasets import segment_static

    pose = log_.pose if log_.pose is not None else segment_static(log_).pose
    pose = np.asarray(pose)
    logged = log_ if log_.pose is not None else log_.with_pose(pose)
    cal, tm, lag = first, None, float(lag0)
    for it in range(iterations):
        idx, pb, motion = moving_timing_data(logged, cal, pose)
        if axis_offsets is not None:
            pb = without_offsets(pb, motion, axis_offsets)
        tm, z, tau = estimate_lag_known_ages(pb, motion, centred_ages(ages[idx], pb.gyro_valid),
                                             period=period, lag0=lag,
                                             remainder_std=remainder_std)
        lag = tm.lag
        da, dg = timing_corrections(pb, z, tau, tm.lag)
        if axis_offsets is not None:
            da = da + axis_offset_terms(pb.Ta, z[:, 3:6], z[:, 6:9], axis_offsets)
        accel = np.array(log_.accel, dtype=float)
        gyro = np.array(log_.gyro, dtype=float)
        accel[idx] -= np.where(pb.accel_valid[..., None], da, 0.0)
        gyro[idx] -= np.where(pb.gyro_valid[..., None], dg, 0.0)
        last = it == iterations - 1
        cal = recalibrate(_with_readings(logged, accel, gyro), trim if last else None,
                          start=cal, final=last)
    # Eq. 1's σ widened by what the timed model's unknowns take away
    cal = with_timing_sigma(cal, timing_sigma_factor(
        pb.time, z, cal.positions, tm, accel_std=cal.accel_std, gyro_std=cal.gyro_std,
        accel_valid=pb.accel_valid, gyro_valid=pb.gyro_valid, reference=cal.reference,
        stride=max(1, round(pb.time.size / SIGMA_FACTOR_SAMPLES)), delay=tau,
        remainder_std=0.0 if remainder_std is None else remainder_std))
    meta = dict(cal.metadata)
    meta["timing"] = {"iterations": iterations, "period_s": period, "ages": "reading_time",
                      "correction": "first order at the known ages; readings corrected and "
                                    "calibrated again"}
    return replace(cal, timing=tm, metadata=meta)



def ages_source(cal):
    """Where the read-out ages of ``cal.timing`` came from: ``"reading_time"``
    (the recording's own reading instants, :func:`calibrate_with_reading_times`
    records it in ``metadata["timing"]["ages"]``), ``"sawtooth"`` (estimated
    from the residuals) or None without timing."""
    if cal.timing is None:
        return None
    timing = cal.metadata.get("timing")
    ages = timing.get("ages") if isinstance(timing, dict) else None
    return "reading_time" if ages == "reading_time" else "sawtooth"


def known_age_readings(log_, cal, ages, *, motion_rounds=None):
    """The raw readings of ``log_`` brought to each frame's time ``t_i``
    with the known read-out ages ``ages`` (n, K) s (:func:`known_ages`) and
    the accelerometer lag of ``cal.timing`` (first order): the per-sample
    timed motion at ``t_i`` estimated given ``cal``, and its timing terms
    subtracted. Samples that do not determine the motion are returned as
    they are.

    The timed model's motion refers to the instant of accelerometer age 0,
    ``c`` before the gyroscope's: chip ``k``'s gyroscope read at
    ``t_i − τ_k(i)`` and its accelerometer at ``t_i − τ_k(i) − c`` are ages
    ``τ_k(i) + c`` of that model about ``t_i``. (The calibration centres the
    ages instead, :func:`centred_ages`, for the expansion point its
    estimate of ``c`` fits best; the readings a log user gets are meant at
    the frame's time.) No remainder is fitted: the ages are measured.

    ``motion_rounds``: rounds of the per-sample timed solve
    (:data:`~imuarray.calibration.timing.READINGS_ROUNDS` when None).

    Returns
    -------
    accel : ndarray, shape (n, K, 3) — m/s²
    gyro : ndarray, shape (n, G, 3) — rad/s
    """
    tm = cal.timing
    accel = np.array(log_.accel, dtype=float)
    gyro = np.array(log_.gyro, dtype=float)
    if tm is None:
        return accel, gyro
    if tm.n_chips != log_.n_accel or ages.shape != (log_.n_samples, log_.n_accel):
        raise ValueError(f"the calibration's timing has {tm.n_chips} chips and the ages have "
                         f"shape {ages.shape} but the log has {log_.n_samples} samples of "
                         f"{log_.n_accel} IMUs; apply it to a log of the board it was "
                         f"estimated on")
    # about t_i (module notes); the ages are measured: no remainder
    return readings_at_ages(log_, cal, lambda idx, pb: ages[idx] + tm.lag, remainder_std=None,
                            motion_rounds=motion_rounds)
