"""The reported covariance of :class:`imuarray.fusion.online.OnlineCalibrator`:
score blocks (time segments and static poses) kept as the filter runs, each
block's score taken at the estimate that leaves it out (CR3), and the
sandwich shrunk towards the model covariance scaled by the measured design
effect with the Ledoit–Wolf weight. The derivation and its measurements are
in ``docs/online_filter.md``.

A base class of the filter, not a thing of its own: its methods read the
filter's state (``_segs``, ``_seg_start``, ``_eta_w``, ``_Lw``, ``_th``,
``_poses``, ``_frozen``, ``_S_gone``, ``_cf``, ``_Lh``, ``_lay``,
``misfit_scale``, ``_information()``).

This module imports numpy and scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve

__all__ = ["SegmentSandwich"]


class SegmentSandwich:
    """The covariance half of the online filter (see the module)."""

    def _close_segment(self):
        """End the open sandwich segment: keep its ``(a_g, S_g)``; beyond
        ``_max_segs`` kept, keep only the oldest one's scores (at this θ)
        and add its information to ``_S_gone``."""
        eta0, L0 = self._seg_start
        self._segs.append((self._eta_w - eta0, self._Lw - L0))
        self._seg_start = (self._eta_w.copy(), self._Lw.copy())
        self._n_seg += 1
        if len(self._segs) > self._max_segs:
            a, S = self._segs.pop(0)
            Lam = self._information()[0]
            u = a - S @ self._th
            self._frozen.append((self._corrected_score(Lam, u, S), u))
            self._S_gone += S

    def _corrected_score(self, Lam, u, S):
        """One block's score at θ with its leverage removed, in units of
        ``Λ``: ``Λ (Λ − S/κ̄)⁻¹ u/κ̄`` (``u``, ``S`` white scale), the score
        the block has at the estimate that leaves it out (CR3)."""
        k = self.misfit_scale
        u = u / k
        try:
            w = cho_solve(cho_factor(Lam - S / k, lower=True, check_finite=False), u,
                          check_finite=False)
        except np.linalg.LinAlgError:  # the block alone determines a direction
            return u
        return u + S @ w / k

    def _blocks(self):
        """Every score block at the current θ, white scale: ``(u, S)`` of the
        kept and the open segment and of the static poses."""
        th = self._th
        n = self._lay.n
        eta0, L0 = self._seg_start
        out = [(a - S @ th, S) for a, S in self._segs + [(self._eta_w - eta0, self._Lw - L0)]]
        for cols, dL, dg, th_lin in self._poses:
            S = np.zeros((n, n))
            S[np.ix_(cols, cols)] = dL
            u = np.zeros(n)
            u[cols] = dg - dL @ (th[cols] - th_lin)
            out.append((u, S))
        return out

    def _sandwich_parts(self):
        """What the reported covariance is built from (see the module).

        Returns
        -------
        U : ndarray, shape (n, B) — every block's leverage-corrected score,
            units of ``Λ`` (the segments let go at the time they left)
        lam : float — shrinkage weight towards the scaled model covariance
        c : float — design effect: the misfit of the data's information
            measured by the uncorrected scores against what the model
            expects of them in the position metric
        """
        Lam = self._information()[0]
        k = self.misfit_scale
        nr, n = self._lay.n_r, self._lay.n
        E = np.zeros((n, nr))
        E[np.arange(nr), np.arange(nr)] = 1.0
        Xp = cho_solve(self._cf, E, check_finite=False)  # Λ⁻¹ E
        Lc = np.linalg.cholesky(0.5 * (Xp[:nr] + Xp[:nr].T))
        Y = np.linalg.solve(Lc, Xp.T).T  # (n, nr): Yᵀ u, a score whitened by C_p
        U = [f[0] for f in self._frozen]
        # the segments let go: their leverage, small by then, left out of den
        num = sum(float(np.sum((Y.T @ f[1]) ** 2)) for f in self._frozen) / k ** 2
        den = float(np.sum(Y * (self._S_gone @ Y))) / k
        for u, S in self._blocks():
            U.append(self._corrected_score(Lam, u, S))
            num += float(np.sum((Y.T @ u) ** 2)) / k ** 2
            Q = S @ Y / k
            den += float(np.sum(Y * Q)) - float(np.sum(Q * cho_solve(self._cf, Q,
                                                                    check_finite=False)))
        U = np.stack(U, axis=1)
        B = U.shape[1]
        if B < 2 or den <= 0:
            return U, 0.0, 1.0
        c = num / den
        Z = Y.T @ U
        P = Y.T @ self._Lh @ Y
        Sz = Z @ Z.T + P
        Tz = c * np.eye(nr) - (c - 1.0) * P
        # Ledoit–Wolf weight: the sampling variance of Σ z zᵀ over its
        # squared distance to the target
        mean = Z @ Z.T / B
        b2 = sum(float(np.sum((np.outer(z, z) - mean) ** 2)) for z in Z.T)
        d2 = float(np.sum((Sz - Tz) ** 2))
        lam = 1.0 if d2 <= 0 else min(b2, d2) / d2
        return U, lam, c

    def covariance(self, columns=None):
        """Covariance of ``θ`` (or of the given columns of ``θ``) at the
        current state: the sandwich of the leverage-corrected block scores,
        shrunk towards the model covariance scaled by the design effect
        (see the module, "reported covariance").

        Parameters
        ----------
        columns : array_like of int, optional — default all of ``θ``

        Returns
        -------
        ndarray, shape (c, c)
        """
        n = self._lay.n
        cols = np.arange(n) if columns is None else np.asarray(columns, np.int64)
        E = np.zeros((n, cols.size))
        E[cols, np.arange(cols.size)] = 1.0
        X = cho_solve(self._cf, E, check_finite=False)  # Λ⁻¹ E, (n, c)
        U, lam, c = self._sandwich_parts()
        V = X.T @ U
        P = X.T @ self._Lh @ X
        C = (1.0 - lam) * (V @ V.T + P) + lam * (c * X[cols] - (c - 1.0) * P)
        return 0.5 * (C + C.T)
