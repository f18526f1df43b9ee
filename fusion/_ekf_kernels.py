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

import numpy as np
from numba import njit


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
def triad_stats(J, C, nu, var, use, Pm, Pown, own, own_kind, gate, S_out, nis_out, keep_out):
    """Prior innovation covariance, NIS and gate decision of every accel
    triad in use.

    ``S_j = H_j P H_jᵀ + R_j`` with the exact motion rows ``Pm`` (9 × n) of
    ``P`` and the own-state block ``Pown[j]`` of triad ``j``; ``nis_j =
    ν_jᵀ S_j⁻¹ ν_j``; ``keep_j = use_j and nis_j <= gate``. Triads not in
    use get zeros.
    """
    K = J.shape[0]
    d = 9 + own.shape[1]
    Hj = np.zeros((3, d))
    idx = np.zeros(d, np.int64)
    Pb = np.zeros((d, d))
    HP = np.zeros((3, d))
    for j in range(K):
        keep_out[j] = False
        if not use[j]:
            S_out[j, :, :] = 0.0
            nis_out[j] = 0.0
            continue
        m = _row_block(j, J, C, own, own_kind, Hj, idx)
        # the block of P this triad touches: motion rows exact, own block
        # from Pown (its own states in the order of idx[9:m])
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
        nis = _nis3(S_out[j], nu[j, 0], nu[j, 1], nu[j, 2])
        nis_out[j] = nis
        keep_out[j] = nis <= gate


@njit(cache=True, nogil=True)
def gyro_stats(nu_g, gvar, use_g, Pww, gate, nis_out, gated_out, keep_out):
    """NIS of every gyroscope triad against its prior ``P_ww + R_g`` and the
    gate decision."""
    S = np.empty((3, 3))
    for g in range(nu_g.shape[0]):
        gated_out[g] = False
        keep_out[g] = False
        if not use_g[g]:
            nis_out[g] = 0.0
            continue
        for a in range(3):
            for b in range(3):
                S[a, b] = 0.5 * (Pww[a, b] + Pww[b, a])
            S[a, a] += gvar[g, a]
        nis = _nis3(S, nu_g[g, 0], nu_g[g, 1], nu_g[g, 2])
        nis_out[g] = nis
        gated_out[g] = nis > gate
        keep_out[g] = nis <= gate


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
    # Lam −= Bᵀ B; entries (i, j) and (j, i) see the same products in the
    # same order, so Lam stays exactly symmetric
    for i in range(n):
        for k in range(9):
            bki = B[k, i]
            for j in range(n):
                Lam[i, j] -= bki * B[k, j]
