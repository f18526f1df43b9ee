"""What the online self-calibrating filter (:mod:`imuarray.fusion.online`)
returns: one sample's statistics and a whole run's kept estimates. Frozen,
shape-documented records; nothing here computes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["OnlineUpdate", "OnlineResult"]


@dataclass(frozen=True)
class OnlineUpdate:
    """What one :meth:`OnlineCalibrator.update` computed.

    Attributes
    ----------
    used : bool — the sample entered (False: no valid gyroscope, the
        reference accelerometer masked, or fewer than 3 accelerometers)
    motion : ndarray, shape (9,) — ``[s (m/s²), ω (rad/s), ω̇ (rad/s²)]`` of
        the sample, fitted at the parameters before the update
    nis : float — motion-fitted residual χ² over the local misfit scale
    dof : int — rows minus the 9 motion parameters (0 if not used)
    accel_weight : ndarray, shape (K,) — Huber weight of each accel triad
        (1: full weight, 0: masked)
    gyro_weight : ndarray, shape (G,)
    """

    used: bool
    motion: np.ndarray
    nis: float
    dof: int
    accel_weight: np.ndarray
    gyro_weight: np.ndarray


@dataclass(frozen=True)
class OnlineResult:
    """The output of :meth:`OnlineCalibrator.run`.

    Attributes
    ----------
    time : ndarray, shape (n,) — s, the kept samples (every ``decimate``-th used one)
    specific_force : ndarray, shape (n, 3) — fitted ``s`` at the reference, m/s²
    omega : ndarray, shape (n, 3) — fitted ω, rad/s
    domega : ndarray, shape (n, 3) — fitted ω̇, rad/s²
    positions : ndarray, shape (n, K, 3) — m, relative to the reference
    position_std : ndarray, shape (n, K, 3) — m, sandwich σ at the kept
        samples (recomputed every ``cov_every`` kept samples, held between)
    nis, dof : ndarray, shape (n,) — of the kept samples
    excited : ndarray of bool, shape (n, K, 3) — the gyroscopes' motion so far
        determines the coordinate to better than ``excitation_std``
        (:meth:`~imuarray.fusion.online.OnlineCalibrator.not_excited`), at
        the samples where σ was recomputed (held between)
    n_samples, n_used, n_static_poses : int
    downweighted_share : float — triad updates with a Huber weight < 1
    nothing_share : float — triad updates down-weighted below 0.01
    mean_nis_dof : float — Σ NIS / Σ dof over every used sample
    final_positions : ndarray, shape (K, 3) — m
    final_position_cov : ndarray, shape (K - 1, 3, K - 1, 3) — m², the
        joint sandwich covariance of the non-reference positions (exact)
    misfit_scale : float — κ̄ at the end (variance ratio to the white noise)
    """

    time: np.ndarray
    specific_force: np.ndarray
    omega: np.ndarray
    domega: np.ndarray
    positions: np.ndarray
    position_std: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    excited: np.ndarray
    n_samples: int
    n_used: int
    n_static_poses: int
    downweighted_share: float
    nothing_share: float
    mean_nis_dof: float
    final_positions: np.ndarray
    final_position_cov: np.ndarray
    misfit_scale: float
