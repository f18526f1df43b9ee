"""The Gauss–Newton step of the compiled timed solve
(:mod:`imuarray.fusion._timed_kernels`), :data:`LANES` samples side by
side: the accelerometers' sums moved by the blocks, the gyroscopes' sums,
the structured normal equations and the 15 × 15 solve, dense (:func:`solve_lanes`) and with
the timed matrix's zero blocks (:func:`factor_timed`,
:func:`substitute_timed`). Internal API of
:mod:`imuarray.fusion._timed_kernels`; notation as there.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["LANES", "sym_times", "moved_sums", "gyro_sums", "normal_equations",
           "factor_lanes", "substitute_lanes", "solve_lanes", "factor_timed", "substitute_timed"]

_FAST = {"reassoc", "contract"}

#: Samples solved side by side, one SIMD lane each (the innermost index of
#: every work array).
LANES = 16


@njit(cache=True, nogil=True, fastmath=_FAST)
def sym_times(x0, x1, x2, x3, x4, x5, x6, x7, x8, v0, v1, v2):
    """``(X + Xᵀ − 2 tr X I) v`` for ``X[i, j] = x[3j + i]``: the product of
    the transpose of ``d vec(C)/dω`` (or of ``d vec(D)/dω̇``) with ``x`` at
    ``ω = v``, and of ``d vec(D)/dω`` at ``ω̇ = v``."""
    s01 = x1 + x3
    s02 = x2 + x6
    s12 = x5 + x7
    d0 = -2.0 * (x4 + x8)
    d1 = -2.0 * (x0 + x8)
    d2 = -2.0 * (x0 + x4)
    return (d0 * v0 + s01 * v1 + s02 * v2, s01 * v0 + d1 * v1 + s12 * v2,
            s02 * v0 + s12 * v1 + d2 * v2)


@njit(cache=True, nogil=True, fastmath=_FAST)
def moved_sums(z, zr, M, Br, dU, Bz):
    """``Σ_k ρ0_k ⊗ L_kᵀ r_k`` and its τ-weighted sum (rows 0–11 and 12–23
    of ``Bz`` (25, B)) at ``z``, from those at ``zr`` (``Br``): the
    accelerometers' model is
    linear in ``Ū``, so they move by the blocks times ``Ū(z) − Ū(zr)``
    (``dU`` (2, 12, B) work space), which is formed from ``z − zr`` without
    cancellation."""
    nb = z.shape[1]
    for b in range(nb):
        w0, w1, w2 = z[3, b], z[4, b], z[5, b]
        a0, a1, a2 = z[6, b], z[7, b], z[8, b]
        v0, v1, v2 = zr[3, b], zr[4, b], zr[5, b]
        dw0, dw1, dw2 = w0 - v0, w1 - v1, w2 - v2
        da0, da1, da2 = a0 - zr[6, b], a1 - zr[7, b], a2 - zr[8, b]
        # C(z) − C(zr) = Δω ωᵀ + ω_r Δωᵀ − (Δω·(ω + ω_r)) I + [Δω̇]×
        # D(z) − D(zr) = D(Δω, ω̇) + D(ω_r, Δω̇), D bilinear
        dw = (dw0, dw1, dw2)
        w = (w0, w1, w2)
        v = (v0, v1, v2)
        a = (a0, a1, a2)
        da = (da0, da1, da2)
        tr_c = dw0 * (w0 + v0) + dw1 * (w1 + v1) + dw2 * (w2 + v2)
        tr_d = 2.0 * (dw0 * a0 + dw1 * a1 + dw2 * a2 + v0 * da0 + v1 * da1 + v2 * da2)
        for i in range(3):
            dU[0, i, b] = z[i, b] - zr[i, b]
            dU[1, i, b] = z[9 + i, b] - zr[9 + i, b]
            for j in range(3):
                dU[0, 3 + 3 * j + i, b] = dw[i] * w[j] + v[i] * dw[j]
                dU[1, 3 + 3 * j + i, b] = (dw[i] * a[j] + a[i] * dw[j] + v[i] * da[j]
                                           + da[i] * v[j])
            dU[0, 3 + 4 * i, b] -= tr_c
            dU[1, 3 + 4 * i, b] -= tr_d
        dU[0, 6, b] -= da2  # C[0, 1]
        dU[0, 9, b] += da1  # C[0, 2]
        dU[0, 4, b] += da2  # C[1, 0]
        dU[0, 10, b] -= da0  # C[1, 2]
        dU[0, 5, b] -= da1  # C[2, 0]
        dU[0, 8, b] += da0  # C[2, 1]
    # the accelerometers' residuals move by −(L_k ΔŪ ρ_k): B0 −= M0 Δu0 − M1 Δu1,
    # B1 −= M1 Δu0 − M2 Δu1
    for q in range(12):
        for b in range(nb):
            Bz[q, b] = Br[q, b]
            Bz[12 + q, b] = Br[12 + q, b]
        for c in range(12):
            for b in range(nb):
                m1 = M[1, q, c, b]
                u0 = dU[0, c, b]
                u1 = dU[1, c, b]
                Bz[q, b] += m1 * u1 - M[0, q, c, b] * u0
                Bz[12 + q, b] += M[2, q, c, b] * u1 - m1 * u0


@njit(cache=True, nogil=True, fastmath=_FAST)
def gyro_sums(z, gam, yg, vg, Lg, gy):
    """The gyroscopes' ``Σ_k Lg_kᵀ rg_k`` and ``Σ_k γ_k Lg_kᵀ rg_k`` at
    ``z`` into ``gy`` (2, 3, B), from every chip's residual
    ``rg_k = yg_k − Lg_k (ω + γ_k ω̇_g)`` (``gam`` (K, B): ``γ_k = c − τ_k``).
    From the residuals, not from the blocks: where the valid gyroscopes'
    γ_k nearly coincide, ω and ω̇_g are nearly confounded, and the residual
    keeps the rounding out of the direction that tells them apart. Flat
    views with the row stride :data:`LANES` (see
    :mod:`imuarray.fusion._timed_kernels`)."""
    nb = z.shape[1]
    K = gam.shape[0]
    n = LANES
    gy[:] = 0.0
    zf, gf, yf, vf, of = z.ravel(), gam.ravel(), yg.ravel(), vg.ravel(), gy.ravel()
    for k in range(K):
        g00, g01, g02 = Lg[k, 0, 0], Lg[k, 0, 1], Lg[k, 0, 2]
        g10, g11, g12 = Lg[k, 1, 0], Lg[k, 1, 1], Lg[k, 1, 2]
        g20, g21, g22 = Lg[k, 2, 0], Lg[k, 2, 1], Lg[k, 2, 2]
        ck = k * n
        yk = 3 * k * n
        for b in range(nb):
            gk = gf[ck + b]
            gv = vf[ck + b]
            w0, w1, w2 = zf[3 * n + b], zf[4 * n + b], zf[5 * n + b]
            e0, e1, e2 = zf[12 * n + b], zf[13 * n + b], zf[14 * n + b]
            x0 = gv * (yf[yk + b] - (g00 * w0 + g01 * w1 + g02 * w2)
                       - gk * (g00 * e0 + g01 * e1 + g02 * e2))
            x1 = gv * (yf[yk + n + b] - (g10 * w0 + g11 * w1 + g12 * w2)
                       - gk * (g10 * e0 + g11 * e1 + g12 * e2))
            x2 = gv * (yf[yk + 2 * n + b] - (g20 * w0 + g21 * w1 + g22 * w2)
                       - gk * (g20 * e0 + g21 * e1 + g22 * e2))
            q0 = g00 * x0 + g10 * x1 + g20 * x2
            q1 = g01 * x0 + g11 * x1 + g21 * x2
            q2 = g02 * x0 + g12 * x1 + g22 * x2
            of[b] += q0
            of[n + b] += q1
            of[2 * n + b] += q2
            of[3 * n + b] += gk * q0
            of[4 * n + b] += gk * q1
            of[5 * n + b] += gk * q2


@njit(cache=True, nogil=True, fastmath=_FAST)
def normal_equations(z, M, L, B01, gy, H, g, P, Q):
    """Gauss–Newton matrix ``H`` (15, 15, B; upper triangle and diagonal)
    and ``Aᵀ r`` into ``g`` (15, B), as
    ``imuarray.fusion.timed_motion._Piece.normal`` forms them, from the
    round's blocks ``M``, ``L`` and the chips' residuals reduced to ``B01``
    (25, B) and ``gy`` (2, 3, B) (see :func:`moved_sums`). Work space:
    ``P``, ``Q`` (12, 6, B). Flat views with the row stride :data:`LANES`
    (see :mod:`imuarray.fusion._timed_kernels`)."""
    nb = z.shape[1]
    n = LANES
    Mf, Lf, Pf, Qf, Hf = M.ravel(), L.ravel(), P.ravel(), Q.ravel(), H.ravel()
    zf, Bf, gyf, gf = z.ravel(), B01.ravel(), gy.ravel(), g.ravel()

    def m_(p, q, c):  # the start of row (p, q, c) of M, of H (15, 15), of L (3, 3, 3)
        return ((12 * p + q) * 12 + c) * n

    def h_(i, j):
        return (15 * i + j) * n

    def l_(p, i, j):
        return ((3 * p + i) * 3 + j) * n

    # rows q of M_p[:, R] against G: P = M0 Gc − M1 Gd, Q = M1 Gc − M2 Gd
    for q in range(12):
        o0, o1, o2 = m_(0, q, 0), m_(1, q, 0), m_(2, q, 0)
        oq = 6 * q * n
        for b in range(nb):
            w0, w1, w2 = zf[3 * n + b], zf[4 * n + b], zf[5 * n + b]
            a0, a1, a2 = zf[6 * n + b], zf[7 * n + b], zf[8 * n + b]
            x = (Mf[o0 + 3 * n + b], Mf[o0 + 4 * n + b], Mf[o0 + 5 * n + b],
                 Mf[o0 + 6 * n + b], Mf[o0 + 7 * n + b], Mf[o0 + 8 * n + b],
                 Mf[o0 + 9 * n + b], Mf[o0 + 10 * n + b], Mf[o0 + 11 * n + b])
            y = (Mf[o1 + 3 * n + b], Mf[o1 + 4 * n + b], Mf[o1 + 5 * n + b],
                 Mf[o1 + 6 * n + b], Mf[o1 + 7 * n + b], Mf[o1 + 8 * n + b],
                 Mf[o1 + 9 * n + b], Mf[o1 + 10 * n + b], Mf[o1 + 11 * n + b])
            t = (Mf[o2 + 3 * n + b], Mf[o2 + 4 * n + b], Mf[o2 + 5 * n + b],
                 Mf[o2 + 6 * n + b], Mf[o2 + 7 * n + b], Mf[o2 + 8 * n + b],
                 Mf[o2 + 9 * n + b], Mf[o2 + 10 * n + b], Mf[o2 + 11 * n + b])
            x_w = sym_times(*x, w0, w1, w2)
            y_w = sym_times(*y, w0, w1, w2)
            y_a = sym_times(*y, a0, a1, a2)
            t_w = sym_times(*t, w0, w1, w2)
            t_a = sym_times(*t, a0, a1, a2)
            Pf[oq + b] = x_w[0] - y_a[0]
            Pf[oq + n + b] = x_w[1] - y_a[1]
            Pf[oq + 2 * n + b] = x_w[2] - y_a[2]
            Pf[oq + 3 * n + b] = (x[5] - x[7]) - y_w[0]
            Pf[oq + 4 * n + b] = (x[6] - x[2]) - y_w[1]
            Pf[oq + 5 * n + b] = (x[1] - x[3]) - y_w[2]
            Qf[oq + b] = y_w[0] - t_a[0]
            Qf[oq + n + b] = y_w[1] - t_a[1]
            Qf[oq + 2 * n + b] = y_w[2] - t_a[2]
            Qf[oq + 3 * n + b] = (y[5] - y[7]) - t_w[0]
            Qf[oq + 4 * n + b] = (y[6] - y[2]) - t_w[1]
            Qf[oq + 5 * n + b] = (y[1] - y[3]) - t_w[2]
    # the accelerometers' rows and columns of s and ṡ
    for i in range(3):
        for j in range(3):
            hs, hd, hsd = h_(i, j), h_(9 + i, 9 + j), h_(i, 9 + j)
            m0, m1, m2 = m_(0, i, j), m_(1, i, j), m_(2, i, j)
            for b in range(nb):
                Hf[hs + b] = Mf[m0 + b]
                Hf[hd + b] = Mf[m2 + b]
                Hf[hsd + b] = -Mf[m1 + b]
        for c in range(6):
            hp, hq, pq = h_(i, 3 + c), h_(3 + c, 9 + i), (6 * i + c) * n
            for b in range(nb):
                Hf[hp + b] = Pf[pq + b]
                Hf[hq + b] = -Qf[pq + b]
    # the gyroscopes: [ω, ω̇_g] with weights 1 and γ = c − τ; ω̇_g meets no
    # other unknown
    for i in range(3):
        for j in range(3):
            hw, l1 = h_(3 + i, 12 + j), l_(1, min(i, j), max(i, j))
            h0, h6, h9 = h_(i, 12 + j), h_(6 + i, 12 + j), h_(9 + i, 12 + j)
            for b in range(nb):
                Hf[hw + b] = Lf[l1 + b]
                Hf[h0 + b] = 0.0
                Hf[h6 + b] = 0.0
                Hf[h9 + b] = 0.0
        for j in range(i, 3):
            hg, l2 = h_(12 + i, 12 + j), l_(2, i, j)
            for b in range(nb):
                Hf[hg + b] = Lf[l2 + b]
    # ΩΩ = Gcᵀ P[R] − Gdᵀ Q[R], column by column
    for c in range(6):
        for b in range(nb):
            w0, w1, w2 = zf[3 * n + b], zf[4 * n + b], zf[5 * n + b]
            a0, a1, a2 = zf[6 * n + b], zf[7 * n + b], zf[8 * n + b]
            p = (Pf[(18 + c) * n + b], Pf[(24 + c) * n + b], Pf[(30 + c) * n + b],
                 Pf[(36 + c) * n + b], Pf[(42 + c) * n + b], Pf[(48 + c) * n + b],
                 Pf[(54 + c) * n + b], Pf[(60 + c) * n + b], Pf[(66 + c) * n + b])
            u = (Qf[(18 + c) * n + b], Qf[(24 + c) * n + b], Qf[(30 + c) * n + b],
                 Qf[(36 + c) * n + b], Qf[(42 + c) * n + b], Qf[(48 + c) * n + b],
                 Qf[(54 + c) * n + b], Qf[(60 + c) * n + b], Qf[(66 + c) * n + b])
            p_w = sym_times(*p, w0, w1, w2)
            u_a = sym_times(*u, a0, a1, a2)
            u_w = sym_times(*u, w0, w1, w2)
            Hf[(48 + c) * n + b] = p_w[0] - u_a[0]  # H[3, 3 + c]
            Hf[(63 + c) * n + b] = p_w[1] - u_a[1]
            Hf[(78 + c) * n + b] = p_w[2] - u_a[2]
            Hf[(93 + c) * n + b] = (p[5] - p[7]) - u_w[0]
            Hf[(108 + c) * n + b] = (p[6] - p[2]) - u_w[1]
            Hf[(123 + c) * n + b] = (p[1] - p[3]) - u_w[2]
    for i in range(3):
        for j in range(i, 3):
            hw, l0 = h_(3 + i, 3 + j), l_(0, i, j)
            for b in range(nb):
                Hf[hw + b] += Lf[l0 + b]
    # Aᵀ r
    for b in range(nb):
        w0, w1, w2 = zf[3 * n + b], zf[4 * n + b], zf[5 * n + b]
        a0, a1, a2 = zf[6 * n + b], zf[7 * n + b], zf[8 * n + b]
        for i in range(3):
            gf[i * n + b] = Bf[i * n + b]
            gf[(9 + i) * n + b] = -Bf[(12 + i) * n + b]
            gf[(3 + i) * n + b] = gyf[i * n + b]
            gf[(12 + i) * n + b] = gyf[(3 + i) * n + b]
        x = (Bf[3 * n + b], Bf[4 * n + b], Bf[5 * n + b], Bf[6 * n + b], Bf[7 * n + b],
             Bf[8 * n + b], Bf[9 * n + b], Bf[10 * n + b], Bf[11 * n + b])
        y = (Bf[15 * n + b], Bf[16 * n + b], Bf[17 * n + b], Bf[18 * n + b], Bf[19 * n + b],
             Bf[20 * n + b], Bf[21 * n + b], Bf[22 * n + b], Bf[23 * n + b])
        x_w = sym_times(*x, w0, w1, w2)
        y_a = sym_times(*y, a0, a1, a2)
        y_w = sym_times(*y, w0, w1, w2)
        gf[3 * n + b] += x_w[0] - y_a[0]
        gf[4 * n + b] += x_w[1] - y_a[1]
        gf[5 * n + b] += x_w[2] - y_a[2]
        gf[6 * n + b] = (x[5] - x[7]) - y_w[0]
        gf[7 * n + b] = (x[6] - x[2]) - y_w[1]
        gf[8 * n + b] = (x[1] - x[3]) - y_w[2]


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def factor_lanes(H, Hf, ok):
    """Cholesky factor per lane of the upper triangle of ``H`` (15, 15, B)
    after the solver's regularisation (``1e-12`` of the diagonal plus
    ``1e-300``, added to ``H`` in place) into ``Hf`` (15, 15, B): the
    factor in the lower triangle and, on the diagonal, the reciprocals of
    the factor's diagonal. ``ok`` (B,) bool: False in a lane where a pivot
    is not positive (:func:`substitute_lanes` solves it by LU)."""
    nb = H.shape[2]
    n = H.shape[0]
    for b in range(nb):
        ok[b] = True
    for i in range(n):
        for b in range(nb):
            H[i, i, b] += 1e-12 * H[i, i, b] + 1e-300
    # lower Cholesky factor in the lower triangle of Hf
    d = np.empty(nb)
    for j in range(n):
        for b in range(nb):
            d[b] = H[j, j, b]
        for l in range(j):
            for b in range(nb):
                d[b] -= Hf[j, l, b] * Hf[j, l, b]
        for b in range(nb):
            pos = d[b] > 0.0
            ok[b] = ok[b] and pos
            Hf[j, j, b] = 1.0 / np.sqrt(d[b] if pos else 1.0)
        for i in range(j + 1, n):
            for b in range(nb):
                d[b] = H[j, i, b]
            for l in range(j):
                for b in range(nb):
                    d[b] -= Hf[i, l, b] * Hf[j, l, b]
            for b in range(nb):
                Hf[i, j, b] = d[b] * Hf[j, j, b]


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def substitute_lanes(H, Hf, ok, g, dz, size):
    """``dz = H⁻¹ g`` per lane from the factor of :func:`factor_lanes`
    (``H`` as regularised there: read by LU in a lane that is not ``ok``),
    and into ``size`` (B,) the step's squared norm in the metric of ``H``,
    ``dzᵀ H dz = |Hf⁻¹ g|²``: it bounds every unknown's move,
    ``|dz_i| ≤ √(H⁻¹)_ii · √size``, that is in units of its σ given the
    others (infinite in a lane solved by LU)."""
    nb = H.shape[2]
    n = H.shape[0]
    for b in range(nb):
        size[b] = 0.0
    for i in range(n):
        for b in range(nb):
            dz[i, b] = g[i, b]
        for l in range(i):
            for b in range(nb):
                dz[i, b] -= Hf[i, l, b] * dz[l, b]
        for b in range(nb):
            dz[i, b] *= Hf[i, i, b]
            size[b] += dz[i, b] * dz[i, b]
    for i in range(n - 1, -1, -1):
        for l in range(i + 1, n):
            for b in range(nb):
                dz[i, b] -= Hf[l, i, b] * dz[l, b]
        for b in range(nb):
            dz[i, b] *= Hf[i, i, b]
    for b in range(nb):
        if ok[b]:
            continue
        A = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                A[i, j] = H[min(i, j), max(i, j), b]
        dz[:, b] = np.linalg.solve(A, np.ascontiguousarray(g[:, b]))
        size[b] = np.inf


@njit(cache=True, nogil=True, fastmath=_FAST)
def solve_lanes(H, g, dz, Hf):
    """``dz = H⁻¹ g`` per lane for the upper triangle of ``H`` (15, 15, B)
    after the solver's regularisation (``1e-12`` of the diagonal plus
    ``1e-300``), by Cholesky; LU on the mirrored matrix in a lane where a
    pivot is not positive. ``Hf`` (15, 15, B): the factor (lower triangle)
    and, on its diagonal, the reciprocals of the factor's diagonal
    (:func:`factor_lanes`, :func:`substitute_lanes`)."""
    nb = H.shape[2]
    ok = np.empty(nb, np.bool_)
    size = np.empty(nb)
    factor_lanes(H, Hf, ok)
    substitute_lanes(H, Hf, ok, g, dz, size)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def factor_timed(H, Hf, ok):
    """:func:`factor_lanes` for the timed solve's matrix, whose ``ω̇_g``
    (rows 12–14) meets only ``ω`` (rows 3–5): ``ω̇_g`` is factored first
    (3 × 3), then the 12 × 12 Schur complement of the rest, so the factor
    takes about half the work of a dense 15 × 15 one. ``Hf``: the 3 × 3
    factor in ``Hf[12:, 12:]`` (lower triangle), its coupling to ``ω`` in
    ``Hf[3:6, 12:]``, the 12 × 12 factor in ``Hf[:12, :12]``, reciprocals
    of the factors' diagonals on the diagonal. The zero blocks of ``H``
    are not read. ``ok`` as in :func:`factor_lanes`."""
    nb = H.shape[2]
    for b in range(nb):
        ok[b] = True
    for i in range(15):
        for b in range(nb):
            H[i, i, b] += 1e-12 * H[i, i, b] + 1e-300
    d = np.empty(nb)
    # ω̇_g
    for j in range(12, 15):
        for b in range(nb):
            d[b] = H[j, j, b]
        for l in range(12, j):
            for b in range(nb):
                d[b] -= Hf[j, l, b] * Hf[j, l, b]
        for b in range(nb):
            pos = d[b] > 0.0
            ok[b] = ok[b] and pos
            Hf[j, j, b] = 1.0 / np.sqrt(d[b] if pos else 1.0)
        for i in range(j + 1, 15):
            for b in range(nb):
                d[b] = H[j, i, b]
            for l in range(12, j):
                for b in range(nb):
                    d[b] -= Hf[i, l, b] * Hf[j, l, b]
            for b in range(nb):
                Hf[i, j, b] = d[b] * Hf[j, j, b]
    # ω against ω̇_g
    for i in range(3, 6):
        for j in range(12, 15):
            for b in range(nb):
                d[b] = H[i, j, b]
            for l in range(12, j):
                for b in range(nb):
                    d[b] -= Hf[i, l, b] * Hf[j, l, b]
            for b in range(nb):
                Hf[i, j, b] = d[b] * Hf[j, j, b]
    # the Schur complement of the rest: the ω block less Hf[ω, ω̇_g] Hf[ω, ω̇_g]ᵀ
    for j in range(12):
        for b in range(nb):
            d[b] = H[j, j, b]
        if 3 <= j < 6:
            for l in range(12, 15):
                for b in range(nb):
                    d[b] -= Hf[j, l, b] * Hf[j, l, b]
        for l in range(j):
            for b in range(nb):
                d[b] -= Hf[j, l, b] * Hf[j, l, b]
        for b in range(nb):
            pos = d[b] > 0.0
            ok[b] = ok[b] and pos
            Hf[j, j, b] = 1.0 / np.sqrt(d[b] if pos else 1.0)
        for i in range(j + 1, 12):
            for b in range(nb):
                d[b] = H[j, i, b]
            if 3 <= j < 6 and i < 6:
                for l in range(12, 15):
                    for b in range(nb):
                        d[b] -= Hf[i, l, b] * Hf[j, l, b]
            for l in range(j):
                for b in range(nb):
                    d[b] -= Hf[i, l, b] * Hf[j, l, b]
            for b in range(nb):
                Hf[i, j, b] = d[b] * Hf[j, j, b]


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def substitute_timed(H, Hf, ok, g, dz, size):
    """:func:`substitute_lanes` for the factor of :func:`factor_timed`
    (``H`` read by LU, its zero blocks included, in a lane that is not
    ``ok``)."""
    nb = H.shape[2]
    for b in range(nb):
        size[b] = 0.0
    # forward, ω̇_g first
    for i in range(12, 15):
        for b in range(nb):
            dz[i, b] = g[i, b]
        for l in range(12, i):
            for b in range(nb):
                dz[i, b] -= Hf[i, l, b] * dz[l, b]
        for b in range(nb):
            dz[i, b] *= Hf[i, i, b]
            size[b] += dz[i, b] * dz[i, b]
    for i in range(12):
        for b in range(nb):
            dz[i, b] = g[i, b]
        if 3 <= i < 6:
            for l in range(12, 15):
                for b in range(nb):
                    dz[i, b] -= Hf[i, l, b] * dz[l, b]
        for l in range(i):
            for b in range(nb):
                dz[i, b] -= Hf[i, l, b] * dz[l, b]
        for b in range(nb):
            dz[i, b] *= Hf[i, i, b]
            size[b] += dz[i, b] * dz[i, b]
    # backward
    for i in range(11, -1, -1):
        for l in range(i + 1, 12):
            for b in range(nb):
                dz[i, b] -= Hf[l, i, b] * dz[l, b]
        for b in range(nb):
            dz[i, b] *= Hf[i, i, b]
    for i in range(14, 11, -1):
        for l in range(i + 1, 15):
            for b in range(nb):
                dz[i, b] -= Hf[l, i, b] * dz[l, b]
        for m in range(3, 6):
            for b in range(nb):
                dz[i, b] -= Hf[m, i, b] * dz[m, b]
        for b in range(nb):
            dz[i, b] *= Hf[i, i, b]
    for b in range(nb):
        if ok[b]:
            continue
        A = np.empty((15, 15))
        for i in range(15):
            for j in range(15):
                A[i, j] = H[min(i, j), max(i, j), b]
        dz[:, b] = np.linalg.solve(A, np.ascontiguousarray(g[:, b]))
        size[b] = np.inf
