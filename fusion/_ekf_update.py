"""The information update of the streaming filter and the statistics of
its gate: functions over arrays, and :class:`GatedUpdate`, the part of
:class:`imuarray.fusion.ekf.ArrayEKF` that runs them on the filter's state
(the gate's two stages, the own-state blocks it reads, kept from the
update's factor, and the position variances taken from that factor). ``kern``
is the module of per-step loops in use (:mod:`imuarray.fusion._ekf_kernels`
or its numpy reference :mod:`imuarray.fusion._ekf_numpy`, same signatures).

Internal API of :mod:`imuarray.fusion`.
"""

from __future__ import annotations

import importlib
import logging
import math

import numpy as np
from scipy.linalg.lapack import dtrtrs
from scipy.special import gammaincinv

from imuarray.errors import FilterDivergence
from imuarray.fusion.model import MOTION_SLICES

__all__ = ["KERNELS", "load_kernels", "update_buffers", "check_mask",
           "GatedUpdate", "Solution", "chi2_ppf", "information_update", "leave_one_out",
           "solution"]

log = logging.getLogger("imuarray.fusion.ekf")

#: Values of ``ArrayEKF(kernels=...)``.
KERNELS = ("auto", "numba", "numpy")
_LOADED = {}  # kernels name -> module, filled on first use


def load_kernels(name):
    """The per-step loops: ``"numba"`` the compiled ones
    (:mod:`imuarray.fusion._ekf_kernels`, compiled on first use and cached),
    ``"numpy"`` their reference in numpy (:mod:`imuarray.fusion._ekf_numpy`),
    ``"auto"`` numba unless it is missing or ``NUMBA_DISABLE_JIT`` is set.
    Imported on first use, so that importing the library stays fast."""
    kern = _LOADED.get(name)
    if kern is not None:
        return kern
    if name not in KERNELS:
        raise ValueError(f"kernels must be one of {KERNELS}; got {name!r}")
    asked = name
    if name == "auto":
        try:
            from numba import config  # lazy
        except ImportError:
            log.info("numba is not installed: the filter runs its numpy loops")
            name = "numpy"
        else:
            name = "numpy" if config.DISABLE_JIT else "numba"
    module = "_ekf_kernels" if name == "numba" else "_ekf_numpy"
    kern = importlib.import_module(f"imuarray.fusion.{module}")  # lazy
    _LOADED[asked] = kern
    return kern


def update_buffers(K, G):
    """The output arrays of one update, uninitialised: innovations (K, 3)
    and (G, 3), prior innovation covariances (K, 3, 3), NIS (K,) and (G,),
    and the bool masks used/gated of accel (K,) and gyro (G,) triads, in the
    order ``(nu, nu_g, S, nis, nis_g, keep, use_g, gated, gated_g)``."""
    return (np.empty((K, 3)), np.empty((G, 3)), np.empty((K, 3, 3)), np.empty(K),
            np.empty(G), np.empty(K, bool), np.empty(G, bool), np.empty(K, bool),
            np.empty(G, bool))


def check_mask(valid, count, name):
    """A caller's validity mask as a bool array of shape (count,)."""
    v = np.asarray(valid, dtype=bool)
    if v.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},); got {v.shape}")
    return v


_W = MOTION_SLICES["w"]
_W_START = _W.start
# updates between two recoveries of the own-state covariance blocks that the
# per-triad gate uses (see imuarray.fusion.ekf)
OWN_REFRESH = 16
_EYE3 = np.eye(3)
_I3 = np.arange(3)


class Solution(tuple):
    """One information update: ``(lam, L, dx, Pm, nis, dof)`` — the new
    information matrix, the Cholesky factor of its reversal, the state
    change, the motion rows of the new covariance, the NIS and its degrees of
    freedom. A plain tuple underneath: built once per step."""

    __slots__ = ()
    lam = property(lambda self: self[0])
    L = property(lambda self: self[1])
    dx = property(lambda self: self[2])
    Pm = property(lambda self: self[3])
    nis = property(lambda self: self[4])
    dof = property(lambda self: self[5])


def chi2_ppf(p, dof):
    """Quantile of the χ² distribution (scipy.stats is slow to import).

    Examples
    --------
    >>> round(chi2_ppf(0.95, 3), 4)
    7.8147
    """
    return 2.0 * float(gammaincinv(0.5 * dof, p))


def information_update(kern, lam_prior, Pm_prior, J, C, nu, var, keep, own, own_kind,
                       nu_g, gvar, use_g, rhs, out=None):
    """The information update with the kept accel triads and the used gyro
    triads: ``Λ⁺ = Λ + Hᵀ R⁻¹ H``, one Cholesky factorisation ``Λ⁺ = L Lᵀ``
    (reversed order), and triangular solves for the state change
    ``δx = Λ⁺⁻¹ Hᵀ R⁻¹ ν`` and the motion rows of ``P⁺``, in one call of
    ``kern.solve_update``. The NIS of the update is ``νᵀ S⁻¹ ν = νᵀ R⁻¹ ν −
    (Hᵀ R⁻¹ ν)ᵀ δx`` (Woodbury), without forming ``S``.

    Parameters
    ----------
    lam_prior : ndarray, shape (n, n) — prior information
    Pm_prior : ndarray, shape (9, n) — motion rows of the prior covariance
        (returned, copied, when nothing enters the update)
    J, C : the linearisation of Eq. 1, shapes (K, 3, 9), (3, 3)
    nu : ndarray, shape (K, 3) — accel innovations, m/s²
    var : ndarray, shape (K, 3) — accel noise variances, (m/s²)²
    keep : ndarray of bool, shape (K,)
    own, own_kind : the filter's state layout (see the loops' module)
    nu_g, gvar, use_g : gyro innovations (G, 3), variances (G, 3), mask (G,)
    rhs : ndarray, shape (10, n) — workspace
    out : tuple of ndarray, optional — ``(lam, Lr, dx, Pm)`` of shapes
        (n, n), (n, n), (n,), (9, n) to write the result into (none of them
        ``lam_prior``); new arrays when omitted

    Returns
    -------
    Solution

    Raises
    ------
    FilterDivergence
        If ``Λ⁺`` is not positive definite.
    """
    n = lam_prior.shape[0]
    if out is None:
        out = np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty((9, n))
    lam, Lr, dx, Pm = out
    nis, dof, info = kern.solve_update(lam_prior, J, C, nu, var, keep, own, own_kind, nu_g,
                                       gvar, use_g, _W_START, lam, Lr, rhs, dx, Pm)
    return solution(lam, Lr, dx, Pm, Pm_prior, nis, dof, info)


def solution(lam, Lr, dx, Pm, Pm_prior, nis, dof, info):
    """The :class:`Solution` of what ``kern.solve_update`` (or
    ``kern.prior_and_solve``) wrote into ``lam, Lr, dx, Pm`` and returned
    (``nis, dof, info``); ``Pm_prior`` (copied) when nothing entered.

    Raises
    ------
    FilterDivergence
        If ``info`` says the new information matrix is not positive definite.
    """
    if dof == 0:
        return Solution((lam, None, dx, Pm_prior.copy(), 0.0, 0))
    if info != 0:
        raise FilterDivergence(
            f"the information matrix is not positive definite after the update "
            f"(LAPACK info {info}): the covariance has degenerated; re-initialise "
            "the filter")
    # Lr holds the factor column-major: Lr.T is the lower factor L of the
    # reversed information matrix
    return Solution((lam, Lr.T, dx, Pm, nis, dof))


def leave_one_out(lam, dx_motion, dr, db, J, C, keep, nu, var, own, own_kind):
    """χ²(3) statistic of each kept accel triad against the estimate from all
    the other readings: the posterior residual ``ε = ν − H δx`` over its
    covariance ``R_k − H_k P⁺ H_kᵀ``.

    That covariance is the difference of two nearly equal matrices where the
    triad's own reading decides its posterior (two triads kept, or a triad
    whose own position the reading pins down), and formed so it loses every
    digit: a reading changed by 1e-12 m/s² moved the statistic by 0.3 % and
    gave negative ones. It is evaluated instead in the equal form
    ``εᵀ R⁻¹ ε + yᵀ Λ₋⁻¹ y``, ``y = H_kᵀ R_k⁻¹ ε`` and ``Λ₋ = Λ⁺ − H_kᵀ R_k⁻¹ H_k``
    the information without the triad (``R − H P⁺ Hᵀ = R (R + H P₋ Hᵀ)⁻¹ R``),
    a sum of positive terms, ``Λ₋`` factored by Cholesky.

    Parameters
    ----------
    lam : ndarray, shape (n, n) — posterior information ``Λ⁺`` (both triangles)
    dx_motion : ndarray, shape (9,) — state change of the motion
    dr : ndarray, shape (K, 3) — state change of every position (0 for the
        reference), m
    db : ndarray, shape (K, 3), or None — of every bias, m/s²
    J, C, nu, var, keep, own, own_kind : as :func:`information_update`

    Returns
    -------
    ndarray, shape (K,) — zero for the triads not kept
    """
    K = J.shape[0]
    eps = nu - J @ dx_motion - dr @ C.T
    if db is not None:
        eps -= db
    out = np.zeros(K)
    sel = np.flatnonzero(keep)
    if not sel.size:
        return out
    n = lam.shape[0]
    H = np.zeros((sel.size, 3, n))  # each kept triad's rows of H
    H[:, :, :9] = J[sel]
    for q in range(own.shape[1] // 3):
        cols = own[sel, 3 * q:3 * q + 3]
        j = np.flatnonzero(cols[:, 0] >= 0)
        H[j[:, None, None], _I3[None, :, None], cols[j][:, None, :]] = (
            C if own_kind[q] == 0 else _EYE3)
    ri = 1.0 / var[sel]  # (m, 3)
    u = eps[sel] * ri  # R⁻¹ ε
    Ht = np.swapaxes(H, 1, 2)
    y = Ht @ u[:, :, None]
    try:
        L = np.linalg.cholesky(lam - Ht @ (H * ri[:, :, None]))
    except np.linalg.LinAlgError:
        raise FilterDivergence(
            "the information without one accelerometer triad is not positive definite: "
            "the covariance has degenerated; re-initialise the filter") from None
    zz = np.empty(sel.size)
    for j in range(sel.size):
        z, _ = dtrtrs(L[j], y[j], lower=1)
        zz[j] = z[:, 0] @ z[:, 0]
    out[sel] = np.sum(eps[sel] * u, axis=1) + zz
    return out


class GatedUpdate:
    """The measurement update of :class:`imuarray.fusion.ekf.ArrayEKF` on
    its state (the arrays of :class:`imuarray.fusion._ekf_state.InformationState`
    and the filter's noise, gate and kernels): a base class of the filter,
    holding no state of its own."""

    def _update_core(self, accel, gyro, av, gv, out):
        """The update of :meth:`update` on checked float arrays and bool
        masks, into the caller's buffers ``out`` (as made by
        :func:`update_buffers`; :func:`imuarray.fusion.ekf_run.run_filter`
        reuses one set for a whole run). Returns ``(nis, dof)``."""
        nu, nu_g, S, nis, nis_g, keep, use_g, gated, gated_g = out
        K, G = nu.shape[0], nu_g.shape[0]
        if self._has_intrinsics:
            accel, gyro = self._correct(accel, gyro)
        gvar = self._gyro_variances(G)
        self._ensure_information()
        kern = self._kernels()

        a_pred, J, C = self.linearize()
        # innovations, per-triad NIS against the prior, the first stage of
        # the gate (invalid or non-finite readings: zeros, not used)
        # and the update with the triads kept, in one call
        gate = self._gate
        buf = self._solution_out()
        lam, Lr, dx, Pm = buf
        n_valid, n_keep, nis_all, dof, info = kern.prior_and_solve(
            accel, a_pred, av, J, C, self._accel_var, self._Pm, self._Pown, self._own,
            self._own_kind, gyro, self._x[_W], gv, gvar, math.inf if gate is None else gate,
            nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g,
            self._lam, _W.start, lam, Lr, self._rhs, dx, Pm)
        if n_valid and not n_keep:
            self._rejected_streak += 1
            if self._rejected_streak >= 100:
                raise FilterDivergence(
                    "every valid accelerometer triad was rejected by the gate for 100 "
                    "updates in a row: the filter lost the motion; re-initialise it, or "
                    "raise jerk_density / gate_probability")
        else:
            self._rejected_streak = 0

        sol = solution(lam, Lr, dx, Pm, self._Pm, nis_all, dof, info)
        if gate is not None and sol.dof and sol.nis > self._total_gate(sol.dof):
            # something does not fit: leave out the worst triad (if it is
            # bad by itself) and redo, at most K // 2 times
            for _ in range(K // 2):
                loo = self._leave_one_out(sol, J, C, keep, nu)
                worst = int(np.argmax(loo))
                if loo[worst] <= gate:
                    break
                keep[worst] = False
                gated[worst] = True
                sol = self._solve(J, C, nu, keep, nu_g, gvar, use_g)
                if not keep.any() or sol.nis <= self._total_gate(sol.dof):
                    break
        # a non-finite δx makes the NIS non-finite too (0 · NaN is NaN)
        if not math.isfinite(sol.nis):
            raise FilterDivergence(
                "the state became non-finite; check the readings' units and noise levels")
        self._x = self._x + sol.dx
        self._lam, self._Pm = sol.lam, sol.Pm
        self._P_cache = None
        self._factor = sol.L if sol.dof else None
        self._factor_blocks = None
        if sol.dof:
            self._since_refresh += 1
            if self._since_refresh >= OWN_REFRESH:
                self._Pown = self._factor_blocks = self._blocks_from_factor(sol.L)
                self._since_refresh = 0

        return sol.nis, sol.dof

    def _blocks_from_factor(self, L):
        """The own-state covariance blocks of every triad (as
        ``_own_blocks``), from the factor ``L`` of an update's information
        matrix (reversed order) without recovering the whole covariance."""
        out = np.empty(self._Pown.shape)
        info = self._kernels().own_blocks_from_factor(L.T, self._own_c, self._work_nn, out)
        if info != 0:
            raise FilterDivergence(f"covariance recovery failed (LAPACK info {info})")
        return out

    @property
    def position_var(self):
        """Variance of every position coordinate, shape (K, 3), m² (zero for
        the reference): the diagonals of :attr:`position_cov`. Right after
        an update it comes from that update's Cholesky factor, at about a
        third of the cost of :attr:`position_cov`."""
        if self._factor is None:
            return np.diagonal(self.position_cov, axis1=1, axis2=2)
        blocks = self._factor_blocks
        if blocks is None:
            blocks = self._factor_blocks = self._blocks_from_factor(self._factor)
        out = np.zeros((self.n_accel, 3))
        out[self._nonref] = np.diagonal(blocks[self._nonref, :3, :3], axis1=1, axis2=2)
        return out

    def _total_gate(self, dof):
        """χ²(dof) bound of the whole update's NIS at the gate probability."""
        bound = self._total_gates.get(dof)
        if bound is None:
            bound = self._total_gates[dof] = chi2_ppf(self.gate_probability, dof)
        return bound

    def _solve(self, J, C, nu, keep, nu_g, gvar, use_g):
        """:func:`~imuarray.fusion._ekf_update.information_update` with this
        filter's information, layout and workspace."""
        return information_update(self._kernels(), self._lam, self._Pm, J, C, nu,
                                  self._accel_var, keep, self._own, self._own_kind, nu_g,
                                  gvar, use_g, self._rhs, self._solution_out())

    def _solution_out(self):
        """Of the two sets of result buffers of an update, the one the prior
        information matrix is not in."""
        out = self._solution_buffers[0]
        return self._solution_buffers[1] if out[0] is self._lam else out

    def _leave_one_out(self, sol, J, C, keep, nu):
        """:func:`~imuarray.fusion._ekf_update.leave_one_out` of the kept
        accel triads (zero for the others)."""
        dx = sol.dx
        dr = np.zeros((self.n_accel, 3))
        dr[self._nonref] = dx[self._pos].reshape(-1, 3)
        db = None if self._bias is None else dx[self._own[:, 3:6]]
        return leave_one_out(sol.lam, dx[:9], dr, db, J, C, keep, nu, self._accel_var,
                             self._own, self._own_kind)
