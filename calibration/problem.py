"""The joint calibration problem: its parameters, residuals and Jacobians,
and the solve of its reduced normal equations under the gauge.

The normal equations are accumulated elsewhere: generically, block by
block (:mod:`._schur`), and with the structure of each model's Jacobians
(:mod:`._structured_positions`, :mod:`._structured_full`), in chunks on
worker threads (:mod:`._chunks`).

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
    ``accel_valid`` (n, K), ``gyro_valid`` (n, G): True where every axis of
    the triad is valid. Per-axis masks ``accel_axis_valid`` (n, K, 3) and
    ``gyro_axis_valid`` (n, G, 3), when given, say which axes of a partly
    valid triad (one axis at the rail, say) are fitted; None: the triad
    masks on every axis. The triad masks are then their ``all(axis=-1)``,
    and code that only reads the triad masks leaves a partly valid triad
    out whole. Static poses (full model):
    mean readings ``pose_accel`` (P, K, 3) over ``pose_accel_n`` (P, K)
    valid samples, ``pose_gyro`` (P, G, 3) over ``pose_gyro_n`` (P, G), and
    ``pose_const`` the whitened within-pose scatter (a constant of the cost).
    ``accel_std`` (K,) m/s² and ``gyro_std`` (G,) rad/s per sample.
    Per-sample weights ``accel_weight`` (n,) and ``gyro_weight`` (n,), when
    given, scale the inverse variance of every accelerometer (gyroscope)
    reading of a sample: its σ is ``accel_std[k] / sqrt(accel_weight[i])``
    (a misfit variance that grows with the motion, say); None: 1.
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
    accel_axis_valid: np.ndarray | None = None
    gyro_axis_valid: np.ndarray | None = None
    accel_weight: np.ndarray | None = None
    gyro_weight: np.ndarray | None = None

    def accel_axes(self, rows=slice(None)):
        """Validity per axis of the accelerometer readings ``rows``, (c, K, 3) bool."""
        return _axes(self.accel_axis_valid, self.accel_valid, rows)

    def gyro_axes(self, rows=slice(None)):
        """Validity per axis of the gyroscope readings ``rows``, (c, G, 3) bool."""
        return _axes(self.gyro_axis_valid, self.gyro_valid, rows)

    def keep_samples(self, keep):
        """Keep only the dynamic samples ``keep`` (n,) bool, in place (the
        poses stay)."""
        for name in ("accel", "gyro", "accel_valid", "gyro_valid", "accel_axis_valid",
                     "gyro_axis_valid", "accel_weight", "gyro_weight"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, value[keep])

    @property
    def n(self):
        return self.accel.shape[0]

    @property
    def n_poses(self):
        return 0 if self.pose_accel is None else self.pose_accel.shape[0]


def _axes(axis_valid, triad_valid, rows):
    if axis_valid is None:
        v = triad_valid[rows]
        return np.broadcast_to(v[..., None], v.shape + (3,))
    return axis_valid[rows]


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
    wa, wg = _weights(data, rows)
    u = accel_physical(x[:, 0:3], x[:, 3:6], x[:, 6:9], prm.r)
    pred = apply_intrinsics(u, *intrinsics_or_none(prm.Ta, prm.ba))
    ea = np.where(wa > 0, ya - pred, 0.0) * wa
    predg = apply_intrinsics(np.broadcast_to(x[:, None, 3:6], yg.shape),
                             *intrinsics_or_none(prm.Tg, prm.bg))
    eg = np.where(wg > 0, yg - predg, 0.0) * wg
    return ea, eg, u


def _weights(data, rows):
    """Whitening weights per reading axis of the samples ``rows``: 1/σ where
    the axis is valid (with the per-sample weights, if any), 0 where masked;
    (c, K, 3) and (c, G, 3)."""
    wa = data.accel_axes(rows) / data.accel_std[None, :, None]
    wg = data.gyro_axes(rows) / data.gyro_std[None, :, None]
    if data.accel_weight is not None:
        wa = wa * np.sqrt(data.accel_weight[rows])[:, None, None]
    if data.gyro_weight is not None:
        wg = wg * np.sqrt(data.gyro_weight[rows])[:, None, None]
    return wa, wg


def dynamic_blocks(prm, x, data, rows, *, full):
    """Residuals and Jacobians of the dynamic samples ``rows`` (motion
    ``x`` (c, 9)), whitened and with masked readings zeroed."""
    ea, eg, u = dynamic_residuals(prm, x, data, rows)
    wa, wg = _weights(data, rows)  # (c, K, 3), (c, G, 3)
    w, dw = x[:, 3:6], x[:, 6:9]
    c, K, G = x.shape[0], prm.r.shape[0], prm.Tg.shape[0]
    Jm = accel_jacobian_motion(w, prm.r)  # (c, K, 3, 9)
    Aa = (prm.Ta[None] @ Jm) * wa[..., None]
    Abar = accel_jacobian_position(w, dw)  # (c, 3, 3)
    Br = prm.Ta[None] @ Abar[:, None]  # (c, K, 3, 3)
    if full:
        Ba = np.concatenate([Br, _kron_rows(u), np.broadcast_to(np.eye(3), (c, K, 3, 3))], axis=-1)
    else:
        Ba = Br
    Ba = Ba * wa[..., None]
    Ag = np.zeros((c, G, 3, 9))
    Ag[..., 3:6] = prm.Tg[None] * wg[..., None]
    Bg = None
    if full:
        Bg = np.concatenate([_kron_rows(np.broadcast_to(w[:, None], (c, G, 3))),
                             np.broadcast_to(np.eye(3), (c, G, 3, 3))], axis=-1)
        Bg = Bg * wg[..., None]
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
