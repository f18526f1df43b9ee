"""Internal parts of the online self-calibrating filter
(:mod:`imuarray.fusion.online`): where every parameter sits in its state
vector, and the information one static pose adds. Internal API of
:mod:`imuarray.fusion`.
"""

from __future__ import annotations

import numpy as np

from imuarray.fusion.model import accel_linearization, axis_offset_linearization

__all__ = ["INTRINSICS", "Layout", "pose_information", "motion_start", "tangent", "ROW9",
           "COL9", "theta_rows"]

#: The choices of ``intrinsics``: known (``"fixed"``), accelerometer biases
#: estimated, or every gain and bias estimated.
INTRINSICS = ("fixed", "accel_bias", "all")
_UPPER = np.array([0, 1, 2, 4, 5, 8])  # row-major entries of an upper triangle
#: d(T v)/d vec(T), row major: entry 3a + b of vec(T) moves row a by v_b.
ROW9, COL9 = np.divmod(np.arange(9), 3)


def tangent(g):
    """Two unit vectors orthogonal to ``g``, shape (3, 2)."""
    u = g / np.linalg.norm(g)
    a = np.array([1.0, 0, 0]) if abs(u[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(u, e1)], axis=1)


class Layout:
    """Column of every parameter in ``θ`` (-1: not a state), for ``K``
    accelerometer and ``G`` gyroscope triads; ``intrinsics`` one of
    :data:`INTRINSICS` (see :mod:`imuarray.fusion.online`)."""

    def __init__(self, K, G, reference, intrinsics):
        self.K, self.G, self.reference = K, G, reference
        i = 0
        self.r = -np.ones((K, 3), np.int64)
        for k in range(K):
            if k != reference:
                self.r[k] = np.arange(i, i + 3)
                i += 3
        self.n_r = i
        self.Ta = -np.ones((K, 9), np.int64)
        self.ba = -np.ones((K, 3), np.int64)
        self.Tg = -np.ones((G, 9), np.int64)
        self.bg = -np.ones((G, 3), np.int64)
        if intrinsics == "all":
            for k in range(K):
                cols = _UPPER if k == reference else np.arange(9)
                self.Ta[k, cols] = np.arange(i, i + cols.size)
                i += cols.size
                self.ba[k] = np.arange(i, i + 3)
                i += 3
            for j in range(G):
                self.Tg[j] = np.arange(i, i + 9)
                i += 9
                self.bg[j] = np.arange(i, i + 3)
                i += 3
        elif intrinsics == "accel_bias":
            for k in range(K):
                self.ba[k] = np.arange(i, i + 3)
                i += 3
        self.n = i
        self.has_Ta = self.Ta >= 0
        # per accel triad: the columns of its own parameters and, for
        # building its Jacobian block, which kind each column is
        self.accel_cols = [np.r_[self.r[k][self.r[k] >= 0], self.Ta[k][self.has_Ta[k]],
                                 self.ba[k][self.ba[k] >= 0]] for k in range(K)]
        self.gyro_cols = [np.r_[self.Tg[j][self.Tg[j] >= 0], self.bg[j][self.bg[j] >= 0]]
                          for j in range(G)]


def pose_information(lay, r, Ta, ba, Tg, bg, accel_var, gyro_var, ya, na, yg, ng, gravity):
    """Reduced information and score of one static pose, its gravity
    eliminated: ``ȳ_k = T_k g + b_k`` (``|g|`` = ``gravity``) for every
    accelerometer and ``ȳ_j = b_j`` for every gyroscope, each weighted by its
    count over the white-noise variance.

    Parameters
    ----------
    lay : Layout
    r, Ta, ba, Tg, bg : ndarray — the current parameters, shapes (K, 3),
        (K, 3, 3), (K, 3), (G, 3, 3), (G, 3)
    accel_var, gyro_var : ndarray, shape (K,), (G,) — white-noise variances
    ya : ndarray, shape (K, 3) — mean accelerometer readings, m/s²
    na : ndarray, shape (K,) — valid samples behind each mean
    yg, ng : ndarray, shapes (G, 3), (G,) — gyroscopes, rad/s
    gravity : float — m/s²

    Returns
    -------
    cols : ndarray of int — the columns of θ the pose informs
    dL : ndarray, shape (c, c) — its reduced information over those columns
    dg : ndarray, shape (c,) — its reduced score at the current parameters
    """
    G = lay.G
    va, vg = accel_var, gyro_var
    ok = na > 0
    # gravity of the pose: the mean over triads of the corrected readings,
    # then Gauss–Newton on the sphere
    u = np.linalg.solve(Ta[ok], (ya[ok] - ba[ok])[..., None])[..., 0]
    g = u.mean(axis=0)
    g *= gravity / np.linalg.norm(g)
    wa = na / va
    for _ in range(3):
        E = tangent(g)
        e = ya - np.einsum("kij,j->ki", Ta, g) - ba
        Hg = np.einsum("kij,jc->kic", Ta, E)  # (K, 3, 2)
        N = np.einsum("k,kic,kid->cd", wa * ok, Hg, Hg)
        d = np.linalg.solve(N, np.einsum("k,kic,ki->c", wa * ok, Hg, e))
        g = g + E @ d
        g *= gravity / np.linalg.norm(g)
    E = tangent(g)
    e = ya - np.einsum("kij,j->ki", Ta, g) - ba
    Hg = np.einsum("kij,jc->kic", Ta, E)
    cols = []
    blocks = []
    for k in np.flatnonzero(ok):
        c_T = lay.Ta[k][lay.has_Ta[k]]
        c_b = lay.ba[k][lay.ba[k] >= 0]
        Jt = g[COL9][None] * (ROW9[None] == np.arange(3)[:, None])
        Jt = Jt[:, lay.has_Ta[k]]
        Jb = np.eye(3)[:, lay.ba[k] >= 0]
        cols.append(np.r_[c_T, c_b])
        blocks.append(np.concatenate([Jt, Jb], axis=1))
    gyro_rows = [j for j in range(G) if ng[j] > 0 and (lay.bg[j] >= 0).any()]
    cols_all = np.concatenate(cols + [lay.bg[j] for j in gyro_rows]).astype(np.int64)
    m = cols_all.size
    nrow = 3 * int(ok.sum()) + 3 * len(gyro_rows)
    H = np.zeros((nrow, m))
    Hn = np.zeros((nrow, 2))
    ev = np.zeros(nrow)
    w = np.zeros(nrow)
    c0 = 0
    for i, k in enumerate(np.flatnonzero(ok)):
        rows = slice(3 * i, 3 * i + 3)
        H[rows, c0:c0 + blocks[i].shape[1]] = blocks[i]
        c0 += blocks[i].shape[1]
        Hn[rows] = Hg[k]
        ev[rows] = e[k]
        w[rows] = wa[k]
    off = 3 * int(ok.sum())
    for i, j in enumerate(gyro_rows):
        rows = slice(off + 3 * i, off + 3 * i + 3)
        H[rows, c0:c0 + 3] = np.eye(3)
        c0 += 3
        ev[rows] = yg[j] - bg[j]
        w[rows] = ng[j] / vg[j]
    Hw = H * w[:, None]
    Hnw = Hn * w[:, None]
    Nn = Hnw.T @ Hn
    B = Hw.T @ Hn
    X = np.linalg.solve(Nn, B.T)
    dL = Hw.T @ H - B @ X
    dg = Hw.T @ ev - X.T @ (Hnw.T @ ev)
    return cols_all, dL, dg


def motion_start(ya, yg, av, gv, r, Ta, ba, Tg, bg, axis_offsets=None):
    """A sample's motion ``[s, ω, ω̇]`` (9,) to start Gauss–Newton from: ω
    the valid gyroscopes' mean, ``[s, ω̇]`` linear least squares given it.

    Parameters
    ----------
    ya, yg : ndarray, shapes (K, 3), (G, 3) — raw readings, m/s², rad/s
    av, gv : ndarray of bool, shapes (K,), (G,) — valid triads
    r : ndarray, shape (K, 3) — positions, m
    Ta, ba, Tg, bg : ndarray — intrinsics, shapes (K, 3, 3), (K, 3), (G, 3, 3), (G, 3)
    axis_offsets : ndarray, shape (K, 3, 3), optional — each axis's sensing
        point relative to its triad's, m (its term is linear in ``ω̇`` too)
    """
    ia, ig = np.flatnonzero(av), np.flatnonzero(gv)
    wg = np.linalg.solve(Tg[ig], (yg[ig] - bg[ig])[..., None])[..., 0]
    w = wg.mean(axis=0)
    ua = np.linalg.solve(Ta[ia], (ya[ia] - ba[ia])[..., None])[..., 0]
    _, J0, A0 = accel_linearization(np.zeros(3), w, np.zeros(3), r[ia])
    Y = ua - r[ia] @ A0.T
    if axis_offsets is not None:
        u_off, J_off = axis_offset_linearization(w, np.zeros(3), axis_offsets[ia])
        J0 = J0 + J_off
        Y = Y - u_off
    X = np.concatenate([J0[:, :, 0:3], J0[:, :, 6:9]], axis=2).reshape(-1, 6)
    Y = Y.ravel()
    sol = np.linalg.lstsq(X, Y, rcond=None)[0]
    return np.concatenate([sol[:3], w, sol[3:]])


def theta_rows(lay, ia, ig, Ta, A, u, w, n_rows):
    """One moving sample's Jacobian in ``θ``, shape (n_rows, lay.n): the
    rows of its valid accelerometer triads ``ia`` (``T_k A`` in the
    position, ``u`` in the gain's entries, the identity in the bias), then
    of its valid gyroscope triads ``ig`` (``ω`` in the gain's entries, the
    identity in the bias). ``A`` (3, 3) is Eq. 1's matrix of the position,
    ``u`` (len(ia), 3) the triads' physical values, ``w`` (3,) rad/s."""
    Ht = np.zeros((n_rows, lay.n))
    for i, k in enumerate(ia):
        rows = slice(3 * i, 3 * i + 3)
        if k != lay.reference:
            Ht[rows, lay.r[k]] = Ta[k] @ A
        if lay.has_Ta[k].any():
            hT = lay.has_Ta[k]
            Ht[3 * i + ROW9[hT], lay.Ta[k][hT]] = u[i][COL9[hT]]
        if lay.ba[k, 0] >= 0:
            Ht[rows, lay.ba[k]] = np.eye(3)
    off = 3 * len(ia)
    for i, j in enumerate(ig):
        rows = slice(off + 3 * i, off + 3 * i + 3)
        if lay.Tg[j, 0] >= 0:
            Ht[off + 3 * i + ROW9, lay.Tg[j]] = w[COL9]
        if lay.bg[j, 0] >= 0:
            Ht[rows, lay.bg[j]] = np.eye(3)
    return Ht
