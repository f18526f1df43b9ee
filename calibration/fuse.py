"""``fuse(log, calibration)``: a calibrated array as one better IMU.

The calibration's positions, intrinsics and noise levels go into either the
per-sample maximum-likelihood estimator (no motion model) or the streaming
filter; the result is the fused stream of
:class:`imuarray.fusion.fused.FusedImu`, which the writers of
:mod:`imuarray.datasets.fused_io` store for ROS 2 or any MCAP viewer.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from imuarray.fusion.fused import filter_motion, fuse_motion
from imuarray.fusion.model import accel_physical, remove_intrinsics

__all__ = ["fuse", "METHODS", "FUSE_TIMING", "frame_readings", "nominal_calibration",
           "residual_spread"]

logger = logging.getLogger(__name__)

#: What ``fuse(method=...)`` accepts.
METHODS = ("ml", "ekf")

#: What ``fuse(timing=...)`` and :func:`frame_readings` accept.
FUSE_TIMING = ("auto", "off")


def frame_readings(log, calibration, *, timing="auto"):
    """The raw readings of ``log`` brought to each frame's instant with the
    calibration's read-out timing, before fusing them.

    With ``timing="auto"`` and a calibration that has read-out timing
    (``calibration.timing``): a log that carries its readings' own instants
    (``log.reading_time``) gives the ages
    (:func:`~imuarray.calibration.reading_times.known_age_readings`);
    otherwise every chip's sawtooth is estimated again on this recording at
    the calibration's positions and intrinsics
    (:func:`~imuarray.calibration.timing.estimate_timing`: the beats and the
    lag are properties of the board, but the phases belong to each
    recording, so the calibration's own phases are right only on the
    recording it was estimated on) and the readings are corrected with it
    (:func:`~imuarray.calibration.timing.timed_readings`). Where the
    recording does not show the sawtooth (too little fast motion, or it
    explains too little of the gyroscope residual) the readings are
    returned as they are, with a warning.

    The corrected readings refer to one instant per frame: ``t_i`` with a
    log's own reading instants; with the sawtooth, the accelerometers'
    age-0 instant ``t_i − c`` of :class:`~imuarray.calibration.timing.TimingEstimate`,
    whose ages are fixed only up to a whole read-out period (on the
    simulator, whose frame instants are known, the fused ω fits the truth
    best 0.5–1 ms before ``t_i``). Readings as recorded mix the chips'
    instants instead.

    Parameters
    ----------
    log : imuarray.datasets.ArrayLog
    calibration : Calibration
    timing : {"auto", "off"}, keyword-only

    Returns
    -------
    accel : ndarray, shape (n, K, 3) — m/s², raw (intrinsics not removed)
    gyro : ndarray, shape (n, G, 3) — rad/s
    source : str or None
        ``"reading_time"``, ``"sawtooth"`` or None (readings as recorded).
    """
    from imuarray.calibration.reading_times import known_age_readings, known_ages
    from imuarray.calibration.timing import timed_readings

    if timing not in FUSE_TIMING:
        raise ValueError(f"timing must be one of {FUSE_TIMING}; got {timing!r}")
    cal = calibration
    raw = (np.array(log.accel, dtype=float), np.array(log.gyro, dtype=float))
    if timing == "off" or cal.timing is None:
        return raw + (None,)
    ages = known_ages(log)
    if ages is not None:
        return known_age_readings(log, cal, ages) + ("reading_time",)
    tm = _timing_of_recording(log, cal)
    if tm is None:
        return raw + (None,)
    return timed_readings(log, replace(cal, timing=tm)) + ("sawtooth",)


def _timing_of_recording(log, cal):
    """``cal.timing`` estimated again on ``log`` (phases, beats and lag), or
    None (with a warning) where the recording does not show it."""
    import warnings

    from imuarray.calibration.timing import (EXPLAINED_MIN, FAST_MIN, determined_timing_data,
                                             estimate_timing, fast_threshold, noise_threshold)

    tm = cal.timing
    if tm.n_chips != log.n_accel or log.n_gyro != log.n_accel:
        raise ValueError(f"the calibration's timing has {tm.n_chips} chips but the log has "
                         f"{log.n_accel} accelerometers and {log.n_gyro} gyroscopes; fuse a "
                         f"log of the board it was estimated on")
    _, pb, motion = determined_timing_data(log, cal)
    dw_min = fast_threshold(motion[2], cal.gyro_std, tm.period)
    why = None
    if dw_min is None:
        low = noise_threshold(cal.gyro_std, tm.period)
        fast = np.linalg.norm(motion[2], axis=1) > low
        why = f"{int(fast.sum())} samples above {low:.0f} rad/s² ({FAST_MIN} needed)"
    else:
        new, _, _ = estimate_timing(pb, motion, period=tm.period,
                                    remainder_std=tm.remainder_std, lag0=tm.lag, dw_min=dw_min)
        if new.explained >= EXPLAINED_MIN:
            logger.info("read-out timing of this recording: c = %.3f ms (calibration %.3f ms)",
                      new.lag * 1e3, tm.lag * 1e3)
            return new
        why = (f"the sawtooth explains {new.explained:.2f} of the gyroscope residual variance "
               f"beyond the null test ({EXPLAINED_MIN} needed)")
    warnings.warn(f"this recording does not show the calibration's read-out timing ({why}): "
                  "its readings are fused as recorded", stacklevel=3)
    return None


def fuse(log, calibration, *, point=None, method="ml", jerk_density=1e5, timing="auto"):
    """Fuse every sample of a log into ω, ω̇ and the specific force at a point.

    Parameters
    ----------
    log : imuarray.datasets.ArrayLog
        Raw readings of the board the calibration was estimated on.
    calibration : Calibration
        Positions, intrinsics and noise levels (e.g. ``Calibration.load``);
        with no calibration at hand, a positions-only one of the nominal
        layout does the same with the design values.
    point : array_like, shape (3,), optional, keyword-only
        Where to give the specific force, m, in the board frame of
        ``log.board`` (the coordinates of its board file). Default: the
        reference IMU.
    method : {"ml", "ekf"}, keyword-only
        ``"ml"``: the per-sample maximum-likelihood estimate (no motion
        model: every sample stands alone). ``"ekf"``: the streaming filter
        started from the calibration (smoother, correlated in time).
    jerk_density : float, keyword-only
        The filter's angular jerk spectral density, (rad/s³)²/Hz (``"ekf"`` only).
    timing : {"auto", "off"}, keyword-only
        ``"auto"``: a calibration with read-out timing has the readings
        brought to each frame's instant first (:func:`frame_readings`: at
        the log's own reading instants where it has them, else at the
        sawtooth estimated again on this recording). ``"off"``: the readings
        as recorded.

    Returns
    -------
    imuarray.fusion.fused.FusedImu
        With ``time`` from the log; ``point`` relative to the reference IMU.

    Raises
    ------
    ValueError
        Another number of IMUs or gyroscopes than the calibration's, an
        unknown method, or a point that is not three finite numbers.

    Examples
    --------
    >>> from imuarray.datasets import mimu4444, simulate
    >>> from imuarray.calibration import calibrate
    >>> log = simulate(mimu4444(corners=True), duration=4.0, rate=100.0, seed=3, n_poses=0)
    >>> out = fuse(log, calibrate(log, model="positions"))
    >>> out.omega.shape, out.cov.shape, bool(out.valid.all())
    ((400, 3), (400, 9, 9), True)
    """
    from imuarray.datasets import ArrayLog

    if not isinstance(log, ArrayLog):
        raise ValueError(f"fuse needs an ArrayLog; got {type(log).__name__}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    cal = calibration
    for what, here, there in (("accelerometer", cal.n_accel, log.n_accel),
                              ("gyroscope", cal.n_gyro, log.n_gyro)):
        if here != there:
            raise ValueError(f"the calibration has {here} {what} triads but the log has "
                             f"{there}; fuse a log of the board it was estimated on")
    ref = int(cal.reference)
    origin = log.board.positions[ref]
    offset = np.zeros(3) if point is None else np.asarray(point, dtype=float) - origin
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"point must be three finite coordinates in m; got {point!r}")
    accel, gyro, _ = frame_readings(log, cal, timing=timing)
    if method == "ml":
        return fuse_motion(accel, gyro, np.asarray(cal.positions) + origin,
                           accel_std=cal.accel_std, gyro_std=cal.gyro_std,
                           point=origin + offset, reference=ref,
                           accel_valid=log.accel_valid, gyro_valid=log.gyro_valid,
                           accel_gain=cal.accel_gain, accel_bias=cal.accel_bias,
                           gyro_gain=cal.gyro_gain, gyro_bias=cal.gyro_bias, time=log.time)
    from imuarray.fusion import ArrayEKF

    # the readings are at the frame instants already: the filter gets no timing of its own
    ekf = ArrayEKF.from_calibration(replace(cal, timing=None), jerk_density=jerk_density)
    return filter_motion(ekf, log.time, accel, gyro, accel_valid=log.accel_valid,
                         gyro_valid=log.gyro_valid, point=offset)


def nominal_calibration(board, *, accel_std, gyro_std, reference=0):
    """A positions-only "calibration" that holds a board's nominal layout:
    what :func:`fuse` uses when no calibration is at hand (no gains, no
    biases, the design positions, and the board's per-axis sensing points
    where it has them).

    Parameters
    ----------
    board : imuarray.datasets.Board
    accel_std : float or array_like, shape (K,) — m/s² per axis and sample
    gyro_std : float or array_like, shape (G,) — rad/s per axis and sample
    reference : int, keyword-only

    Returns
    -------
    Calibration
        ``method="nominal"``, zero position covariance.

    Examples
    --------
    >>> from imuarray.datasets import mimu4444
    >>> cal = nominal_calibration(mimu4444(corners=True), accel_std=0.04, gyro_std=0.0035)
    >>> cal.method, cal.n_accel, (cal.positions[1] * 1e3).round(3).tolist()
    ('nominal', 8, [0.0, 0.0, -2.0])
    """
    from imuarray.calibration.result import Calibration, Excitation

    K, G = board.n_accel, board.n_gyro
    a = np.broadcast_to(np.asarray(accel_std, dtype=float), (K,)).copy()
    g = np.broadcast_to(np.asarray(gyro_std, dtype=float), (G,)).copy()
    r = board.positions - board.positions[reference]
    return Calibration(model="positions", method="nominal", reference=int(reference),
                       positions=r, position_cov=np.zeros((K, 3, 3)), accel_std=a, gyro_std=g,
                       sigma="none (nominal layout)", iterations=0, converged=True,
                       cost_history=(), residual_rms_accel=a, residual_rms_gyro=g,
                       excitation=Excitation(np.zeros((K, 3)), [], 1.0, True),
                       nominal_positions=r, board_name=board.name,
                       axis_offsets=board.axis_offsets, axis_offset_std=board.axis_offset_std)


def residual_spread(log, calibration, fused, *, statistic="rms", timing="auto", readings=None):
    """How well the sensors agree with the fused motion: RMS of every
    corrected reading about what the fused ``ω``, ``ω̇`` and specific force
    predict for it.

    Gyroscope ``g``: ``T_g⁻¹ (y_g − b_g) − ω̂``; accelerometer ``k``:
    ``T_k⁻¹ (y_k − b_k) − (ŝ + ω̂×(ω̂×r_k) + ω̂̇×r_k)``, with the calibration's
    intrinsics and positions ``r_k`` (identity, zero and the nominal layout
    for :func:`nominal_calibration`). A calibration that describes the
    board leaves the noise; a wrong layout or bias leaves more.

    Parameters
    ----------
    log : imuarray.datasets.ArrayLog
    calibration : Calibration
    fused : imuarray.fusion.fused.FusedImu
        ``fuse(log, calibration)`` with the specific force at the reference.
    statistic : {"rms", "robust"}, keyword-only
        The RMS, or the robust σ ``median(|e|) / 0.6745`` (equal to the RMS
        for Gaussian residuals, blind to a few large ones).
    timing : {"auto", "off"}, keyword-only
        The readings compared are :func:`frame_readings` ``(log,
        calibration, timing=timing)``, the ones :func:`fuse` with the same
        ``timing`` fuses: pass the same value as to ``fuse``.
    readings : tuple (accel, gyro) of ndarrays, optional, keyword-only
        The raw readings to compare instead, shapes as the log's (e.g. the
        first two of :func:`frame_readings`, computed once for both calls).

    Returns
    -------
    gyro : float — rad/s, over valid readings, axes and fused samples
    accel : float — m/s²
    """
    if statistic not in ("rms", "robust"):
        raise ValueError(f"statistic must be 'rms' or 'robust'; got {statistic!r}")
    cal = calibration
    if np.any(np.asarray(fused.point) != 0):
        raise ValueError("residual_spread needs the fused specific force at the reference "
                         "IMU (fuse without point=)")
    ok = np.asarray(fused.valid, bool)
    gv = log.gyro_valid & ok[:, None]
    av = log.accel_valid & ok[:, None]
    if readings is None:
        readings = frame_readings(log, cal, timing=timing)[:2]
    ya, yg = readings
    if np.shape(ya) != np.shape(log.accel) or np.shape(yg) != np.shape(log.gyro):
        raise ValueError(f"readings must have the log's shapes {np.shape(log.accel)} and "
                         f"{np.shape(log.gyro)}; got {np.shape(ya)} and {np.shape(yg)}")
    u_g = remove_intrinsics(np.where(gv[..., None], yg, 0.0), cal.gyro_gain, cal.gyro_bias)
    u_a = remove_intrinsics(np.where(av[..., None], ya, 0.0), cal.accel_gain, cal.accel_bias)
    w = np.where(ok[:, None], fused.omega, 0.0)
    pred = accel_physical(np.where(ok[:, None], fused.specific_force, 0.0), w,
                          np.where(ok[:, None], fused.domega, 0.0), np.asarray(cal.positions))
    e_g = (u_g - w[:, None])[gv]
    e_a = (u_a - pred)[av]
    if statistic == "robust":
        return (float(np.median(np.abs(e_g)) / 0.6745), float(np.median(np.abs(e_a)) / 0.6745))
    return float(np.sqrt(np.mean(e_g ** 2))), float(np.sqrt(np.mean(e_a ** 2)))
