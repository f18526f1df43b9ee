"""Per-sample motion when every chip reads at its own instant (first order
in the read-out age).

The model is :func:`imuarray.fusion.model.accel_timed` and
:func:`imuarray.fusion.model.gyro_timed`: per sample the unknowns are
``z = [s, ω, ω̇, ṡ, ω̇_g]`` (15 numbers; ``ṡ`` the rate of the specific
force, ``ω̇_g`` the angular acceleration at the gyroscopes' instant), and per
sample and chip a remainder ``ε_k`` of the read-out age with a Gaussian prior
(σ ``remainder_std``)::

    accel_k = T_k (s − τ'_k ṡ + (C − τ'_k D) r_k) + b_k
    gyro_k  = T_k (ω + (c − τ'_k) ω̇_g) + b_k,        τ'_k = τ_k + ε_k

with ``C = [ω]×² + [ω̇]×`` (so ``C r = ω×(ω×r) + ω̇×r``) and
``D = ω ω̇ᵀ + ω̇ ωᵀ − 2 (ω·ω̇) I`` (so ``D r = J_ω(ω, r) ω̇``, the rate of the
centripetal term). :func:`timed_motion` minimises the whitened residuals and
the prior by block coordinate descent (Gauss–Newton in ``z`` with ``ε``
fixed, then ``ε`` in closed form), so the cost never rises.

How it is fast: every chip's prediction is ``u_k = Ū ρ_k`` with the
per-sample matrix ``Ū = [s, C, −ṡ, −D]`` (3 × 8) and the per-chip vector
``ρ_k = [1, r_k, τ'_k, τ'_k r_k]``. The whitened predictions of all chips
are therefore a few matrix products of ``Ū`` with operators fixed by the
positions and gains, and the Gauss–Newton matrix over the chips is
``Gᵀ 𝕄 G`` with ``G = dŪ/dz`` and ``𝕄 = Σ_k ρ_k ρ_kᵀ ⊗ T_kᵀT_k/σ_k²``,
whose blocks are products of the (n, K) ages and their squares with
constants: the cost per sample of the normal equations does not grow with
the number of chips.

With numba the descent runs as one compiled loop over the samples
(:mod:`imuarray.fusion._timed_kernels`: the same iterates, without the
(n, 6K) temporaries); this module's numpy solve is its reference and the
path without numba or with ``NUMBA_DISABLE_JIT=1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.fusion._batched import CHUNK
from imuarray.fusion.model import skew

__all__ = ["TimedMotion", "TimedOperators", "timed_operators", "timed_motion",
           "timed_residuals", "timed_information", "with_timing", "remainder", "N_TIMED",
           "MOTION_TOL"]

#: Unknowns per sample: ``[s, ω, ω̇, ṡ, ω̇_g]``.
N_TIMED = 15

#: The ``tol`` of :func:`timed_motion` that :func:`with_timing` (and so
#: ``estimate_motion`` with read-out timing) passes, in units of σ.
MOTION_TOL = 1e-3


@dataclass(frozen=True)
class TimedOperators:
    """What :func:`timed_motion` needs of the array, fixed by its positions,
    gains, biases and noise (build it with :func:`timed_operators`).

    Attributes
    ----------
    Qs : ndarray, shape (3, 3K) — ``x @ Qs`` = every chip's whitened ``L_k x``,
        ``L_k = T_k / σ_k`` (accelerometers)
    Qc : ndarray, shape (9, 3K) — ``vec(C) @ Qc`` = every chip's ``L_k C r_k``
    Qg : ndarray, shape (3, 3K) — ``x @ Qg`` = every gyroscope's ``T_k x / σ_k``
    R0 : ndarray, shape (3K, 12) — ``e @ R0`` = ``[Σ_k ρ0_ka L_kᵀ e_k]_a``,
        ``ρ0_k = [1, r_k]``
    F : ndarray, shape (K, 144) — ``ρ0_k ρ0_kᵀ ⊗ L_kᵀL_k`` per chip
    Fg : ndarray, shape (K, 9) — ``T_kᵀT_k / σ_k²`` per gyroscope
    onehot : ndarray, shape (6K, K) — the chip of every residual row
    """

    Qs: np.ndarray
    Qc: np.ndarray
    Qg: np.ndarray
    R0: np.ndarray
    F: np.ndarray
    Fg: np.ndarray
    onehot: np.ndarray


def timed_operators(positions, accel_gain, accel_std, gyro_gain, gyro_std):
    """:class:`TimedOperators` of an array with one gyroscope per chip.

    Parameters
    ----------
    positions : array_like, shape (K, 3) — m, relative to the reference
    accel_gain, gyro_gain : array_like, shape (K, 3, 3)
    accel_std, gyro_std : array_like, shape (K,) — m/s², rad/s per axis

    Returns
    -------
    TimedOperators
    """
    r = np.asarray(positions, float)
    K = r.shape[0]
    La = np.asarray(accel_gain, float) / np.asarray(accel_std, float)[:, None, None]
    Lg = np.asarray(gyro_gain, float) / np.asarray(gyro_std, float)[:, None, None]
    Qs = La.transpose(2, 0, 1).reshape(3, 3 * K)  # [i, (k, m)] = L_k[m, i]
    Qc = np.einsum("kmi,kj->ijkm", La, r).reshape(9, 3 * K)
    Qg = Lg.transpose(2, 0, 1).reshape(3, 3 * K)
    rho0 = np.concatenate([np.ones((K, 1)), r], axis=1)  # (K, 4)
    R0 = np.einsum("ka,kmi->kmai", rho0, La).reshape(3 * K, 12)
    W = np.einsum("kmi,kmj->kij", La, La)
    F = np.einsum("ka,kb,kij->kaibj", rho0, rho0, W).reshape(K, 144)
    Fg = np.einsum("kmi,kmj->kij", Lg, Lg).reshape(K, 9)
    chip = np.repeat(np.tile(np.arange(K), 2), 3)
    onehot = (chip[:, None] == np.arange(K)[None]).astype(float)
    return TimedOperators(Qs, Qc, Qg, R0, F, Fg, onehot)


@dataclass(frozen=True)
class TimedMotion:
    """Result of :func:`timed_motion`.

    Attributes
    ----------
    z : ndarray, shape (n, 15) — ``[s, ω, ω̇, ṡ, ω̇_g]`` per sample, SI
    eps : ndarray, shape (n, K) — remainder of the read-out age, s (on the
        wrap branch it was fitted on: ``τ + ε`` is the fitted age)
    cost : float — whitened squared residuals plus the remainder prior
    """

    z: np.ndarray
    eps: np.ndarray
    cost: float


def remainder(eps, period):
    """ε without its wrap branch (a whole number of periods), s."""
    return eps - period * np.round(eps / period)


def _e_basis(v, j):
    """``E(v, e_j) = v e_jᵀ + v_j I − 2 e_j vᵀ`` (n, 3, 3): the derivative of
    ``ω×(ω×r)`` in ω at ``ω = v``, for ``r = e_j``."""
    E = np.zeros((v.shape[0], 3, 3))
    E[:, :, j] = v
    E += v[:, j, None, None] * np.eye(3)
    E[:, j, :] -= 2.0 * v
    return E


def _cd(z):
    """``vec(C)`` and ``vec(D)`` (n, 9) of every sample (row-major)."""
    w, dw = z[:, 3:6], z[:, 6:9]
    ww = np.einsum("ni,nj->nij", w, w)
    C = ww - (w * w).sum(1)[:, None, None] * np.eye(3) + skew(dw)
    D = (np.einsum("ni,nj->nij", w, dw) + np.einsum("ni,nj->nij", dw, w)
         - 2.0 * (w * dw).sum(1)[:, None, None] * np.eye(3))
    n = z.shape[0]
    return C.reshape(n, 9), D.reshape(n, 9)


class _Piece:
    """One piece of samples: whitened readings, masks, and the products of
    the motion with the operators (see :func:`timed_residuals`)."""

    def __init__(self, ops, ya, yg, va, vg):
        self.ops = ops
        self.ya, self.yg = ya, yg  # (n, 3K) whitened readings, bias removed, masked
        self.va, self.vg = va, vg  # (n, K) float masks
        self.va3 = np.repeat(va, 3, axis=1)
        self.vg3 = np.repeat(vg, 3, axis=1)

    def residuals(self, z, tau, lag, *, jac):
        """Whitened residuals ``(n, 6K)`` ``[accel chips, gyro chips]`` and,
        with ``jac``, ``d(model)/dτ'`` and ``d(model)/dc`` (n, 6K), and the
        per-sample products kept for the Gauss–Newton matrix."""
        o = self.ops
        Cv, Dv = _cd(z)
        s, sd, dwg, w = z[:, 0:3], z[:, 9:12], z[:, 12:15], z[:, 3:6]
        p = s @ o.Qs + Cv @ o.Qc  # L_k (s + C r_k)
        v = sd @ o.Qs + Dv @ o.Qc  # L_k (ṡ + D r_k)
        tau3 = np.repeat(tau, 3, axis=1)
        gdw = dwg @ o.Qg  # L_gk ω̇_g
        ra = self.va3 * (self.ya - p + tau3 * v)
        rg = self.vg3 * (self.yg - w @ o.Qg - (lag - tau3) * gdw)
        res = np.concatenate([ra, rg], axis=1)
        if not jac:
            return res, None, None
        Dt = np.concatenate([-self.va3 * v, -self.vg3 * gdw], axis=1)
        Dc = np.concatenate([np.zeros_like(ra), self.vg3 * gdw], axis=1)
        return res, Dt, Dc

    def normal(self, z, tau, lag, res):
        """Gauss–Newton matrix (n, 15, 15) and ``Aᵀ r`` (n, 15) at ``z``.

        ``G = dŪ/d[s, ω, ω̇, ṡ]`` is sparse: ``s`` and ``ṡ`` enter only their
        own columns of ``Ū``, ``Ω = [ω, ω̇]`` only ``C`` (``Gc``) and ``D``
        (``Gd``). The blocks of ``Gᵀ 𝕄 G`` follow from those of
        ``M_p = Σ_k v_k τ_k^p ρ0_k ρ0_kᵀ ⊗ W_k`` (p = 0, 1, 2; rows and
        columns ``[1 | r]`` × the 3 axes): ``ss`` (3 × 3), ``sR`` (3 × 9),
        ``RR`` (9 × 9)."""
        o = self.ops
        n, K = tau.shape
        w, dw = z[:, 3:6], z[:, 6:9]
        Gc = np.empty((n, 3, 3, 6))  # rows (j, i): d(C e_j)_i / d[ω, ω̇]
        Gd = np.empty((n, 3, 3, 6))  # d(D e_j)_i / d[ω, ω̇]
        for j in range(3):
            Ew = _e_basis(w, j)
            Gc[:, j, :, 0:3] = Ew
            Gc[:, j, :, 3:6] = -skew(np.eye(3)[j])
            Gd[:, j, :, 0:3] = _e_basis(dw, j)
            Gd[:, j, :, 3:6] = Ew
        Gc, Gd = Gc.reshape(n, 9, 6), Gd.reshape(n, 9, 6)
        va = self.va
        M0, M1, M2 = (((va * tau ** p) @ o.F).reshape(n, 12, 12) for p in (0, 1, 2))
        H = np.zeros((n, N_TIMED, N_TIMED))
        # rows of Ū's columns: [s | C] weigh with M0 (and M1 against [−ṡ | −D])
        H[:, 0:3, 0:3] = M0[:, 0:3, 0:3]
        H[:, 0:3, 9:12] = -M1[:, 0:3, 0:3]
        H[:, 9:12, 0:3] = -M1[:, 0:3, 0:3]
        H[:, 9:12, 9:12] = M2[:, 0:3, 0:3]
        sO = M0[:, 0:3, 3:] @ Gc - M1[:, 0:3, 3:] @ Gd
        dO = -(M1[:, 0:3, 3:] @ Gc - M2[:, 0:3, 3:] @ Gd)
        P0 = M0[:, 3:, 3:] @ Gc - M1[:, 3:, 3:] @ Gd
        P1 = M1[:, 3:, 3:] @ Gc - M2[:, 3:, 3:] @ Gd
        OO = np.swapaxes(Gc, 1, 2) @ P0 - np.swapaxes(Gd, 1, 2) @ P1
        H[:, 0:3, 3:9] = sO
        H[:, 3:9, 0:3] = np.swapaxes(sO, 1, 2)
        H[:, 9:12, 3:9] = dO
        H[:, 3:9, 9:12] = np.swapaxes(dO, 1, 2)
        H[:, 3:9, 3:9] = OO
        # gyroscopes: [ω, ω̇_g] with weights 1 and γ = c − τ
        gam = self.vg * (lag - tau)
        L0 = (self.vg @ o.Fg).reshape(n, 3, 3)
        L1 = (gam @ o.Fg).reshape(n, 3, 3)
        L2 = ((gam * (lag - tau)) @ o.Fg).reshape(n, 3, 3)
        H[:, 3:6, 3:6] += L0
        H[:, 3:6, 12:15] = L1
        H[:, 12:15, 3:6] = L1
        H[:, 12:15, 12:15] = L2
        # Aᵀ r: accelerometers Σ_a G_aᵀ Σ_k ρ_ka L_kᵀ r_k, gyroscopes likewise
        ra, rg = res[:, :3 * K], res[:, 3 * K:]
        B0 = ra @ o.R0  # (n, 12): [Σ L_kᵀ r_k, Σ r_ka L_kᵀ r_k]
        B1 = (np.repeat(tau, 3, axis=1) * ra) @ o.R0  # the same weighted by τ_k
        g = np.empty((n, N_TIMED))
        g[:, 0:3] = B0[:, 0:3]
        g[:, 9:12] = -B1[:, 0:3]
        g[:, 3:9] = (np.einsum("nri,nr->ni", Gc, B0[:, 3:])
                     - np.einsum("nri,nr->ni", Gd, B1[:, 3:]))
        QgT = o.Qg.T
        g[:, 3:6] += rg @ QgT
        g[:, 12:15] = (np.repeat(lag - tau, 3, axis=1) * rg) @ QgT
        return H, g


def _branch_eps(srr, sdr, sdd, saw, remainder_std, period):
    """Per sample and chip: the least cost over ε and the wrap branch, and
    that ε. Near a wrap the age may be on either side of it (a reading taken
    just before or just after the register update): each of the branches
    τ − P, τ, τ + P there gets its own ε, the cheapest wins."""
    den = sdd + 1.0 / remainder_std ** 2
    best_cost, best_eps = None, None
    for b in (0.0, period, -period):
        num = sdr - b * sdd
        cost_b = srr - 2 * b * sdr + b * b * sdd - num ** 2 / den
        if b > 0:
            cost_b = np.where(saw < 0.25 * period, cost_b, np.inf)
        elif b < 0:
            cost_b = np.where(saw > 0.75 * period, cost_b, np.inf)
        e_b = b + num / den
        if best_cost is None:
            best_cost, best_eps = cost_b, e_b
        else:
            take = cost_b < best_cost
            best_cost = np.where(take, cost_b, best_cost)
            best_eps = np.where(take, e_b, best_eps)
    return best_cost, best_eps


def _piece_of(ops, accel, gyro, accel_valid, gyro_valid, accel_bias, gyro_bias, accel_std,
              gyro_std):
    n, K, _ = accel.shape
    va = np.asarray(accel_valid, bool)
    vg = np.asarray(gyro_valid, bool)
    ya = np.where(va[..., None], (accel - accel_bias[None]) / accel_std[None, :, None], 0.0)
    yg = np.where(vg[..., None], (gyro - gyro_bias[None]) / gyro_std[None, :, None], 0.0)
    return _Piece(ops, ya.reshape(n, 3 * K), yg.reshape(n, 3 * K), va.astype(float),
                  vg.astype(float))


def _pieces(n):
    return [slice(a, min(a + CHUNK, n)) for a in range(0, max(n, 1), CHUNK)]


def timed_residuals(accel, gyro, *, ops, accel_valid, gyro_valid, accel_bias, gyro_bias,
                    accel_std, gyro_std, z, delay, lag, jac=True):
    """Whitened residuals of the timed model and their derivatives in the
    age and the lag.

    Parameters
    ----------
    accel, gyro : ndarray, shape (n, K, 3) — raw readings, m/s², rad/s
    ops : TimedOperators
    accel_valid, gyro_valid : ndarray, shape (n, K) bool
    accel_bias, gyro_bias : ndarray, shape (K, 3)
    accel_std, gyro_std : ndarray, shape (K,)
    z : ndarray, shape (n, 15) — ``[s, ω, ω̇, ṡ, ω̇_g]``
    delay : ndarray, shape (n, K) — read-out age ``τ'`` of every chip, s
    lag : float — accelerometer lag behind the gyroscopes ``c``, s
    jac : bool

    Returns
    -------
    res : ndarray, shape (n, 6K) — ``(y − model)/σ`` for the accelerometers
        (chip-major, 3 axes each) then the gyroscopes; 0 where masked
    d_delay, d_lag : ndarray, shape (n, 6K) or None — ``d(model)/dτ'_k``
        (each chip's own rows) and ``d(model)/dc``, whitened
    """
    n = accel.shape[0]
    out = []
    for sl in _pieces(n):
        pc = _piece_of(ops, accel[sl], gyro[sl], accel_valid[sl], gyro_valid[sl], accel_bias,
                       gyro_bias, accel_std, gyro_std)
        out.append(pc.residuals(z[sl], delay[sl], lag, jac=jac))
    res = np.concatenate([o[0] for o in out])
    if not jac:
        return res, None, None
    return res, np.concatenate([o[1] for o in out]), np.concatenate([o[2] for o in out])


def timed_motion(accel, gyro, *, ops, accel_valid, gyro_valid, accel_bias, gyro_bias,
                 accel_std, gyro_std, z, eps, sawtooth, lag, remainder_std, period,
                 iterations=4, gauss_newton_steps=2, workers=1, tol=None):
    """Per-sample unknowns of the timed model by block coordinate descent.

    Each of ``iterations`` rounds takes ``gauss_newton_steps`` Gauss–Newton
    steps in ``z`` with ``ε`` fixed, then ``ε`` in closed form (the model is
    linear in it; the cheapest of the wrap branches τ − P, τ, τ + P near a
    wrap). The samples are independent: with numba the work is one compiled
    loop over them (:mod:`imuarray.fusion._timed_kernels`), without it (or
    with ``NUMBA_DISABLE_JIT=1``) numpy in pieces of
    :data:`imuarray.fusion._batched.CHUNK` samples; both compute the same
    iterates. With ``workers`` > 1 the compiled loop runs on that many of
    numba's threads (at most its ``NUMBA_NUM_THREADS``), each on whole
    blocks of samples: the same iterates, to the rounding of a sum the
    compiler may order differently in the threaded loop (within 1e-15 of
    each column's largest value at 32 + 32 triads × 100,000 samples); the
    default, one, leaves the threads to the caller (the calibrators run
    several solves at once on their own worker threads).

    With a ``tol`` the compiled loop leaves out steps that would move the
    result by far less than ``tol`` σ (σ of each unknown given the others,
    from the Gauss–Newton information), deciding for each block of
    :data:`imuarray.fusion._timed_steps.LANES` samples at once: a step
    whose size ``√(dzᵀ H dz)`` (``H`` the information; it bounds
    ``|dz_i|/σ_i`` for every unknown) is below ``tol`` in every sample of
    the block ends its round's steps (the next Gauss–Newton step is smaller
    still, about the square of it in units of σ); with the ages as given
    (``remainder_std=None``) the rounds are one Gauss–Newton descent, which
    then ends. The numpy solve ignores ``tol`` and takes every step (the
    reference).
    With ``tol`` = :data:`MOTION_TOL` (1e-3) the unknowns of
    ``benchmarks/bench_timed_motion.py`` stay within 2e-8 σ of those
    without it with the ages as given (3 steps instead of 8); with the
    remainder no step there falls below it.

    Parameters
    ----------
    accel, gyro : ndarray, shape (n, K, 3) — raw readings, m/s², rad/s
    ops : TimedOperators — of the positions, gains and noise
    accel_valid, gyro_valid : ndarray, shape (n, K) bool
    accel_bias, gyro_bias : ndarray, shape (K, 3)
    accel_std, gyro_std : ndarray, shape (K,) — per axis
    z : ndarray, shape (n, 15) — start ``[s, ω, ω̇, ṡ, ω̇_g]`` (finite)
    eps : ndarray, shape (n, K) — start of the remainder, s
    sawtooth : ndarray, shape (n, K) — modelled read-out age τ, s
    lag : float — ``c``, s
    remainder_std : float or None — prior σ of ε, s; None: ε stays as given
    period : float — register update period ``P``, s
    iterations, gauss_newton_steps : int
    workers : int — threads of the compiled loop
    tol : float or None — allowance in units of σ (above); None: every
        round takes ``gauss_newton_steps`` full steps

    Returns
    -------
    TimedMotion — the cost never rises from the start
    """
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive whole number of threads; got {workers!r}")
    if tol is not None and not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a non-negative number of σ or None; got {tol!r}")
    kern = _compiled()
    args = dict(ops=ops, accel_valid=accel_valid, gyro_valid=gyro_valid, accel_bias=accel_bias,
                gyro_bias=gyro_bias, accel_std=accel_std, gyro_std=gyro_std, z=z, eps=eps,
                sawtooth=sawtooth, lag=lag, remainder_std=remainder_std, period=period,
                iterations=iterations, gauss_newton_steps=gauss_newton_steps)
    if kern is None:
        return _descent_numpy(accel, gyro, **args)
    return _descent_compiled(accel, gyro, workers=int(workers), stop_tol=tol,
                             **args)


def _compiled():
    """The compiled loop of the solve (:mod:`imuarray.fusion._timed_kernels`,
    compiled on first use and cached), or None where numba is not installed
    or ``NUMBA_DISABLE_JIT`` is set: then the numpy solve runs. Imported on
    first use, so that importing the library stays fast."""
    try:
        from numba import config  # lazy
    except ImportError:
        return None
    if config.DISABLE_JIT:
        return None
    from imuarray.fusion import _timed_kernels  # lazy

    return _timed_kernels


def _descent_compiled(accel, gyro, *, ops, accel_valid, gyro_valid, accel_bias, gyro_bias,
                      accel_std, gyro_std, z, eps, sawtooth, lag, remainder_std, period,
                      iterations, gauss_newton_steps, workers=1, stop_tol=None):
    """:func:`timed_motion` by the compiled per-sample loop, on ``workers``
    threads; ``stop_tol`` (σ, or None: never): the step size that ends a
    round's steps (``tol`` in :func:`timed_motion`)."""
    from imuarray.fusion import _timed_kernels as kern  # lazy

    n, K = np.shape(eps)
    La = ops.Qs.reshape(3, K, 3).transpose(1, 2, 0)  # L_k[m, i] = Qs[i, (k, m)]
    Lg = ops.Qg.reshape(3, K, 3).transpose(1, 2, 0)
    # r_ka from R0[(k, m), (a, i)] = ρ0_ka L_k[m, i]
    R0 = ops.R0.reshape(K, 3, 4, 3)
    r = np.einsum("kmai,kmi->ka", R0[:, :, 1:], La) / (La ** 2).sum(axis=(1, 2))[:, None]

    def arr(x, dtype=float):
        return np.ascontiguousarray(x, dtype=dtype)

    z_out, eps_out, cost = np.empty((n, N_TIMED)), np.empty((n, K)), np.empty(n)
    inv_var = -1.0 if remainder_std is None else 1.0 / float(remainder_std) ** 2
    args = (arr(accel), arr(gyro), arr(accel_valid, bool), arr(gyro_valid, bool),
            arr(accel_bias), arr(gyro_bias), arr(accel_std), arr(gyro_std), arr(La), arr(Lg),
            arr(r), arr(ops.F), arr(ops.Fg), arr(z), arr(eps), arr(sawtooth), float(lag),
            inv_var, float(period), int(iterations), int(gauss_newton_steps),
            -1.0 if stop_tol is None else float(stop_tol), z_out, eps_out, cost)
    if workers == 1:
        kern.timed_descent(*args)
    else:
        from numba import config, get_num_threads, set_num_threads  # lazy

        before = get_num_threads()
        set_num_threads(min(workers, config.NUMBA_NUM_THREADS))
        try:
            # a few pieces a thread, so that one slow thread does not hold the rest
            kern.timed_descent_threads(4 * workers, *args)
        finally:
            set_num_threads(before)
    return TimedMotion(z_out, eps_out, float(cost.sum()))


def _descent_numpy(accel, gyro, *, ops, accel_valid, gyro_valid, accel_bias, gyro_bias,
                   accel_std, gyro_std, z, eps, sawtooth, lag, remainder_std, period,
                   iterations, gauss_newton_steps):
    """:func:`timed_motion` in numpy, piece by piece: the reference the
    compiled loop is held to."""
    n, K = eps.shape
    zs, es, cost = [], [], 0.0
    for sl in _pieces(n):
        pc = _piece_of(ops, accel[sl], gyro[sl], accel_valid[sl], gyro_valid[sl], accel_bias,
                       gyro_bias, accel_std, gyro_std)
        zz, ee, cc = _timed_piece(pc, z[sl], eps[sl], sawtooth[sl], lag, remainder_std,
                                  period, iterations, gauss_newton_steps)
        zs.append(zz)
        es.append(ee)
        cost += cc
    return TimedMotion(np.concatenate(zs), np.concatenate(es), float(cost))


def _timed_piece(pc, z, eps, saw, lag, remainder_std, period, iterations, steps):
    onehot = pc.ops.onehot
    reg = np.eye(N_TIMED)[None]
    for _ in range(iterations):
        for _ in range(steps):
            tau = saw + eps
            r, _, _ = pc.residuals(z, tau, lag, jac=False)
            H, g = pc.normal(z, tau, lag, r)
            H += reg * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :] + 1e-300)
            z = z + np.linalg.solve(H, g[..., None])[..., 0]
        if remainder_std is None:
            continue  # the ages as given
        r, Dt, _ = pc.residuals(z, saw + eps, lag, jac=True)
        r0 = r + Dt * (eps @ onehot.T)  # residual at ε = 0 (no branch)
        srr, sdr, sdd = (r0 * r0) @ onehot, (Dt * r0) @ onehot, (Dt * Dt) @ onehot
        _, eps = _branch_eps(srr, sdr, sdd, saw, remainder_std, period)
    r, _, _ = pc.residuals(z, saw + eps, lag, jac=False)
    prior = 0.0 if remainder_std is None else ((remainder(eps, period) / remainder_std) ** 2).sum()
    return z, eps, float((r ** 2).sum() + prior)


def timed_information(accel, gyro, *, ops, accel_valid, gyro_valid, accel_bias, gyro_bias,
                      accel_std, gyro_std, z, delay, lag):
    """Gauss–Newton information of ``z = [s, ω, ω̇, ṡ, ω̇_g]`` at every sample,
    shape (n, 15, 15), given the ages ``delay`` (n, K), s (arguments as in
    :func:`timed_motion`)."""
    n = accel.shape[0]
    out = np.empty((n, N_TIMED, N_TIMED))
    for sl in _pieces(n):
        pc = _piece_of(ops, accel[sl], gyro[sl], accel_valid[sl], gyro_valid[sl], accel_bias,
                       gyro_bias, accel_std, gyro_std)
        r, _, _ = pc.residuals(z[sl], delay[sl], lag, jac=False)
        out[sl] = pc.normal(z[sl], delay[sl], lag, r)[0]
    return out


def with_timing(plain, accel, gyro, positions, *, accel_valid, gyro_valid, accel_gain,
                accel_bias, gyro_gain, gyro_bias, accel_std, gyro_std, delay, lag,
                remainder_std, period, iterations, workers=1):
    """The motion of :func:`imuarray.fusion.motion.estimate_motion` with
    read-out timing: the timed model's ``z`` started from the motion
    ``plain`` without timing (``ṡ = 0``, ``ω̇_g = ω̇``, ``ε = 0``) on its
    determined samples. Arguments checked by the caller; biases may be None.
    Returns a :class:`imuarray.fusion.motion.Motion` with ``sdot``,
    ``dw_gyro`` and ``delay`` set, ``cov`` that of ``[s, ω, ω̇]`` (given the
    fitted ages) assembled at the first read. ``workers``: threads of the
    compiled loop (:func:`timed_motion`, with ``tol`` =
    :data:`MOTION_TOL`)."""
    from imuarray.fusion.motion import Motion

    n, K = accel.shape[:2]
    if gyro.shape[1] != K:
        raise ValueError(f"read-out timing needs one gyroscope per accelerometer (a chip "
                         f"each); got {K} accelerometer and {gyro.shape[1]} gyroscope triads")
    tau = np.asarray(delay, dtype=float)
    if tau.shape != (n, K) or not np.all(np.isfinite(tau)):
        raise ValueError(f"delay must be finite read-out ages of shape ({n}, {K}) in seconds; "
                         f"got shape {tau.shape}")
    if remainder_std is not None and not remainder_std > 0:
        raise ValueError(f"remainder_std must be a positive number of seconds or None; "
                         f"got {remainder_std!r}")
    # the determined samples: views where that is every sample (the solve
    # itself reads no masked reading, so the arrays need no copy)
    d = slice(None) if np.all(plain.determined) else np.flatnonzero(plain.determined)
    ba = np.zeros((K, 3)) if accel_bias is None else accel_bias
    bg = np.zeros((K, 3)) if gyro_bias is None else gyro_bias
    args = dict(ops=timed_operators(positions, accel_gain, accel_std, gyro_gain, gyro_std),
                accel_valid=accel_valid[d], gyro_valid=gyro_valid[d], accel_bias=ba,
                gyro_bias=bg, accel_std=accel_std, gyro_std=gyro_std)
    ya, yg = accel[d], gyro[d]
    s, w, dw = plain.s[d], plain.w[d], plain.dw[d]
    z0 = np.concatenate([s, w, dw, np.zeros_like(s), dw], axis=1)
    out = timed_motion(ya, yg, z=z0, eps=np.zeros((s.shape[0], K)), sawtooth=tau[d],
                       lag=float(lag), remainder_std=remainder_std, period=float(period),
                       iterations=int(iterations), workers=workers, tol=MOTION_TOL, **args)
    z = np.full((n, N_TIMED), np.nan)
    z[d] = out.z
    age = np.full((n, K), np.nan)
    age[d] = tau[d] + out.eps

    def cov():
        c = np.full((n, 9, 9), np.nan)
        H = timed_information(ya, yg, z=out.z, delay=age[d], lag=float(lag), **args)
        # ṡ and ω̇_g are not determined where the ages and the lag vanish:
        # the solver's regularisation keeps those blocks apart
        H += np.eye(N_TIMED)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :]
                                      + 1e-300)
        c[d] = np.linalg.solve(H, np.broadcast_to(np.eye(N_TIMED), H.shape))[:, :9, :9]
        return c

    return Motion(s=z[:, 0:3], w=z[:, 3:6], dw=z[:, 6:9], cov=cov, converged=plain.converged,
                  determined=plain.determined, iterations=plain.iterations, sdot=z[:, 9:12],
                  dw_gyro=z[:, 12:15], delay=age)
