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


@njit(cache=True, nogil=True)
def _cd(z, C, D):
    """``C = [ω]×² + [ω̇]×`` and ``D = ω ω̇ᵀ + ω̇ ωᵀ − 2 (ω·ω̇) I`` (3 × 3)."""
    w0, w1, w2 = z[3], z[4], z[5]
    d0, d1, d2 = z[6], z[7], z[8]
    ww = w0 * w0 + w1 * w1 + w2 * w2
    wd = w0 * d0 + w1 * d1 + w2 * d2
    w = (w0, w1, w2)
    d = (d0, d1, d2)
    for i in range(3):
        for j in range(3):
            C[i, j] = w[i] * w[j]
            D[i, j] = w[i] * d[j] + d[i] * w[j]
        C[i, i] -= ww
        D[i, i] -= 2.0 * wd
    C[0, 1] -= d2
    C[0, 2] += d1
    C[1, 0] += d2
    C[1, 2] -= d0
    C[2, 0] -= d1
    C[2, 1] += d0


@njit(cache=True, nogil=True)
def _residuals(t, z, tau, lag, ya, yg, vaf, vgf, La, Lg, r, C, D, ra, rg, dta, dtg):
    """Whitened residuals ``ra``, ``rg`` (K, 3) of sample ``t`` and, into
    ``dta``, ``dtg``, their model's derivative in each chip's age."""
    K = r.shape[0]
    _cd(z, C, D)
    for k in range(K):
        r0, r1, r2 = r[k, 0], r[k, 1], r[k, 2]
        u0 = z[0] + (C[0, 0] * r0 + C[0, 1] * r1 + C[0, 2] * r2)
        u1 = z[1] + (C[1, 0] * r0 + C[1, 1] * r1 + C[1, 2] * r2)
        u2 = z[2] + (C[2, 0] * r0 + C[2, 1] * r1 + C[2, 2] * r2)
        v0 = z[9] + (D[0, 0] * r0 + D[0, 1] * r1 + D[0, 2] * r2)
        v1 = z[10] + (D[1, 0] * r0 + D[1, 1] * r1 + D[1, 2] * r2)
        v2 = z[11] + (D[2, 0] * r0 + D[2, 1] * r1 + D[2, 2] * r2)
        a = vaf[t, k]
        g = vgf[t, k]
        tk = tau[k]
        for m in range(3):
            p = La[k, m, 0] * u0 + La[k, m, 1] * u1 + La[k, m, 2] * u2
            q = La[k, m, 0] * v0 + La[k, m, 1] * v1 + La[k, m, 2] * v2
            ra[k, m] = a * (ya[k, m] - p + tk * q)
            dta[k, m] = -a * q
            lw = Lg[k, m, 0] * z[3] + Lg[k, m, 1] * z[4] + Lg[k, m, 2] * z[5]
            ld = Lg[k, m, 0] * z[12] + Lg[k, m, 1] * z[13] + Lg[k, m, 2] * z[14]
            rg[k, m] = g * (yg[k, m] - lw - (lag - tk) * ld)
            dtg[k, m] = -g * ld


@njit(cache=True, nogil=True)
def _blocks(t, tau, lag, vaf, vgf, F, Fg, M, L):
    """``M[p]`` (12 × 12) ``= Σ_k v_k τ_k^p F_k`` and ``L[p]`` (3 × 3) the
    gyroscopes' ``Σ_k v_k γ_k^p Fg_k`` with ``γ_k = c − τ_k``; upper
    triangles summed, then mirrored."""
    K = tau.shape[0]
    M[:] = 0.0
    L[:] = 0.0
    for k in range(K):
        a = vaf[t, k]
        if a != 0.0:
            a1 = a * tau[k]
            a2 = a * tau[k] ** 2
            for q in range(12):
                for c in range(q, 12):
                    f = F[k, 12 * q + c]
                    M[0, q, c] += a * f
                    M[1, q, c] += a1 * f
                    M[2, q, c] += a2 * f
        g = vgf[t, k]
        if g != 0.0:
            g1 = g * (lag - tau[k])
            g2 = g1 * (lag - tau[k])
            for i in range(3):
                for j in range(i, 3):
                    f = Fg[k, 3 * i + j]
                    L[0, i, j] += g * f
                    L[1, i, j] += g1 * f
                    L[2, i, j] += g2 * f
    for p in range(3):
        for q in range(12):
            for c in range(q):
                M[p, q, c] = M[p, c, q]
        for i in range(3):
            for j in range(i):
                L[p, i, j] = L[p, j, i]


@njit(cache=True, nogil=True)
def _jacobian_blocks(z, Gc, Gd):
    """``Gc``, ``Gd`` (9 × 6): rows ``(j, i)``, ``d(C e_j)_i`` and
    ``d(D e_j)_i`` in ``[ω, ω̇]``."""
    for j in range(3):
        for i in range(3):
            row = 3 * j + i
            for l in range(3):
                ew = -2.0 * z[3 + l] if i == j else 0.0
                ed = -2.0 * z[6 + l] if i == j else 0.0
                if l == j:
                    ew += z[3 + i]
                    ed += z[6 + i]
                if i == l:
                    ew += z[3 + j]
                    ed += z[6 + j]
                Gc[row, l] = ew
                Gd[row, l] = ed
                Gd[row, 3 + l] = ew
                Gc[row, 3 + l] = 0.0
    # −skew(e_j) in the ω̇ columns of C e_j: [ω̇]× e_j = −[e_j]× ω̇
    # skew(e_0) = [[0,0,0],[0,0,-1],[0,1,0]], skew(e_1) = [[0,0,1],[0,0,0],[-1,0,0]],
    # skew(e_2) = [[0,-1,0],[1,0,0],[0,0,0]]
    Gc[1, 5] = 1.0
    Gc[2, 4] = -1.0
    Gc[3, 5] = -1.0
    Gc[5, 3] = 1.0
    Gc[6, 4] = 1.0
    Gc[7, 3] = -1.0


@njit(cache=True, nogil=True)
def _normal(z, tau, lag, r, La, Lg, ra, rg, M, L, Gc, Gd, H, g, work):
    """Gauss–Newton matrix ``H`` (15 × 15, upper triangle and diagonal
    filled) and ``Aᵀ r`` into ``g`` (15), as
    ``imuarray.fusion.timed_motion._Piece.normal`` forms them."""
    K = r.shape[0]
    _jacobian_blocks(z, Gc, Gd)
    B0 = work[0, :12]
    B1 = work[1, :12]
    B0[:] = 0.0
    B1[:] = 0.0
    gy0 = work[2, :3]
    gy1 = work[3, :3]
    gy0[:] = 0.0
    gy1[:] = 0.0
    for k in range(K):
        tk = tau[k]
        for i in range(3):
            qa = La[k, 0, i] * ra[k, 0] + La[k, 1, i] * ra[k, 1] + La[k, 2, i] * ra[k, 2]
            qg = Lg[k, 0, i] * rg[k, 0] + Lg[k, 1, i] * rg[k, 1] + Lg[k, 2, i] * rg[k, 2]
            B0[i] += qa
            B1[i] += tk * qa
            for a in range(3):
                B0[3 + 3 * a + i] += r[k, a] * qa
                B1[3 + 3 * a + i] += tk * r[k, a] * qa
            gy0[i] += qg
            gy1[i] += (lag - tk) * qg
    H[:] = 0.0
    for i in range(3):
        g[i] = B0[i]
        g[9 + i] = -B1[i]
        g[12 + i] = gy1[i]
        for j in range(3):
            H[i, j] = M[0, i, j]
            H[i, 9 + j] = -M[1, i, j]
            H[9 + i, 9 + j] = M[2, i, j]
            H[12 + i, 12 + j] = L[2, i, j]
            H[3 + i, 12 + j] = L[1, i, j]
    for c in range(6):
        acc = 0.0
        for q in range(9):
            acc += Gc[q, c] * B0[3 + q] - Gd[q, c] * B1[3 + q]
        g[3 + c] = acc
    for i in range(3):
        g[3 + i] += gy0[i]
    # sO, dO (3 × 6): the [s | ṡ] rows against Ω
    for i in range(3):
        for c in range(6):
            s0 = 0.0
            d0 = 0.0
            for q in range(9):
                m0 = M[0, i, 3 + q]
                m1 = M[1, i, 3 + q]
                m2 = M[2, i, 3 + q]
                s0 += m0 * Gc[q, c] - m1 * Gd[q, c]
                d0 += m2 * Gd[q, c] - m1 * Gc[q, c]
            H[i, 3 + c] = s0
            H[3 + c, 9 + i] = d0
    # P0, P1 (9 × 6), then OO = Gcᵀ P0 − Gdᵀ P1 (6 × 6, upper triangle)
    P0 = work[4:13, :6]
    P1 = work[13:22, :6]
    for q in range(9):
        for c in range(6):
            a0 = 0.0
            a1 = 0.0
            for u in range(9):
                m0 = M[0, 3 + q, 3 + u]
                m1 = M[1, 3 + q, 3 + u]
                m2 = M[2, 3 + q, 3 + u]
                a0 += m0 * Gc[u, c] - m1 * Gd[u, c]
                a1 += m1 * Gc[u, c] - m2 * Gd[u, c]
            P0[q, c] = a0
            P1[q, c] = a1
    for b in range(6):
        for c in range(b, 6):
            acc = 0.0
            for q in range(9):
                acc += Gc[q, b] * P0[q, c] - Gd[q, b] * P1[q, c]
            H[3 + b, 3 + c] = acc
    for i in range(3):
        for j in range(i, 3):
            H[3 + i, 3 + j] += L[0, i, j]


@njit(cache=True, nogil=True)
def _solve(H, g, dz, Hf):
    """``dz = H⁻¹ g`` for the upper triangle of ``H`` (15 × 15) after the
    solver's regularisation (``1e-12`` of the diagonal plus ``1e-300``), by
    Cholesky; LU on the mirrored matrix where a pivot is not positive."""
    n = H.shape[0]
    for i in range(n):
        H[i, i] += 1e-12 * H[i, i] + 1e-300
    # lower Cholesky factor, stored in the lower triangle of Hf
    ok = True
    for j in range(n):
        s = H[j, j]
        for l in range(j):
            s -= Hf[j, l] * Hf[j, l]
        if not s > 0.0:
            ok = False
            break
        d = np.sqrt(s)
        Hf[j, j] = d
        for i in range(j + 1, n):
            s = H[j, i]
            for l in range(j):
                s -= Hf[i, l] * Hf[j, l]
            Hf[i, j] = s / d
    if ok:
        for i in range(n):
            s = g[i]
            for l in range(i):
                s -= Hf[i, l] * dz[l]
            dz[i] = s / Hf[i, i]
        for i in range(n - 1, -1, -1):
            s = dz[i]
            for l in range(i + 1, n):
                s -= Hf[l, i] * dz[l]
            dz[i] = s / Hf[i, i]
        return
    for i in range(n):
        for j in range(i):
            Hf[i, j] = H[j, i]
        for j in range(i, n):
            Hf[i, j] = H[i, j]
    dz[:] = np.linalg.solve(Hf, g)


@njit(cache=True, nogil=True)
def _branch(srr, sdr, sdd, saw, inv_var, period):
    """The least cost over ε and the wrap branch (τ − P, τ, τ + P) for one
    chip, and that ε, as ``imuarray.fusion.timed_motion._branch_eps``."""
    den = sdd + inv_var
    best_cost = 0.0
    best_eps = 0.0
    for ib in range(3):
        b = 0.0 if ib == 0 else (period if ib == 1 else -period)
        num = sdr - b * sdd
        cost_b = srr - 2 * b * sdr + b * b * sdd - num ** 2 / den
        if ib == 1 and not saw < 0.25 * period:
            cost_b = np.inf
        elif ib == 2 and not saw > 0.75 * period:
            cost_b = np.inf
        e_b = b + num / den
        if ib == 0 or cost_b < best_cost:
            best_cost = cost_b
            best_eps = e_b
    return best_eps


@njit(cache=True, nogil=True)
def timed_descent(accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias, accel_std,
                  gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var, period,
                  iterations, steps, z_out, eps_out, cost_out):
    """Block coordinate descent of the timed model, one sample at a time.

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
    ya = np.empty((K, 3))
    yg = np.empty((K, 3))
    ra = np.empty((K, 3))
    rg = np.empty((K, 3))
    dta = np.empty((K, 3))
    dtg = np.empty((K, 3))
    tau = np.empty(K)
    vaf = accel_valid.astype(np.float64)
    vgf = gyro_valid.astype(np.float64)
    C = np.empty((3, 3))
    D = np.empty((3, 3))
    M = np.empty((3, 12, 12))
    L = np.empty((3, 3, 3))
    Gc = np.empty((9, 6))
    Gd = np.empty((9, 6))
    H = np.empty((15, 15))
    Hf = np.empty((15, 15))
    g = np.empty(15)
    dz = np.empty(15)
    work = np.empty((22, 12))
    zt = np.empty(15)
    et = np.empty(K)
    for t in range(n):
        for k in range(K):
            for m in range(3):
                ya[k, m] = ((accel[t, k, m] - accel_bias[k, m]) / accel_std[k]
                            if accel_valid[t, k] else 0.0)
                yg[k, m] = ((gyro[t, k, m] - gyro_bias[k, m]) / gyro_std[k]
                            if gyro_valid[t, k] else 0.0)
        zt[:] = z[t]
        et[:] = eps[t]
        for _ in range(iterations):
            for k in range(K):
                tau[k] = sawtooth[t, k] + et[k]
            _blocks(t, tau, lag, vaf, vgf, F, Fg, M, L)
            for _ in range(steps):
                _residuals(t, zt, tau, lag, ya, yg, vaf, vgf, La, Lg, r, C, D, ra, rg, dta,
                           dtg)
                _normal(zt, tau, lag, r, La, Lg, ra, rg, M, L, Gc, Gd, H, g, work)
                _solve(H, g, dz, Hf)
                for i in range(15):
                    zt[i] += dz[i]
            if inv_var < 0.0:
                continue
            _residuals(t, zt, tau, lag, ya, yg, vaf, vgf, La, Lg, r, C, D, ra, rg, dta, dtg)
            for k in range(K):
                srr = 0.0
                sdr = 0.0
                sdd = 0.0
                for m in range(3):
                    r0 = ra[k, m] + dta[k, m] * et[k]
                    srr += r0 * r0
                    sdr += dta[k, m] * r0
                    sdd += dta[k, m] * dta[k, m]
                    r0 = rg[k, m] + dtg[k, m] * et[k]
                    srr += r0 * r0
                    sdr += dtg[k, m] * r0
                    sdd += dtg[k, m] * dtg[k, m]
                et[k] = _branch(srr, sdr, sdd, sawtooth[t, k], inv_var, period)
        for k in range(K):
            tau[k] = sawtooth[t, k] + et[k]
        _residuals(t, zt, tau, lag, ya, yg, vaf, vgf, La, Lg, r, C, D, ra, rg, dta, dtg)
        c = 0.0
        for k in range(K):
            for m in range(3):
                c += ra[k, m] * ra[k, m] + rg[k, m] * rg[k, m]
            if inv_var >= 0.0:
                e = et[k] - period * np.rint(et[k] / period)
                c += e * e * inv_var
        z_out[t] = zt
        eps_out[t] = et
        cost_out[t] = c
