"""``fuse(log, calibration)``: a calibrated array as one better IMU.

The calibration's positions, intrinsics and noise levels go into either the
per-sample maximum-likelihood estimator (no motion model) or the streaming
filter; the result is the fused stream of
:class:`imuarray.fusion.fused.FusedImu`, which the writers of
:mod:`imuarray.datasets.fused_io` store for ROS 2 or any MCAP viewer.
"""

from __future__ import annotations

import numpy as np

from imuarray.fusion.fused import filter_motion, fuse_motion

__all__ = ["fuse", "METHODS"]

#: What ``fuse(method=...)`` accepts.
METHODS = ("ml", "ekf")


def fuse(log, calibration, *, point=None, method="ml", jerk_density=1e5):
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
    if method == "ml":
        return fuse_motion(log.accel, log.gyro, np.asarray(cal.positions) + origin,
                           accel_std=cal.accel_std, gyro_std=cal.gyro_std,
                           point=origin + offset, reference=ref,
                           accel_valid=log.accel_valid, gyro_valid=log.gyro_valid,
                           accel_gain=cal.accel_gain, accel_bias=cal.accel_bias,
                           gyro_gain=cal.gyro_gain, gyro_bias=cal.gyro_bias, time=log.time)
    from imuarray.fusion import ArrayEKF

    ekf = ArrayEKF.from_calibration(cal, jerk_density=jerk_density)
    return filter_motion(ekf, log.time, log.accel, log.gyro, accel_valid=log.accel_valid,
                         gyro_valid=log.gyro_valid, point=offset)
