"""The state of :class:`imuarray.fusion.ekf.ArrayEKF` in information form:
the state vector, its layout, Eq. 1 linearised at it, and the information
matrix with the covariance recovered from it on demand.

The filter keeps the **information matrix** ``Λ = P⁻¹`` of the
state, not ``P``. Each accelerometer row touches only the nine motion
states, its own position and its own bias, so the update ``Λ⁺ = Λ + Hᵀ R⁻¹
H`` is a sum of 12 × 12 (15 × 15) blocks, ``O(K)`` work; the state change
``δx = Λ⁺⁻¹ Hᵀ R⁻¹ ν`` costs one Cholesky factorisation of ``Λ⁺`` and
triangular solves — no explicit inverse, no ``n × m`` gain, no ``O(n² m)``
covariance product (with m ≈ n rows per sample, that product is what makes a
covariance-form EKF slow here). The factorisation is of ``Λ⁺`` with its rows
and columns reversed, so that the motion states come last and the motion
rows of ``P⁺`` cost one triangular solve. The prediction is exact in
information form: ``Λ ← F⁻ᵀ Λ F⁻¹`` (row and column axpys, ``F = I + A
dt``), then the process noise by the Woodbury identity, a rank-9 downdate
``Λ − Bᵀ B`` computed so that ``Λ`` stays exactly symmetric. ``P`` itself is
recovered only when asked for (:attr:`ArrayEKF.P`, ``position_cov``), with
``dpotri``; the blocks of it that the gate reads, and the position σ that
:meth:`ArrayEKF.run` keeps, come from the Cholesky factor of an update with
one triangular inversion (``dtrtri``). The information form is the
same filter as the covariance form in exact arithmetic (the tests hold it
to filterpy's ``ExtendedKalmanFilter.update`` to 1e-9 in units of σ); it
replaces the Joseph form: ``Λ + Hᵀ R⁻¹ H`` is a sum of positive
semi-definite terms, and positive definiteness is checked by the Cholesky
factorisation of every update.

Internal API of :mod:`imuarray.fusion`: :class:`InformationState` is the
base of the filter class.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotri

from imuarray.errors import FilterDivergence
from imuarray.fusion._checks import noise_std
from imuarray.fusion.model import (MOTION_SLICES, accel_jacobian_motion, accel_linearization,
                                   accel_physical, axis_offset_linearization)

__all__ = ["InformationState", "spd_inverse_from_factor", "per_triad_var",
           "prior_position_cov"]

_N_MOTION = 9
_S, _W, _DW = MOTION_SLICES["s"], MOTION_SLICES["w"], MOTION_SLICES["dw"]


def per_triad_var(std, count, name):
    """Standard deviations (scalar, (count,) or (count, 3)) as variances of
    shape (count, 3)."""
    return noise_std(std, count, name, per_axis=True) ** 2


def prior_position_cov(position_std, K):
    """The prior covariance (K, 3, 3), m², of the positions from their σ
    (scalar, (K,) or (K, 3), m) or their covariance ((K, 3, 3), m²)."""
    a = np.asarray(position_std, dtype=float)
    if a.shape == (K, 3, 3):
        return 0.5 * (a + np.swapaxes(a, 1, 2))
    var = per_triad_var(a, K, "position_std")
    return var[:, :, None] * np.eye(3)


def spd_inverse_from_factor(L, reversed_order=False):
    """``(L Lᵀ)⁻¹`` from the lower Cholesky factor ``L`` (LAPACK ``dpotri``),
    both triangles filled, exactly symmetric; with ``reversed_order`` ``L``
    is the factor of the matrix with its rows and columns reversed, and the
    inverse is returned in the original order."""
    X, info = dpotri(L, lower=1)
    if info != 0:
        raise FilterDivergence(f"covariance recovery failed (LAPACK info {info})")
    low = np.tril(X)
    out = low + np.tril(X, -1).T
    return np.ascontiguousarray(out[::-1, ::-1]) if reversed_order else out


class InformationState:
    """State vector ``x`` and information matrix ``Λ`` of a filter of the
    motion, the K accelerometer positions (the reference left out) and,
    optionally, the K accelerometer biases; the layout is the one of
    :mod:`imuarray.fusion.ekf`.

    Parameters
    ----------
    n_accel : int — K
    reference : int — triad fixed at the origin
    estimate_accel_bias : bool — the biases are states

    The state starts at zero with no covariance: the filter sets both
    (``_x`` and ``_set_pending``).
    """

    def __init__(self, n_accel, reference, estimate_accel_bias, axis_offsets=None):
        K = int(n_accel)
        # (K, 3, 3) m or None: each accelerometer axis's sensing point
        # relative to its triad's (see linearize)
        self.axis_offsets = axis_offsets
        reference = int(reference)
        self.n_accel = K
        self.reference = reference
        self.estimate_accel_bias = bool(estimate_accel_bias)
        # state layout: positions of the non-reference triads ascending,
        # biases of ``_order`` = non-reference triads ascending, then the
        # reference (see :mod:`imuarray.fusion.ekf`)
        self._nonref = np.array([k for k in range(K) if k != reference], dtype=int)
        self._order = np.r_[self._nonref, reference]
        self._n_pos = 3 * (K - 1)
        n = _N_MOTION + self._n_pos + (3 * K if estimate_accel_bias else 0)
        self.n_states = n
        self._pos = slice(_N_MOTION, _N_MOTION + self._n_pos)
        self._bias = slice(_N_MOTION + self._n_pos, n) if estimate_accel_bias else None
        self._r_t = np.zeros((K, 3))  # positions in triad order (reference 0)
        # the own states of every triad (triad order) for the compiled
        # loops: columns [position (3), bias (3)], -1 where absent (the
        # reference's position)
        i3 = np.arange(3)
        n_grp = 2 if estimate_accel_bias else 1
        own = -np.ones((K, 3 * n_grp), dtype=np.int64)
        own[self._nonref, :3] = _N_MOTION + 3 * np.arange(K - 1)[:, None] + i3
        if estimate_accel_bias:
            own[self._order, 3:6] = self._bias.start + 3 * np.arange(K)[:, None] + i3
        self._own = own
        self._own_kind = np.arange(n_grp, dtype=np.int64)  # 0 position, 1 bias
        # the same, compacted (present states first), for the covariance blocks
        own_c = -np.ones_like(own)
        for k in range(K):
            present = own[k][own[k] >= 0]
            own_c[k, :present.size] = present
        self._own_c = own_c
        self._x = np.zeros(n)
        self._lam = None
        self._P_pending = None
        self._P_cache = None
        self._Pm = None
        self._Pown = None
        self._since_refresh = 0

    @property
    def x(self):
        """State vector, shape (n_states,) (a copy). Order: see :mod:`imuarray.fusion.ekf`."""
        return self._x.copy()

    @x.setter
    def x(self, value):
        v = np.array(value, dtype=float)
        if v.shape != (self.n_states,) or not np.all(np.isfinite(v)):
            raise ValueError(f"x must be finite with shape ({self.n_states},); got {v.shape}")
        self._x = v

    @property
    def P(self):
        """State covariance, shape (n_states, n_states) (a copy), recovered
        from the information matrix the filter keeps (one ``dpotrf`` and
        one ``dpotri``, cached until the state changes)."""
        return self._covariance().copy()

    @P.setter
    def P(self, value):
        v = np.array(value, dtype=float)
        n = self.n_states
        if v.shape != (n, n) or not np.all(np.isfinite(v)):
            raise ValueError(f"P must be finite with shape ({n}, {n}); got {v.shape}")
        self._set_pending(np.ascontiguousarray(0.5 * (v + v.T)))

    @property
    def specific_force(self):
        """Specific force at the reference triad, shape (3,), m/s²."""
        return self._x[_S].copy()

    @property
    def omega(self):
        """Angular velocity estimate, shape (3,), rad/s."""
        return self._x[_W].copy()

    @property
    def domega(self):
        """Angular acceleration estimate, shape (3,), rad/s²."""
        return self._x[_DW].copy()

    @property
    def positions(self):
        """Position estimates, shape (K, 3), m; the reference row is zero."""
        out = np.zeros((self.n_accel, 3))
        out[self._nonref] = self._x[self._pos].reshape(-1, 3)
        return out

    @property
    def position_cov(self):
        """Covariance of each position estimate, shape (K, 3, 3), m²; the
        reference block is zero."""
        out = np.zeros((self.n_accel, 3, 3))
        P = self._covariance()
        Prr = P[self._pos, self._pos].reshape(self.n_accel - 1, 3, self.n_accel - 1, 3)
        out[self._nonref] = np.einsum("kikj->kij", Prr)
        return out

    @property
    def accel_bias_estimate(self):
        """Accelerometer bias estimates, shape (K, 3), m/s² (None unless
        the biases are states)."""
        if self._bias is None:
            return None
        out = np.empty((self.n_accel, 3))
        out[self._order] = self._x[self._bias].reshape(-1, 3)
        return out

    def state_slices(self):
        """Named slices of the state vector: ``s``, ``w``, ``dw``,
        ``positions`` (the K − 1 non-reference triads in index order) and,
        with biases, ``accel_bias`` (non-reference triads, then the
        reference)."""
        out = dict(MOTION_SLICES, positions=self._pos)
        if self._bias is not None:
            out["accel_bias"] = self._bias
        return out

    # ------------------------------------------- the model at the state --
    def linearize(self):
        """Prediction and Jacobian blocks of Eq. 1 at the current state.

        Returns
        -------
        a_pred : ndarray, shape (K, 3) — predicted specific force at every
            triad (plus the bias states, if any), m/s²
        J_motion : ndarray, shape (K, 3, 9) — d a_k / d[s, w, dw]
        J_position : ndarray, shape (3, 3) — d a_k / d r_k, the same for all k

        With :attr:`axis_offsets`, axis ``a`` of triad ``k`` is Eq. 1 at
        ``r_k + δ_ka``: its value and motion Jacobian gain the offset's term
        (:func:`~imuarray.fusion.model.axis_offset_linearization`), its
        position Jacobian is unchanged.
        """
        x = self._x
        if self.reference == 0:  # the non-reference rows are one slice
            self._r_t[1:] = x[self._pos].reshape(-1, 3)
        else:
            self._r_t[self._nonref] = x[self._pos].reshape(-1, 3)
        a_pred, J, C = accel_linearization(x[_S], x[_W], x[_DW], self._r_t)
        if self.axis_offsets is not None:
            a_off, J_off = axis_offset_linearization(x[_W], x[_DW], self.axis_offsets)
            a_pred += a_off
            J += J_off
        if self._bias is not None:
            a_pred += x[self._own[:, 3:6]]
        return a_pred, J, C

    def initialize(self, accel, gyro, *, accel_valid=None, gyro_valid=None):
        """Set the motion states from one sample, keeping the covariance.

        ``w`` becomes the mean of the valid gyroscope triads; ``s`` and
        ``dw`` the least-squares solution of Eq. 1 at the current positions
        given that ``w``. Positions and biases are left alone.

        Parameters
        ----------
        accel : array_like, shape (K, 3) — m/s²
        gyro : array_like, shape (G, 3) — rad/s
        accel_valid, gyro_valid : array_like of bool, optional
        """
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        av = np.ones(accel.shape[0], bool) if accel_valid is None else np.asarray(accel_valid, bool)
        gv = np.ones(gyro.shape[0], bool) if gyro_valid is None else np.asarray(gyro_valid, bool)
        av = av & np.all(np.isfinite(accel), axis=1)
        gv = gv & np.all(np.isfinite(gyro), axis=1)
        accel, gyro = self._correct(accel, gyro)
        if gv.any():
            self._x[_W] = gyro[gv].mean(axis=0)
        if av.any():
            r = self.positions[av]
            w = self._x[None, _W]
            y = accel[av] - accel_physical(np.zeros((1, 3)), w, np.zeros((1, 3)), r)[0]
            if self._bias is not None:
                y = y - self.accel_bias_estimate[av]
            if self.axis_offsets is not None:
                a_off, J_off = axis_offset_linearization(w[0], np.zeros(3), self.axis_offsets[av])
                y = y - a_off
            if av.sum() < 3:  # dw is not determined: set s only
                self._x[_S] = y.mean(axis=0)
            else:
                # y_k = s + dw x r_k is linear in [s, dw]: least squares
                Jm = accel_jacobian_motion(w, r)[0]
                if self.axis_offsets is not None:
                    Jm = Jm + J_off  # the offsets' term is linear in dw too
                M = np.concatenate([Jm[..., _S], Jm[..., _DW]], axis=2).reshape(-1, 6)
                sol = np.linalg.lstsq(M, y.ravel(), rcond=None)[0]
                self._x[_S] = sol[:3]
                self._x[_DW] = sol[3:]

    def measurement_matrix(self, gyro_count=1):
        """The dense Jacobian ``H`` of all triads at the current state, for
        comparisons and tests (the filter itself never forms it).

        Parameters
        ----------
        gyro_count : int — number of gyroscope triads G

        Returns
        -------
        ndarray, shape (3 K + 3 G, n_states) — accel rows in triad order,
            then the gyro rows
        """
        _, J, Ar = self.linearize()
        K = self.n_accel
        H = np.zeros((3 * K + 3 * gyro_count, self.n_states))
        for k in range(K):
            H[3 * k:3 * k + 3, :9] = J[k]
            if k != self.reference:
                i = self._own[k, 0]
                H[3 * k:3 * k + 3, i:i + 3] = Ar
            if self._bias is not None:
                i = self._own[k, 3]
                H[3 * k:3 * k + 3, i:i + 3] = np.eye(3)
        for g in range(gyro_count):
            H[3 * K + 3 * g:3 * K + 3 * g + 3, _W] = np.eye(3)
        return H

    # -------------------------------------------------- covariance recovery --
    def _set_pending(self, P):
        """Take ``P`` as the covariance; it becomes the information matrix
        at the next predict or update (where a non-positive-definite ``P`` is
        reported as a divergence)."""
        self._P_pending = P
        self._lam = None
        self._P_cache = None
        self._factor = self._factor_blocks = None

    def _ensure_information(self):
        P = self._P_pending
        if P is None:
            return
        L, info = dpotrf(P, lower=1, clean=0, overwrite_a=0)
        if info != 0:
            raise FilterDivergence(
                f"the state covariance is not positive definite (LAPACK info {info}); "
                "re-initialise the filter")
        self._lam = np.ascontiguousarray(spd_inverse_from_factor(L))
        self._P_pending = None
        self._P_cache = P
        self._Pm = np.ascontiguousarray(P[:9])
        self._refresh_blocks(P)

    def _covariance(self):
        """The full state covariance (recovered from the information matrix
        with one Cholesky factorisation and ``dpotri``, cached until the
        state changes)."""
        if self._P_pending is not None:
            return self._P_pending
        if self._P_cache is None:
            L, info = dpotrf(self._lam.T, lower=1, clean=0, overwrite_a=0)
            if info != 0:
                raise FilterDivergence(
                    f"the information matrix is not positive definite (LAPACK info "
                    f"{info}); re-initialise the filter")
            self._P_cache = spd_inverse_from_factor(L)
            self._refresh_blocks(self._P_cache)
        return self._P_cache

    def _own_blocks(self, P):
        """The covariance block of each ordered triad's own states (position,
        then bias), shape (K, m, m), zero where a triad has fewer."""
        oc = self._own_c
        valid = oc >= 0
        i = np.where(valid, oc, 0)
        return P[i[:, :, None], i[:, None, :]] * (valid[:, :, None] & valid[:, None, :])

    def _refresh_blocks(self, P):
        self._Pown = self._own_blocks(P)
        self._since_refresh = 0
