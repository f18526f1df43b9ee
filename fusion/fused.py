"""The array as one virtual IMU: per-sample angular velocity ω, angular
acceleration ω̇ and the specific force at a chosen point of the board, each
with its covariance.

The estimates come from the per-sample maximum-likelihood estimator
(:func:`imuarray.fusion.motion.estimate_motion`, after Skog, Nilsson, Händel &
Nehorai, "Inertial sensor arrays, maximum likelihood, and Cramér–Rao bound",
IEEE TSP 64(16), 2016), or from any estimate of ``[s, ω, ω̇]`` and its
covariance at the reference triad (e.g. the streaming filter's). Moving the
specific force from the reference triad to another point ``p`` is Eq. 1
itself: ``f_p = s + ω×(ω×d) + ω̇×d`` with ``d = p − r_ref``, and its
covariance follows through the same Jacobian
(:func:`imuarray.fusion.model.accel_jacobian_motion`). SI arrays only:
the file formats live in ``imuarray.datasets``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.fusion.model import accel_jacobian_motion, accel_physical
from imuarray.fusion.motion import estimate_motion

__all__ = ["FusedImu", "fuse_motion", "filter_motion", "move_to_point"]


@dataclass(frozen=True)
class FusedImu:
    """Per-sample output of the array seen as one IMU at ``point``.

    Attributes
    ----------
    point : ndarray, shape (3,)
        Where ``specific_force`` is given, m, relative to the reference
        triad, board frame.
    specific_force : ndarray, shape (n, 3) — m/s², board frame, at ``point``
    omega : ndarray, shape (n, 3) — angular velocity, rad/s, board frame
    domega : ndarray, shape (n, 3) — angular acceleration, rad/s²
    cov : ndarray, shape (n, 9, 9)
        Covariance of ``[specific_force, omega, domega]``, SI units squared.
    valid : ndarray of bool, shape (n,)
        False where the sample's readings do not determine the motion (then
        every output of the sample is NaN).
    time : ndarray, shape (n,), or None — sample times, s
    """

    point: np.ndarray
    specific_force: np.ndarray
    omega: np.ndarray
    domega: np.ndarray
    cov: np.ndarray
    valid: np.ndarray
    time: np.ndarray | None = None

    @property
    def n_samples(self):
        """Number of samples n."""
        return self.omega.shape[0]

    @property
    def specific_force_cov(self):
        """Covariance of the specific force, shape (n, 3, 3), (m/s²)²."""
        return self.cov[:, 0:3, 0:3]

    @property
    def omega_cov(self):
        """Covariance of ω, shape (n, 3, 3), (rad/s)²."""
        return self.cov[:, 3:6, 3:6]

    @property
    def domega_cov(self):
        """Covariance of ω̇, shape (n, 3, 3), (rad/s²)²."""
        return self.cov[:, 6:9, 6:9]


def move_to_point(s, w, dw, cov, offset):
    """Specific force and covariance moved from the reference triad to a point.

    Parameters
    ----------
    s : array_like, shape (n, 3) — specific force at the reference, m/s²
    w : array_like, shape (n, 3) — rad/s
    dw : array_like, shape (n, 3) — rad/s²
    cov : array_like, shape (n, 9, 9) — covariance of ``[s, w, dw]``
    offset : array_like, shape (3,) — the point minus the reference, m

    Returns
    -------
    f : ndarray, shape (n, 3)
        Specific force at the point, m/s².
    cov_f : ndarray, shape (n, 9, 9)
        Covariance of ``[f, w, dw]`` (first order in the motion's errors).

    Examples
    --------
    Spinning at 10 rad/s about z, a point 1 cm out along x feels 1 m/s²
    towards the axis, and inherits the ω uncertainty through ``2 ω d``:

    >>> import numpy as np
    >>> cov = np.diag([0.0, 0, 0, 1e-6, 1e-6, 1e-6, 0, 0, 0])[None]
    >>> f, c = move_to_point(np.zeros((1, 3)), [[0, 0, 10.0]], np.zeros((1, 3)), cov,
    ...                      [0.01, 0, 0])
    >>> f.round(12).tolist(), float(np.sqrt(c[0, 0, 0]).round(9))
    ([[-1.0, 0.0, 0.0]], 0.0002)
    """
    s = np.asarray(s, dtype=float)
    w = np.asarray(w, dtype=float)
    dw = np.asarray(dw, dtype=float)
    cov = np.asarray(cov, dtype=float)
    d = np.asarray(offset, dtype=float).reshape(1, 3)
    f = accel_physical(s, w, dw, d)[:, 0]
    A = np.zeros((s.shape[0], 9, 9))
    A[:, 0:3] = accel_jacobian_motion(w, d)[:, 0]
    A[:, 3:9, 3:9] = np.eye(6)
    cov_f = A @ cov @ np.swapaxes(A, 1, 2)
    cov_f = 0.5 * (cov_f + np.swapaxes(cov_f, 1, 2))
    return f, cov_f


def fuse_motion(accel, gyro, positions, *, accel_std, gyro_std, point=None, reference=0,
                accel_valid=None, gyro_valid=None, accel_gain=None, accel_bias=None,
                gyro_gain=None, gyro_bias=None, time=None, max_iter=30, tol=1e-12):
    """The array's ML estimate of ω, ω̇ and the specific force at ``point``,
    sample by sample, with covariances.

    Parameters
    ----------
    accel : array_like, shape (n, K, 3) — m/s², board frame
    gyro : array_like, shape (n, G, 3) — rad/s, board frame
    positions : array_like, shape (K, 3)
        Accelerometer triad positions, m, board frame.
    accel_std : float or array_like, shape (K,) — m/s² per axis and sample
    gyro_std : float or array_like, shape (G,) — rad/s per axis and sample
    point : array_like, shape (3,), optional, keyword-only
        Where to give the specific force, m, board frame (the same frame and
        origin as ``positions``). Default: the reference triad.
    reference : int, keyword-only
        The triad whose position is the origin of the motion estimate.
    accel_valid, gyro_valid : array_like of bool, shapes (n, K), (n, G), optional
    accel_gain, accel_bias, gyro_gain, gyro_bias : array_like, optional
        Intrinsics of the readings (``y = T u + b``), as for
        :func:`~imuarray.fusion.motion.estimate_motion`.
    time : array_like, shape (n,), optional, keyword-only
        Sample times, s, carried into the result.
    max_iter, tol
        Gauss–Newton settings of :func:`~imuarray.fusion.motion.estimate_motion`.

    Returns
    -------
    FusedImu

    Examples
    --------
    Four triads spinning at 30 rad/s: the fused IMU at the centre of the
    first two reads the centripetal pull of that point.

    >>> import numpy as np
    >>> from imuarray.fusion.model import accel_physical
    >>> r = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]])
    >>> w = np.array([[0, 0, 30.0]])
    >>> y = accel_physical(np.array([[0, 0, 9.81]]), w, np.zeros((1, 3)), r)
    >>> out = fuse_motion(y, np.repeat(w[:, None], 4, 1), r, accel_std=0.01,
    ...                   gyro_std=0.001, point=[0.01, 0, 0])
    >>> (out.specific_force.round(9) + 0.0).tolist(), out.omega_cov.shape
    ([[-9.0, 0.0, 9.81]], (1, 3, 3))
    """
    r = np.asarray(positions, dtype=float)
    m = estimate_motion(accel, gyro, r, accel_std=accel_std, gyro_std=gyro_std,
                        accel_valid=accel_valid, gyro_valid=gyro_valid, reference=reference,
                        accel_gain=accel_gain, accel_bias=accel_bias, gyro_gain=gyro_gain,
                        gyro_bias=gyro_bias, max_iter=max_iter, tol=tol)
    p = r[reference] if point is None else np.asarray(point, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"point must be three finite coordinates in m; got {point!r}")
    offset = p - r[reference]
    f, cov = move_to_point(m.s, m.w, m.dw, m.cov, offset)
    return FusedImu(point=offset, specific_force=f, omega=m.w, domega=m.dw, cov=cov,
                    valid=m.determined.copy(), time=_times(time, m.w.shape[0]))


def _times(time, n):
    if time is None:
        return None
    t = np.asarray(time, dtype=float)
    if t.shape != (n,):
        raise ValueError(f"time must have shape ({n},); got {t.shape}")
    return t.copy()


def filter_motion(ekf, time, accel, gyro, *, accel_valid=None, gyro_valid=None, point=None):
    """The streaming filter's ω, ω̇ and specific force at ``point``, sample
    by sample, with the covariances of its motion states.

    Parameters
    ----------
    ekf : imuarray.fusion.ArrayEKF
        A filter set up for the array (e.g. ``ArrayEKF.from_calibration``); it
        is run from its current state (initialised from the first sample)
        and left at the last one. With read-out timing (``ekf.readout``)
        the readings are first brought to the frame instants.
    time : array_like, shape (n,) — s, strictly increasing
    accel : array_like, shape (n, K, 3) — m/s², board frame, raw readings
        (the filter removes the intrinsics it was given)
    gyro : array_like, shape (n, G, 3) — rad/s
    accel_valid, gyro_valid : array_like of bool, shapes (n, K), (n, G), optional
    point : array_like, shape (3,), optional, keyword-only
        Where to give the specific force, m, relative to the filter's
        reference triad, board frame. Default: the reference triad.

    Returns
    -------
    FusedImu
        ``cov`` is the filter's covariance of the motion states moved to
        ``point`` (the positions' uncertainty enters through the filter's
        correlations).
    """
    from threadpoolctl import threadpool_limits  # lazy, as the filter's own loop

    t = np.asarray(time, dtype=float)
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    n = t.shape[0]
    av = np.ones(accel.shape[:2], bool) if accel_valid is None else np.asarray(accel_valid, bool)
    gv = np.ones(gyro.shape[:2], bool) if gyro_valid is None else np.asarray(gyro_valid, bool)
    offset = np.zeros(3) if point is None else np.asarray(point, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"point must be three finite coordinates in m; got {point!r}")
    if getattr(ekf, "readout", None) is not None:  # readings at the frame instants
        accel, gyro = ekf.readout.correct_log(t, accel, gyro, av, gv)
    x = np.full((n, 9), np.nan)
    P = np.full((n, 9, 9), np.nan)
    with threadpool_limits(limits=1, user_api="blas"):
        for i in range(n):
            if i == 0:
                ekf.initialize(accel[0], gyro[0], accel_valid=av[0], gyro_valid=gv[0])
            else:
                ekf.predict(t[i] - t[i - 1])
            ekf.update(accel[i], gyro[i], accel_valid=av[i], gyro_valid=gv[i])
            x[i] = ekf.x[:9]
            P[i] = ekf.P[:9, :9]
    f, cov = move_to_point(x[:, 0:3], x[:, 3:6], x[:, 6:9], P, offset)
    return FusedImu(point=offset, specific_force=f, omega=x[:, 3:6].copy(),
                    domega=x[:, 6:9].copy(), cov=cov, valid=np.ones(n, bool), time=t.copy())
