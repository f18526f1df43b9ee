"""What the streaming filter returns: one update's statistics and a whole
run's kept states. Frozen, shape-documented records; nothing here computes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["UpdateResult", "FilterResult"]


@dataclass(frozen=True)
class UpdateResult:
    """What one :meth:`ArrayEKF.update` computed. Entries of triads that were
    masked are zero (and ``*_used`` False).

    Attributes
    ----------
    accel_innovation : ndarray, shape (K, 3) — reading minus prediction, m/s²
    gyro_innovation : ndarray, shape (G, 3) — rad/s
    accel_innovation_cov : ndarray, shape (K, 3, 3) — prior covariance of each
        triad's innovation, (m/s²)² (its own-position block may be up to 16
        updates old, never smaller than the exact one: see :mod:`imuarray.fusion.ekf`)
    accel_nis : ndarray, shape (K,) — per-triad NIS against the prior
    gyro_nis : ndarray, shape (G,)
    accel_used, gyro_used : ndarray of bool, shape (K,), (G,) — valid and
        not gated, i.e. in the update
    accel_gated, gyro_gated : ndarray of bool — valid but rejected by the gate
    nis : float — NIS of everything that entered the update
    dof : int — its degrees of freedom (3 per accel triad + 3 for the fused
        gyroscope triads)
    """

    accel_innovation: np.ndarray
    gyro_innovation: np.ndarray
    accel_innovation_cov: np.ndarray
    accel_nis: np.ndarray
    gyro_nis: np.ndarray
    accel_used: np.ndarray
    gyro_used: np.ndarray
    accel_gated: np.ndarray
    gyro_gated: np.ndarray
    nis: float
    dof: int


@dataclass(frozen=True)
class FilterResult:
    """The output of :meth:`ArrayEKF.run`, kept at the chosen decimation.

    Attributes
    ----------
    time : ndarray, shape (n,) — s
    omega : ndarray, shape (n, 3) — angular velocity, rad/s
    domega : ndarray, shape (n, 3) — angular acceleration, rad/s²
    specific_force : ndarray, shape (n, 3) — at the reference triad, m/s²
    positions : ndarray, shape (n, K, 3) — m, relative to the reference
    position_std : ndarray, shape (n, K, 3) — m, one σ per axis, recovered at one
        kept state in ``std_every`` and held in between (see ``ArrayEKF.run``)
    nis : ndarray, shape (n,) — NIS of each kept update
    dof : ndarray of int, shape (n,)
    accel_gated : ndarray of int, shape (K,) — updates in which each accel
        triad was rejected by the gate (over all samples, not only kept ones)
    gyro_gated : ndarray of int, shape (G,)
    n_samples : int — samples filtered
    n_skipped : int — samples skipped (time not increasing)
    final_positions : ndarray, shape (K, 3) — m
    final_position_cov : ndarray, shape (K, 3, 3) — m²
    """

    time: np.ndarray
    omega: np.ndarray
    domega: np.ndarray
    specific_force: np.ndarray
    positions: np.ndarray
    position_std: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    accel_gated: np.ndarray
    gyro_gated: np.ndarray
    n_samples: int
    n_skipped: int
    final_positions: np.ndarray
    final_position_cov: np.ndarray
