"""Compiled per-sample loop of the timed motion solve
(:func:`imuarray.fusion.timed_motion.timed_motion`).

The numpy solve works on (n, ·) arrays: a few dozen array operations per
Gauss–Newton step, each a pass over memory with (n, 6K) and (n, 15, 15)
temporaries and a batched LAPACK call. This loop (numba, compiled on first
use and cached on disk) does one sample at a time in registers and small
work arrays: the residuals of every chip, the structured normal equations,
a 15 × 15 Cholesky solve, and the remainder ε of every chip in closed form
with its wrap branches. It computes the same iterates as the numpy solve,
which stays the reference it is tested against
(:mod:`imuarray.fusion.timed_motion`) and the path taken without numba or
with ``NUMBA_DISABLE_JIT=1``.

Two savings over the numpy solve, neither changing the result: the blocks
``M_p = Σ_k v_k τ_k^p ρ0_k ρ0_kᵀ ⊗ W_k`` and their gyroscope counterparts
depend on the ages only, which stay fixed within a round, so they are formed
once a round instead of once a Gauss–Newton step; and only their upper
triangles are summed.

Notation as in :mod:`imuarray.fusion.timed_motion`: per sample
``z = [s, ω, ω̇, ṡ, ω̇_g]``; per chip ``k`` the whitened gains ``L_k`` (3 × 3,
accelerometer) and ``Lg_k`` (gyroscope), the position ``r_k`` and
``ρ0_k = [1, r_k]``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["timed_descent"]

_FAST = {"reassoc", "contract"}


#: Samples solved side by side, one SIMD lane each (the innermost index of
#: every work array).
LANES = 32


@njit(cache=True, nogil=True, fastmath=_FAST)
def _cd(z, C, D):
    """``C = [ω]×² + [ω̇]×`` and ``D = ω ω̇ᵀ + ω̇ ωᵀ − 2 (ω·ω̇) I`` (3, 3, B)."""
    for b in range(LANES):
        ww = z[3, b] * z[3, b] + z[4, b] * z[4, b] + z[5, b] * z[5, b]
        wd = z[3, b] * z[6, b] + z[4, b] * z[7, b] + z[5, b] * z[8, b]
        for i in range(3):
            for j in range(3):
                C[i, j, b] = z[3 + i, b] * z[3 + j, b]
                D[i, j, b] = z[3 + i, b] * z[6 + j, b] + z[6 + i, b] * z[3 + j, b]
            C[i, i, b] -= ww
            D[i, i, b] -= 2.0 * wd
        C[0, 1, b] -= z[8, b]
        C[0, 2, b] += z[7, b]
        C[1, 0, b] += z[8, b]
        C[1, 2, b] -= z[6, b]
        C[2, 0, b] -= z[7, b]
        C[2, 1, b] += z[6, b]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _residuals(z, tau, lag, ya, yg, va, vg, La, Lg, r, C, D, ra, rg, dta, dtg):
    """Whitened residuals ``ra``, ``rg`` (K, 3, B) and, into ``dta``,
    ``dtg``, their model's derivative in each chip's age."""
    K = r.shape[0]
    _cd(z, C, D)
    for k in range(K):
        r0, r1, r2 = r[k, 0], r[k, 1], r[k, 2]
        a00, a01, a02 = La[k, 0, 0], La[k, 0, 1], La[k, 0, 2]
        a10, a11, a12 = La[k, 1, 0], La[k, 1, 1], La[k, 1, 2]
        a20, a21, a22 = La[k, 2, 0], La[k, 2, 1], La[k, 2, 2]
        g00, g01, g02 = Lg[k, 0, 0], Lg[k, 0, 1], Lg[k, 0, 2]
        g10, g11, g12 = Lg[k, 1, 0], Lg[k, 1, 1], Lg[k, 1, 2]
        g20, g21, g22 = Lg[k, 2, 0], Lg[k, 2, 1], Lg[k, 2, 2]
        for b in range(LANES):
            u0 = z[0, b] + (C[0, 0, b] * r0 + C[0, 1, b] * r1 + C[0, 2, b] * r2)
            u1 = z[1, b] + (C[1, 0, b] * r0 + C[1, 1, b] * r1 + C[1, 2, b] * r2)
            u2 = z[2, b] + (C[2, 0, b] * r0 + C[2, 1, b] * r1 + C[2, 2, b] * r2)
            v0 = z[9, b] + (D[0, 0, b] * r0 + D[0, 1, b] * r1 + D[0, 2, b] * r2)
            v1 = z[10, b] + (D[1, 0, b] * r0 + D[1, 1, b] * r1 + D[1, 2, b] * r2)
            v2 = z[11, b] + (D[2, 0, b] * r0 + D[2, 1, b] * r1 + D[2, 2, b] * r2)
            tk = tau[k, b]
            a = va[k, b]
            gv = vg[k, b]
            w0, w1, w2 = z[3, b], z[4, b], z[5, b]
            e0, e1, e2 = z[12, b], z[13, b], z[14, b]
            q0 = a00 * v0 + a01 * v1 + a02 * v2
            q1 = a10 * v0 + a11 * v1 + a12 * v2
            q2 = a20 * v0 + a21 * v1 + a22 * v2
            ra[k, 0, b] = a * (ya[k, 0, b] - (a00 * u0 + a01 * u1 + a02 * u2) + tk * q0)
            ra[k, 1, b] = a * (ya[k, 1, b] - (a10 * u0 + a11 * u1 + a12 * u2) + tk * q1)
            ra[k, 2, b] = a * (ya[k, 2, b] - (a20 * u0 + a21 * u1 + a22 * u2) + tk * q2)
            dta[k, 0, b] = -a * q0
            dta[k, 1, b] = -a * q1
            dta[k, 2, b] = -a * q2
            d0 = g00 * e0 + g01 * e1 + g02 * e2
            d1 = g10 * e0 + g11 * e1 + g12 * e2
            d2 = g20 * e0 + g21 * e1 + g22 * e2
            gl = lag - tk
            rg[k, 0, b] = gv * (yg[k, 0, b] - (g00 * w0 + g01 * w1 + g02 * w2) - gl * d0)
            rg[k, 1, b] = gv * (yg[k, 1, b] - (g10 * w0 + g11 * w1 + g12 * w2) - gl * d1)
            rg[k, 2, b] = gv * (yg[k, 2, b] - (g20 * w0 + g21 * w1 + g22 * w2) - gl * d2)
            dtg[k, 0, b] = -gv * d0
            dtg[k, 1, b] = -gv * d1
            dtg[k, 2, b] = -gv * d2


@njit(cache=True, nogil=True, fastmath=_FAST)
def _blocks(tau, lag, va, vg, Fu, Fg, Wt, L):
    """The upper triangles of ``M_p = Σ_k v_k τ_k^p F_k`` (p = 0, 1, 2) as
    one matrix product, returned (78, 3, B) (row ``UPPER[q, c]``), and into
    ``L[p]`` (3, 3, B) the gyroscopes' ``Σ_k v_k γ_k^p Fg_k`` with
    ``γ_k = c − τ_k`` (upper triangles). ``Fu`` (78, K): the upper
    triangles of the ``F_k``; ``Wt`` (K, 3B) work space."""
    K = tau.shape[0]
    L[:] = 0.0
    for k in range(K):
        for b in range(LANES):
            Wt[k, b] = va[k, b]
            Wt[k, LANES + b] = va[k, b] * tau[k, b]
            Wt[k, 2 * LANES + b] = va[k, b] * tau[k, b] ** 2
        for i in range(3):
            for j in range(i, 3):
                f = Fg[k, 3 * i + j]
                for b in range(LANES):
                    g1 = vg[k, b] * (lag - tau[k, b])
                    L[0, i, j, b] += vg[k, b] * f
                    L[1, i, j, b] += g1 * f
                    L[2, i, j, b] += g1 * (lag - tau[k, b]) * f
    return np.dot(Fu, Wt).reshape((Fu.shape[0], 3, LANES))


def upper_index():
    """``UPPER`` (12, 12) int: the row of entry ``(q, c)`` of a symmetric
    12 × 12 matrix among its upper triangle's 78, row by row."""
    ix = np.empty((12, 12), np.int64)
    e = 0
    for q in range(12):
        for c in range(q, 12):
            ix[q, c] = ix[c, q] = e
            e += 1
    return ix


UPPER = upper_index()


@njit(cache=True, nogil=True, fastmath=_FAST)
def _jacobian_blocks(z, Gc, Gd):
    """``Gc``, ``Gd`` (9, 6, B): rows ``(j, i)``, ``d(C e_j)_i`` and
    ``d(D e_j)_i`` in ``[ω, ω̇]``; ``E(v, e_j)[i, l] = v_i δ_lj + v_j δ_il
    − 2 δ_ij v_l``."""
    for j in range(3):
        for i in range(3):
            row = 3 * j + i
            for l in range(3):
                for b in range(LANES):
                    ew = -2.0 * z[3 + l, b] if i == j else 0.0
                    ed = -2.0 * z[6 + l, b] if i == j else 0.0
                    if l == j:
                        ew += z[3 + i, b]
                        ed += z[6 + i, b]
                    if i == l:
                        ew += z[3 + j, b]
                        ed += z[6 + j, b]
                    Gc[row, l, b] = ew
                    Gd[row, l, b] = ed
                    Gd[row, 3 + l, b] = ew
                    Gc[row, 3 + l, b] = 0.0
    # −skew(e_j) in the ω̇ columns of C e_j: [ω̇]× e_j = −[e_j]× ω̇
    for b in range(LANES):
        Gc[1, 5, b] = 1.0
        Gc[2, 4, b] = -1.0
        Gc[3, 5, b] = -1.0
        Gc[5, 3, b] = 1.0
        Gc[6, 4, b] = 1.0
        Gc[7, 3, b] = -1.0


@njit(cache=True, nogil=True, fastmath=_FAST)
def _normal(z, tau, lag, r, La, Lg, ra, rg, M, ix, L, Gc, Gd, H, g, W):
    """Gauss–Newton matrix ``H`` (15, 15, B; upper triangle and diagonal)
    and ``Aᵀ r`` into ``g`` (15, B), as
    ``imuarray.fusion.timed_motion._Piece.normal`` forms them; ``W``
    (44, 6, B) work space."""
    K = r.shape[0]
    _jacobian_blocks(z, Gc, Gd)
    B0 = W[0:2]  # (2, 6, B) as 12 rows: [Σ L_kᵀ r_k, Σ r_ka L_kᵀ r_k]
    B1 = W[2:4]  # the same weighted by τ_k
    gy = W[4]  # [Σ Lg_kᵀ rg_k, Σ (c − τ_k) Lg_kᵀ rg_k]
    W[0:5] = 0.0
    for k in range(K):
        for i in range(3):
            for b in range(LANES):
                tk = tau[k, b]
                qa = (La[k, 0, i] * ra[k, 0, b] + La[k, 1, i] * ra[k, 1, b]
                      + La[k, 2, i] * ra[k, 2, b])
                qg = (Lg[k, 0, i] * rg[k, 0, b] + Lg[k, 1, i] * rg[k, 1, b]
                      + Lg[k, 2, i] * rg[k, 2, b])
                B0[0, i, b] += qa
                B1[0, i, b] += tk * qa
                B0[0, 3 + i, b] += r[k, 0] * qa
                B1[0, 3 + i, b] += tk * r[k, 0] * qa
                B0[1, i, b] += r[k, 1] * qa
                B1[1, i, b] += tk * r[k, 1] * qa
                B0[1, 3 + i, b] += r[k, 2] * qa
                B1[1, 3 + i, b] += tk * r[k, 2] * qa
                gy[i, b] += qg
                gy[3 + i, b] += (lag - tk) * qg
    H[:] = 0.0
    for i in range(3):
        for b in range(LANES):
            g[i, b] = B0[0, i, b]
            g[9 + i, b] = -B1[0, i, b]
            g[12 + i, b] = gy[3 + i, b]
        for j in range(3):
            for b in range(LANES):
                H[i, j, b] = M[ix[i, j], 0, b]
                H[i, 9 + j, b] = -M[ix[i, j], 1, b]
                H[9 + i, 9 + j, b] = M[ix[i, j], 2, b]
                H[12 + i, 12 + j, b] = L[2, min(i, j), max(i, j), b]
                H[3 + i, 12 + j, b] = L[1, min(i, j), max(i, j), b]
    for c in range(6):
        g[3 + c] = 0.0
        for q in range(9):
            h, e = (3 + q) // 6, (3 + q) % 6
            for b in range(LANES):
                g[3 + c, b] += Gc[q, c, b] * B0[h, e, b] - Gd[q, c, b] * B1[h, e, b]
    for i in range(3):
        for b in range(LANES):
            g[3 + i, b] += gy[i, b]
    # sO, dO (3 × 6): the [s | ṡ] rows against Ω
    for i in range(3):
        for c in range(6):
            for q in range(9):
                e = ix[i, 3 + q]
                for b in range(LANES):
                    m1 = M[e, 1, b]
                    H[i, 3 + c, b] += M[e, 0, b] * Gc[q, c, b] - m1 * Gd[q, c, b]
                    H[3 + c, 9 + i, b] += M[e, 2, b] * Gd[q, c, b] - m1 * Gc[q, c, b]
    # P0, P1 (9 × 6), then OO = Gcᵀ P0 − Gdᵀ P1 (6 × 6, upper triangle)
    P0 = W[8:17]
    P1 = W[17:26]
    P0[:] = 0.0
    P1[:] = 0.0
    for q in range(9):
        for u in range(9):
            e = ix[3 + q, 3 + u]
            for c in range(6):
                for b in range(LANES):
                    m1 = M[e, 1, b]
                    P0[q, c, b] += M[e, 0, b] * Gc[u, c, b] - m1 * Gd[u, c, b]
                    P1[q, c, b] += m1 * Gc[u, c, b] - M[e, 2, b] * Gd[u, c, b]
    for e in range(6):
        for c in range(e, 6):
            for q in range(9):
                for b in range(LANES):
                    H[3 + e, 3 + c, b] += Gc[q, e, b] * P0[q, c, b] - Gd[q, e, b] * P1[q, c, b]
    for i in range(3):
        for j in range(i, 3):
            for b in range(LANES):
                H[3 + i, 3 + j, b] += L[0, i, j, b]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _solve(H, g, dz, Hf):
    """``dz = H⁻¹ g`` per lane for the upper triangle of ``H`` (15, 15, B)
    after the solver's regularisation (``1e-12`` of the diagonal plus
    ``1e-300``), by Cholesky; LU on the mirrored matrix in a lane where a
    pivot is not positive."""
    n = H.shape[0]
    ok = np.ones(LANES, np.bool_)
    for i in range(n):
        for b in range(LANES):
            H[i, i, b] += 1e-12 * H[i, i, b] + 1e-300
    # lower Cholesky factor in the lower triangle of Hf
    d = np.empty(LANES)
    for j in range(n):
        for b in range(LANES):
            d[b] = H[j, j, b]
        for l in range(j):
            for b in range(LANES):
                d[b] -= Hf[j, l, b] * Hf[j, l, b]
        for b in range(LANES):
            pos = d[b] > 0.0
            ok[b] = ok[b] and pos
            Hf[j, j, b] = np.sqrt(d[b] if pos else 1.0)
        for i in range(j + 1, n):
            for b in range(LANES):
                d[b] = H[j, i, b]
            for l in range(j):
                for b in range(LANES):
                    d[b] -= Hf[i, l, b] * Hf[j, l, b]
            for b in range(LANES):
                Hf[i, j, b] = d[b] / Hf[j, j, b]
    for i in range(n):
        for b in range(LANES):
            dz[i, b] = g[i, b]
        for l in range(i):
            for b in range(LANES):
                dz[i, b] -= Hf[i, l, b] * dz[l, b]
        for b in range(LANES):
            dz[i, b] /= Hf[i, i, b]
    for i in range(n - 1, -1, -1):
        for l in range(i + 1, n):
            for b in range(LANES):
                dz[i, b] -= Hf[l, i, b] * dz[l, b]
        for b in range(LANES):
            dz[i, b] /= Hf[i, i, b]
    for b in range(LANES):
        if ok[b]:
            continue
        A = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                A[i, j] = H[min(i, j), max(i, j), b]
        dz[:, b] = np.linalg.solve(A, np.ascontiguousarray(g[:, b]))


@njit(cache=True, nogil=True, fastmath=_FAST)
def _branches(srr, sdr, sdd, saw, inv_var, period, out):
    """Per lane: the ε of the least cost over ε and the wrap branch
    (τ − P, τ, τ + P), as ``imuarray.fusion.timed_motion._branch_eps``."""
    for b in range(LANES):
        den = sdd[b] + inv_var
        num = sdr[b]
        best_cost = srr[b] - num ** 2 / den
        best_eps = num / den
        if saw[b] < 0.25 * period:
            num = sdr[b] - period * sdd[b]
            cost_b = srr[b] - 2 * period * sdr[b] + period * period * sdd[b] - num ** 2 / den
            if cost_b < best_cost:
                best_cost = cost_b
                best_eps = period + num / den
        if saw[b] > 0.75 * period:
            num = sdr[b] + period * sdd[b]
            cost_b = srr[b] + 2 * period * sdr[b] + period * period * sdd[b] - num ** 2 / den
            if cost_b < best_cost:
                best_cost = cost_b
                best_eps = -period + num / den
        out[b] = best_eps


@njit(cache=True, nogil=True)
def timed_descent(accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias, accel_std,
                  gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var, period,
                  iterations, steps, z_out, eps_out, cost_out):
    """Block coordinate descent of the timed model, :data:`LANES` samples
    at a time.

    Parameters
    ----------
    accel, gyro : ndarray, shape (n, K, 3) — raw readings, m/s², rad/s
    accel_valid, gyro_valid : ndarray, shape (n, K) bool
    accel_bias, gyro_bias : ndarray, shape (K, 3)
    accel_std, gyro_std : ndarray, shape (K,)
    La, Lg : ndarray, shape (K, 3, 3) — whitened gains ``T_k / σ_k``
    r : ndarray, shape (K, 3) — positions, m
    F : ndarray, shape (K, 144) — ``ρ0_k ρ0_kᵀ ⊗ L_kᵀL_k``
    Fg : ndarray, shape (K, 9) — ``Lg_kᵀ Lg_k``
    z : ndarray, shape (n, 15) — start
    eps : ndarray, shape (n, K) — start of the remainder, s
    sawtooth : ndarray, shape (n, K) — modelled ages τ, s
    lag : float — ``c``, s
    inv_var : float — ``1/σ_ε²``; negative: ε stays as given
    period : float — ``P``, s
    iterations, steps : int
    z_out, eps_out : ndarray, shapes (n, 15), (n, K) — filled
    cost_out : ndarray, shape (n,) — each sample's whitened squared
        residuals plus its remainder prior, filled
    """
    n, K = eps.shape
    B = LANES
    ya, yg = np.empty((K, 3, B)), np.empty((K, 3, B))
    ra, rg = np.empty((K, 3, B)), np.empty((K, 3, B))
    dta, dtg = np.empty((K, 3, B)), np.empty((K, 3, B))
    va, vg = np.empty((K, B)), np.empty((K, B))
    tau, et, saw = np.empty((K, B)), np.empty((K, B)), np.empty((K, B))
    C, D = np.empty((3, 3, B)), np.empty((3, 3, B))
    L, Wt = np.empty((3, 3, 3, B)), np.empty((K, 3 * B))
    ix = UPPER
    Fu = np.empty((78, K))
    for q in range(12):
        for c in range(q, 12):
            for k in range(K):
                Fu[ix[q, c], k] = F[k, 12 * q + c]
    Gc, Gd = np.empty((9, 6, B)), np.empty((9, 6, B))
    H, Hf = np.empty((15, 15, B)), np.empty((15, 15, B))
    g, dz, zt = np.empty((15, B)), np.empty((15, B)), np.empty((15, B))
    W = np.empty((26, 6, B))
    srr, sdr, sdd, eb = np.empty(B), np.empty(B), np.empty(B), np.empty(B)
    for t0 in range(0, n, B):
        m_b = min(B, n - t0)
        for b in range(B):
            t = t0 + min(b, m_b - 1)  # a short last block repeats its last sample
            for k in range(K):
                va[k, b] = 1.0 if accel_valid[t, k] else 0.0
                vg[k, b] = 1.0 if gyro_valid[t, k] else 0.0
                for m in range(3):
                    ya[k, m, b] = ((accel[t, k, m] - accel_bias[k, m]) / accel_std[k]
                                   if accel_valid[t, k] else 0.0)
                    yg[k, m, b] = ((gyro[t, k, m] - gyro_bias[k, m]) / gyro_std[k]
                                   if gyro_valid[t, k] else 0.0)
                et[k, b] = eps[t, k]
                saw[k, b] = sawtooth[t, k]
            for i in range(15):
                zt[i, b] = z[t, i]
        for _ in range(iterations):
            for k in range(K):
                for b in range(B):
                    tau[k, b] = saw[k, b] + et[k, b]
            M = _blocks(tau, lag, va, vg, Fu, Fg, Wt, L)
            for _ in range(steps):
                _residuals(zt, tau, lag, ya, yg, va, vg, La, Lg, r, C, D, ra, rg, dta, dtg)
                _normal(zt, tau, lag, r, La, Lg, ra, rg, M, ix, L, Gc, Gd, H, g, W)
                _solve(H, g, dz, Hf)
                for i in range(15):
                    for b in range(B):
                        zt[i, b] += dz[i, b]
            if inv_var < 0.0:
                continue
            _residuals(zt, tau, lag, ya, yg, va, vg, La, Lg, r, C, D, ra, rg, dta, dtg)
            for k in range(K):
                for b in range(B):
                    s0 = 0.0
                    s1 = 0.0
                    s2 = 0.0
                    for m in range(3):
                        r0 = ra[k, m, b] + dta[k, m, b] * et[k, b]
                        s0 += r0 * r0
                        s1 += dta[k, m, b] * r0
                        s2 += dta[k, m, b] * dta[k, m, b]
                        r0 = rg[k, m, b] + dtg[k, m, b] * et[k, b]
                        s0 += r0 * r0
                        s1 += dtg[k, m, b] * r0
                        s2 += dtg[k, m, b] * dtg[k, m, b]
                    srr[b] = s0
                    sdr[b] = s1
                    sdd[b] = s2
                _branches(srr, sdr, sdd, saw[k], inv_var, period, eb)
                for b in range(B):
                    et[k, b] = eb[b]
        for k in range(K):
            for b in range(B):
                tau[k, b] = saw[k, b] + et[k, b]
        _residuals(zt, tau, lag, ya, yg, va, vg, La, Lg, r, C, D, ra, rg, dta, dtg)
        for b in range(m_b):
            c = 0.0
            for k in range(K):
                for m in range(3):
                    c += ra[k, m, b] * ra[k, m, b] + rg[k, m, b] * rg[k, m, b]
                if inv_var >= 0.0:
                    e = et[k, b] - period * np.rint(et[k, b] / period)
                    c += e * e * inv_var
            for i in range(15):
                z_out[t0 + b, i] = zt[i, b]
            for k in range(K):
                eps_out[t0 + b, k] = et[k, b]
            cost_out[t0 + b] = c
