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

``J(ω) = qᵀ C q − 2 qᵀ b + λ |ω − ḡ|²``  (plus a constant),

with ``C = M̃ᵀ P M̃`` (6 × 6, shared) and ``λ, ḡ`` the gyroscopes' total
weight and weighted mean, and each Gauss–Newton step costs a few dozen
flops per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.fusion._batched import inv3, mask_patterns, solve3
from imuarray.fusion._checks import noise_std
from imuarray.fusion.model import positions_array
from imuarray.fusion.model import (
    accel_jacobian_motion,
    centripetal_basis,
    quadratic_monomials,
    skew,
)

__all__ = ["Motion", "estimate_motion", "motion_information", "information_from_weights"]


@dataclass(frozen=True)
class Motion:
    """Per-sample motion estimates.

    Attributes
    ----------
    s : ndarray, shape (n, 3) — specific force at the reference triad, m/s²
    w : ndarray, shape (n, 3) — angular velocity, rad/s
    dw : ndarray, shape (n, 3) — angular acceleration, rad/s²
    cov : ndarray, shape (n, 9, 9) — covariance of ``[s, w, dw]`` (inverse
        Fisher information at the estimate), SI units squared
    converged : ndarray, shape (n,) bool — Gauss–Newton met its tolerance
    determined : ndarray, shape (n,) bool — the valid readings of the sample
        determine the motion; where False every output of the sample is NaN
    iterations : int — Gauss–Newton iterations run (the slowest sample)
    """

    s: np.ndarray
    w: np.ndarray
    dw: np.ndarray
    cov: np.ndarray
    converged: np.ndarray
    determined: np.ndarray
    iterations: int

    @property
    def std(self):
        """Standard deviations of ``[s, w, dw]``, shape (n, 9)."""
        return np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))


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
    # A non-finite reading is never fitted: it counts as masked.
    # (a non-finite axis makes the triad's sum non-finite: one product is
    # much cheaper than isfinite over every axis)
    ones = np.ones(3)
    with np.errstate(invalid="ignore", over="ignore"):
        av = av & np.isfinite(accel @ ones)
        gv = gv & np.isfinite(gyro @ ones)
    return accel, gyro, av, gv


def motion_information(w, positions, *, accel_std, gyro_std, accel_valid=None,
                       gyro_valid=None, reference=0, accel_gain=None, gyro_gain=None):
    """Fisher information of ``[s, w, dw]`` at every sample.

    The Cramér–Rao bound of the per-sample motion is its inverse; evaluated
    at the true ω it is the bound an unbiased estimator can reach.

    Parameters
    ----------
    w : array_like, shape (n, 3) — angular velocity, rad/s
    positions : array_like, shape (K, 3) — m, board frame
    accel_std : float or array_like, shape (K,) — m/s² per axis
    gyro_std : float or array_like, shape (G,) — rad/s per axis; ``G`` is
        taken from its length, or from ``gyro_valid`` or ``gyro_gain``; a
        scalar with neither means one gyroscope triad per accelerometer triad
    accel_valid : array_like, shape (n, K) bool, optional
    gyro_valid : array_like, shape (n, G) bool, optional
    reference : int, keyword-only
    accel_gain : array_like, shape (K, 3, 3), optional — readings ``T u + b``
    gyro_gain : array_like, shape (G, 3, 3), optional

    Returns
    -------
    ndarray, shape (n, 9, 9)

    Examples
    --------
    >>> import numpy as np
    >>> r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    >>> F = motion_information(np.zeros((1, 3)), r, accel_std=0.01, gyro_std=0.01)
    >>> F.shape
    (1, 9, 9)
    """
    r = positions_array(positions, reference)
    r = r - r[reference]
    w = np.atleast_2d(np.asarray(w, dtype=float))
    n, K = w.shape[0], r.shape[0]
    gstd = np.asarray(gyro_std, dtype=float)
    if gstd.ndim:
        G = gstd.shape[0]
    elif gyro_valid is not None:
        G = np.shape(gyro_valid)[1]
    elif gyro_gain is not None:
        G = np.shape(gyro_gain)[0]
    else:
        G = K
    a_w = 1.0 / noise_std(accel_std, K, "accel_std") ** 2
    g_w = 1.0 / noise_std(gyro_std, G, "gyro_std") ** 2
    av = np.ones((n, K)) if accel_valid is None else np.asarray(accel_valid, float)
    gv = np.ones((n, G)) if gyro_valid is None else np.asarray(gyro_valid, float)
    Ta = _gains(accel_gain, K, "accel_gain")
    Tg = _gains(gyro_gain, G, "gyro_gain")
    Lam = (gv * g_w) @ np.einsum("gji,gjk->gik", Tg, Tg).reshape(G, 9)
    return information_from_weights(w, r, av * a_w, Ta, Lam.reshape(n, 3, 3))


def _gains(gain, count, name):
    if gain is None:
        return np.broadcast_to(np.eye(3), (count, 3, 3))
    T = np.asarray(gain, dtype=float)
    if T.shape != (count, 3, 3):
        raise ValueError(f"{name} must have shape ({count}, 3, 3); got {T.shape}")
    return T


def jacobian_basis(w):
    """Eq. 1's motion Jacobian is affine in the position: J_k = Σ_α ρ_kα J_α
    with ρ_k = [1, r_k]. Returns the four J_α, shape (n, 4, 3, 9): J_0 (at
    r = 0) and J_x, J_y, J_z (the change per metre along each axis), from
    one call of :func:`imuarray.fusion.model.accel_jacobian_motion`."""
    probes = np.concatenate([np.zeros((1, 3)), np.eye(3)])
    J = accel_jacobian_motion(w, probes)  # (n, 4, 3, 9)
    J[:, 1:] -= J[:, :1]
    return J


def information_from_weights(w, r, aw, Ta, Lam, *, jhat=None):
    """Fisher information of [s, w, dw], shape (n, 9, 9), from per-sample
    accel weights ``aw`` (n, K) (1/σ² of valid triads, 0 for masked), the
    positions ``r`` (K, 3) relative to the reference, accel gains ``Ta``
    (K, 3, 3) and the gyroscopes' information about ω, ``Lam`` (n, 3, 3).

    Eq. 1's Jacobian is affine in r_k: J_k = Σ_α ρ_kα J_α with
    ρ_k = [1, r_k] and J_α ∈ {J0, J1_x, J1_y, J1_z}, so
    Σ_k w_k J_kᵀ T_kᵀT_k J_k = Ĵᵀ Mom Ĵ, where Ĵ stacks the four J_α and
    Mom = Σ_k w_k (ρ_k ρ_kᵀ ⊗ T_kᵀT_k) needs one product over triads.
    ``jhat``: the four J_α from :func:`jacobian_basis`, if already at hand.
    """
    n = w.shape[0]
    K = r.shape[0]
    if jhat is None:
        jhat = jacobian_basis(w)
    Jhat = jhat.reshape(n, 12, 9)
    rho = np.concatenate([np.ones((K, 1)), r], axis=1)  # (K, 4)
    TT = np.einsum("kji,kjl->kil", Ta, Ta)  # (K, 3, 3)
    per_triad = np.einsum("ka,kb,kij->kaibj", rho, rho, TT).reshape(K, 144)
    if np.all(aw == aw[:1]):  # one weight pattern: one GEMM for all samples
        Mom0 = (aw[0] @ per_triad).reshape(12, 12)
        MJ = (Mom0 @ Jhat.transpose(1, 0, 2).reshape(12, -1)).reshape(12, n, 9).transpose(1, 0, 2)
    else:
        MJ = (aw @ per_triad).reshape(n, 12, 12) @ Jhat
    F = np.swapaxes(Jhat, -1, -2) @ MJ
    F[:, 3:6, 3:6] += Lam
    return F


def _inv_by_s_block(F):
    """Inverse of the (n, 9, 9) information by its s block: F = [[A, B],
    [Bᵀ, D]] with A (3 × 3) inverted in closed form and the Schur
    complement D − BᵀA⁻¹B (6 × 6) by LAPACK — about a third of the work of
    inverting 9 × 9 directly."""
    A, B, D = F[:, :3, :3], F[:, :3, 3:], F[:, 3:, 3:]
    Ai = inv3(A)
    AiB = Ai @ B  # (n, 3, 6)
    Si = np.linalg.inv(D - np.swapaxes(B, 1, 2) @ AiB)
    out = np.empty_like(F)
    X = AiB @ Si  # (n, 3, 6)
    out[:, 3:, 3:] = Si
    out[:, :3, 3:] = -X
    out[:, 3:, :3] = -np.swapaxes(X, 1, 2)
    out[:, :3, :3] = Ai + X @ np.swapaxes(AiB, 1, 2)
    return out


def _pattern_operators(r, a_ws, Ta, mask):
    """Projection operators for one pattern of valid accelerometers.

    Whitened readings ỹ_k = (y_k − b_k)/σ_k are modelled as
    ``L_k (s + Ω² r_k + [ω̇]x r_k)`` with ``L_k = T_k/σ_k``. Returns
    (PM, C, G, GM) such that the sufficient statistics are ``b = ỹ @ PM``
    (PM = P M̃, 3m × 6), ``C = M̃ᵀPM̃``, and ``[s, dw] = ỹ @ G.T − GM q``;
    None when the pattern's triads cannot determine s and ω̇.
    """
    idx = np.flatnonzero(mask)
    m = idx.size
    if m == 0:
        return None
    L = Ta[idx] * a_ws[idx, None, None]  # (m, 3, 3)
    H = np.zeros((m, 3, 6))
    H[:, :, 0:3] = L
    H[:, :, 3:6] = -L @ skew(r[idx])
    H = H.reshape(3 * m, 6)
    Mt = (L @ centripetal_basis(r[idx])).reshape(3 * m, 6)
    Q, R = np.linalg.qr(H)
    d = np.abs(np.diag(R))
    if d.min() <= 1e-9 * max(d.max(), 1e-300):
        return None  # s and ω̇ not determined by these triads
    PM = Mt - Q @ (Q.T @ Mt)
    C = Mt.T @ PM
    G = np.linalg.solve(R, Q.T)  # (6, 3m): least-squares solution operator
    GM = G @ Mt
    return PM, C, G, GM


def estimate_motion(accel, gyro, positions, *, accel_std, gyro_std,
                    accel_valid=None, gyro_valid=None, reference=0,
                    accel_gain=None, accel_bias=None, gyro_gain=None,
                    gyro_bias=None, w_init=None, max_iter=30, tol=1e-12):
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

    Returns
    -------
    Motion
        A sample needs at least one valid gyroscope (the accelerometers fix
        ω only up to its sign) and three non-collinear valid accelerometers;
        otherwise its outputs are NaN and ``determined`` is False.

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
    from imuarray.fusion._batched import CHUNK  # read at each call, not frozen at import

    if n > CHUNK:
        # in pieces: every step is per sample, so this changes nothing but
        # the size of the temporaries (bounded memory for long records)
        if w_init is not None:
            w_init = np.asarray(w_init, dtype=float)
            if w_init.shape != (n, 3):
                raise ValueError(f"w_init must have shape ({n}, 3); got {w_init.shape}")
        parts = [estimate_motion(accel[a:a + CHUNK], gyro[a:a + CHUNK], r,
                                 accel_std=accel_std, gyro_std=gyro_std,
                                 accel_valid=av[a:a + CHUNK], gyro_valid=gv[a:a + CHUNK],
                                 reference=reference, accel_gain=accel_gain,
                                 accel_bias=accel_bias, gyro_gain=gyro_gain, gyro_bias=gyro_bias,
                                 w_init=None if w_init is None else w_init[a:a + CHUNK],
                                 max_iter=max_iter, tol=tol)
                 for a in range(0, n, CHUNK)]
        return Motion(*(np.concatenate([getattr(p, f) for p in parts])
                        for f in ("s", "w", "dw", "cov", "converged", "determined")),
                      iterations=max(p.iterations for p in parts))
    a_ws = 1.0 / noise_std(accel_std, K, "accel_std")
    g_w = 1.0 / noise_std(gyro_std, G, "gyro_std") ** 2
    Ta = _gains(accel_gain, K, "accel_gain")
    Tg = _gains(gyro_gain, G, "gyro_gain")
    if accel_bias is not None:
        accel = accel - np.asarray(accel_bias, float)[None]
    if gyro_bias is not None:
        gyro = gyro - np.asarray(gyro_bias, float)[None]

    # Gyroscopes: Σ_j |T_j ω − g_j|²/σ_j² = (ω − ḡ)ᵀ Λ (ω − ḡ) + const.
    gw = gv * g_w  # (n, G)
    Lam = (gw @ np.einsum("gji,gjk->gik", Tg, Tg).reshape(G, 9)).reshape(n, 3, 3)
    gyro0 = np.where(gv[..., None], gyro, 0.0)
    if gyro_gain is not None:  # T_jᵀ g_j per triad
        gyro0 = (np.swapaxes(Tg, 1, 2)[None] @ gyro0[..., None])[..., 0]
    h = (gw[:, None, :] @ gyro0)[:, 0]  # Σ_j w_j T_jᵀ g_j
    determined = gv.any(axis=1)
    Lam_d = np.where(determined[:, None, None], Lam, np.eye(3))
    gbar = np.linalg.solve(Lam_d, h[..., None])[..., 0]

    # Accelerometers: sufficient statistics per pattern of valid triads.
    b = np.zeros((n, 6))
    C = np.zeros((n, 6, 6))
    sd_lin = np.zeros((n, 6))
    GM = np.zeros((n, 6, 6))
    patterns, inverse = mask_patterns(av)
    if len(patterns) > 1 or not patterns[0].all():
        accel = np.where(av[..., None], accel, 0.0)  # masked NaNs must not leak
    flat = accel.reshape(n, 3 * K)
    for p, mask in enumerate(patterns):
        ops = _pattern_operators(r, a_ws, Ta, mask)
        rows = slice(None) if len(patterns) == 1 else np.flatnonzero(inverse == p)
        if ops is None:
            determined[rows] = False
            continue
        PM, Cp, Gp, GMp = ops
        # Whitening and the pattern's triads folded into the operators:
        # zero rows for masked triads, so one product over all triads.
        sel = np.zeros((K, 3))
        sel[mask] = a_ws[mask, None]
        sel = sel.reshape(-1)
        PMf = np.zeros((3 * K, 6))
        Gf = np.zeros((3 * K, 6))
        PMf[sel > 0] = PM
        Gf[sel > 0] = Gp.T
        PMf *= sel[:, None]
        Gf *= sel[:, None]
        yr = flat if len(patterns) == 1 else flat[rows]
        b[rows] = yr @ PMf
        sd_lin[rows] = yr @ Gf
        C[rows] = Cp
        GM[rows] = GMp

    # Gauss–Newton on the concentrated cost, vectorised over samples.
    gbar_d = np.where(determined[:, None], gbar, 0.0)
    if w_init is None:
        w = gbar_d.copy()
    else:
        w = np.array(w_init, dtype=float, copy=True)
        if w.shape != (n, 3):
            raise ValueError(f"w_init must have shape ({n}, 3); got {w.shape}")
        w = np.where(determined[:, None] & np.isfinite(w), w, gbar_d)

    def cost(w_, C_, b_, Lam_, gbar_):
        q_ = quadratic_monomials(w_)[0]
        dev = w_ - gbar_
        Cq_ = (C_ @ q_[..., None])[..., 0]
        Ld = (Lam_ @ dev[..., None])[..., 0]
        return (q_ * (Cq_ - 2 * b_)).sum(axis=1) + (dev * Ld).sum(axis=1)

    J = cost(w, C, b, Lam_d, gbar_d)
    converged = ~determined
    it = 0
    for it in range(1, max_iter + 1):
        act = np.flatnonzero(~converged)
        if act.size == 0:
            it -= 1
            break
        wa, Ca, ba, La, ga, Ja = w[act], C[act], b[act], Lam_d[act], gbar_d[act], J[act]
        q, dq = quadratic_monomials(wa)
        CQ = Ca @ dq  # (n, 6, 3)
        resid = ba - (Ca @ q[..., None])[..., 0]
        dqT = np.swapaxes(dq, -1, -2)
        grad = (dqT @ resid[..., None])[..., 0] - (La @ (wa - ga)[..., None])[..., 0]
        Hm = dqT @ CQ + La
        step = solve3(Hm, grad)
        # Step halving keeps the cost from rising (Gauss–Newton can overshoot
        # far from the optimum, where the quadratic terms dominate).
        t = np.ones(act.size)
        for _ in range(40):
            Jn = cost(wa + t[:, None] * step, Ca, ba, La, ga)
            bad = Jn > Ja + 1e-13 * np.abs(Ja)
            if not bad.any():
                break
            t = np.where(bad, 0.5 * t, t)
        bad = Jn > Ja + 1e-13 * np.abs(Ja)
        t = np.where(bad, 0.0, t)
        delta = t[:, None] * step
        w[act] = wa + delta
        J[act] = np.where(bad, Ja, Jn)
        small = np.linalg.norm(delta, axis=1) <= tol * (1 + np.linalg.norm(wa, axis=1))
        converged[act[small]] = True

    q = quadratic_monomials(w)[0]
    sdw = sd_lin - (GM @ q[..., None])[..., 0]
    s, dw = sdw[:, 0:3], sdw[:, 3:6]

    F = information_from_weights(w, r, av * a_ws**2, Ta, Lam)
    cov = np.full((n, 9, 9), np.nan)
    if determined.any():
        Fd = F[determined]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            try:  # the covariance itself is the output here, so invert
                cd = _inv_by_s_block(Fd)
            except np.linalg.LinAlgError:
                cd = np.stack([np.full((9, 9), np.nan) if np.linalg.matrix_rank(f) < 9
                               else np.linalg.inv(f) for f in Fd])
        # Information that is (numerically) singular leaves a direction of
        # the motion undetermined: flag the sample instead of reporting it.
        diag = np.diagonal(cd, axis1=-2, axis2=-1)
        ok = (np.all(np.isfinite(cd), axis=(1, 2)) & np.all(diag > 0, axis=1)
              & np.all(diag * np.diagonal(Fd, axis1=-2, axis2=-1) < 1e10, axis=1))
        dmask = np.flatnonzero(determined)
        cov[dmask[ok]] = cd[ok]
        determined[dmask[~ok]] = False
    nanrows = ~determined
    w[nanrows] = s[nanrows] = dw[nanrows] = np.nan
    converged = converged & determined
    return Motion(s=s, w=w, dw=dw, cov=cov, converged=converged,
                  determined=determined, iterations=it)
