"""The joint calibration problem: its parameters, residuals, Jacobians and
the Schur-complement accumulation of its reduced normal equations.

Unknowns
--------
Sensor parameters θ, shared by all samples:

- ``model="positions"``: the position ``r_k`` (3) of every accelerometer
  triad; the reference triad's is fixed at the origin.
- ``model="full"``: per accelerometer triad ``[r_k (3), T_k (9, row-major),
  b_k (3)]``, per gyroscope triad ``[T_j (9), b_j (3)]``.

Nuisance parameters, one block per sample (eliminated by the Schur
complement, as in bundle adjustment):

- every dynamic sample: its motion ``x_i = [s, ω, ω̇]`` (9);
- every static pose (full model): its gravity vector ``g_p`` in the board
  frame, of known magnitude, moved on the sphere in a 2-D tangent basis.
  A pose enters through the mean reading of each triad over the pose,
  weighted by the number of samples: exactly equivalent to fitting every
  static sample, up to a constant (the within-pose scatter).

Readings are ``y = T u + b`` with ``u`` from the shared model
(:mod:`imuarray.fusion.model`); every residual and Jacobian here is computed
through that module's functions.

The gauge (full model), after Carlsson, Skog & Jaldén (IEEE Sensors J.
21(6), 2021):

- the reference triad's position is the origin (translation of the frame);
- the reference accelerometer's gain is upper triangular (rotation of the
  frame: any rotation R maps a solution to another with T_k Rᵀ, R r_k);
- the mean of the gyroscope gains' diagonals is one (scale: gyro gains
  ``T_j/α`` with ``ω·α``, ``ω̇·α²``, ``r_k/α²`` leave every reading unchanged);
- the gravity magnitude is known (scale of the accelerometers).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from imuarray.fusion.model import (
    GRAVITY,
    accel_jacobian_motion,
    accel_jacobian_position,
    accel_physical,
    apply_intrinsics,
)


@dataclass(frozen=True)
class Params:
    """Sensor parameters. ``r`` (K, 3) m relative to the reference triad;
    ``Ta`` (K, 3, 3), ``ba`` (K, 3) m/s²; ``Tg`` (G, 3, 3), ``bg`` (G, 3)
    rad/s. For the positions model the intrinsics stay identity / zero."""

    r: np.ndarray
    Ta: np.ndarray
    ba: np.ndarray
    Tg: np.ndarray
    bg: np.ndarray

    @classmethod
    def identity(cls, r, n_gyro):
        K = r.shape[0]
        return cls(np.array(r, float), np.tile(np.eye(3), (K, 1, 1)), np.zeros((K, 3)),
                   np.tile(np.eye(3), (n_gyro, 1, 1)), np.zeros((n_gyro, 3)))


class Layout:
    """Where each sensor parameter sits in the vector θ, which entries are
    free (the gauge fixes the rest) and the linear gauge constraint."""

    def __init__(self, K, G, *, full, reference):
        self.K, self.G, self.full, self.reference = K, G, full, reference
        self.pa = 15 if full else 3
        self.pg = 12 if full else 0
        self.size = K * self.pa + G * self.pg
        free = np.ones(self.size, bool)
        ref0 = reference * self.pa
        free[ref0:ref0 + 3] = False  # reference position: the origin
        if full:
            # reference accelerometer gain upper triangular: T[1,0], T[2,0], T[2,1]
            for (i, j) in ((1, 0), (2, 0), (2, 1)):
                free[ref0 + 3 + 3 * i + j] = False
        self.free = free
        self.free_index = np.flatnonzero(free)
        if full:
            c = np.zeros(self.size)
            base = K * self.pa
            for j in range(G):
                for d in range(3):
                    c[base + j * 12 + 4 * d] = 1.0 / G
            self.constraint = c[free]  # mean of gyro diagonals: cᵀθ = 1
        else:
            self.constraint = None

    def pack(self, prm):
        """θ from parameters, shape (size,)."""
        K, G = self.K, self.G
        if not self.full:
            return prm.r.reshape(-1).copy()
        a = np.concatenate([prm.r, prm.Ta.reshape(K, 9), prm.ba], axis=1).reshape(-1)
        g = np.concatenate([prm.Tg.reshape(G, 9), prm.bg], axis=1).reshape(-1)
        return np.concatenate([a, g])

    def unpack(self, theta, like):
        K, G = self.K, self.G
        if not self.full:
            return replace(like, r=theta.reshape(K, 3).copy())
        a = theta[:K * 15].reshape(K, 15)
        g = theta[K * 15:].reshape(G, 12)
        return Params(a[:, 0:3].copy(), a[:, 3:12].reshape(K, 3, 3).copy(), a[:, 12:15].copy(),
                      g[:, 0:9].reshape(G, 3, 3).copy(), g[:, 9:12].copy())

    def position_columns(self):
        """Indices in θ of every triad's position, shape (K, 3)."""
        return np.arange(self.K)[:, None] * self.pa + np.arange(3)[None, :]


@dataclass
class Data:
    """What the problem fits, in SI units and the board frame.

    Dynamic samples: ``accel`` (n, K, 3), ``gyro`` (n, G, 3), masks
    ``accel_valid`` (n, K), ``gyro_valid`` (n, G). Static poses (full model):
    mean readings ``pose_accel`` (P, K, 3) over ``pose_accel_n`` (P, K)
    valid samples, ``pose_gyro`` (P, G, 3) over ``pose_gyro_n`` (P, G), and
    ``pose_const`` the whitened within-pose scatter (a constant of the cost).
    ``accel_std`` (K,) m/s² and ``gyro_std`` (G,) rad/s per sample.
    """

    accel: np.ndarray
    gyro: np.ndarray
    accel_valid: np.ndarray
    gyro_valid: np.ndarray
    accel_std: np.ndarray
    gyro_std: np.ndarray
    pose_accel: np.ndarray | None = None
    pose_accel_n: np.ndarray | None = None
    pose_gyro: np.ndarray | None = None
    pose_gyro_n: np.ndarray | None = None
    pose_const: float = 0.0
    gravity: float = GRAVITY

    @property
    def n(self):
        return self.accel.shape[0]

    @property
    def n_poses(self):
        return 0 if self.pose_accel is None else self.pose_accel.shape[0]


def tangent_basis(g):
    """Two unit vectors orthogonal to each g, shape (P, 3, 2)."""
    g = np.asarray(g, float)
    u = g / np.linalg.norm(g, axis=1, keepdims=True)
    a = np.where(np.abs(u[:, [0]]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2], axis=-1)


def _kron_rows(v):
    """d(T v)/d vec(T) for row-major vec(T): shape (..., 3, 9)."""
    out = np.zeros(v.shape[:-1] + (3, 9))
    for a in range(3):
        out[..., a, 3 * a:3 * a + 3] = v
    return out


@dataclass
class Blocks:
    """Whitened residuals and Jacobians of a chunk of blocks (samples or
    poses): accel rows per triad, gyro rows per triad.

    ``ea`` (c, K, 3), ``Aa`` (c, K, 3, m), ``Ba`` (c, K, 3, pa);
    ``eg`` (c, G, 3), ``Ag`` (c, G, 3, m), ``Bg`` (c, G, 3, pg) or None.
    """

    ea: np.ndarray
    Aa: np.ndarray
    Ba: np.ndarray
    eg: np.ndarray
    Ag: np.ndarray
    Bg: np.ndarray | None

    def cost(self):
        return float(np.sum(self.ea ** 2) + np.sum(self.eg ** 2))


def intrinsics_or_none(T, b):
    """``(T, b)`` with None for an identity gain or a zero bias (the
    positions model's), which :func:`apply_intrinsics` then skips."""
    return (None if np.array_equal(T, np.broadcast_to(np.eye(3), T.shape)) else T,
            None if not np.any(b) else b)


def dynamic_residuals(prm, x, data, rows):
    """Whitened residuals of dynamic samples ``rows`` at motion ``x`` (c, 9):
    accel (c, K, 3), gyro (c, G, 3)."""
    ya, yg = data.accel[rows], data.gyro[rows]
    wa = data.accel_valid[rows] / data.accel_std[None, :]
    wg = data.gyro_valid[rows] / data.gyro_std[None, :]
    u = accel_physical(x[:, 0:3], x[:, 3:6], x[:, 6:9], prm.r)
    pred = apply_intrinsics(u, *intrinsics_or_none(prm.Ta, prm.ba))
    ea = np.where(wa[..., None] > 0, ya - pred, 0.0) * wa[..., None]
    predg = apply_intrinsics(np.broadcast_to(x[:, None, 3:6], yg.shape),
                             *intrinsics_or_none(prm.Tg, prm.bg))
    eg = np.where(wg[..., None] > 0, yg - predg, 0.0) * wg[..., None]
    return ea, eg, u


def dynamic_blocks(prm, x, data, rows, *, full):
    """Residuals and Jacobians of the dynamic samples ``rows`` (motion
    ``x`` (c, 9)), whitened and with masked readings zeroed."""
    ea, eg, u = dynamic_residuals(prm, x, data, rows)
    wa = data.accel_valid[rows] / data.accel_std[None, :]
    wg = data.gyro_valid[rows] / data.gyro_std[None, :]
    w, dw = x[:, 3:6], x[:, 6:9]
    c, K, G = x.shape[0], prm.r.shape[0], prm.Tg.shape[0]
    Jm = accel_jacobian_motion(w, prm.r)  # (c, K, 3, 9)
    Aa = (prm.Ta[None] @ Jm) * wa[..., None, None]
    Abar = accel_jacobian_position(w, dw)  # (c, 3, 3)
    Br = prm.Ta[None] @ Abar[:, None]  # (c, K, 3, 3)
    if full:
        Ba = np.concatenate([Br, _kron_rows(u), np.broadcast_to(np.eye(3), (c, K, 3, 3))], axis=-1)
    else:
        Ba = Br
    Ba = Ba * wa[..., None, None]
    Ag = np.zeros((c, G, 3, 9))
    Ag[..., 3:6] = prm.Tg[None] * wg[..., None, None]
    Bg = None
    if full:
        Bg = np.concatenate([_kron_rows(np.broadcast_to(w[:, None], (c, G, 3))),
                             np.broadcast_to(np.eye(3), (c, G, 3, 3))], axis=-1)
        Bg = Bg * wg[..., None, None]
    return Blocks(ea, Aa, Ba, eg, Ag, Bg)


def pose_residuals(prm, g, data):
    """Whitened residuals of the static poses at gravity ``g`` (P, 3)."""
    wa = np.sqrt(data.pose_accel_n) / data.accel_std[None, :]
    wg = np.sqrt(data.pose_gyro_n) / data.gyro_std[None, :]
    P, K = data.pose_accel.shape[:2]
    pred = apply_intrinsics(np.broadcast_to(g[:, None, :], (P, K, 3)), prm.Ta, prm.ba)
    ea = np.where(wa[..., None] > 0, data.pose_accel - pred, 0.0) * wa[..., None]
    eg = np.where(wg[..., None] > 0, data.pose_gyro - prm.bg[None], 0.0) * wg[..., None]
    return ea, eg


def pose_blocks(prm, g, data):
    """Residuals and Jacobians of the static poses: nuisance is the gravity
    direction, 2 parameters per pose in the tangent basis of ``g``."""
    ea, eg = pose_residuals(prm, g, data)
    wa = np.sqrt(data.pose_accel_n) / data.accel_std[None, :]
    wg = np.sqrt(data.pose_gyro_n) / data.gyro_std[None, :]
    P, K = data.pose_accel.shape[:2]
    G = prm.Tg.shape[0]
    E = tangent_basis(g)  # (P, 3, 2)
    Aa = (prm.Ta[None] @ E[:, None]) * wa[..., None, None]  # (P, K, 3, 2)
    Ba = np.concatenate([np.zeros((P, K, 3, 3)),
                         _kron_rows(np.broadcast_to(g[:, None], (P, K, 3))),
                         np.broadcast_to(np.eye(3), (P, K, 3, 3))], axis=-1) * wa[..., None, None]
    Ag = np.zeros((P, G, 3, 2))
    Bg = np.concatenate([np.zeros((P, G, 3, 9)), np.broadcast_to(np.eye(3), (P, G, 3, 3))],
                        axis=-1) * wg[..., None, None]
    return Blocks(ea, Aa, Ba, eg, Ag, Bg)


def move_gravity(g, E, delta, magnitude):
    """Gravity vectors moved by ``delta`` (P, 2) in their tangent basis and
    put back on the sphere of radius ``magnitude``."""
    v = g + (E @ delta[..., None])[..., 0]
    return magnitude * v / np.linalg.norm(v, axis=1, keepdims=True)


class Accumulator:
    """Reduced normal equations of the sensor parameters, accumulated over
    chunks of nuisance blocks: ``S = Σ (BᵀB − BᵀA (AᵀA)⁻¹ AᵀB)`` and
    ``rhs = Σ (Bᵀe − BᵀA (AᵀA)⁻¹ Aᵀe)``. The full Jacobian is never formed:
    per chunk, ``W = AᵀB`` (c, m, P) comes from per-triad products, and the
    Schur term is one GEMM over the stacked chunk."""

    def __init__(self, layout, *, n_score_blocks=0):
        self.layout = layout
        P = layout.size
        self.S = np.zeros((P, P))
        self.rhs = np.zeros(P)
        self.cost = 0.0
        self.scores = np.zeros((n_score_blocks, P)) if n_score_blocks else None
        self.triad_cost = None  # (K,), (G,) cost per triad, where known
        self.kept = None  # what a back-substitution at this point may reuse

    @classmethod
    def finished(cls, layout, S, rhs, cost_a, cost_g, scores, kept):
        """A completed accumulation from a structured pass: ``S`` is made
        exactly symmetric, the cost is the sum of the per-triad costs."""
        acc = cls.__new__(cls)
        acc.layout, acc.S, acc.rhs, acc.scores = layout, 0.5 * (S + S.T), rhs, scores
        acc.cost = float(cost_a.sum() + cost_g.sum())
        acc.triad_cost = (cost_a, cost_g)
        acc.kept = kept
        return acc

    def _W(self, blk):
        L = self.layout
        c, K = blk.Aa.shape[:2]
        m = blk.Aa.shape[-1]
        AaT = np.swapaxes(blk.Aa, -1, -2)  # (c, K, m, 3)
        Wa = (AaT @ blk.Ba).transpose(0, 2, 1, 3).reshape(c, m, K * L.pa)
        ga = (blk.Ba * blk.ea[..., None]).sum(axis=2).reshape(c, K * L.pa)
        if L.pg:
            G = blk.Ag.shape[1]
            AgT = np.swapaxes(blk.Ag, -1, -2)
            Wg = (AgT @ blk.Bg).transpose(0, 2, 1, 3).reshape(c, m, G * L.pg)
            gg = (blk.Bg * blk.eg[..., None]).sum(axis=2).reshape(c, G * L.pg)
            return np.concatenate([Wa, Wg], axis=2), np.concatenate([ga, gg], axis=1)
        return Wa, ga

    def _U(self, blk):
        c = blk.Aa.shape[0]
        m = blk.Aa.shape[-1]
        A = np.concatenate([blk.Aa.reshape(c, -1, m), blk.Ag.reshape(c, -1, m)], axis=1)
        e = np.concatenate([blk.ea.reshape(c, -1), blk.eg.reshape(c, -1)], axis=1)
        AT = np.swapaxes(A, -1, -2)
        return AT @ A, (AT @ e[..., None])[..., 0]

    def add(self, blk, score_block=None):
        """Add a chunk; ``score_block`` (c,) int assigns each block's reduced
        score to a time segment (for the sandwich covariance)."""
        L = self.layout
        U, gx = self._U(blk)
        W, gth = self._W(blk)
        c, m, P = W.shape
        Y = np.linalg.solve(U, np.concatenate([W, gx[..., None]], axis=2))  # U⁻¹[W | gx]
        Wf = W.reshape(c * m, P)
        # contiguous, or numpy's matmul falls back from BLAS to a slow loop
        Yf = np.ascontiguousarray(Y[..., :P]).reshape(c * m, P)
        self.S -= Wf.T @ Yf
        red = gth - (W.transpose(0, 2, 1) @ Y[..., P:])[..., 0]  # per-block reduced score
        self.rhs += red.sum(axis=0)
        # block-diagonal BᵀB, per triad
        K = blk.Ba.shape[1]
        Ba = blk.Ba.reshape(c, K, 3, L.pa)
        Va = np.einsum("ckip,ckiq->kpq", Ba, Ba)
        for k in range(K):
            sl = slice(k * L.pa, (k + 1) * L.pa)
            self.S[sl, sl] += Va[k]
        if L.pg:
            G = blk.Bg.shape[1]
            Vg = np.einsum("cgip,cgiq->gpq", blk.Bg, blk.Bg)
            base = K * L.pa
            for j in range(G):
                sl = slice(base + j * L.pg, base + (j + 1) * L.pg)
                self.S[sl, sl] += Vg[j]
        self.cost += blk.cost()
        if self.scores is not None and score_block is not None:
            np.add.at(self.scores, score_block, red)
        return U, W, gx

    def finish(self):
        self.S = 0.5 * (self.S + self.S.T)
        return self


def _free_basis(layout):
    """Orthonormal basis of the free entries that keep the linear gauge
    constraint: (n_free, n_free − 1), or None without a constraint. The
    reduced matrix is singular along the gauge, so it is projected first."""
    c = layout.constraint
    if c is None:
        return None
    import scipy.linalg

    return scipy.linalg.null_space(c[None, :])


def solve_reduced(S, rhs, layout, damping=0.0):
    """Solve the free part of ``(S + λ diag S) δ = rhs`` under the gauge
    constraint; returns δ over all of θ (zeros at fixed entries), or None
    when the reduced matrix is not positive definite."""
    import scipy.linalg

    f = layout.free_index
    Sf = S[np.ix_(f, f)]
    Sf = Sf + damping * np.diag(np.diag(Sf))
    bf = rhs[f]
    N = _free_basis(layout)
    if N is not None:
        Sf, bf = N.T @ Sf @ N, N.T @ bf
    try:
        cf = scipy.linalg.cho_factor(Sf, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None
    d = scipy.linalg.cho_solve(cf, bf, check_finite=False)
    if N is not None:
        d = N @ d
    out = np.zeros(layout.size)
    out[f] = d
    return out


def reduced_covariance(S, layout):
    """Covariance of θ from the reduced information ``S`` under the gauge:
    the inverse over the free entries in the constraint's null space; fixed
    entries get zero. Shape (size, size).

    Raises numpy.linalg.LinAlgError when ``S`` is singular there (the data
    do not determine the parameters)."""
    import scipy.linalg

    f = layout.free_index
    Sf = S[np.ix_(f, f)]
    N = _free_basis(layout)
    if N is not None:
        Sf = N.T @ Sf @ N
    cf = scipy.linalg.cho_factor(Sf, lower=True, check_finite=False)
    Ci = scipy.linalg.cho_solve(cf, np.eye(Sf.shape[0]), check_finite=False)
    if N is not None:
        Ci = N @ Ci @ N.T
    out = np.zeros((layout.size, layout.size))
    out[np.ix_(f, f)] = 0.5 * (Ci + Ci.T)
    return out


# --------------------------------------------------------------------------
# Passes over the samples: chunks (bounded memory) on worker threads
# --------------------------------------------------------------------------

#: Samples per chunk of a pass of the positions model: cache-sized pieces
#: and enough of them to keep two or more threads busy to the end.
CHUNK = 4096


def default_workers():
    """Threads for the passes over the samples: the cores this process may
    use, at most 4 (numpy releases the GIL inside the chunk's array
    operations; BLAS stays at one thread per worker)."""
    import os

    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, 4))


def map_chunks(fn, n, chunk, workers=None):
    """``(rows, fn(rows))`` for the chunks ``rows`` of ``range(n)``, in
    order, computed on ``workers`` threads (default
    :func:`default_workers`; 1: in this thread). The caller adds the
    partial results in the order given, so sums do not depend on the
    number of threads."""
    starts = range(0, n, chunk)
    slices = [slice(a, min(a + chunk, n)) for a in starts]
    workers = default_workers() if workers is None else int(workers)
    if workers <= 1 or len(slices) <= 1:
        for rows in slices:
            yield rows, fn(rows)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(workers, len(slices))) as pool:
        yield from zip(slices, pool.map(fn, slices))


def sum_chunks(parts, scores=None):
    """Add up the partial sums of a pass's chunks, in the order given (so
    the totals do not depend on the thread count): arrays and tuples of
    arrays summed, dicts of arrays (per mask pattern) summed per key, the
    reduced scores ``red`` = (segments, sums) added into ``scores``, the
    kept solves ``Y`` listed. Returns (totals, Ys)."""
    tot, Ys = {}, []
    for _, part in parts:
        for name, val in part.items():
            if name == "Y":
                Ys.append(val)
            elif name == "red":
                if scores is not None:
                    scores[val[0]] += val[1]
            elif isinstance(val, dict):
                d = tot.setdefault(name, {})
                for p, a in val.items():
                    d[p] = d[p] + a if p in d else a
            elif isinstance(val, tuple):
                tot[name] = tuple(t + a for t, a in zip(tot[name], val)) if name in tot else val
            else:
                tot[name] = tot[name] + val if name in tot else val
    return tot, Ys


def sum_segments(segment, red):
    """Rows of ``red`` summed per segment: (segments (m,), sums (m, P)),
    the segments distinct, so ``scores[segments] += sums`` adds them."""
    if segment.size > 1 and np.all(segment[1:] > segment[:-1]):
        return segment, red
    if segment.size > 1 and np.all(segment[1:] >= segment[:-1]):  # runs (time segments)
        starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
        return segment[starts], np.add.reduceat(red, starts, axis=0)
    ids, inverse = np.unique(segment, return_inverse=True)
    sums = np.zeros((ids.size,) + red.shape[1:])
    np.add.at(sums, inverse.reshape(-1), red)
    return ids, sums


#: Motion entries whose Jacobian columns do not depend on the motion
#: (s: I; ω̇: −[r_k]x): their block of U is the same for every sample of a
#: mask pattern.
_SD = np.array([0, 1, 2, 6, 7, 8])


def motion_information(wt, Umap, pattern):
    """Per-sample accelerometer information of the motion, (c, 81): the
    quadratic form ``Umap`` (n_p, 16, 81) in ω̃ = [1, ω] (``wt`` (c, 4)) of
    each sample's mask ``pattern`` (c,)."""
    WW = (wt[:, :, None] * wt[:, None, :]).reshape(len(wt), 16)
    if len(Umap) == 1:
        return WW @ Umap[0]
    U = np.empty((len(wt), 81))
    for p in np.unique(pattern):
        sel = pattern == p
        U[sel] = WW[sel] @ Umap[p]
    return U


def solve_motion_blocks(U, R, Ci):
    """``U⁻¹ R`` for per-sample informations ``U`` (c, 9, 9) and
    right-hand sides ``R`` (c, 9, q), given the inverse ``Ci`` (6, 6) or
    (c, 6, 6) of U's s/ω̇ block: a 3 × 3 Schur complement on ω per sample,
    inverted by the adjugate."""
    from imuarray.fusion._batched import inv3

    E = U[:, _SD, 3:6]  # (c, 6, 3): s/ω̇ against ω
    Et = np.swapaxes(E, 1, 2)
    G = Ci @ E
    Si = inv3(U[:, 3:6, 3:6] - Et @ G)  # ω's Schur complement, inverted
    CR = Ci @ R[:, _SD]
    Yw = Si @ (R[:, 3:6] - Et @ CR)
    Y = np.empty_like(R)
    Y[:, 3:6] = Yw
    Y[:, _SD] = CR - G @ Yw
    return Y


# --------------------------------------------------------------------------
# The positions model, structured: W_i = Z_i Π_i
#
# With identity intrinsics, triad k's motion Jacobian is affine in its
# position, J_ik = Σ_α ρ_kα J_α(ω_i) with ρ_k = [1, r_k], and its position
# Jacobian is Ā_i = [ω_i]x² + [ω̇_i]x for every triad. So the coupling block
# W_i = A_iᵀ B_i = Z_i Π_i, with Z_i = [J_αᵀ Ā_i]_α (9 × 12) per sample and
# Π_i = (ρᵀ diag(v_i/σ²)) ⊗ I₃ (12 × 3K) fixed for every sample that has the
# same valid triads. The Schur term Σ_i W_iᵀ U_i⁻¹ W_i is then
# Σ_p Π_pᵀ (Σ_{i∈p} Z_iᵀ U_i⁻¹ Z_i) Π_p: a 12 × 12 accumulation per sample
# instead of a 3K × 3K one — 64 times less work on a 32-IMU board.
# --------------------------------------------------------------------------


class StructuredPositions:
    """Reduced normal equations of the positions model, accumulated with
    the W = Z Π structure; the same S, rhs, cost and reduced scores as
    :class:`Accumulator` on :func:`dynamic_blocks` (tested).

    Each sample's 9 × 9 information U is solved through its s/ω̇ block,
    which is the same for every sample of a mask pattern (the Jacobian
    columns of s and ω̇, ``I`` and ``−[r_k]x``, do not depend on the
    motion): one 6 × 6 inverse per pattern, then a 3 × 3 Schur complement
    on ω per sample, inverted in closed form (its gyroscope term keeps it
    well conditioned). That is 8 times cheaper than LAPACK's batched 9 × 9
    solve, whose cost per matrix is mostly call overhead.
    """

    def __init__(self, data, layout):
        from imuarray.fusion._batched import mask_patterns

        self.data, self.layout = data, layout
        self.patterns, self.pattern_of = mask_patterns(data.accel_valid)
        self.wk2 = 1.0 / data.accel_std ** 2
        self.gw2 = 1.0 / data.gyro_std ** 2
        # masked readings may hold anything (NaN): zero them per chunk,
        # unless every reading is valid
        self._accel_all_valid = bool(data.accel_valid.all())
        self._gyro_all_valid = bool(data.gyro_valid.all())
        # The four Jacobian bases J_α of jacobian_basis are affine in ω:
        # Ĵ(ω) = Σ_i ω̃_i L_i with ω̃ = [1, ω] (from the model at four probe
        # rates). So U = Ĵᵀ Mom Ĵ is a quadratic form in ω̃ and
        # Z = [J_αᵀ Ā]_α bilinear in ω̃ and Ā: per sample, one row of one
        # GEMM each, with the constant maps below.
        from imuarray.fusion.motion import jacobian_basis

        J = jacobian_basis(np.concatenate([np.zeros((1, 3)), np.eye(3)])).reshape(4, 12, 9)
        self._L = np.concatenate([J[:1], J[1:] - J[:1]])  # (4, 12, 9)
        self._Lcat = self._L.transpose(1, 0, 2).reshape(12, 36)  # Qe → Σ ω̃_i L_iᵀ Qe
        # Ĵ with its entries ordered (m, α, a): Z = Ĵ' Ā, one 36 × 3 by 3 × 3
        # product per sample
        self._Lz = self._L.reshape(4, 4, 3, 9).transpose(0, 3, 1, 2).reshape(4, 108)

    def _rho(self, prm):
        return np.concatenate([np.ones((self.layout.K, 1)), prm.r], axis=1)  # (K, 4)

    def _Pi(self, prm, p):
        R = (self._rho(prm) * (self.patterns[p] * self.wk2)[:, None]).T  # (4, K)
        return np.kron(R, np.eye(3))  # (12, 3K)

    def _U_map(self, prm):
        """U = Ĵᵀ Mom Ĵ as a map of ω̃ ⊗ ω̃ per mask pattern, (n_p, 16, 81)
        (the gyroscopes' term added per sample)."""
        rho = self._rho(prm)
        per_triad = np.einsum("ka,kb,ij->kaibj", rho, rho, np.eye(3)).reshape(len(rho), 144)
        Mom = ((self.patterns * self.wk2) @ per_triad).reshape(-1, 12, 12)
        return np.einsum("ixm,pxy,jyn->pijmn", self._L, Mom, self._L).reshape(-1, 16, 81)

    @staticmethod
    def _sd_inverse(Umap):
        """Inverse of the s/ω̇ block of U for every mask pattern, (n_p, 6, 6):
        the ω̃₀² term of :meth:`_U_map` (the only one in that block)."""
        C = Umap[:, 0].reshape(-1, 9, 9)[:, _SD][:, :, _SD]
        return np.linalg.inv(C)

    def _chunk(self, prm, x, rows, Umap):
        """Per-sample pieces of a chunk: U (c,9,9), gx (c,9), Z (c,9,12),
        Ā (c,3,3), the position gradient per sample (c, K, 3), the accel
        weights per axis (c, K, 3) or (K, 3), and the cost per accelerometer
        (K,) and gyroscope triad (G,). ``Umap``: :meth:`_U_map`."""
        d = self.data
        K = self.layout.K
        w, dw = x[:, 3:6], x[:, 6:9]
        c = x.shape[0]
        Abar = accel_jacobian_position(w, dw)  # (c, 3, 3)
        ya, yg = d.accel[rows], d.gyro[rows]
        # weights per axis; masked readings (which may hold anything) zeroed
        if self._accel_all_valid:
            aw3 = np.repeat(self.wk2[:, None], 3, axis=1)  # (K, 3) for every sample
        else:
            v = d.accel_valid[rows]
            ya = np.where(v[..., None], ya, 0.0)
            aw3 = np.repeat((v * self.wk2)[..., None], 3, axis=2)  # (c, K, 3)
        gv = d.gyro_valid[rows]
        gw = gv * self.gw2[None]
        if not self._gyro_all_valid:
            yg = np.where(gv[..., None], yg, 0.0)
        rho = self._rho(prm)
        # Eq. 1, u_k = s + Ā r_k (accel_physical), as one product with ρ_k = [1, r_k]
        u = rho[None] @ np.concatenate([x[:, None, 0:3], np.swapaxes(Abar, 1, 2)], axis=1)
        E = ya - u  # (c, K, 3)
        awE = E * aw3
        Eg = yg - w[:, None]  # (c, G, 3)
        gwE = Eg * np.repeat(gw[..., None], 3, axis=2)
        ones = np.ones(c)
        cost = ((ones @ (awE * E).reshape(c, -1)).reshape(K, 3).sum(axis=1),
                (ones @ (gwE * Eg).reshape(c, -1)).reshape(-1, 3).sum(axis=1))
        wt = np.concatenate([np.ones((c, 1)), w], axis=1)  # ω̃ = [1, ω]
        U = motion_information(wt, Umap, self.pattern_of[rows])
        U[:, [30, 40, 50]] += gw.sum(axis=1)[:, None]  # gyroscopes: λ I on ω
        U = U.reshape(c, 9, 9)
        Qe = rho.T[None] @ awE  # (c, 4, 3): Σ_k aw ρ_kα E_k
        gx = (wt[:, None, :] @ (Qe.reshape(c, 12) @ self._Lcat).reshape(c, 4, 9))[:, 0]  # Ĵᵀ Qe
        gx[:, 3:6] += np.ones(gwE.shape[1]) @ gwE
        # Z[:, m, (α, b)] = Σ_a J_α[a, m] Ā[a, b]
        Z = ((wt @ self._Lz).reshape(c, 36, 3) @ Abar).reshape(c, 9, 12)
        gth = awE @ Abar  # (c, K, 3): Āᵀ (aw E) per triad, as rows
        return U, gx, Z, Abar, gth, aw3, cost

    def _pass(self, prm, x, rows, Cinv, Umap, rho, keep, segment):
        """One chunk of :meth:`accumulate`: its partial sums (the reduced
        scores summed per ``segment`` of the chunk's samples, if given)."""
        U, gx, Z, Abar, gth, aw3, cost = self._chunk(prm, x[rows], rows, Umap)
        pat = self.pattern_of[rows]
        Ci = Cinv[0] if len(Cinv) == 1 else Cinv[pat]
        Y = solve_motion_blocks(U, np.concatenate([Z, gx[..., None]], axis=2), Ci)  # U⁻¹[Z | gx]
        YZ = np.ascontiguousarray(Y[..., :12])
        ZtYg = (np.swapaxes(Z, 1, 2) @ Y[..., 12:])[..., 0]  # (c, 12)
        M, h = {}, {}
        for p in (np.unique(pat) if len(Cinv) > 1 else (0,)):
            sel = np.flatnonzero(pat == p) if len(Cinv) > 1 else slice(None)
            Zs, Ys = Z[sel], YZ[sel]
            M[p] = Zs.reshape(-1, 12).T @ Ys.reshape(-1, 12)
            h[p] = ZtYg[sel].sum(axis=0)
        AtA = (np.swapaxes(Abar, 1, 2) @ Abar).reshape(-1, 9)
        aw = aw3[..., 0]  # (c, K) or (K,)
        V = aw.T @ AtA if aw.ndim == 2 else aw[:, None] * AtA.sum(axis=0)[None]
        red = None
        if segment is not None:
            red = (gth - aw3 * (rho[None] @ ZtYg.reshape(-1, 4, 3))).reshape(len(gth), -1)
            red = sum_segments(segment, red)
        return dict(M=M, h=h, V=V, g=gth.sum(axis=0), cost=cost, red=red,
                    Y=Y if keep else None)

    def accumulate(self, prm, x, *, score_segment=None, n_segments=0, chunk=CHUNK,
                   workers=None, keep=False):
        """The reduced normal equations at ``(prm, x)``, an
        :class:`Accumulator` with S, rhs, cost (and the reduced scores per
        segment), and ``triad_cost``: the cost per accelerometer (K,) and
        gyroscope triad (G,). ``workers`` threads take the chunks of
        ``chunk`` samples (default :func:`default_workers`); the partial
        sums are added in chunk order, so the result does not depend on the
        thread count. With ``keep``, U⁻¹[Z | gx] per sample (12 + 1
        numbers × 9 per sample) stays on the result (``kept``) for
        :meth:`step` at the same point, which then costs no second pass of
        Jacobians and solves."""
        L, d = self.layout, self.data
        K, P = L.K, L.size
        n_p = len(self.patterns)
        scores = np.zeros((n_segments, P)) if score_segment is not None else None
        rho = self._rho(prm)
        Umap = self._U_map(prm)
        Cinv = self._sd_inverse(Umap)

        def one(rows):
            seg = None if score_segment is None else score_segment[rows]
            return self._pass(prm, x, rows, Cinv, Umap, rho, keep, seg)

        tot, Ys = sum_chunks(map_chunks(one, d.n, chunk, workers), scores)
        M, h = tot["M"], tot["h"]
        V, g_theta, (cost_a, cost_g) = tot["V"], tot["g"], tot["cost"]
        S = np.zeros((P, P))
        for k in range(K):
            S[3 * k:3 * k + 3, 3 * k:3 * k + 3] = V[k].reshape(3, 3)
        rhs = g_theta.reshape(-1).copy()
        for p in M:
            Pi = self._Pi(prm, p)
            S -= Pi.T @ (0.5 * (M[p] + M[p].T)) @ Pi
            rhs -= Pi.T @ h[p]
        return Accumulator.finished(L, S, rhs, cost_a, cost_g, scores,
                                    (prm, x, chunk, Ys) if keep else None)

    def step(self, prm, x, delta, prm_new, *, kept=None, chunk=CHUNK, with_cost=True):
        """Back-substitute the motion for the position step ``delta`` and
        return (x_new, cost at (prm_new, x_new)); the cost is NaN without
        ``with_cost``. ``kept``: an accumulation's ``kept`` at ``(prm, x)``
        (its solves are reused)."""
        d = self.data
        x_new = np.empty_like(x)
        cost = 0.0 if with_cost else np.nan
        Pd = np.stack([self._Pi(prm, p) @ delta for p in range(len(self.patterns))])  # (n_p, 12)
        Ys = None
        if kept is not None and kept[0] is prm and kept[1] is x and kept[3]:
            chunk, Ys = kept[2], kept[3]
        Umap = self._U_map(prm) if Ys is None else None
        Cinv = self._sd_inverse(Umap) if Ys is None else None
        for i, a in enumerate(range(0, d.n, chunk)):
            rows = slice(a, min(a + chunk, d.n))
            PdI = Pd[self.pattern_of[rows]]  # (c, 12)
            if Ys is not None:  # δx = U⁻¹gx − U⁻¹Z (Π δθ)
                Y = Ys[i]
                dx = Y[..., 12] - (Y[..., :12] @ PdI[..., None])[..., 0]
            else:
                U, gx, Z, *_ = self._chunk(prm, x[rows], rows, Umap)
                rhs = gx - (Z @ PdI[..., None])[..., 0]
                Ci = Cinv[0] if len(Cinv) == 1 else Cinv[self.pattern_of[rows]]
                dx = solve_motion_blocks(U, rhs[..., None], Ci)[..., 0]
            x_new[rows] = x[rows] + dx
            if with_cost:
                cost += self._cost(prm_new, x_new[rows], rows)
        return x_new, cost

    def _cost(self, prm, x, rows):
        d = self.data
        v = d.accel_valid[rows]
        gv = d.gyro_valid[rows]
        u = accel_physical(x[:, 0:3], x[:, 3:6], x[:, 6:9], prm.r)
        E = np.where(v[..., None], d.accel[rows] - u, 0.0)
        Eg = np.where(gv[..., None], d.gyro[rows] - x[:, None, 3:6], 0.0)
        return float(((v * self.wk2)[..., None] * E * E).sum()
                     + ((gv * self.gw2)[..., None] * Eg * Eg).sum())


# --------------------------------------------------------------------------
# The full model, structured and exact: W_i = Z_i Π with Z_i = Ĵ'_iᵀ ⊗ v_iᵀ
#
# Per sample everything is linear in one 16-vector v = [s, Ā e_1, Ā e_2,
# Ā e_3, ω, 1]: triad k's reading Jacobian for its 15 parameters is
# B_ik = Σ_l v_l G_k[l] (G_k fixed by T_k, r_k), the gyroscopes' too. The
# motion Jacobians are A_ik = T_k Σ_α ρ_kα J_α(ω) (rows of the four J_α
# stacked as Ĵ, 12 × 9) and, for a gyroscope, T_j P_ω (P_ω picks ω). With
# Ĵ' = [Ĵ; P_ω] (15 × 9), every coupling block is A_ikᵀ B_ik = Ĵ'ᵀ (I ⊗ vᵀ) Π_k,
# so the Schur term Σ_i W_iᵀ U_i⁻¹ W_i is Πᵀ (Σ_i R_i ⊗ v_i v_iᵀ) Π with
# R_i = Ĵ' U_i⁻¹ Ĵ'ᵀ (15 × 15): a 120 × 136 accumulation of unique products
# per sample instead of 9 × P² (P = 864 on a 32-IMU board). U_i = Ĵᵀ Mom Ĵ
# + P_ωᵀ (Σ_j T_jᵀT_j) P_ω is, as for the positions model, a quadratic form
# in [1, ω] with Mom = Σ_k w_k ρ_kρ_kᵀ ⊗ T_kᵀT_k per mask pattern. Nothing
# is neglected: the gains enter Π, Mom and the gradients exactly.
# --------------------------------------------------------------------------

_NV, _NR = 16, 15  # v = [s, Ā e_1, Ā e_2, Ā e_3, ω, 1]; Ĵ' rows: 12 of Ĵ, 3 of P_ω
_IU_R = np.triu_indices(_NR)
_IU_V = np.triu_indices(_NV)


def _unpack_sym(flat, n):
    """Symmetric (n, n) matrices from their upper triangles (..., n(n+1)/2)."""
    iu = np.triu_indices(n)
    out = np.zeros(flat.shape[:-1] + (n, n))
    out[..., iu[0], iu[1]] = flat
    out[..., iu[1], iu[0]] = flat
    return out


def _segment_sums(segment, v, ea, eg, y, cid, n_combos):
    """Per segment of a chunk: Σ vᵀ ea, Σ vᵀ eg (as (m, 16·3K), (m, 16·3G))
    and Σ y ⊗ v per mask combination (m, n_combos, 15·16); small products
    per run of equal segments (time segments are runs)."""
    starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
    ids = segment[starts]
    if np.unique(ids).size != ids.size:  # not runs: make them
        order = np.argsort(segment, kind="stable")
        return _segment_sums(segment[order], v[order], ea[order], eg[order], y[order],
                             cid[order], n_combos)
    ends = np.r_[starts[1:], len(segment)]
    m = len(starts)
    sa = np.empty((m, v.shape[1], ea.shape[1]))
    sg = np.empty((m, v.shape[1], eg.shape[1]))
    sh = np.zeros((m, n_combos, y.shape[1], v.shape[1]))
    for i, (a, b) in enumerate(zip(starts, ends)):
        vt = v[a:b].T
        sa[i] = vt @ ea[a:b]
        sg[i] = vt @ eg[a:b]
        if n_combos == 1:
            sh[i, 0] = y[a:b].T @ v[a:b]
    if n_combos > 1:
        yv = (y[:, :, None] * v[:, None, :]).reshape(len(y), -1)
        for p in np.unique(cid):
            sh[:, p] = np.add.reduceat(np.where((cid == p)[:, None], yv, 0.0), starts,
                                       axis=0).reshape(m, *sh.shape[2:])
    return ids, sa.reshape(m, -1), sg.reshape(m, -1), sh.reshape(m, n_combos, -1)

class StructuredFull:
    """Reduced normal equations of the full model's dynamic samples, exact
    (the same S, rhs, cost and reduced scores as :class:`Accumulator` on
    :func:`dynamic_blocks`, tested), accumulated with the W = Z Π structure
    above. Poses are added exactly by the caller (:class:`Accumulator` on
    :func:`pose_blocks`). Interface as :class:`StructuredPositions`."""

    def __init__(self, data, layout):
        from imuarray.fusion._batched import mask_patterns
        from imuarray.fusion.motion import jacobian_basis

        self.data, self.layout = data, layout
        self.patterns, self.pattern_of = mask_patterns(data.accel_valid)
        self.gpatterns, self.gpattern_of = mask_patterns(data.gyro_valid)
        combo = self.pattern_of * len(self.gpatterns) + self.gpattern_of
        self.combos, self.combo_of = np.unique(combo, return_inverse=True)
        self.combo_of = self.combo_of.reshape(-1)
        self.wk2 = 1.0 / data.accel_std ** 2
        self.gw2 = 1.0 / data.gyro_std ** 2
        self._accel_all_valid = bool(data.accel_valid.all())
        self._gyro_all_valid = bool(data.gyro_valid.all())
        J = jacobian_basis(np.concatenate([np.zeros((1, 3)), np.eye(3)])).reshape(4, 12, 9)
        self._L = np.concatenate([J[:1], J[1:] - J[:1]])  # Ĵ(ω) = Σ_t ω̃_t L_t, ω̃ = [1, ω]
        self._Lflat = self._L.reshape(4, 108)
        # gyroscope reading Jacobian in v: G_g[l, i, p] (T row-major, then bias)
        Gg = np.zeros((_NV, 3, 12))
        for i in range(3):
            for b in range(3):
                Gg[12 + b, i, 3 * i + b] = 1.0
            Gg[15, i, 9 + i] = 1.0
        self._Gg = Gg

    # ---- per-parameter constants ------------------------------------------
    def _Ga(self, prm):
        """Accelerometer reading Jacobians in v: G_k[l, i, p], (K, 16, 3, 15)
        for p = [r (3), T row-major (9), b (3)]."""
        K = self.layout.K
        rho = np.concatenate([np.ones((K, 1)), prm.r], axis=1)
        G = np.zeros((K, _NV, 3, 15))
        for d in range(3):  # position: T_k Ā e_d = T_k v[3(d+1):3(d+2)]
            G[:, 3 * (d + 1):3 * (d + 2), :, d] = np.swapaxes(prm.Ta, 1, 2)
        for i in range(3):  # gain row i: u_k = Σ_β ρ_kβ v[3β:3β+3]
            for beta in range(4):
                for b in range(3):
                    G[:, 3 * beta + b, i, 3 + 3 * i + b] = rho[:, beta]
            G[:, 15, i, 12 + i] = 1.0
        return G

    def _prep(self, prm):
        """Everything of a pass that depends on the parameters only."""
        L = self.layout
        K, G = L.K, L.G
        rho = np.concatenate([np.ones((K, 1)), prm.r], axis=1)
        Na = np.swapaxes(prm.Ta, 1, 2) @ prm.Ta  # T_kᵀT_k
        Ng = np.swapaxes(prm.Tg, 1, 2) @ prm.Tg
        aw = self.patterns * self.wk2  # (n_p, K)
        Mom = np.einsum("pk,ka,kb,kij->paibj", aw, rho, rho, Na).reshape(-1, 12, 12)
        Umap = np.einsum("ixm,pxy,jyn->pijmn", self._L, Mom, self._L).reshape(-1, 16, 81)
        Cinv = StructuredPositions._sd_inverse(Umap)
        Ga = self._Ga(prm)
        # Π per combination of accel and gyro pattern: (n_c, 240, P)
        # (4, 3, 16, K, 15): ρ_kα (T_kᵀ G_k[l])[a, p]
        Pa = np.einsum("kz,kia,klip->zalkp", rho, prm.Ta, Ga)
        Pa = Pa.reshape(12 * _NV, K, 15)
        Pg = np.einsum("jim,lip->mljp", prm.Tg, self._Gg).reshape(3 * _NV, G, 12)
        n_g = len(self.gpatterns)
        Pis = np.zeros((len(self.combos), _NR * _NV, L.size))
        for c, combo in enumerate(self.combos):
            wa = self.patterns[combo // n_g] * self.wk2
            wg = self.gpatterns[combo % n_g] * self.gw2
            Pis[c, :12 * _NV, :15 * K] = (Pa * wa[None, :, None]).reshape(12 * _NV, -1)
            Pis[c, 12 * _NV:, 15 * K:] = (Pg * wg[None, :, None]).reshape(3 * _NV, -1)
        # Φ[(k, i), (β, b)] = ρ_kβ T_k[i, b]: readings T_k u_k = (Φ v[:12])_k, and
        # Φᵀ gathers Σ_k ρ_kα T_kᵀ e_k; the gyroscopes' T_j stacked likewise
        Phi = np.einsum("kz,kib->kizb", rho, prm.Ta).reshape(3 * K, 12)
        return dict(rho=rho, Ng=Ng.reshape(G, 9), Umap=Umap, Cinv=Cinv, Ga=Ga, Pis=Pis,
                    Phi=Phi, Phig=prm.Tg.reshape(3 * G, 3), ba=prm.ba.reshape(-1),
                    bg=prm.bg.reshape(-1))

    # ---- per chunk -----------------------------------------------------------
    def _chunk(self, prm, x, rows, pre):
        """Per-sample pieces of a chunk: U (c, 9, 9), gx (c, 9), Ĵ'ᵀ (c, 9, 15),
        v (c, 16), the weighted residuals (c, K, 3) and (c, G, 3), and the
        cost per accelerometer (K,) and gyroscope triad (G,)."""
        d = self.data
        K = self.layout.K
        s, w, dw = x[:, 0:3], x[:, 3:6], x[:, 6:9]
        c = x.shape[0]
        Abar = accel_jacobian_position(w, dw)  # (c, 3, 3)
        AbT = np.swapaxes(Abar, 1, 2)  # rows: Ā e_d
        v = np.concatenate([s, AbT.reshape(c, 9), w, np.ones((c, 1))], axis=1)
        ya, yg = d.accel[rows], d.gyro[rows]
        if self._accel_all_valid:
            aw3 = np.repeat(self.wk2[:, None], 3, axis=1)  # (K, 3)
        else:
            av = d.accel_valid[rows]
            ya = np.where(av[..., None], ya, 0.0)
            aw3 = np.repeat((av * self.wk2)[..., None], 3, axis=2)
        gv = d.gyro_valid[rows]
        gw = gv * self.gw2[None]
        if not self._gyro_all_valid:
            yg = np.where(gv[..., None], yg, 0.0)
        # readings T_k (s + Ā r_k) + b_k of all triads as one product with v
        Phi, Phig = pre["Phi"], pre["Phig"]
        E = ya - (v[:, :12] @ Phi.T + pre["ba"]).reshape(c, K, 3)
        awE = E * aw3
        Eg = yg - (w @ Phig.T + pre["bg"]).reshape(c, -1, 3)
        gwE = Eg * gw[..., None]
        ones = np.ones(c)
        cost = ((ones @ (awE * E).reshape(c, -1)).reshape(K, 3).sum(axis=1),
                (ones @ (gwE * Eg).reshape(c, -1)).reshape(-1, 3).sum(axis=1))
        wt = np.concatenate([np.ones((c, 1)), w], axis=1)
        Jh = (wt @ self._Lflat).reshape(c, 12, 9)  # Ĵ
        # gradient of the motion: Ĵᵀ Σ_k ρ_k ⊗ T_kᵀ(w e_k) + Σ_j T_jᵀ(w e_j)
        Qe = (awE.reshape(c, -1) @ Phi).reshape(c, 1, 12)  # Σ_k ρ_kα T_kᵀ(w e_k)
        gx = (Qe @ Jh)[:, 0]
        gx[:, 3:6] += gwE.reshape(c, -1) @ Phig
        # information: quadratic form in ω̃ per pattern, the gyroscopes' T_jᵀT_j on ω
        U = motion_information(wt, pre["Umap"], self.pattern_of[rows]).reshape(c, 9, 9)
        U[:, 3:6, 3:6] += (gw @ pre["Ng"]).reshape(c, 3, 3)
        JpT = np.zeros((c, 9, _NR))
        JpT[:, :, :12] = np.swapaxes(Jh, 1, 2)
        JpT[:, 3:6, 12:15] = np.eye(3)
        return U, gx, JpT, v, awE, gwE, cost

    def _pass(self, prm, x, rows, pre, keep, segment):
        K, G = self.layout.K, self.layout.G
        U, gx, JpT, v, awE, gwE, cost = self._chunk(prm, x[rows], rows, pre)
        c = U.shape[0]
        pat = self.pattern_of[rows]
        Cinv = pre["Cinv"]
        Ci = Cinv[0] if len(Cinv) == 1 else Cinv[pat]
        Y = solve_motion_blocks(U, np.concatenate([JpT, gx[..., None]], axis=2), Ci)  # (c, 9, 16)
        Jp = np.swapaxes(JpT, 1, 2)
        R = Jp @ Y[..., :_NR]  # Ĵ' U⁻¹ Ĵ'ᵀ (c, 15, 15)
        y = (Jp @ Y[..., _NR:])[..., 0]  # Ĵ' U⁻¹ gx (c, 15)
        Rf = R[:, _IU_R[0], _IU_R[1]]  # (c, 120)
        vv = v[:, _IU_V[0]] * v[:, _IU_V[1]]  # (c, 136)
        cid = self.combo_of[rows]
        ids = np.unique(cid) if len(self.combos) > 1 else (0,)
        X, h, Q = {}, {}, {}
        for p in ids:
            sel = np.flatnonzero(cid == p) if len(self.combos) > 1 else slice(None)
            X[p] = Rf[sel].T @ vv[sel]
            h[p] = (y[sel].T @ v[sel]).reshape(-1)  # Σ Z_iᵀU_i⁻¹gx_i = Σ y_i ⊗ v_i
            Q[p] = vv[sel].sum(axis=0)
        # gradient of the parameters: Σ_i v_i ⊗ (w e_i) per triad
        Ea = v.T @ awE.reshape(c, -1)  # (16, 3K)
        Eg = v.T @ gwE.reshape(c, -1)  # (16, 3G)
        red = None
        if segment is not None:
            # per segment: Σ v ⊗ (w e) per triad, less Πᵀ Σ (U⁻¹-reduced y ⊗ v)
            segs, sa, sg, sh = _segment_sums(segment, v, awE.reshape(c, -1), gwE.reshape(c, -1),
                                             y, cid, len(self.combos))
            ga = np.einsum("slki,klip->skp", sa.reshape(-1, _NV, K, 3), pre["Ga"])
            gg = np.einsum("slji,lip->sjp", sg.reshape(-1, _NV, G, 3), self._Gg)
            red = np.concatenate([ga.reshape(len(segs), -1), gg.reshape(len(segs), -1)], axis=1)
            for p in ids:
                red -= sh[:, p] @ pre["Pis"][p]
            red = (segs, red)
        return dict(X=X, h=h, Q=Q, Ea=Ea, Eg=Eg, cost=cost, red=red,
                    Y=Y if keep else None)

    def accumulate(self, prm, x, *, score_segment=None, n_segments=0, chunk=None,
                   workers=None, keep=False):
        """The reduced normal equations at ``(prm, x)`` (an :class:`Accumulator`
        with S, rhs, cost, the reduced scores per segment if asked, and
        ``triad_cost``); ``workers``, ``keep``: as
        :meth:`StructuredPositions.accumulate`. Reduced scores of samples
        are summed per segment; their segments need not be sorted."""
        L, d = self.layout, self.data
        K, G, P = L.K, L.G, L.size
        chunk = CHUNK if chunk is None else chunk
        pre = self._prep(prm)
        n_g = len(self.gpatterns)
        scores = np.zeros((n_segments, P)) if score_segment is not None else None

        def one(rows):
            seg = None if score_segment is None else score_segment[rows]
            return self._pass(prm, x, rows, pre, keep, seg)

        tot, Ys = sum_chunks(map_chunks(one, d.n, chunk, workers), scores)
        X, h, Q, (cost_a, cost_g) = tot["X"], tot["h"], tot["Q"], tot["cost"]
        Ga = pre["Ga"]
        # BᵀB per triad: Σ_i w v_l v_m G[l]ᵀ G[m]
        Qa = np.zeros((K, _NV, _NV))
        Qg = np.zeros((G, _NV, _NV))
        for c, Qc in Q.items():
            combo, Qf = self.combos[c], _unpack_sym(Qc, _NV)
            Qa += (self.patterns[combo // n_g] * self.wk2)[:, None, None] * Qf
            Qg += (self.gpatterns[combo % n_g] * self.gw2)[:, None, None] * Qf
        Va = np.einsum("klm,klip,kmiq->kpq", Qa, Ga, Ga)
        Vg = np.einsum("jlm,lip,miq->jpq", Qg, self._Gg, self._Gg)
        S = np.zeros((P, P))
        for k in range(K):
            S[15 * k:15 * k + 15, 15 * k:15 * k + 15] = Va[k]
        for j in range(G):
            o = 15 * K + 12 * j
            S[o:o + 12, o:o + 12] = Vg[j]
        ga = np.einsum("lki,klip->kp", tot["Ea"].reshape(_NV, K, 3), Ga)
        gg = np.einsum("lji,lip->jp", tot["Eg"].reshape(_NV, G, 3), self._Gg)
        rhs = np.concatenate([ga.reshape(-1), gg.reshape(-1)])
        for c in X:
            # M = Σ R ⊗ v vᵀ from the unique products: (l, m, a, b) → ((a, l), (b, m))
            Xf = _unpack_sym(np.moveaxis(_unpack_sym(X[c], _NV), 0, -1), _NR)
            M = Xf.transpose(2, 0, 3, 1).reshape(_NR * _NV, _NR * _NV)
            Pi = pre["Pis"][c]
            S -= Pi.T @ M @ Pi
            rhs -= Pi.T @ h[c]
        return Accumulator.finished(L, S, rhs, cost_a, cost_g, scores,
                                    (prm, x, chunk, Ys) if keep else None)

    def step(self, prm, x, delta, prm_new, *, kept=None, chunk=None, with_cost=True):
        """Back-substitute the motion for the parameter step ``delta``:
        (x_new, cost at (prm_new, x_new)), the cost NaN without
        ``with_cost``; ``kept``: as :meth:`StructuredPositions.step`."""
        d = self.data
        chunk = CHUNK if chunk is None else chunk
        x_new = np.empty_like(x)
        cost = 0.0 if with_cost else np.nan
        Ys = None
        if kept is not None and kept[0] is prm and kept[1] is x and kept[3]:
            chunk, Ys = kept[2], kept[3]
        pre = self._prep(prm)
        D = (pre["Pis"] @ delta).reshape(-1, _NR, _NV)  # (n_c, 15, 16)
        for i, a in enumerate(range(0, d.n, chunk)):
            rows = slice(a, min(a + chunk, d.n))
            if Ys is not None:
                Y = Ys[i]
                v = self._v(x[rows])
            else:
                U, gx, JpT, v, *_ = self._chunk(prm, x[rows], rows, pre)
                Ci = pre["Cinv"][0] if len(pre["Cinv"]) == 1 else pre["Cinv"][self.pattern_of[rows]]
                Y = solve_motion_blocks(U, np.concatenate([JpT, gx[..., None]], axis=2), Ci)
            Dv = (D[self.combo_of[rows]] @ v[..., None])  # (c, 15, 1): Π δ applied to v
            dx = Y[..., _NR] - (Y[..., :_NR] @ Dv)[..., 0]  # δx = U⁻¹(gx − W δ)
            x_new[rows] = x[rows] + dx
            if with_cost:
                ea, eg, _ = dynamic_residuals(prm_new, x_new[rows], d, rows)
                cost += float(np.sum(ea ** 2) + np.sum(eg ** 2))
        return x_new, cost

    @staticmethod
    def _v(x):
        c = x.shape[0]
        AbT = np.swapaxes(accel_jacobian_position(x[:, 3:6], x[:, 6:9]), 1, 2)
        return np.concatenate([x[:, 0:3], AbT.reshape(c, 9), x[:, 3:6], np.ones((c, 1))], axis=1)
