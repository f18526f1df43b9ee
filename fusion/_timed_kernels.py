"""Compiled per-sample loop of the timed motion solve
(:func:`imuarray.fusion.timed_motion.timed_motion`).

The numpy solve works on (n, ·) arrays: a few dozen array operations per
Gauss–Newton step, each a pass over memory with (n, 6K) and (n, 15, 15)
temporaries and a batched LAPACK call. This loop (numba, compiled on first
use and cached on disk) solves :data:`LANES` samples side by side, one SIMD
lane each, in small work arrays: the structured normal equations, a
15 × 15 Cholesky solve, and the remainder ε of every chip in closed form
with its wrap branches. Without an allowance (``stop_tol`` negative) it computes the same iterates as the numpy solve (to rounding),
which stays the reference it is tested against
(:mod:`imuarray.fusion.timed_motion`) and the path taken without numba or
with ``NUMBA_DISABLE_JIT=1``; with one, it leaves out steps that move the
result by far less than σ (``tol`` in
:func:`imuarray.fusion.timed_motion.timed_motion`), deciding per block of
:data:`LANES` samples.

Where it saves work over the numpy solve, none of it changing the result:

- The blocks ``M_p = Σ_k v_k τ_k^p ρ0_k ρ0_kᵀ ⊗ W_k`` (p = 0, 1, 2) and
  their gyroscope counterparts depend on the ages only, which stay fixed
  within a round: formed once a round (upper triangles), not once a step;
  ``M_0`` (the masks alone) once, and with the ages as given all of them
  once.
- The 15 × 15 solve takes ``ω̇_g``, which meets only ``ω``, first
  (:func:`imuarray.fusion._timed_steps.factor_timed`): a 3 × 3 and a
  12 × 12 factor. The functions that divide or take roots use numpy's
  error model: numba's default tests every divisor, and the branch keeps
  the loop from being vectorised.
- A Gauss–Newton step visits no accelerometer. The model is linear in
  ``Ū = [s, C, −ṡ, −D]``, so the sums ``Σ_k ρ0_k ⊗ L_kᵀ r_k`` and
  ``Σ_k τ_k ρ0_k ⊗ L_kᵀ r_k`` that make ``Aᵀr`` move from one step to the
  next by the blocks times ``Ū(z) − Ū(z_r)`` (formed from ``z − z_r``
  without cancellation): one pass over the chips a round gives them at the
  round's start ``z_r``, and the same pass updates ε and gives the cost.
  Not from the readings directly (``Σ_k ρ0_k ⊗ L_kᵀ y_k − 𝕄 vec Ū``),
  which cancels the readings' size down to the residuals' and loses, where
  the ages are close, the digits of ṡ. The gyroscopes' sums are formed
  from every chip's residual at every step
  (:func:`imuarray.fusion._timed_steps.gyro_sums`).
- ``G = dŪ/dz`` is sparse and structured
  (:func:`imuarray.fusion._timed_steps.sym_times`): with
  ``X[i, j] = x[3j + i]``, ``Gcᵀx = [(X + Xᵀ − 2 tr X I) ω, a(X − Xᵀ)]``
  (``a`` the axial vector) and ``Gdᵀx = [(X + Xᵀ − 2 tr X I) ω̇,
  (X + Xᵀ − 2 tr X I) ω]``, so every product with it is a few symmetric
  3 × 3 products instead of a dense 9 × 6 one.

The loops over the lanes have a run-time trip count (a constant one is
unrolled, and the unrolled code is not vectorised) and touch few arrays,
or flat views with the constant row stride :data:`LANES`, so that the
compiler vectorises them without giving up on run-time alias checks.

Notation as in :mod:`imuarray.fusion.timed_motion`: per sample
``z = [s, ω, ω̇, ṡ, ω̇_g]``; per chip ``k`` the whitened gains ``L_k`` (3 × 3,
accelerometer) and ``Lg_k`` (gyroscope), the position ``r_k`` and
``ρ0_k = [1, r_k]``; the 12 entries of ``vec [s, C]`` (and of the blocks'
rows and columns) ordered ``(a, i) → 3a + i``, ``a`` the entry of ``ρ0``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from imuarray.fusion._timed_steps import (
    LANES,
    gyro_sums,
    moved_sums,
    factor_timed,
    normal_equations,
    substitute_timed,
)

__all__ = ["timed_descent", "timed_descent_threads"]

_FAST = {"reassoc", "contract"}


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
def _cd(z, Z):
    """``Z`` (33, B): ``z`` in rows 0–14, then ``C = [ω]×² + [ω̇]×`` and
    ``D = ω ω̇ᵀ + ω̇ ωᵀ − 2 (ω·ω̇) I`` row-major in rows 15–23 and 24–32 (one
    array, so that a loop reading them all needs no run-time alias check to
    vectorise)."""
    nb = z.shape[1]
    for b in range(nb):
        for i in range(15):
            Z[i, b] = z[i, b]
        ww = z[3, b] * z[3, b] + z[4, b] * z[4, b] + z[5, b] * z[5, b]
        wd = z[3, b] * z[6, b] + z[4, b] * z[7, b] + z[5, b] * z[8, b]
        for i in range(3):
            for j in range(3):
                Z[15 + 3 * i + j, b] = z[3 + i, b] * z[3 + j, b]
                Z[24 + 3 * i + j, b] = z[3 + i, b] * z[6 + j, b] + z[6 + i, b] * z[3 + j, b]
            Z[15 + 4 * i, b] -= ww
            Z[24 + 4 * i, b] -= 2.0 * wd
        Z[16, b] -= z[8, b]  # C[0, 1]
        Z[17, b] += z[7, b]  # C[0, 2]
        Z[18, b] += z[8, b]  # C[1, 0]
        Z[20, b] -= z[6, b]  # C[1, 2]
        Z[21, b] -= z[7, b]  # C[2, 0]
        Z[22, b] += z[6, b]  # C[2, 1]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _blocks(tau, lag, va, vg, Fu, Fg, Wt, Mu, M, L):
    """``M_p = Σ_k v_k τ_k^p F_k`` into ``M`` (3, 12, 12, B), its upper
    triangles as one matrix product (``Fu`` (78, K): the upper triangles of
    the ``F_k``, row ``UPPER[q, c]``; work space ``Wt`` (K, mB), ``Mu``
    (78, mB)), and into ``L[p]`` (3, 3, B) the gyroscopes'
    ``Σ_k v_k γ_k^p Fg_k`` with ``γ_k = c − τ_k`` (upper triangles). With
    ``m`` = 3 every power p = 0, 1, 2; with ``m`` = 2 only p = 1, 2 (the
    p = 0 blocks depend on the masks alone: they stay from the first
    round)."""
    nb = tau.shape[1]
    K = tau.shape[0]
    m = Wt.shape[1] // nb
    p0 = 3 - m
    for p in range(p0, 3):
        L[p] = 0.0
    for k in range(K):
        for b in range(nb):
            w = va[k, b]
            if p0 == 0:
                Wt[k, b] = w
            Wt[k, (1 - p0) * nb + b] = w * tau[k, b]
            Wt[k, (2 - p0) * nb + b] = w * tau[k, b] ** 2
        for i in range(3):
            for j in range(i, 3):
                f = Fg[k, 3 * i + j]
                if p0 == 0:
                    for b in range(nb):
                        L[0, i, j, b] += vg[k, b] * f
                for b in range(nb):
                    g1 = vg[k, b] * (lag - tau[k, b])
                    L[1, i, j, b] += g1 * f
                    L[2, i, j, b] += g1 * (lag - tau[k, b]) * f
    np.dot(Fu, Wt, Mu)
    e = 0
    for q in range(12):
        for c in range(q, 12):
            for p in range(p0, 3):
                for b in range(nb):
                    M[p, q, c, b] = Mu[e, (p - p0) * nb + b]
                    M[p, c, q, b] = Mu[e, (p - p0) * nb + b]
            e += 1


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _update_remainder(Xf, etf, sawf, ck, nb, inv_var, period, de):
    """One chip's remainder ε of least cost given ``z``, in every lane:
    from its residuals and their derivative in its age (rows 0–5 and 6–11
    of ``Xf``, the flat view of :func:`_chips`' ``X``) the three sums of
    the cost at ε = 0, the closed-form ε of each wrap branch (τ − P, τ,
    τ + P; the outer two only near a wrap) and the cheapest, as
    ``imuarray.fusion.timed_motion._branch_eps``; then the residuals moved
    to it. ``etf``, ``sawf``: flat views of the (K, B) remainders and ages,
    chip ``k``'s row at ``ck``; ``de`` (B,) work space. Loops over the
    lanes without branches (and numpy's error model: no test of the
    divisor), so that the compiler vectorises them."""
    n = LANES
    for b in range(nb):
        e = etf[ck + b]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for m in range(6):
            dt = Xf[(6 + m) * n + b]
            x = Xf[m * n + b] + dt * e  # at ε = 0
            s0 += x * x
            s1 += dt * x
            s2 += dt * dt
        iden = 1.0 / (s2 + inv_var)
        best_cost = s0 - s1 * s1 * iden
        best_eps = s1 * iden
        saw = sawf[ck + b]
        num = s1 - period * s2
        cost_b = s0 - 2 * period * s1 + period * period * s2 - num * num * iden
        take = (saw < 0.25 * period) & (cost_b < best_cost)
        best_cost = cost_b if take else best_cost
        best_eps = period + num * iden if take else best_eps
        num = s1 + period * s2
        cost_b = s0 + 2 * period * s1 + period * period * s2 - num * num * iden
        take = (saw > 0.75 * period) & (cost_b < best_cost)
        best_eps = -period + num * iden if take else best_eps
        de[b] = best_eps
    for b in range(nb):
        e = de[b]
        de[b] = e - etf[ck + b]
        etf[ck + b] = e
    for m in range(6):
        for b in range(nb):
            Xf[m * n + b] -= Xf[(6 + m) * n + b] * de[b]


@njit(cache=True, nogil=True, fastmath=_FAST)
def _chips(z, et, saw, lag, ya, yg, va, vg, La, Lg, r, Z, update, inv_var, period, X, de, Br):
    """One pass over the chips at ``z``: every chip's whitened residuals at
    its age ``saw + et`` (with ``update``, first ``et`` (K, B) replaced by
    the remainder of least cost given ``z``: in closed form from three sums
    per lane, on the cheapest wrap branch: :func:`_update_remainder`),
    reduced to the accelerometers' ``Br`` (25, B): rows 0–11 and 12–23 the sums of
    :func:`imuarray.fusion._timed_steps.moved_sums`, row 24 the squared
    residuals. Work space: ``Z`` (33, B) (:func:`_cd`), ``X`` (12, B) (a
    chip's residuals, then their derivative in its age), ``de`` (B,).

    The lane loops index flat views with the row stride :data:`LANES`, a
    constant: with the arrays' own (run-time) strides the compiler cannot
    tell the rows apart, and would need more run-time alias checks than it
    is willing to emit before vectorising."""
    nb = z.shape[1]
    K = r.shape[0]
    n = LANES
    _cd(z, Z)
    Br[:] = 0.0
    Zf, Xf, Bf = Z.ravel(), X.ravel(), Br.ravel()
    sawf, etf, vaf, vgf = saw.ravel(), et.ravel(), va.ravel(), vg.ravel()
    yaf, ygf = ya.ravel(), yg.ravel()
    for k in range(K):
        r0, r1, r2 = r[k, 0], r[k, 1], r[k, 2]
        a00, a01, a02 = La[k, 0, 0], La[k, 0, 1], La[k, 0, 2]
        a10, a11, a12 = La[k, 1, 0], La[k, 1, 1], La[k, 1, 2]
        a20, a21, a22 = La[k, 2, 0], La[k, 2, 1], La[k, 2, 2]
        g00, g01, g02 = Lg[k, 0, 0], Lg[k, 0, 1], Lg[k, 0, 2]
        g10, g11, g12 = Lg[k, 1, 0], Lg[k, 1, 1], Lg[k, 1, 2]
        g20, g21, g22 = Lg[k, 2, 0], Lg[k, 2, 1], Lg[k, 2, 2]
        ck = k * n  # chip k's row of the (K, B) arrays
        yk = 3 * k * n  # its first row of the (K, 3, B) arrays
        for b in range(nb):
            # s + C r_k, ṡ + D r_k
            u0 = Zf[b] + (Zf[15 * n + b] * r0 + Zf[16 * n + b] * r1 + Zf[17 * n + b] * r2)
            u1 = Zf[n + b] + (Zf[18 * n + b] * r0 + Zf[19 * n + b] * r1 + Zf[20 * n + b] * r2)
            u2 = Zf[2 * n + b] + (Zf[21 * n + b] * r0 + Zf[22 * n + b] * r1
                                  + Zf[23 * n + b] * r2)
            v0 = Zf[9 * n + b] + (Zf[24 * n + b] * r0 + Zf[25 * n + b] * r1
                                  + Zf[26 * n + b] * r2)
            v1 = Zf[10 * n + b] + (Zf[27 * n + b] * r0 + Zf[28 * n + b] * r1
                                   + Zf[29 * n + b] * r2)
            v2 = Zf[11 * n + b] + (Zf[30 * n + b] * r0 + Zf[31 * n + b] * r1
                                   + Zf[32 * n + b] * r2)
            w0, w1, w2 = Zf[3 * n + b], Zf[4 * n + b], Zf[5 * n + b]
            e0, e1, e2 = Zf[12 * n + b], Zf[13 * n + b], Zf[14 * n + b]
            tk = sawf[ck + b] + etf[ck + b]
            a = vaf[ck + b]
            gv = vgf[ck + b]
            gl = lag - tk
            q0 = a00 * v0 + a01 * v1 + a02 * v2
            q1 = a10 * v0 + a11 * v1 + a12 * v2
            q2 = a20 * v0 + a21 * v1 + a22 * v2
            Xf[b] = a * (yaf[yk + b] - (a00 * u0 + a01 * u1 + a02 * u2) + tk * q0)
            Xf[n + b] = a * (yaf[yk + n + b] - (a10 * u0 + a11 * u1 + a12 * u2) + tk * q1)
            Xf[2 * n + b] = a * (yaf[yk + 2 * n + b] - (a20 * u0 + a21 * u1 + a22 * u2)
                                 + tk * q2)
            Xf[6 * n + b] = -a * q0
            Xf[7 * n + b] = -a * q1
            Xf[8 * n + b] = -a * q2
            d0 = g00 * e0 + g01 * e1 + g02 * e2
            d1 = g10 * e0 + g11 * e1 + g12 * e2
            d2 = g20 * e0 + g21 * e1 + g22 * e2
            Xf[3 * n + b] = gv * (ygf[yk + b] - (g00 * w0 + g01 * w1 + g02 * w2) - gl * d0)
            Xf[4 * n + b] = gv * (ygf[yk + n + b] - (g10 * w0 + g11 * w1 + g12 * w2) - gl * d1)
            Xf[5 * n + b] = gv * (ygf[yk + 2 * n + b] - (g20 * w0 + g21 * w1 + g22 * w2)
                                  - gl * d2)
            Xf[9 * n + b] = -gv * d0
            Xf[10 * n + b] = -gv * d1
            Xf[11 * n + b] = -gv * d2
        if update:
            _update_remainder(Xf, etf, sawf, ck, nb, inv_var, period, de)
        for b in range(nb):
            tk = sawf[ck + b] + etf[ck + b]
            x0, x1, x2 = Xf[b], Xf[n + b], Xf[2 * n + b]
            Bf[24 * n + b] += (x0 * x0 + x1 * x1 + x2 * x2
                               + (Xf[3 * n + b] * Xf[3 * n + b] + Xf[4 * n + b] * Xf[4 * n + b]
                                  + Xf[5 * n + b] * Xf[5 * n + b]))
            # ρ0_k ⊗ L_kᵀ r_k and τ_k times it
            qa0 = a00 * x0 + a10 * x1 + a20 * x2
            qa1 = a01 * x0 + a11 * x1 + a21 * x2
            qa2 = a02 * x0 + a12 * x1 + a22 * x2
            ta0, ta1, ta2 = tk * qa0, tk * qa1, tk * qa2
            Bf[b] += qa0
            Bf[n + b] += qa1
            Bf[2 * n + b] += qa2
            Bf[3 * n + b] += r0 * qa0
            Bf[4 * n + b] += r0 * qa1
            Bf[5 * n + b] += r0 * qa2
            Bf[6 * n + b] += r1 * qa0
            Bf[7 * n + b] += r1 * qa1
            Bf[8 * n + b] += r1 * qa2
            Bf[9 * n + b] += r2 * qa0
            Bf[10 * n + b] += r2 * qa1
            Bf[11 * n + b] += r2 * qa2
            Bf[12 * n + b] += ta0
            Bf[13 * n + b] += ta1
            Bf[14 * n + b] += ta2
            Bf[15 * n + b] += r0 * ta0
            Bf[16 * n + b] += r0 * ta1
            Bf[17 * n + b] += r0 * ta2
            Bf[18 * n + b] += r1 * ta0
            Bf[19 * n + b] += r1 * ta1
            Bf[20 * n + b] += r1 * ta2
            Bf[21 * n + b] += r2 * ta0
            Bf[22 * n + b] += r2 * ta1
            Bf[23 * n + b] += r2 * ta2


@njit(cache=True, nogil=True)
def _descent_range(lo, hi, accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias, accel_std,
                   gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var, period, iterations,
                   steps, stop_tol, z_out, eps_out, cost_out):
    """:func:`timed_descent` of the samples ``lo`` to ``hi`` (``lo`` a
    multiple of :data:`LANES`)."""
    K = eps.shape[1]
    B = LANES
    ya, yg = np.empty((K, 3, B)), np.empty((K, 3, B))
    va, vg = np.empty((K, B)), np.empty((K, B))
    tau, et, saw = np.empty((K, B)), np.empty((K, B)), np.empty((K, B))
    M, L = np.empty((3, 12, 12, B)), np.empty((3, 3, 3, B))
    Wt, Mu = np.empty((K, 3 * B)), np.empty((78, 3 * B))
    Wt2, Mu2 = np.empty((K, 2 * B)), np.empty((78, 2 * B))
    ix = UPPER
    Fu = np.empty((78, K))
    for q in range(12):
        for c in range(q, 12):
            for k in range(K):
                Fu[ix[q, c], k] = F[k, 12 * q + c]
    Br, Bz, dU = np.empty((25, B)), np.empty((25, B)), np.empty((2, 12, B))
    Z = np.empty((33, B))
    gam, gy = np.empty((K, B)), np.empty((2, 3, B))
    P, Q = np.empty((12, 6, B)), np.empty((12, 6, B))
    H, Hf = np.empty((15, 15, B)), np.empty((15, 15, B))
    g, dz = np.empty((15, B)), np.empty((15, B))
    zt, zr = np.empty((15, B)), np.empty((15, B))
    X, de = np.empty((12, B)), np.empty(B)
    ok, size = np.empty(B, np.bool_), np.empty(B)
    update = inv_var >= 0.0
    stop2 = stop_tol * stop_tol if stop_tol >= 0.0 else -1.0
    B = zt.shape[1]  # a run-time lane count: the loops over it vectorise
    for t0 in range(lo, hi, B):
        m_b = min(B, hi - t0)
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
        # the accelerometers' residuals at the start, reduced (Br); each
        # round's steps move them by the blocks, each round ends with a pass
        # over the chips
        _chips(zt, et, saw, lag, ya, yg, va, vg, La, Lg, r, Z, False, inv_var, period, X, de, Br)
        for it in range(iterations):
            if it == 0 or update:
                for k in range(K):
                    for b in range(B):
                        tau[k, b] = saw[k, b] + et[k, b]
                        gam[k, b] = lag - tau[k, b]
                if it == 0:
                    _blocks(tau, lag, va, vg, Fu, Fg, Wt, Mu, M, L)
                else:
                    _blocks(tau, lag, va, vg, Fu, Fg, Wt2, Mu2, M, L)
            for i in range(15):
                for b in range(B):
                    zr[i, b] = zt[i, b]
            done = False
            for step in range(steps):
                gyro_sums(zt, gam, yg, vg, Lg, gy)
                if step == 0:
                    normal_equations(zt, M, L, Br, gy, H, g, P, Q)
                    factor_timed(H, Hf, ok)
                else:
                    moved_sums(zt, zr, M, Br, dU, Bz)
                    normal_equations(zt, M, L, Bz, gy, H, g, P, Q)
                    factor_timed(H, Hf, ok)
                substitute_timed(H, Hf, ok, g, dz, size)
                last = 0.0  # the largest squared size of the step in the block
                for b in range(B):
                    if not size[b] <= last:  # a NaN stays: no lane left out
                        last = size[b]
                    for i in range(15):
                        zt[i, b] += dz[i, b]
                if last < stop2:
                    done = not update  # the ages as given: the descent has converged
                    break
            _chips(zt, et, saw, lag, ya, yg, va, vg, La, Lg, r, Z, update, inv_var, period, X, de,
                   Br)
            if done:
                break
        for b in range(m_b):
            c = Br[24, b]
            if update:
                for k in range(K):
                    e = et[k, b] - period * np.rint(et[k, b] / period)
                    c += e * e * inv_var
            for i in range(15):
                z_out[t0 + b, i] = zt[i, b]
            for k in range(K):
                eps_out[t0 + b, k] = et[k, b]
            cost_out[t0 + b] = c


@njit(cache=True, nogil=True)
def timed_descent(accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias, accel_std,
                  gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var, period,
                  iterations, steps, stop_tol, z_out, eps_out, cost_out):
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
    stop_tol : float — a step whose size ``√(dzᵀ H dz)`` is below it in
        every lane of a block ends the block's round (with ε as given, its
        descent); negative: never
    z_out, eps_out : ndarray, shapes (n, 15), (n, K) — filled
    cost_out : ndarray, shape (n,) — each sample's whitened squared
        residuals plus its remainder prior, filled
    """
    _descent_range(0, eps.shape[0], accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias,
                   accel_std, gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var, period,
                   iterations, steps, stop_tol, z_out, eps_out, cost_out)


@njit(cache=True, nogil=True, parallel=True)
def timed_descent_threads(chunks, accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias,
                          accel_std, gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var,
                          period, iterations, steps, stop_tol, z_out, eps_out,
                          cost_out):
    """:func:`timed_descent` in ``chunks`` pieces of whole blocks on numba's
    threads. The blocks are those of :func:`timed_descent` whatever the
    number of pieces or threads, so the iterates are the same, to the
    rounding of sums that the compiler (``reassoc``) may order differently
    where it compiles the loop into this one."""
    n = eps.shape[0]
    per = LANES * -(-n // (LANES * chunks))
    for c in prange(chunks):
        lo = c * per
        hi = min(n, lo + per)
        if lo < hi:
            _descent_range(lo, hi, accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias,
                           accel_std, gyro_std, La, Lg, r, F, Fg, z, eps, sawtooth, lag, inv_var,
                           period, iterations, steps, stop_tol, z_out, eps_out,
                           cost_out)
