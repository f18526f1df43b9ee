"""Per-sample maximum-likelihood motion estimation for an inertial sensor
array with known sensor positions.

Following Skog, Nilsson, Händel & Nehorai, "Inertial sensor arrays, maximum
likelihood, and Cramér–Rao bound" (IEEE TSP 64(16), 2016): at every sample
the unknowns are ``θ = [s, ω, ω̇]`` (specific force at the reference triad,
angular velocity, angular acceleration). Given ω, Eq. 1 is linear in
``(s, ω̇)``, so they are eliminated in closed form by weighted least squares;
ω is then found by Gauss–Newton on the concentrated cost, started from the
weighted mean of the gyroscopes.

How it is fast: with the positions fixed, the projection that removes
``(s, ω̇)`` is one matrix for every sample (per pattern of valid
accelerometers), and the centripetal term ``ω×(ω×r_k)`` depends on ω only
through the six quadratic monomials ``q(ω)``. One matrix product over all
samples reduces each sample's accelerometer readings to six numbers
``b = M̃ᵀ P ỹ``; the concentrated cost is then

``J(ω) = qᵀ C q − 2 qᵀ b + (ω − ḡ)ᵀ Λ (ω − ḡ)``  (plus a constant),

with ``C = M̃ᵀ P M̃`` (6 × 6, shared) and ``Λ, ḡ`` the gyroscopes'
information and weighted mean. Its Gauss–Newton matrix ``dqᵀ C dq + Λ`` is
quadratic in ω, so it too is one product of ``q`` with a matrix fixed per
pattern, and each step costs a few dozen flops per sample.

The covariance costs nothing more: the Gauss–Newton matrix at the estimate
is the Schur complement ``S`` of the information's ``(s, ω̇)`` block ``A``
(the same for every sample of a pattern), so with ``Y = A⁻¹B = G M̃ dq``

``cov(x, ω) = [[A⁻¹ + Y S⁻¹ Yᵀ, −Y S⁻¹], [−S⁻¹ Yᵀ, S⁻¹]]``,  x = (s, ω̇).

The estimator keeps ``Y`` and ``S⁻¹`` (27 numbers a sample) and assembles the
``(n, 9, 9)`` stack the first time :attr:`Motion.cov` is read.

The unknowns of a sample are grouped by how they enter the model: the ones
that enter linearly (``_LINEAR``: eliminated by the pattern's operators,
:func:`_accel_operators`) and ω (``_OMEGA``: Gauss–Newton, :func:`_gauss_newton`);
the covariance is assembled from the same split (:class:`_CovarianceFactors`).
A further linear unknown is a further column of ``H`` and an index in
``_LINEAR``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from imuarray.fusion._batched import inv3, mask_patterns, matvec3, rows_times, solve3
from imuarray.fusion._checks import noise_std
from imuarray.fusion._threads import available_cores
from imuarray.fusion.motion_information import (
    gain_stack,
    information_from_weights,
    motion_information,
)
from imuarray.fusion.model import (
    MOTION_SLICES,
    centripetal_basis,
    positions_array,
    quadratic_monomials,
    skew,
)

__all__ = ["Motion", "estimate_motion", "motion_information", "information_from_weights"]

#: Where the unknowns of one sample sit in ``θ = [s, ω, ω̇]`` (the order of
#: :attr:`Motion.cov`): those that Eq. 1 makes linear, eliminated in closed
#: form (columns of ``H`` in this order), and ω.
_LINEAR = np.r_[MOTION_SLICES["s"], MOTION_SLICES["dw"]]
_OMEGA = np.r_[MOTION_SLICES["w"]]
_N_THETA = _LINEAR.size + _OMEGA.size


class _Evaluated:
    """The descriptor behind :attr:`Motion.cov`: it holds an array, or a
    callable that computes it, called at the first read and replaced by its
    value."""

    def __get__(self, obj, objtype=None):
        if obj is None:  # no class-level value: the dataclass field stays required
            raise AttributeError("cov")
        value = obj.__dict__["_cov"]
        if callable(value):
            value = value()
            obj.__dict__["_cov"] = value
        return value

    def __set__(self, obj, value):
        obj.__dict__["_cov"] = value


@dataclass(frozen=True)
class Motion:
    """Per-sample motion estimates.

    Attributes
    ----------
    s : ndarray, shape (n, 3) — specific force at the reference triad, m/s²
    w : ndarray, shape (n, 3) — angular velocity, rad/s
    dw : ndarray, shape (n, 3) — angular acceleration, rad/s²
    cov : ndarray, shape (n, 9, 9) — covariance of ``[s, w, dw]`` (inverse
        Fisher information at the estimate), SI units squared; NaN where the
        sample is not determined. Computed at the first read:
        :func:`estimate_motion` hands over its factors, not the stack. A
        ``Motion`` built directly takes the array, or a callable that
        returns it.
    converged : ndarray, shape (n,) bool — Gauss–Newton met its tolerance
    determined : ndarray, shape (n,) bool — the valid readings of the sample
        determine the motion; where False every output of the sample is NaN
    iterations : int — Gauss–Newton iterations run (the slowest sample)
    sdot, dw_gyro : ndarray, shape (n, 3), or None — with read-out timing
        (:func:`estimate_motion`'s ``delay``): the rate of the specific
        force ṡ, m/s³, and the angular acceleration at the gyroscopes'
        instant ω̇_g, rad/s²; ``cov`` is then that of ``[s, w, dw]`` given
        the fitted ages
    delay : ndarray, shape (n, K), or None — with read-out timing: the
        fitted age of every chip's reading (the given sawtooth plus its
        remainder), s
    """

    s: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    cov: np.ndarray = _Evaluated()
    converged: np.ndarray
    determined: np.ndarray
    iterations: int
    sdot: np.ndarray | None = None
    dw_gyro: np.ndarray | None = None
    delay: np.ndarray | None = None

    @property
    def std(self):
        """Standard deviations of ``[s, w, dw]``, shape (n, 9)."""
        return np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))

    @classmethod
    def concatenate(cls, parts):
        """One ``Motion`` of consecutive pieces of a record, in their order;
        covariances not read yet stay unread.

        Parameters
        ----------
        parts : sequence of Motion

        Returns
        -------
        Motion — ``iterations`` is the largest of the parts'

        Examples
        --------
        >>> import numpy as np
        >>> r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
        >>> y, g = np.zeros((2, 4, 3)), np.ones((2, 4, 3))
        >>> a, b = (estimate_motion(y, g, r, accel_std=0.01, gyro_std=0.01) for _ in "ab")
        >>> both = Motion.concatenate([a, b])
        >>> both.w.shape, both.cov.shape
        ((4, 3), (4, 9, 9))
        """
        parts = list(parts)
        if len(parts) == 1:
            return parts[0]
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("s", "w", "dw")),
                   cov=_Concatenated([p.__dict__["_cov"] for p in parts]),
                   converged=np.concatenate([p.converged for p in parts]),
                   determined=np.concatenate([p.determined for p in parts]),
                   iterations=max(p.iterations for p in parts),
                   **{f: (None if parts[0].__dict__[f] is None
                          else np.concatenate([p.__dict__[f] for p in parts]))
                      for f in ("sdot", "dw_gyro", "delay")})


class _CovarianceFactors:
    """The covariance of ``θ`` at every sample of a piece, factored.

    ``a_inv`` (p, 6, 6): ``A⁻¹`` of each pattern, over the linear unknowns;
    ``pattern`` (n,): each sample's pattern; ``y`` (n, 6, 3): ``Y = A⁻¹B``;
    ``s_inv`` (n, 3, 3): ``S⁻¹``, the covariance of ω; ``determined`` (n,):
    where False the covariance is NaN. Called, it assembles the (n, 9, 9)
    stack of :attr:`Motion.cov`.
    """

    def __init__(self, a_inv, pattern, y, s_inv, determined):
        self.a_inv, self.pattern, self.y, self.s_inv = a_inv, pattern, y, s_inv
        self.determined = determined

    def __len__(self):
        return self.pattern.shape[0]

    def fill(self, out):
        """Write the covariances into ``out``, shape (n, 9, 9)."""
        d = self.determined
        every = bool(d.all())
        Y, Si = (self.y, self.s_inv) if every else (self.y[d], self.s_inv[d])
        a_inv = self.a_inv[0] if self.a_inv.shape[0] == 1 else self.a_inv[self.pattern[d]]
        YS = Y @ Si
        blk = out if every else np.empty((Y.shape[0], _N_THETA, _N_THETA))
        lin, om = _LINEAR[:, None], _OMEGA[:, None]
        blk[:, lin, _LINEAR] = a_inv + YS @ np.swapaxes(Y, 1, 2)
        blk[:, lin, _OMEGA] = -YS
        blk[:, om, _LINEAR] = -np.swapaxes(YS, 1, 2)
        blk[:, om, _OMEGA] = Si
        if not every:
            out[~d] = np.nan
            out[d] = blk

    def __call__(self):
        out = np.empty((len(self), _N_THETA, _N_THETA))
        self.fill(out)
        return out


class _Concatenated:
    """The covariance of :meth:`Motion.concatenate`: its parts' covariances
    (arrays, factors or callables) one after the other, assembled into one
    stack when called."""

    def __init__(self, sources):
        self.sources = sources

    def __call__(self):
        parts = [s if isinstance(s, (np.ndarray, _CovarianceFactors)) else np.asarray(s())
                 for s in self.sources]
        out = np.empty((sum(len(p) for p in parts), _N_THETA, _N_THETA))
        a = 0
        for p in parts:
            if isinstance(p, _CovarianceFactors):
                p.fill(out[a:a + len(p)])
            else:
                out[a:a + len(p)] = p
            a += len(p)
        return out


def _check_readings(accel, gyro, n_accel, accel_valid, gyro_valid):
    accel = np.asarray(accel, dtype=float)
    gyro = np.asarray(gyro, dtype=float)
    if accel.ndim != 3 or accel.shape[1:] != (n_accel, 3):
        raise ValueError(
            f"accel must have shape (n, {n_accel}, 3) to match the {n_accel} "
            f"positions; got {accel.shape}")
    if gyro.ndim != 3 or gyro.shape[2] != 3 or gyro.shape[0] != accel.shape[0]:
        raise ValueError(
            f"gyro must have shape ({accel.shape[0]}, G, 3); got {gyro.shape}")
    n, G = accel.shape[0], gyro.shape[1]
    av = np.ones((n, n_accel), bool) if accel_valid is None else np.asarray(accel_valid, bool)
    gv = np.ones((n, G), bool) if gyro_valid is None else np.asarray(gyro_valid, bool)
    if av.shape != (n, n_accel):
        raise ValueError(f"accel_valid must have shape ({n}, {n_accel}); got {av.shape}")
    if gv.shape != (n, G):
        raise ValueError(f"gyro_valid must have shape ({n}, {G}); got {gv.shape}")
    return accel, gyro, av, gv


def _piece_readings(x, bias, valid):
    """One piece of readings (n, T, 3) as the rows that the operators
    multiply, with the bias (T, 3) removed and masked readings zeroed.

    Returns ``(flat, valid, axis_major)``: ``flat`` (n, 3T), a view where
    the memory allows — triad-major ``[T][3]`` per sample, or axis-major
    ``[3][T]`` (``axis_major`` True, the layout Eq. 1's vectorised readings
    come in) —, and the mask (n, T) of the valid triads: a non-finite
    reading is never fitted, so it counts as masked.
    """
    if bias is not None:
        x = np.subtract(x, bias[None], out=np.empty(x.shape))
    n, T = x.shape[:2]
    xt = x.transpose(0, 2, 1)
    axis_major = not x.flags.c_contiguous and xt.flags.c_contiguous
    v = xt if axis_major else np.ascontiguousarray(x)
    # (a non-finite axis makes the triad's sum non-finite: one sum over the
    # axes is much cheaper than isfinite over every axis)
    with np.errstate(invalid="ignore", over="ignore"):
        if axis_major:
            finite = np.isfinite(v[:, 0] + v[:, 1] + v[:, 2])
        else:
            finite = np.isfinite(v.reshape(-1, 3) @ np.ones(3)).reshape(n, T)
    valid = valid & finite
    if not valid.all():  # masked readings (NaN, say) must not leak
        v = np.where(valid[:, None, :] if axis_major else valid[..., None], v, 0.0)
    return v.reshape(n, 3 * T), valid, axis_major


def _axis_major(rows, T):
    """Operator rows (..., 3T, c) ordered triad-major, reordered axis-major."""
    shape = rows.shape
    return np.swapaxes(rows.reshape(shape[:-2] + (T, 3, shape[-1])), -3, -2).reshape(shape)


def _in_monomials(X):
    """``dq(ω)ᵀ X dq(ω)`` as a linear map of ``q(ω)``: returns ``K``, shape
    (..., 6, 9), with ``dqᵀ X dq = (q @ K).reshape(3, 3)``, for symmetric
    ``X`` of shape (..., 6, 6).

    The form is quadratic in ω, so its coefficients come by polarisation
    from :func:`imuarray.fusion.model.quadratic_monomials` at six probes
    (as :func:`imuarray.fusion.model.centripetal_basis` does for Eq. 1)."""
    e = np.eye(3)
    probes = np.array([e[0], e[1], e[2], e[0] + e[1], e[0] + e[2], e[1] + e[2]])
    D = quadratic_monomials(probes)[1]  # (6, 6, 3)
    f = np.swapaxes(D, -1, -2) @ X[..., None, :, :] @ D  # (..., 6, 3, 3)
    K = f.copy()
    for m, (i, j) in zip((3, 4, 5), ((0, 1), (0, 2), (1, 2))):
        K[..., m, :, :] -= f[..., i, :, :] + f[..., j, :, :]
    return K.reshape(X.shape[:-2] + (6, 9))


#: ``dq(ω) = Σ_j ω_j D_j`` (``q`` is quadratic, ``dq`` linear in ω): the
#: three ``D_j``, shape (3, 6, 3), from the model's own ``q``.
_DQ_BASIS = quadratic_monomials(np.eye(3))[1]
#: Its nine non-zero entries ``D_j[m, a]``: monomial m, ω component j, axis a.
_DQ_M, _DQ_J, _DQ_A = np.nonzero(np.moveaxis(_DQ_BASIS, 0, 1))
_DQ_TERMS = np.moveaxis(_DQ_BASIS, 0, 1)[_DQ_M, _DQ_J, _DQ_A]
#: Sums of the nine terms into the 6 monomials and into the 3 axes.
_TO_M = np.zeros((_DQ_M.size, 6))
_TO_M[np.arange(_DQ_M.size), _DQ_M] = _DQ_TERMS
_TO_A = np.zeros((_DQ_M.size, 3))
_TO_A[np.arange(_DQ_M.size), _DQ_A] = _DQ_TERMS


def _dq_times(w, d):
    """``dq(ω) d`` per row: ``w``, ``d`` (n, 3) -> (n, 6). Since ``q`` is
    quadratic, ``q(ω + d) − q(ω) = dq(ω + d/2) d`` and ``q(ω) = dq(ω) ω / 2``
    exactly."""
    return (w[:, _DQ_J] * d[:, _DQ_A]) @ _TO_M


def _dq_transpose_times(w, v):
    """``dq(ω)ᵀ v`` per row: ``w`` (n, 3) rad/s, ``v`` (n, 6) -> (n, 3)."""
    return (w[:, _DQ_J] * v[:, _DQ_M]) @ _TO_A


class _AccelOperators(NamedTuple):
    """Per pattern of valid accelerometers (leading axis p, the shapes
    given), the operators that eliminate the linear unknowns
    ``x = θ[_LINEAR]``.

    Whitened readings are ``ỹ = H x + M̃ q(ω)`` (3m rows for m valid
    triads); ``H = QR``, ``P = I − QQᵀ``, ``G = R⁻¹Qᵀ``.
    """

    reduce: np.ndarray  # (p, 3K, 12): raw readings @ reduce = [b = M̃ᵀPỹ, Gỹ]
    C: np.ndarray  # (p, 6, 6): M̃ᵀ P M̃
    Hq: np.ndarray  # (p, 6, 9): dqᵀ C dq = q @ Hq (the Gauss–Newton matrix)
    GMt: np.ndarray  # (p, 6, 6): (G M̃)ᵀ, so x = Gỹ − q @ GMt
    GMD: np.ndarray  # (p, 3, 18): Y = G M̃ dq(ω) = (ω @ GMD).reshape(6, 3)
    a_inv: np.ndarray  # (p, 6, 6): (HᵀH)⁻¹ = G Gᵀ, covariance of x given ω
    a_diag: np.ndarray  # (p, 6): diag(HᵀH)
    e_diag: np.ndarray  # (p, 6, 3): diag(dqᵀ M̃ᵀM̃ dq) = q @ e_diag
    usable: np.ndarray  # (p,) bool: the pattern's triads determine x


def _accel_operators(r, a_ws, Ta, cache, patterns):
    """:class:`_AccelOperators` for every row of ``patterns`` (p, K) bool,
    stacked; ``cache`` (a dict) keeps each pattern's across the pieces of a
    record. Positions ``r`` (K, 3) m relative to the reference, 1/σ ``a_ws``
    (K,), gains ``Ta`` (K, 3, 3)."""
    per = []
    for mask in patterns:
        key = mask.tobytes()
        if key not in cache:
            cache[key] = _pattern_operators(r, a_ws, Ta, mask)
        per.append(cache[key])
    return _AccelOperators(*(np.stack(f) for f in zip(*per)))


def _pattern_operators(r, a_ws, Ta, mask):
    """:class:`_AccelOperators` of one pattern ``mask`` (K,) bool of valid
    triads, without the leading axis. A pattern whose triads cannot
    determine ``s`` and ``ω̇`` (fewer than three, or collinear) gets zeros
    and ``usable = False``."""
    K = mask.shape[0]
    idx = np.flatnonzero(mask)
    m = idx.size
    reduce = np.zeros((3 * K, 12))
    zeros = _AccelOperators(reduce, np.zeros((6, 6)), np.zeros((6, 9)), np.zeros((6, 6)),
                            np.zeros((3, 18)), np.zeros((6, 6)), np.zeros(6), np.zeros((6, 3)),
                            np.False_)
    if m == 0:
        return zeros
    L = Ta[idx] * a_ws[idx, None, None]  # (m, 3, 3): whitened gains T_k/σ_k
    H = np.zeros((m, 3, 6))
    H[:, :, 0:3] = L
    H[:, :, 3:6] = -L @ skew(r[idx])
    H = H.reshape(3 * m, 6)
    Mt = (L @ centripetal_basis(r[idx])).reshape(3 * m, 6)
    Q, R = np.linalg.qr(H)
    d = np.abs(np.diag(R))
    if d.min() <= 1e-9 * max(d.max(), 1e-300):
        return zeros  # s and ω̇ not determined by these triads
    PM = Mt - Q @ (Q.T @ Mt)
    G = np.linalg.solve(R, Q.T)  # (6, 3m): least-squares solution operator
    GM = G @ Mt
    C = Mt.T @ PM
    # Whitening and the pattern's triads folded into one operator on the raw
    # readings of all K triads: zero rows for the masked ones.
    rows = (3 * idx[:, None] + np.arange(3)).ravel()
    ws = np.repeat(a_ws[idx], 3)[:, None]
    reduce[rows, 0:6] = ws * PM
    reduce[rows, 6:12] = ws * G.T
    return _AccelOperators(reduce, C, _in_monomials(C), GM.T, (GM @ _DQ_BASIS).reshape(3, 18),
                           G @ G.T, np.einsum("ij,ij->j", H, H),
                           _in_monomials(Mt.T @ Mt)[:, [0, 4, 8]], np.True_)


def _cost_change(w, d, q, Cq, b, Lam, dev, C, which):
    """``J(ω + d) − J(ω)`` per row, formed as a difference: ``q`` is
    quadratic, so ``q(ω + d) − q(ω) = dq(ω + d/2) d`` exactly, and the
    change is computed to the precision of the change itself, not of ``J``
    (near the optimum the change is far below the rounding of ``J``).

    ``q``, ``Cq = C q``, ``dev = ω − ḡ`` at ``ω``; ``b``, ``Lam`` and ``C``
    (the pattern ``which`` of each row) as in the cost."""
    dlt = _dq_times(w + 0.5 * d, d)
    return ((dlt * (2 * Cq + rows_times(dlt, C, which) - 2 * b)).sum(axis=1)
            + (d * matvec3(Lam, 2 * dev + d)).sum(axis=1))


def _gauss_newton(w, ops, which, b, Lam, gbar, active, max_iter, tol):
    """Minimise the concentrated cost ``J(ω) = qᵀ C q − 2 qᵀ b + (ω − ḡ)ᵀ Λ
    (ω − ḡ)`` from ``w`` (n, 3), rad/s, in place, over the rows where
    ``active`` is True; returns (converged, iterations).

    ``b`` (n, 6), ``Lam`` (n, 3, 3), ``gbar`` (n, 3) are each row's
    statistics, ``which`` (n,) its pattern in ``ops``. A step is halved
    until the cost does not rise, so the cost never rises from the start.
    """
    C, Hq = ops.C, ops.Hq
    converged = ~active
    it = 0
    for it in range(1, max_iter + 1):
        act = np.flatnonzero(~converged)
        if act.size == 0:
            it -= 1
            break
        wa, ba, La, pa = w[act], b[act], Lam[act], which[act]
        dev = wa - gbar[act]
        q = 0.5 * _dq_times(wa, wa)
        Cq = rows_times(q, C, pa)
        grad = _dq_transpose_times(wa, ba - Cq) - matvec3(La, dev)
        Hm = rows_times(q, Hq, pa).reshape(-1, 3, 3) + La
        step = solve3(Hm, grad)
        # Step halving keeps the cost from rising (Gauss–Newton can overshoot
        # far from the optimum, where the quadratic terms dominate).
        t = np.ones(act.size)
        for _ in range(40):
            bad = _cost_change(wa, t[:, None] * step, q, Cq, ba, La, dev, C, pa) > 0
            if not bad.any():
                break
            t = np.where(bad, 0.5 * t, t)
        delta = np.where(bad, 0.0, t)[:, None] * step
        w[act] = wa + delta
        small = np.linalg.norm(delta, axis=1) <= tol * (1 + np.linalg.norm(wa, axis=1))
        converged[act[small]] = True
    return converged, it


def estimate_motion(accel, gyro, positions, *, accel_std, gyro_std,
                    accel_valid=None, gyro_valid=None, reference=0,
                    accel_gain=None, accel_bias=None, gyro_gain=None,
                    gyro_bias=None, w_init=None, max_iter=30, tol=1e-12, delay=None,
                    lag=0.0, remainder_std=None, period=1e-3, timed_iterations=4, workers=None):
    """Maximum-likelihood ``s, ω, ω̇`` at every sample, given the positions
    (and, optionally, the intrinsics ``y = T u + b`` of every triad).

    Parameters
    ----------
    accel : array_like, shape (n, K, 3)
        Accelerometer readings, m/s², board frame.
    gyro : array_like, shape (n, G, 3)
        Gyroscope readings, rad/s, board frame.
    positions : array_like, shape (K, 3)
        Accelerometer triad positions, m, board frame.
    accel_std : float or array_like, shape (K,)
        White-noise standard deviation per axis and sample, m/s².
    gyro_std : float or array_like, shape (G,)
        White-noise standard deviation per axis and sample, rad/s.
    accel_valid : array_like, shape (n, K) bool, optional
        False leaves that triad's reading out (saturated, missing). Readings
        that are not finite are left out too.
    gyro_valid : array_like, shape (n, G) bool, optional
    reference : int, keyword-only
        The triad at which ``s`` is estimated (origin of the positions).
    accel_gain, accel_bias : array_like, shapes (K, 3, 3) and (K, 3), optional
        Intrinsics of the readings; identity and zero when omitted. The
        likelihood is that of the raw readings (noise σ on ``y``).
    gyro_gain, gyro_bias : array_like, shapes (G, 3, 3) and (G, 3), optional
    w_init : array_like, shape (n, 3), optional
        Starting ω for Gauss–Newton (default: the gyroscopes' weighted
        mean). The cost never rises from it, which the alternating
        calibrator relies on.
    max_iter : int
        Gauss–Newton iterations at most.
    tol : float
        Convergence when the step in ω is below ``tol · (1 + |ω|)`` rad/s.
    delay : array_like, shape (n, K), optional
        Read-out timing (one gyroscope per accelerometer, a chip each): the
        age of every chip's reading, s (e.g. the sawtooth
        :func:`imuarray.fusion.model.readout_delay`). The motion is then
        that of the timed model (:mod:`imuarray.fusion.timed_motion`), with
        ``ṡ`` and ``ω̇_g`` per sample, started from the motion without
        timing; ``lag`` (s) is the accelerometers' lag behind the
        gyroscopes, ``remainder_std`` (s) the prior σ of a per-sample
        remainder of each age (None: the ages are taken as given),
        ``period`` (s) the register update period (the wrap of the
        sawtooth), ``timed_iterations`` the rounds of its block coordinate
        descent.
    workers : int, keyword-only
        Threads of the timed solve's compiled loop (with ``delay``; the
        samples are independent, and the result is the same to rounding:
        1e-15 of each unknown's scale). Default: the cores this process may
        use, at most 4, as :func:`imuarray.calibration.calibrate` (whose
        own timed solves run on one thread each).

    Returns
    -------
    Motion
        A sample needs at least one valid gyroscope (the accelerometers fix
        ω only up to its sign) and three non-collinear valid accelerometers;
        otherwise its outputs are NaN and ``determined`` is False. Its
        ``cov`` is assembled when first read (about a third of the time of
        the estimate itself at 32 + 32 triads, and 648 bytes a sample).

    Examples
    --------
    >>> import numpy as np
    >>> from imuarray.fusion.model import ArrayModel
    >>> r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    >>> w = np.array([[1.0, -2.0, 30.0]])
    >>> s, dw = np.array([[0, 0, 9.81]]), np.array([[5.0, 0, 0]])
    >>> y = ArrayModel(r).accel(s, w, dw)
    >>> m = estimate_motion(y, w[:, None, :], r, accel_std=0.01, gyro_std=0.01)
    >>> bool(np.allclose(m.w, w) and np.allclose(m.dw, dw) and np.allclose(m.s, s))
    True
    """
    r = positions_array(positions, reference)
    r = r - r[reference]
    K = r.shape[0]
    accel, gyro, av, gv = _check_readings(accel, gyro, K, accel_valid, gyro_valid)
    n, G = accel.shape[0], gyro.shape[1]
    if w_init is not None:
        w_init = np.asarray(w_init, dtype=float)
        if w_init.shape != (n, 3):
            raise ValueError(f"w_init must have shape ({n}, 3); got {w_init.shape}")
    a_ws = 1.0 / noise_std(accel_std, K, "accel_std")
    g_w = 1.0 / noise_std(gyro_std, G, "gyro_std") ** 2
    Ta = gain_stack(accel_gain, K, "accel_gain")
    Tg = gain_stack(gyro_gain, G, "gyro_gain")
    ba = None if accel_bias is None else np.asarray(accel_bias, float)
    bg = None if gyro_bias is None else np.asarray(gyro_bias, float)
    # Gyroscopes: Σ_j |T_j ω − g_j|²/σ_j² = (ω − ḡ)ᵀ Λ (ω − ḡ) + const, with
    # Λ = Σ_j w_j T_jᵀT_j and Λḡ = Σ_j w_j T_jᵀ g_j (one product each).
    gyro_ops = (np.einsum("gji,gjk->gik", Tg, Tg).reshape(G, 9),
                (g_w[:, None, None] * Tg).reshape(3 * G, 3))
    # the operators of each pattern of valid accelerometers, kept across pieces
    accel_ops = functools.partial(_accel_operators, r, a_ws, Ta, {})

    from imuarray.fusion._batched import CHUNK  # read at each call, not frozen at import

    # In pieces: every step is per sample, so this changes nothing but the
    # size of the temporaries (bounded memory for long records).
    plain = Motion.concatenate(
        _estimate_piece(accel[a:a + CHUNK], gyro[a:a + CHUNK], av[a:a + CHUNK], gv[a:a + CHUNK],
                        accel_ops, g_w, gyro_ops, ba, bg,
                        None if w_init is None else w_init[a:a + CHUNK], max_iter, tol)
        for a in range(0, max(n, 1), CHUNK))
    if delay is None:
        return plain
    from imuarray.fusion.timed_motion import with_timing

    return with_timing(plain, accel, gyro, r, accel_valid=av, gyro_valid=gv, accel_gain=Ta,
                       accel_bias=ba, gyro_gain=Tg, gyro_bias=bg, accel_std=1.0 / a_ws,
                       gyro_std=1.0 / np.sqrt(g_w), delay=delay, lag=lag,
                       remainder_std=remainder_std, period=period, iterations=timed_iterations,
                       workers=available_cores(4) if workers is None else workers)


def _estimate_piece(accel, gyro, av, gv, accel_ops, g_w, gyro_ops, ba, bg, w_init,
                    max_iter, tol):
    """:func:`estimate_motion` on one piece of checked readings;
    ``accel_ops(patterns)`` gives the :class:`_AccelOperators` of patterns."""
    n, K = av.shape
    G = gv.shape[1]
    flat, av, accel_axis_major = _piece_readings(accel, ba, av)
    gflat, gv, gyro_axis_major = _piece_readings(gyro, bg, gv)
    patterns, which = mask_patterns(av)
    ops = accel_ops(patterns)
    reduce = _axis_major(ops.reduce, K) if accel_axis_major else ops.reduce

    # Gyroscopes: their information Λ about ω and their weighted mean ḡ.
    TgTg, Wg = gyro_ops
    Lam = ((gv * g_w) @ TgTg).reshape(n, 3, 3)
    h = gflat @ (_axis_major(Wg, G) if gyro_axis_major else Wg)  # Σ_j w_j T_jᵀ g_j
    determined = gv.any(axis=1) & ops.usable[which]
    Lam_d = np.where(determined[:, None, None], Lam, np.eye(3))
    gbar = np.where(determined[:, None], solve3(Lam_d, h), 0.0)

    # Accelerometers: the sufficient statistics b and Gỹ of every sample, by
    # one product per pattern.
    if reduce.shape[0] == 1:
        stats = flat @ reduce[0]
    else:
        stats = np.empty((n, 12))
        order = np.argsort(which, kind="stable")
        cuts = np.flatnonzero(np.diff(which[order])) + 1
        for rows in np.split(order, cuts):
            stats[rows] = flat[rows] @ reduce[which[rows[0]]]
    b, x_lin = stats[:, 0:6], stats[:, 6:12]

    # Gauss–Newton on the concentrated cost, vectorised over samples.
    if w_init is None:
        w = gbar.copy()
    else:
        w = np.where(determined[:, None] & np.isfinite(w_init), w_init, gbar)
    converged, it = _gauss_newton(w, ops, which, b, Lam_d, gbar, determined, max_iter, tol)

    q = 0.5 * _dq_times(w, w)
    x = x_lin - rows_times(q, ops.GMt, which)
    s, dw = x[:, 0:3], x[:, 3:6]  # the order of _LINEAR

    # Covariance factors: S (the Gauss–Newton matrix at the estimate) and
    # Y = A⁻¹B. Information that is (numerically) singular leaves a
    # direction of the motion undetermined: flag the sample instead of
    # reporting it.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        S_inv = inv3(rows_times(q, ops.Hq, which).reshape(n, 3, 3) + Lam_d)
        Y = rows_times(w, ops.GMD, which).reshape(n, 6, 3)
        var = np.concatenate([np.diagonal(ops.a_inv, axis1=1, axis2=2)[which]
                              + ((Y @ S_inv) * Y).sum(axis=2),
                              np.diagonal(S_inv, axis1=1, axis2=2)], axis=1)
        info = np.concatenate([ops.a_diag[which], rows_times(q, ops.e_diag, which)
                               + np.diagonal(Lam, axis1=1, axis2=2)], axis=1)
        ok = (np.isfinite(Y).all(axis=(1, 2)) & np.isfinite(S_inv).all(axis=(1, 2))
              & np.all(var > 0, axis=1) & np.all(var * info < 1e10, axis=1))
    determined &= ok
    nanrows = ~determined
    w[nanrows] = s[nanrows] = dw[nanrows] = np.nan
    return Motion(s=s, w=w, dw=dw,
                  cov=_CovarianceFactors(ops.a_inv, which, Y, S_inv, determined.copy()),
                  converged=converged & determined, determined=determined, iterations=it)
