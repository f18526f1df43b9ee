"""Per-step loops of :class:`imuarray.fusion.ekf.ArrayEKF` in numpy and
scipy's LAPACK: the reference the compiled loops
(:mod:`imuarray.fusion._ekf_kernels`) are tested against, and the path the
filter takes when numba is not installed or ``NUMBA_DISABLE_JIT=1``.

The functions have the signatures and in-place outputs of their compiled
counterparts (see that module for the layout of ``own`` and ``own_kind``):
the filter calls either set the same way. Each triad's rows of ``H`` are
built once per call as a (K, 3, d) stack (``d = 9 +`` its own states, zero
columns where a triad has fewer), and the per-triad work is batched over
that stack.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf, dtrtri

from imuarray.fusion._batched import quadratic3

__all__ = ["triad_stats", "prior_stats", "add_information", "predict_motion",
           "solve_update", "prior_and_solve", "own_blocks_from_factor"]

_EYE3 = np.eye(3)


def _row_blocks(J, C, own, own_kind):
    """Every triad's nonzero columns of ``H`` and their state indices.

    Returns ``H`` (K, 3, d) and ``idx`` (K, d): columns 0–8 the motion, then
    the triad's own states in the order they are present (compacted, as the
    covariance blocks ``Pown`` are); absent slots have zero columns and
    index 0."""
    K = J.shape[0]
    n_grp = own.shape[1] // 3
    d = 9 + 3 * n_grp
    H = np.zeros((K, 3, d))
    H[:, :, :9] = J
    idx = np.zeros((K, d), np.int64)
    idx[:, :9] = np.arange(9)
    slot = np.zeros(K, np.int64)
    i3 = np.arange(3)
    for q in range(n_grp):
        rows = np.flatnonzero(own[:, 3 * q] >= 0)
        cols = 9 + 3 * slot[rows, None] + i3  # (r, 3)
        block = C if own_kind[q] == 0 else _EYE3
        H[rows[:, None, None], i3[None, :, None], cols[:, None, :]] = block
        idx[rows[:, None], cols] = own[rows, 3 * q:3 * q + 3]
        slot[rows] += 1
    return H, idx


def _innovation_cov(H, idx, var, Pm, Pown):
    """``S_j = H_j P H_jᵀ + R_j`` for the triads of the stack, from the exact
    motion rows ``Pm`` (9 × n) of ``P`` and the own-state blocks ``Pown``."""
    k, d = idx.shape
    Pb = np.empty((k, d, d))
    Pb[:, :9, :] = np.swapaxes(Pm[:, idx], 0, 1)
    Pb[:, 9:, :9] = np.swapaxes(Pb[:, :9, 9:], 1, 2)
    Pb[:, 9:, 9:] = Pown
    S = H @ Pb @ np.swapaxes(H, 1, 2)
    low = np.tril(np.ones((3, 3), bool))
    S = np.where(low, S, np.swapaxes(S, 1, 2))  # the lower triangle, mirrored
    S[:, [0, 1, 2], [0, 1, 2]] += var
    return S


def _usable(valid, rows):
    return np.asarray(valid, bool) & np.all(np.isfinite(rows), axis=1)


def triad_stats(J, C, nu, var, use, Pm, Pown, own, own_kind, S_out, nis_out):
    """``S_j`` and ``ν_jᵀ S_j⁻¹ ν_j`` of every accel triad in ``use`` (zeros
    for the others), into ``S_out`` (K, 3, 3) and ``nis_out`` (K,)."""
    S_out[:] = 0.0
    nis_out[:] = 0.0
    sel = np.flatnonzero(use)
    if sel.size:
        H, idx = _row_blocks(J[sel], C, own[sel], own_kind)
        S = _innovation_cov(H, idx, var[sel], Pm, Pown[sel])
        S_out[sel] = S
        nis_out[sel] = quadratic3(S, nu[sel])


def prior_stats(accel, a_pred, valid, J, C, var, Pm, Pown, own, own_kind,
                gyro, w, gvalid, gvar, gate,
                nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g):
    """Innovations, prior innovation covariances, NIS and the first stage of
    the gate for every accel and gyro triad (outputs in place). Returns the
    number of valid and of kept accel triads."""
    ok = _usable(valid, accel)
    nu[:] = np.where(ok[:, None], accel - a_pred, 0.0)
    triad_stats(J, C, nu, var, ok, Pm, Pown, own, own_kind, S, nis)
    keep[:] = ok & (nis <= gate)
    gated[:] = ok & ~keep
    ok_g = _usable(gvalid, gyro)
    nu_g[:] = np.where(ok_g[:, None], gyro - w, 0.0)
    Sw = 0.5 * (Pm[3:6, 3:6] + Pm[3:6, 3:6].T)
    Sg = Sw[None] + gvar[:, :, None] * _EYE3
    nis_g[:] = np.where(ok_g, quadratic3(Sg, nu_g), 0.0)
    use_g[:] = ok_g & (nis_g <= gate)
    gated_g[:] = ok_g & ~use_g
    return int(ok.sum()), int(keep.sum())


def add_information(Lam, g, J, C, nu, var, keep, own, own_kind, nu_g, gvar, use_g, w0):
    """Add ``Hᵀ R⁻¹ H`` of the kept accel triads and of the used gyro triads
    (fused into one triad of the inverse-variance weighted mean) to ``Lam``
    and ``Hᵀ R⁻¹ ν`` to ``g``, in place. Returns ``ν̄ᵀ R̄⁻¹ ν̄`` over the rows
    that entered and their number."""
    sel = np.flatnonzero(keep)
    chi = 0.0
    rows = 3 * sel.size
    if sel.size:
        H, idx = _row_blocks(J[sel], C, own[sel], own_kind)
        ri = 1.0 / var[sel]
        HR = H * ri[:, :, None]
        chi += float(np.sum(nu[sel] ** 2 * ri))
        np.add.at(g, idx, np.einsum("kap,ka->kp", HR, nu[sel]))
        np.add.at(Lam, (idx[:, :, None], idx[:, None, :]), np.swapaxes(HR, 1, 2) @ H)
    used = np.asarray(use_g, bool)
    if used.any():
        ri = 1.0 / gvar[used]
        wsum = ri.sum(axis=0)
        gsum = (ri * nu_g[used]).sum(axis=0)
        w = np.arange(w0, w0 + 3)
        Lam[w, w] += wsum
        g[w] += gsum
        chi += float(np.sum(gsum * gsum / wsum))
        rows += 3
    return chi, rows


def predict_motion(Lam, Pm, x, dt, Lq, q_diag):
    """Move the information matrix, the motion rows of the covariance and
    the state over ``dt`` in place: ``Lam ← F⁻ᵀ Lam F⁻¹ − Bᵀ B`` (Woodbury,
    ``Q = Lq Lqᵀ``), ``Pm`` the motion rows of ``F P Fᵀ + Q`` (``q_diag``
    holds ``Q``'s 9 × 9 block)."""
    x[3:6] += dt * x[6:9]
    Lam[:, 6:9] -= dt * Lam[:, 3:6]
    Lam[6:9, :] -= dt * Lam[3:6, :]
    b = Lam[6:9, 6:9]
    Lam[6:9, 6:9] = 0.5 * (b + b.T)
    Pm[3:6, :] += dt * Pm[6:9, :]
    Pm[:, 3:6] += dt * Pm[:, 6:9]
    b = Pm[:, :9]
    Pm[:, :9] = 0.5 * (b + b.T) + q_diag
    Cw = Lam[:, :9] @ Lq  # (n, 9)
    M = Lq.T @ Cw[:9]
    M = 0.5 * (M + M.T) + np.eye(9)
    Lm = np.linalg.cholesky(M)
    B = solve_triangular(Lm, Cw.T, lower=True)  # (9, n)
    D = B.T @ B
    Lam -= 0.5 * (D + D.T)


def solve_update(lam_prior, J, C, nu, var, keep, own, own_kind, nu_g, gvar, use_g, w0,
                 lam, Lr, R, dx, Pm):
    """The whole information update of one sample into the caller's
    buffers, as :func:`imuarray.fusion._ekf_kernels.solve_update`: ``lam``
    the new information, ``Lr`` the Cholesky factor of its reversal stored
    so that ``Lr.T`` is the lower factor, ``dx`` the state change, ``Pm`` the
    motion rows of ``lam⁻¹`` (``R`` is not used). Returns ``(nis, dof,
    info)``."""
    n = lam_prior.shape[0]
    lam[:] = lam_prior
    g = np.zeros(n)
    chi, dof = add_information(lam, g, J, C, nu, var, keep, own, own_kind,
                               nu_g, gvar, use_g, w0)
    if dof == 0:
        dx[:] = 0.0
        return 0.0, 0, 0
    L, info = dpotrf(np.ascontiguousarray(lam[::-1, ::-1]), lower=1, clean=1)
    if info != 0:
        return 0.0, dof, int(info)
    Lr[:] = L.T
    m0 = n - 9
    rhs = np.zeros((n, 10))
    rhs[:, 0] = solve_triangular(L, g[::-1], lower=True, check_finite=False)
    # with the motion last, L⁻¹ applied to the motion unit vectors is
    # [0; L_mm⁻¹]: one back substitution gives the motion rows of lam⁻¹
    rhs[m0:, 1:] = solve_triangular(L[m0:, m0:], np.eye(9), lower=True, check_finite=False)
    sol = solve_triangular(L, rhs, lower=True, trans="T", check_finite=False)
    dx[:] = sol[::-1, 0]
    Pm[:] = sol[::-1, 9:0:-1].T
    return chi - float(g @ dx), dof, 0


def prior_and_solve(accel, a_pred, valid, J, C, var, Pm, Pown, own, own_kind,
                    gyro, w, gvalid, gvar, gate,
                    nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g,
                    lam_prior, w0, lam, Lr, R, dx, Pm_out):
    """:func:`prior_stats` then :func:`solve_update`, as
    :func:`imuarray.fusion._ekf_kernels.prior_and_solve`. Returns
    ``(n_valid, n_keep, nis, dof, info)``."""
    n_valid, n_keep = prior_stats(accel, a_pred, valid, J, C, var, Pm, Pown, own, own_kind,
                                  gyro, w, gvalid, gvar, gate,
                                  nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g)
    chi, dof, info = solve_update(lam_prior, J, C, nu, var, keep, own, own_kind, nu_g, gvar,
                                  use_g, w0, lam, Lr, R, dx, Pm_out)
    return n_valid, n_keep, chi, dof, info


def own_blocks_from_factor(Lr, own_c, W, Pown):
    """Every triad's own-state covariance block from the factor of an
    update, as :func:`imuarray.fusion._ekf_kernels.own_blocks_from_factor`
    (``W`` is not used). Returns LAPACK's ``info``."""
    n = Lr.shape[0]
    Linv, info = dtrtri(Lr.T, lower=1)
    if info != 0:
        return int(info)
    valid = own_c >= 0
    cols = n - 1 - np.where(valid, own_c, 0)  # reversed order, (K, m)
    X = np.tril(Linv)[:, cols] * valid  # columns of L⁻¹, (n, K, m)
    Pown[:] = np.einsum("kta,ktb->tab", X, X)
    return 0
