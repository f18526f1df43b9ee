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

from imuarray.fusion.model import (
    _as_positions,
    accel_jacobian_motion,
    centripetal_basis,
    quadratic_monomials,
    skew,
)

__all__ = ["Motion", "estimate_motion", "motion_information"]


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


def _per_triad(std, count, name):
    std = np.asarray(std, dtype=float)
    if std.ndim == 0:
        std = np.full(count, float(std))
    if std.shape != (count,):
        raise ValueError(
            f"{name} must be a scalar or have shape ({count},) (one σ per "
            f"triad); got shape {std.shape}")
    if not np.all(np.isfinite(std) & (std > 0)):
        raise ValueError(f"{name} must be positive and finite; got {std}")
    return std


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
                       gyro_valid=None, reference=0):
    """Fisher information of ``[s, w, dw]`` at every sample.

    The Cramér–Rao bound of the per-sample motion is its inverse; evaluated
    at the true ω it is the bound an unbiased estimator can reach.

    Parameters
    ----------
    w : array_like, shape (n, 3) — angular velocity, rad/s
    positions : array_like, shape (K, 3) — m, board frame
    accel_std : float or array_like, shape (K,) — m/s² per axis
    gyro_std : float or array_like, shape (G,) — rad/s per axis; ``G`` is
        taken from its length, or from ``gyro_valid``; a scalar with no mask
        means one gyroscope triad per accelerometer triad
    accel_valid : array_like, shape (n, K) bool, optional
    gyro_valid : array_like, shape (n, G) bool, optional
    reference : int, keyword-only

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
    r = _as_positions(positions, reference)
    r = r - r[reference]
    w = np.atleast_2d(np.asarray(w, dtype=float))
    n, K = w.shape[0], r.shape[0]
    gstd = np.asarray(gyro_std, dtype=float)
    G = gstd.shape[0] if gstd.ndim else (K if gyro_valid is None else np.shape(gyro_valid)[1])
    a_w = 1.0 / _per_triad(accel_std, K, "accel_std") ** 2
    g_w = 1.0 / _per_triad(gyro_std, G, "gyro_std") ** 2
    av = np.ones((n, K)) if accel_valid is None else np.asarray(accel_valid, float)
    gv = np.ones((n, G)) if gyro_valid is None else np.asarray(gyro_valid, float)
    return _information(w, r, av * a_w, gv @ g_w)


def _information(w, r, aw, lam):
    """Fisher information from per-sample accel weights aw (n, K) and the
    total gyro weight lam (n,). Eq. 1's Jacobian is affine in r_k,
    J_k = J0 + Σ_c r_kc J1_c, so the sum over triads needs only the weighted
    moments Σ w_k, Σ w_k r_k, Σ w_k r_k r_kᵀ of the valid triads."""
    n = w.shape[0]
    J0 = accel_jacobian_motion(w, np.zeros((1, 3)))[:, 0]  # (n, 3, 9)
    J1 = accel_jacobian_motion(w, np.eye(3)) - J0[:, None]  # (n, 3c, 3a, 9)
    W0 = aw.sum(axis=1)
    R1 = aw @ r  # (n, 3)
    S2 = (aw @ (r[:, :, None] * r[:, None, :]).reshape(-1, 9)).reshape(n, 3, 3)
    # Σ_k w_k J_kᵀ J_k = W0 J0ᵀJ0 + Σ_c R1_c (J0ᵀJ1_c + J1_cᵀJ0) + Σ_ce S2_ce J1_cᵀJ1_e
    X = J1.reshape(n, 9, 9)  # rows (c, a), columns i
    XT = np.swapaxes(X, -1, -2)
    J0T = np.swapaxes(J0, -1, -2)
    F = W0[:, None, None] * (J0T @ J0)
    R1J1 = (R1[:, None, :] @ J1.reshape(n, 3, 27)).reshape(n, 3, 9)  # Σ_c R1_c J1_c
    cross = J0T @ R1J1
    F += cross + np.swapaxes(cross, -1, -2)
    F += XT @ (S2 @ J1.reshape(n, 3, 27)).reshape(n, 9, 9)  # Σ_c J1_cᵀ Σ_e S2_ce J1_e
    F[:, 3:6, 3:6] += lam[:, None, None] * np.eye(3)
    return F


def _mask_patterns(mask):
    """Unique rows of a boolean mask (n, K) and each row's pattern index.

    Rows are packed into 64-bit words first: sorting a few integers per row
    is ~100 times faster than ``np.unique(mask, axis=0)``.
    """
    n, K = mask.shape
    if mask.all():
        return np.ones((1, K), bool), np.zeros(n, np.intp)
    packed = np.packbits(mask, axis=1)
    pad = (-packed.shape[1]) % 8
    words = np.pad(packed, ((0, 0), (0, pad))).view(np.uint64)
    if words.shape[1] == 1:
        keys, first, inverse = np.unique(words[:, 0], return_index=True, return_inverse=True)
    else:
        keys, first, inverse = np.unique(words, axis=0, return_index=True, return_inverse=True)
    return mask[first], inverse.reshape(-1)


def _pattern_operators(r, a_w_sqrt, mask):
    """Projection operators for one pattern of valid accelerometers.

    Returns (PM, C, G, GM, rank_ok): whitened readings ỹ (3m,) map to the
    sufficient statistics by ``b = ỹ @ PM`` (PM = P M̃, 3m × 6), C = M̃ᵀPM̃,
    and ``[s, dw] = ỹ @ G.T − q @ GM.T``.
    """
    idx = np.flatnonzero(mask)
    m = idx.size
    if m == 0:
        return None
    sw = a_w_sqrt[idx]  # (m,)
    H = np.zeros((m, 3, 6))
    H[:, :, 0:3] = np.eye(3)
    H[:, :, 3:6] = -skew(r[idx])
    H = (H * sw[:, None, None]).reshape(3 * m, 6)
    Mt = (centripetal_basis(r[idx]) * sw[:, None, None]).reshape(3 * m, 6)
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
                    max_iter=30, tol=1e-12):
    """Maximum-likelihood ``s, ω, ω̇`` at every sample, given the positions.

    Parameters
    ----------
    accel : array_like, shape (n, K, 3)
        Accelerometer readings, m/s², board frame (intrinsics removed).
    gyro : array_like, shape (n, G, 3)
        Gyroscope readings, rad/s, board frame (intrinsics removed).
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
    r = _as_positions(positions, reference)
    r = r - r[reference]
    K = r.shape[0]
    accel, gyro, av, gv = _check_readings(accel, gyro, K, accel_valid, gyro_valid)
    n, G = accel.shape[0], gyro.shape[1]
    a_std = _per_triad(accel_std, K, "accel_std")
    g_std = _per_triad(gyro_std, G, "gyro_std")
    a_ws = 1.0 / a_std
    g_w = 1.0 / g_std**2

    # Gyroscopes: total weight and weighted mean per sample.
    gw = gv * g_w  # (n, G)
    lam = gw.sum(axis=1)
    gyro0 = np.where(gv[..., None], gyro, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        gbar = np.einsum("ng,ngi->ni", gw, gyro0) / lam[:, None]

    # Accelerometers: sufficient statistics per pattern of valid triads.
    b = np.zeros((n, 6))
    C = np.zeros((n, 6, 6))
    sd_lin = np.zeros((n, 6))
    GM = np.zeros((n, 6, 6))
    determined = lam > 0
    patterns, inverse = _mask_patterns(av)
    if len(patterns) > 1 or not patterns[0].all():
        accel = np.where(av[..., None], accel, 0.0)  # masked NaNs must not leak
    flat = accel.reshape(n, 3 * K)
    for p, mask in enumerate(patterns):
        ops = _pattern_operators(r, a_ws, mask)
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
    w = np.where(determined[:, None], gbar, 0.0)
    lam_d = np.where(determined, lam, 1.0)
    gbar_d = np.where(determined[:, None], gbar, 0.0)

    def cost(w_, C_, b_, lam_, gbar_):
        q_ = quadratic_monomials(w_)[0]
        dev = w_ - gbar_
        Cq_ = (C_ @ q_[..., None])[..., 0]
        return ((q_ * (Cq_ - 2 * b_)).sum(axis=1) + lam_ * (dev * dev).sum(axis=1))

    J = cost(w, C, b, lam_d, gbar_d)
    converged = ~determined
    it = 0
    eye3 = np.eye(3)
    for it in range(1, max_iter + 1):
        act = np.flatnonzero(~converged)
        if act.size == 0:
            it -= 1
            break
        wa, Ca, ba, la, ga, Ja = w[act], C[act], b[act], lam_d[act], gbar_d[act], J[act]
        q, dq = quadratic_monomials(wa)
        CQ = Ca @ dq  # (n, 6, 3)
        resid = ba - (Ca @ q[..., None])[..., 0]
        dqT = np.swapaxes(dq, -1, -2)
        grad = (dqT @ resid[..., None])[..., 0] - la[:, None] * (wa - ga)
        Hm = dqT @ CQ + la[:, None, None] * eye3
        step = np.linalg.solve(Hm, grad[..., None])[..., 0]
        # Step halving keeps the cost from rising (Gauss–Newton can overshoot
        # far from the optimum, where the quadratic terms dominate).
        t = np.ones(act.size)
        for _ in range(40):
            Jn = cost(wa + t[:, None] * step, Ca, ba, la, ga)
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

    F = _information(w, r, av * a_ws**2, lam)
    cov = np.full((n, 9, 9), np.nan)
    if determined.any():
        Fd = F[determined]
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            cd = np.linalg.solve(Fd, np.broadcast_to(np.eye(9), Fd.shape))
        # Information that is (numerically) singular leaves a direction of
        # the motion undetermined: flag the sample instead of reporting it.
        diag = np.diagonal(cd, axis1=-2, axis2=-1)
        ok = np.all(np.isfinite(cd), axis=(1, 2)) & np.all(diag > 0, axis=1) & \
            np.all(diag * np.diagonal(Fd, axis1=-2, axis2=-1) < 1e10, axis=1)
        dmask = np.flatnonzero(determined)
        cov[dmask[ok]] = cd[ok]
        determined[dmask[~ok]] = False
    nanrows = ~determined
    w[nanrows] = s[nanrows] = dw[nanrows] = np.nan
    converged = converged & determined
    return Motion(s=s, w=w, dw=dw, cov=cov, converged=converged,
                  determined=determined, iterations=it)
