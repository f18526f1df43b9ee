"""Compiled per-step loops of :class:`imuarray.fusion.ekf.ArrayEKF`.

At 32 + 32 triads one filter step does a few thousand floating-point
operations per triad on 3×3 and 3×12 blocks; written as numpy calls that
is some sixty calls of ~2 µs of interpreter overhead each on a 2-core VM,
more than the whole budget of the step. These loops (numba, compiled on the
first use and cached on disk) do that per-triad work; the O(n³) parts stay in
LAPACK/BLAS (``ekf.py``).

Eq. 1 itself is not written here: the loops take the linearisation that
:func:`imuarray.fusion.model.accel_linearization` computed (readings
prediction, the motion Jacobian of every triad, the position Jacobian), so
the model stays in one place.

Triads ``j = 0 … K−1`` in index order: triad ``j`` owns the states
``own[j, :]`` (its position, then its bias if the biases are states), ``-1``
where it has none (the reference has no position). The row block of triad
``j`` in ``H`` is ``[J[j] (3×9) | own blocks]`` with ``C`` (3×3) for the
position and ``I`` for the bias.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address

# LAPACK through scipy's Cython table (the same library scipy.linalg calls),
# registered as named symbols so that compiled code calls it directly and
# numba can still cache that code on disk (a ctypes pointer it cannot)
for _name in ("dpotrf", "dtrtrs", "dtrtri"):
    llvm.add_symbol(f"imuarray_{_name}",
                    get_cython_function_address("scipy.linalg.cython_lapack", _name))
_vp = types.voidptr
_dpotrf = types.ExternalFunction("imuarray_dpotrf", types.void(_vp, _vp, _vp, _vp, _vp))
_dtrtrs = types.ExternalFunction("imuarray_dtrtrs",
                                 types.void(_vp, _vp, _vp, _vp, _vp, _vp, _vp, _vp, _vp, _vp))
_dtrtri = types.ExternalFunction("imuarray_dtrtri", types.void(_vp, _vp, _vp, _vp, _vp, _vp))
_ORD_L, _ORD_N, _ORD_T = ord("L"), ord("N"), ord("T")


@njit(cache=True, nogil=True)
def _row_block(j, J, C, own, own_kind, Hj, idx):
    """Fill ``Hj`` (3 × d) with the nonzero columns of triad ``j``'s rows
    of ``H`` and ``idx`` with their state indices; returns their count."""
    for a in range(3):
        for c in range(9):
            Hj[a, c] = J[j, a, c]
    for c in range(9):
        idx[c] = c
    m = 9
    for q in range(own.shape[1] // 3):
        if own[j, 3 * q] < 0:
            continue
        for a in range(3):
            idx[m + a] = own[j, 3 * q + a]
            for b in range(3):
                if own_kind[q] == 0:
                    Hj[a, m + b] = C[a, b]
                else:
                    Hj[a, m + b] = 1.0 if a == b else 0.0
        m += 3
    return m


@njit(cache=True, nogil=True)
def _nis3(S, v0, v1, v2):
    """``vᵀ S⁻¹ v`` for a 3×3 SPD ``S`` (Cholesky written out)."""
    l00 = np.sqrt(S[0, 0])
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    l11 = np.sqrt(S[1, 1] - l10 * l10)
    l21 = (S[2, 1] - l20 * l10) / l11
    l22 = np.sqrt(S[2, 2] - l20 * l20 - l21 * l21)
    y0 = v0 / l00
    y1 = (v1 - l10 * y0) / l11
    y2 = (v2 - l20 * y0 - l21 * y1) / l22
    return y0 * y0 + y1 * y1 + y2 * y2


@njit(cache=True, nogil=True)
def _triad_cov(j, J, C, var, Pm, Pown, own, own_kind, Hj, idx, Pb, HP, S_out):
    """``S_j = H_j P H_jᵀ + R_j`` into ``S_out[j]`` from the exact motion
    rows ``Pm`` (9 × n) of ``P`` and the own-state block ``Pown[j]``."""
    m = _row_block(j, J, C, own, own_kind, Hj, idx)
    # the block of P this triad touches: motion rows exact, own block from
    # Pown (its own states in the order of idx[9:m])
    for p in range(9):
        for q in range(m):
            Pb[p, q] = Pm[p, idx[q]]
    for p in range(9, m):
        for q in range(9):
            Pb[p, q] = Pb[q, p]
        for q in range(9, m):
            Pb[p, q] = Pown[j, p - 9, q - 9]
    for a in range(3):
        for c in range(m):
            v = 0.0
            for p in range(m):
                v += Hj[a, p] * Pb[p, c]
            HP[a, c] = v
    for a in range(3):
        for b in range(a + 1):
            v = 0.0
            for c in range(m):
                v += HP[a, c] * Hj[b, c]
            S_out[j, a, b] = v
            S_out[j, b, a] = v
        S_out[j, a, a] += var[j, a]


@njit(cache=True, nogil=True)
def triad_stats(J, C, nu, var, use, Pm, Pown, own, own_kind, S_out, nis_out):
    """``S_j`` and ``ν_jᵀ S_j⁻¹ ν_j`` of every accel triad in ``use`` (zeros
    for the others)."""
    d = 9 + own.shape[1]
    Hj = np.zeros((3, d))
    idx = np.zeros(d, np.int64)
    Pb = np.zeros((d, d))
    HP = np.zeros((3, d))
    for j in range(J.shape[0]):
        if not use[j]:
            S_out[j, :, :] = 0.0
            nis_out[j] = 0.0
            continue
        _triad_cov(j, J, C, var, Pm, Pown, own, own_kind, Hj, idx, Pb, HP, S_out)
        nis_out[j] = _nis3(S_out[j], nu[j, 0], nu[j, 1], nu[j, 2])


@njit(cache=True, nogil=True)
def _usable(flag, row):
    """Valid by the caller's mask and finite."""
    return flag and np.isfinite(row[0]) and np.isfinite(row[1]) and np.isfinite(row[2])


@njit(cache=True, nogil=True)
def prior_stats(accel, a_pred, valid, J, C, var, Pm, Pown, own, own_kind,
                gyro, w, gvalid, gvar, gate,
                nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g):
    """Innovations, prior innovation covariances, NIS and the first stage
    of the gate for every accel and gyro triad, in one pass.

    A triad is valid where ``valid`` says so and its reading is finite;
    invalid triads get zero innovation, covariance and NIS and are neither
    kept nor gated. Kept: valid and ``nis <= gate``. Returns the number of
    valid and of kept accel triads.
    """
    d = 9 + own.shape[1]
    Hj = np.zeros((3, d))
    idx = np.zeros(d, np.int64)
    Pb = np.zeros((d, d))
    HP = np.zeros((3, d))
    n_valid = 0
    n_keep = 0
    for j in range(accel.shape[0]):
        keep[j] = gated[j] = False
        if not _usable(valid[j], accel[j]):
            nu[j, :] = 0.0
            S[j, :, :] = 0.0
            nis[j] = 0.0
            continue
        n_valid += 1
        for a in range(3):
            nu[j, a] = accel[j, a] - a_pred[j, a]
        _triad_cov(j, J, C, var, Pm, Pown, own, own_kind, Hj, idx, Pb, HP, S)
        v = _nis3(S[j], nu[j, 0], nu[j, 1], nu[j, 2])
        nis[j] = v
        if v <= gate:
            keep[j] = True
            n_keep += 1
        else:
            gated[j] = True
    Sg = np.empty((3, 3))
    for g in range(gyro.shape[0]):
        use_g[g] = gated_g[g] = False
        if not _usable(gvalid[g], gyro[g]):
            nu_g[g, :] = 0.0
            nis_g[g] = 0.0
            continue
        for a in range(3):
            nu_g[g, a] = gyro[g, a] - w[a]
            for b in range(3):
                Sg[a, b] = 0.5 * (Pm[3 + a, 3 + b] + Pm[3 + b, 3 + a])
            Sg[a, a] += gvar[g, a]
        v = _nis3(Sg, nu_g[g, 0], nu_g[g, 1], nu_g[g, 2])
        nis_g[g] = v
        if v <= gate:
            use_g[g] = True
        else:
            gated_g[g] = True
    return n_valid, n_keep


@njit(cache=True, nogil=True)
def add_information(Lam, g, J, C, nu, var, keep, own, own_kind, nu_g, gvar, use_g, w0):
    """Add ``Hᵀ R⁻¹ H`` of the kept accel triads and of the used gyro triads
    to ``Lam`` (in place, both triangles) and ``Hᵀ R⁻¹ ν`` to ``g``.

    The gyro triads all measure ``w`` (states ``w0 … w0+2``): they enter as
    one fused triad, the inverse-variance weighted mean of their
    innovations, whose information is the sum of theirs (exact). Returns
    ``ν̄ᵀ R̄⁻¹ ν̄`` over the rows that entered (the fused triad's own term
    for the gyros) and their number.
    """
    K = J.shape[0]
    d = 9 + own.shape[1]
    Hj = np.zeros((3, d))
    HR = np.zeros((3, d))
    idx = np.zeros(d, np.int64)
    chi = 0.0
    rows = 0
    for j in range(K):
        if not keep[j]:
            continue
        m = _row_block(j, J, C, own, own_kind, Hj, idx)
        for a in range(3):
            ri = 1.0 / var[j, a]
            chi += nu[j, a] * nu[j, a] * ri
            for p in range(m):
                HR[a, p] = Hj[a, p] * ri
        rows += 3
        for p in range(m):
            ip = idx[p]
            v = 0.0
            for a in range(3):
                v += HR[a, p] * nu[j, a]
            g[ip] += v
            for q in range(m):
                v = 0.0
                for a in range(3):
                    v += HR[a, p] * Hj[a, q]
                Lam[ip, idx[q]] += v
    any_g = False
    for a in range(3):
        wsum = 0.0
        gsum = 0.0
        for gg in range(nu_g.shape[0]):
            if use_g[gg]:
                ri = 1.0 / gvar[gg, a]
                wsum += ri
                gsum += ri * nu_g[gg, a]
                any_g = True
        if wsum > 0.0:
            Lam[w0 + a, w0 + a] += wsum
            g[w0 + a] += gsum
            chi += gsum * gsum / wsum
    if any_g:
        rows += 3
    return chi, rows


@njit(cache=True, nogil=True)
def predict_motion(Lam, Pm, x, dt, Lq, q_diag):
    """Move the information matrix, the motion rows of the covariance and
    the state over ``dt`` (``F = I + A dt``, ``A`` maps ``dw`` to ``w``), in
    place: ``Lam ← F⁻ᵀ Lam F⁻¹ − Bᵀ B``, the process noise ``Q = Lq Lqᵀ``
    entering by the Woodbury identity as the rank-9 downdate ``Bᵀ B``.

    ``Lam`` becomes ``F⁻ᵀ Lam F⁻¹``; ``Pm`` becomes the motion rows of
    ``F P Fᵀ + Q`` (``q_diag`` holds ``Q``'s 9 × 9 block).
    """
    n = Lam.shape[0]
    for a in range(3):
        x[3 + a] += dt * x[6 + a]
    # F⁻¹ = I − dt E, E[w, dw] = I: columns dw −= dt columns w, then rows
    for i in range(n):
        for a in range(3):
            Lam[i, 6 + a] -= dt * Lam[i, 3 + a]
    for a in range(3):
        for i in range(n):
            Lam[6 + a, i] -= dt * Lam[3 + a, i]
    # exact symmetry of the dw–dw block (the only one touched twice)
    for a in range(3):
        for b in range(a + 1, 3):
            v = 0.5 * (Lam[6 + a, 6 + b] + Lam[6 + b, 6 + a])
            Lam[6 + a, 6 + b] = v
            Lam[6 + b, 6 + a] = v
    # covariance motion rows: rows w += dt rows dw; motion columns likewise
    for a in range(3):
        for i in range(n):
            Pm[3 + a, i] += dt * Pm[6 + a, i]
    for r in range(9):
        for a in range(3):
            Pm[r, 3 + a] += dt * Pm[r, 6 + a]
    for r in range(9):
        for c in range(r + 1, 9):
            v = 0.5 * (Pm[r, c] + Pm[c, r])
            Pm[r, c] = v
            Pm[c, r] = v
    for r in range(9):
        for c in range(9):
            Pm[r, c] += q_diag[r, c]
    # Woodbury: C = Lam[:, :9] Lq, M = I + Lqᵀ Lam_mm Lq = Lm Lmᵀ, B = Lm⁻¹ Cᵀ
    Cw = np.zeros((n, 9))
    for i in range(n):
        for c in range(9):
            v = 0.0
            for k in range(9):
                v += Lam[i, k] * Lq[k, c]
            Cw[i, c] = v
    M = np.zeros((9, 9))
    for r in range(9):
        for c in range(9):
            v = 0.0
            for k in range(9):
                v += Lq[k, r] * Cw[k, c]
            M[r, c] = v
    for r in range(9):
        for c in range(r):
            v = 0.5 * (M[r, c] + M[c, r])
            M[r, c] = v
            M[c, r] = v
        M[r, r] += 1.0
    Lm = np.linalg.cholesky(M)
    B = np.empty((9, n))
    for i in range(n):
        for r in range(9):
            v = Cw[i, r]
            for k in range(r):
                v -= Lm[r, k] * B[k, i]
            B[r, i] = v / Lm[r, r]
    # Lam −= Bᵀ B on the lower triangle, then mirrored: entries (i, j) and
    # (j, i) would see the same products in the same order, so the mirror
    # is what computing both gives, at half the work
    for i in range(n):
        for k in range(9):
            bki = B[k, i]
            for j in range(i + 1):
                Lam[i, j] -= bki * B[k, j]
    for i in range(n):
        for j in range(i):
            Lam[j, i] = Lam[i, j]


@njit(cache=True, nogil=True)
def solve_update(lam_prior, J, C, nu, var, keep, own, own_kind, nu_g, gvar, use_g, w0,
                 lam, Lr, R, dx, Pm):
    """The whole information update of one sample, in place into the
    caller's buffers.

    ``lam = lam_prior + Hᵀ R⁻¹ H`` (:func:`add_information`); ``Lr`` the
    Cholesky factor of ``lam`` with rows and columns reversed (motion
    states last), stored column-major in the C-order buffer (so ``Lr.T`` is
    the lower factor ``L``); ``dx = lam⁻¹ Hᵀ R⁻¹ ν``; ``Pm`` (9 × n) the
    motion rows of ``lam⁻¹``, from one triangular solve: with the motion
    last, ``L⁻¹`` applied to their unit vectors is ``[0; L_mm⁻¹]``.
    ``R`` (10 × n) is workspace. Returns ``(nis, dof, info)``: the NIS
    ``νᵀ R⁻¹ ν − (Hᵀ R⁻¹ ν)ᵀ dx``, the rows that entered, and LAPACK's
    ``info`` of the factorisation (0: positive definite).
    """
    n = lam_prior.shape[0]
    lam[:, :] = lam_prior
    g = np.zeros(n)
    chi, dof = add_information(lam, g, J, C, nu, var, keep, own, own_kind,
                               nu_g, gvar, use_g, w0)
    if dof == 0:
        dx[:] = 0.0
        return 0.0, 0, 0
    for i in range(n):
        for j in range(n):
            Lr[i, j] = lam[n - 1 - i, n - 1 - j]
    nn = np.array([n], np.int32)
    info = np.zeros(1, np.int32)
    ch_l = np.array([_ORD_L], np.uint8)
    ch_n = np.array([_ORD_N], np.uint8)
    ch_t = np.array([_ORD_T], np.uint8)
    _dpotrf(ch_l.ctypes, nn.ctypes, Lr.ctypes, nn.ctypes, info.ctypes)
    if info[0] != 0:
        return 0.0, dof, info[0]
    # column-major view: L[i, j] = Lr[j, i] for i >= j
    m0 = n - 9
    Minv = np.zeros((9, 9))  # L_mm⁻¹ by forward substitution
    for k in range(9):
        for i in range(k, 9):
            v = 1.0 if i == k else 0.0
            for t in range(k, i):
                v -= Lr[m0 + t, m0 + i] * Minv[t, k]
            Minv[i, k] = v / Lr[m0 + i, m0 + i]
    R[:, :] = 0.0
    for i in range(n):
        R[0, i] = g[n - 1 - i]
    one = np.array([1], np.int32)
    _dtrtrs(ch_l.ctypes, ch_n.ctypes, ch_n.ctypes, nn.ctypes, one.ctypes, Lr.ctypes,
            nn.ctypes, R.ctypes, nn.ctypes, info.ctypes)
    for k in range(9):
        for i in range(9):
            R[1 + k, m0 + i] = Minv[i, k]
    ten = np.array([10], np.int32)
    _dtrtrs(ch_l.ctypes, ch_t.ctypes, ch_n.ctypes, nn.ctypes, ten.ctypes, Lr.ctypes,
            nn.ctypes, R.ctypes, nn.ctypes, info.ctypes)
    gdx = 0.0
    for i in range(n):
        dx[i] = R[0, n - 1 - i]
        gdx += g[i] * dx[i]
    # column 1 + k of the solution is P⁺ at reversed motion index m0 + k,
    # i.e. public motion state 8 − k
    for c in range(9):
        for i in range(n):
            Pm[c, i] = R[9 - c, n - 1 - i]
    return chi - gdx, dof, 0


@njit(cache=True, nogil=True)
def prior_and_solve(accel, a_pred, valid, J, C, var, Pm, Pown, own, own_kind,
                    gyro, w, gvalid, gvar, gate,
                    nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g,
                    lam_prior, w0, lam, Lr, R, dx, Pm_out):
    """:func:`prior_stats` then :func:`solve_update` with the triads it
    kept, in one call (the common step, where the whole update passes its
    bound). Returns ``(n_valid, n_keep, nis, dof, info)``."""
    n_valid, n_keep = prior_stats(accel, a_pred, valid, J, C, var, Pm, Pown, own, own_kind,
                                  gyro, w, gvalid, gvar, gate,
                                  nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g)
    chi, dof, info = solve_update(lam_prior, J, C, nu, var, keep, own, own_kind, nu_g, gvar,
                                  use_g, w0, lam, Lr, R, dx, Pm_out)
    return n_valid, n_keep, chi, dof, info


@njit(cache=True, nogil=True)
def own_blocks_from_factor(Lr, own_c, W, Pown):
    """The covariance block of every triad's own states, from the factor of
    an update, without the whole covariance.

    ``Lr`` is the factor as :func:`solve_update` leaves it (the lower
    factor ``L`` of the reversed information matrix, column-major in the
    C-order buffer). With ``P_rev = L⁻ᵀ L⁻¹`` one triangular inversion
    (LAPACK ``dtrtri``, into the workspace ``W``, n × n) and a dot product
    of two columns of ``L⁻¹`` per entry give the blocks: about half the
    work of the whole inverse (``dpotri``). ``own_c`` (K, m) holds each
    triad's own state indices, present ones first, -1 where absent; the
    result goes to ``Pown`` (K, m, m), zero where a triad has fewer states.
    Returns LAPACK's ``info`` (0: the factor is non-singular).
    """
    n = Lr.shape[0]
    W[:, :] = Lr
    nn = np.array([n], np.int32)
    info = np.zeros(1, np.int32)
    ch_l = np.array([_ORD_L], np.uint8)
    ch_n = np.array([_ORD_N], np.uint8)
    _dtrtri(ch_l.ctypes, ch_n.ctypes, nn.ctypes, W.ctypes, nn.ctypes, info.ctypes)
    if info[0] != 0:
        return info[0]
    # column-major: L⁻¹[k, p] = W[p, k] for k >= p, so
    # P_rev[p, q] = sum over k >= max(p, q) of W[p, k] W[q, k]
    m = own_c.shape[1]
    for t in range(own_c.shape[0]):
        for a in range(m):
            oa = own_c[t, a]
            for b in range(a + 1):
                ob = own_c[t, b]
                v = 0.0
                if oa >= 0 and ob >= 0:
                    p = n - 1 - oa
                    q = n - 1 - ob
                    k0 = p if p > q else q
                    for k in range(k0, n):
                        v += W[p, k] * W[q, k]
                Pown[t, a, b] = v
                Pown[t, b, a] = v
    return 0
