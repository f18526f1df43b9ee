"""The information update of the streaming filter and the statistics of
its gate, as functions over arrays (:class:`imuarray.fusion.ekf.ArrayEKF`
holds the arrays and calls them). ``kern`` is the module of per-step loops
in use (:mod:`imuarray.fusion._ekf_kernels` or its numpy reference
:mod:`imuarray.fusion._ekf_numpy`, same signatures).

Internal API of :mod:`imuarray.fusion`.
"""

from __future__ import annotations

import numpy as np
from scipy.special import gammaincinv

from imuarray.errors import FilterDivergence
from imuarray.fusion._batched import quadratic3
from imuarray.fusion.model import MOTION_SLICES

__all__ = ["Solution", "chi2_ppf", "information_update", "leave_one_out", "solution"]

_W_START = MOTION_SLICES["w"].start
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


def leave_one_out(kern, P_new, P_own, dx_motion, dr, db, J, C, keep, nu, var, own, own_kind):
    """χ²(3) statistic of each kept accel triad against the estimate from all
    the other readings: the posterior residual ``ε = ν − H δx`` over its
    covariance ``R_k − H_k P⁺ H_kᵀ``.

    Parameters
    ----------
    P_new : ndarray, shape (n, n) — posterior covariance
    P_own : ndarray, shape (K, m, m) — its own-state blocks per triad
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
    S_post = np.empty((K, 3, 3))
    # H P⁺ Hᵀ + R from the same loop as the prior statistics, then
    # R − H P⁺ Hᵀ = 2 R − (H P⁺ Hᵀ + R)
    kern.triad_stats(J, C, np.zeros((K, 3)), var, keep, np.ascontiguousarray(P_new[:9]),
                     P_own, own, own_kind, S_post, np.empty(K))
    D = -S_post[keep]
    D[:, _I3, _I3] += 2.0 * var[keep]
    out = np.zeros(K)
    out[keep] = quadratic3(D, eps[keep])
    return out
