"""What :class:`imuarray.fusion.online.OnlineCalibrator` reports about itself
between samples: the positions' covariance and σ, the noise levels in use,
the innovation statistics, and which coordinates the motion has not yet
excited.

A base class of the filter, not a thing of its own: its methods read the
filter's state.

This module imports numpy and scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve

from imuarray.fusion.model import centripetal_matrix

__all__ = ["OnlineReport"]


class OnlineReport:
    """The reporting half of the online filter (see the module)."""

    @property
    def position_cov(self):
        """Joint sandwich covariance of the non-reference positions, shape
        (K - 1, 3, K - 1, 3), m² (triads in index order, reference left out)."""
        K = self.n_accel
        C = self.covariance(np.arange(self._lay.n_r))
        return C.reshape(K - 1, 3, K - 1, 3)

    @property
    def accel_std(self):
        """White-noise σ of every accelerometer triad, shape (K,), m/s² (given,
        or pooled from the static poses so far)."""
        return np.sqrt(self._noise()[0])

    @property
    def gyro_std(self):
        """White-noise σ of every gyroscope triad, shape (G,), rad/s."""
        return np.sqrt(self._noise()[1])

    @property
    def noise_levels_known(self):
        """Whether the white-noise levels are set (given, or pooled from the
        static poses so far)."""
        try:
            self._noise()
        except ValueError:
            return False
        return True

    @property
    def downweighted_share(self):
        """Share of the triad updates so far with a Huber weight below one."""
        return self._n_down / max(self._n_triads, 1)

    @property
    def nothing_share(self):
        """Share of the triad updates so far down-weighted below 0.01."""
        return self._n_nothing / max(self._n_triads, 1)

    @property
    def mean_nis_dof(self):
        """Σ NIS / Σ dof over the samples so far."""
        return self._nis_sum / max(self._nis_dof, 1)

    def position_stats(self):
        """σ of every position coordinate (K, 3), the share of its posterior
        information that comes from the readings (K, 3) and the σ the
        readings alone would give (K, 3, m; inf before any); zero (inf for
        the last) for the reference."""
        K, n, nr = self.n_accel, self._lay.n, self._lay.n_r
        E = np.zeros((n, nr))
        E[np.arange(nr), np.arange(nr)] = 1.0
        X = cho_solve(self._cf, E, check_finite=False)
        var = np.diag(self.covariance(np.arange(nr)))
        data = np.einsum("ij,ik,kj->j", X, (self._Lw + self._Ls) / self.misfit_scale, X)
        xd = X[np.arange(nr), np.arange(nr)]
        share = data / np.maximum(xd, 1e-300)
        with np.errstate(divide="ignore"):
            data_var = np.where(data > 0, xd * xd / np.maximum(data, 1e-300), np.inf)
        sd = np.zeros((K, 3))
        sh = np.zeros((K, 3), bool)
        dsd = np.full((K, 3), np.inf)
        m = self._lay.r[:, 0] >= 0
        sd[m] = np.sqrt(np.maximum(var, 0.0)).reshape(-1, 3)
        sh[m] = share.reshape(-1, 3)
        dsd[m] = np.sqrt(data_var).reshape(-1, 3)
        return sd, sh, dsd

    def position_std(self):
        """σ of every position coordinate, shape (K, 3), m (zero for the
        reference): the sandwich, exact at the current state."""
        return self.position_stats()[0]

    def _excitation(self, t, w, ia, weight=1.0):
        """Add the position information this sample's gyroscope motion gives
        (``Aᵀ A`` times the accelerometers' misfit ``weight`` over twice the
        noise and the local misfit variance, ``A`` the
        centripetal matrix at ω and the difference quotient of ω, the
        reading differenced against the reference)."""
        prev, self._w_prev = self._w_prev, (t, w)
        if prev is None or not 0.0 < t - prev[0] < 0.1:
            return
        A = centripetal_matrix(w, (w - prev[1]) / (t - prev[0]))
        va = self._noise()[0]
        self._exc[ia] += (weight * A.T @ A)[None] / (2.0 * self.local_misfit
                                                     * va[ia, None, None])

    def excitation_std(self):
        """σ of every position coordinate that the gyroscopes' motion so
        far would give (the information at ω and its difference quotient,
        per triad), shape (K, 3), m; inf where not determined, zero for the
        reference."""
        out = np.full((self.n_accel, 3), np.inf)
        for k in range(self.n_accel):
            if k == self.reference:
                out[k] = 0.0
                continue
            E = self._exc[k]
            lam = np.linalg.eigvalsh(E)
            if lam[0] > 1e-12 * max(lam[-1], 1e-300):
                out[k] = np.sqrt(np.diag(np.linalg.inv(E)))
        return out

    def not_excited(self, excitation_std=1e-4):
        """Names (``'r3.z'``) of the position coordinates that the motion
        has not yet excited: the gyroscopes' motion so far would determine
        them to no better than ``excitation_std`` (m), whatever the prior
        says (:meth:`excitation_std`).

        Examples
        --------
        >>> import numpy as np
        >>> from imuarray.fusion import OnlineCalibrator
        >>> r = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]])
        >>> OnlineCalibrator(r, accel_std=0.01, gyro_std=0.001, n_gyro=1,
        ...                  intrinsics="fixed").not_excited()[:4]
        ['r1.x', 'r1.y', 'r1.z', 'r2.x']
        """
        m = self._lay.r >= 0
        bad = m & ~(self.excitation_std() <= excitation_std)
        return [f"r{k}.{'xyz'[a]}" for k, a in zip(*np.nonzero(bad))]
