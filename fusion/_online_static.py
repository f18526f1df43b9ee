"""The static poses and the noise levels of the online self-calibrating
filter (:mod:`imuarray.fusion.online`): each pose's mean readings enter
with its gravity eliminated, relinearised at the current parameters, and
the pooled within-pose scatter gives the white-noise levels.

A base class of the filter, not a thing of its own: its methods read and
advance the filter's state.

This module imports numpy.
"""

from __future__ import annotations

import logging

import numpy as np

from imuarray.fusion._online_parts import pose_information

__all__ = ["StaticPoses"]

log = logging.getLogger("imuarray.fusion.online")


class StaticPoses:
    """The static-pose half of the online filter (see the module)."""

    # ---------------------------------------------------------- noise --
    def _noise(self):
        if self._accel_var is None:
            if not (self._pose_dof > 0).all():
                raise ValueError(
                    "no noise level: pass accel_std= and gyro_std= (m/s², rad/s per sample), "
                    "or give static poses first (update_static, or a log with pose labels)")
            self._accel_var = self._pose_ss / self._pose_dof
            log.info("accel noise from the static poses: median %.3g m/s²",
                     float(np.sqrt(np.median(self._accel_var))))
        if self._gyro_var is None:
            if not (self._pose_dof_g > 0).all():
                raise ValueError(
                    "no gyroscope noise level: pass gyro_std= (rad/s per sample) or give "
                    "static poses first")
            self._gyro_var = self._pose_ss_g / self._pose_dof_g
        return self._accel_var, self._gyro_var

    # ---------------------------------------------------- static poses --
    def update_static(self, accel_mean, accel_count, gyro_mean, gyro_count, *,
                      accel_scatter=None, gyro_scatter=None):
        """Add one static pose: the mean readings over the pose.

        ``ȳ_k = T_k g + b_k`` for every accelerometer (``g`` the pose's
        gravity, of magnitude ``gravity``, a nuisance eliminated here) and
        ``ȳ_j = b_j`` for every gyroscope, each weighted by its count over
        the white-noise variance.

        Parameters
        ----------
        accel_mean : array_like, shape (K, 3) — m/s²
        accel_count : array_like, shape (K,) — valid samples behind each mean
        gyro_mean : array_like, shape (G, 3) — rad/s
        gyro_count : array_like, shape (G,)
        accel_scatter, gyro_scatter : array_like, shape (K,) / (G,), optional
            Sum of squared deviations from the mean over the pose (all three
            axes): pooled into the noise levels when those are not given.
        """
        K, G = self.n_accel, self.n_gyro
        ya = np.asarray(accel_mean, float)
        na = np.asarray(accel_count, float)
        yg = np.asarray(gyro_mean, float)
        ng = np.asarray(gyro_count, float)
        if ya.shape != (K, 3) or na.shape != (K,) or yg.shape != (G, 3) or ng.shape != (G,):
            raise ValueError(f"a static pose needs accel_mean ({K}, 3), accel_count ({K},), "
                             f"gyro_mean ({G}, 3), gyro_count ({G},)")
        self._timing_pose((ya, na, yg, ng, accel_scatter, gyro_scatter))
        if accel_scatter is not None:
            self._pose_ss += np.asarray(accel_scatter, float)
            self._pose_dof += 3 * np.maximum(na - 1, 0)
            if not self._noise_given[0]:
                self._accel_var = None  # pooled again over the poses so far
        if gyro_scatter is not None:
            self._pose_ss_g += np.asarray(gyro_scatter, float)
            self._pose_dof_g += 3 * np.maximum(ng - 1, 0)
            if not self._noise_given[1]:
                self._gyro_var = None
        if self.intrinsics == "fixed" or not (na > 0).any():
            return
        self._pose_data.append((ya, na, yg, ng))
        # the static part is small: relinearise every pose at the current θ
        # (Gauss–Newton over the poses so far), so that the first poses,
        # linearised at T = I, b = 0, do not bias the gains
        for _ in range(3):
            self._relinearise_static()
            self._solve()

    def _relinearise_static(self):
        """Recompute the static poses' information and scores at the current θ."""
        n = self._lay.n
        self._Ls = np.zeros((n, n))
        self._eta_s = np.zeros(n)
        self._poses = []
        for ya, na, yg, ng in self._pose_data:
            va, vg = self._noise()
            cols, dL, dg = pose_information(self._lay, *self._params(), va, vg, ya, na, yg, ng,
                                            self.gravity)
            th_lin = self._th[cols].copy()
            self._Ls[np.ix_(cols, cols)] += dL
            self._eta_s[cols] += dL @ th_lin + dg
            self._poses.append((cols, dL, dg, th_lin))
