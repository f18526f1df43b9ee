"""The Fisher information of the per-sample motion ``[s, ω, ω̇]`` of an
inertial sensor array (its inverse is the Cramér–Rao bound of
:func:`imuarray.fusion.motion.estimate_motion`), after Skog, Nilsson,
Händel & Nehorai, "Inertial sensor arrays, maximum likelihood, and
Cramér–Rao bound" (IEEE TSP 64(16), 2016)."""

from __future__ import annotations

import numpy as np

from imuarray.fusion._checks import noise_std
from imuarray.fusion.model import accel_jacobian_motion, positions_array

__all__ = ["motion_information", "information_from_weights", "jacobian_basis", "gain_stack"]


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
    Ta = gain_stack(accel_gain, K, "accel_gain")
    Tg = gain_stack(gyro_gain, G, "gyro_gain")
    Lam = (gv * g_w) @ np.einsum("gji,gjk->gik", Tg, Tg).reshape(G, 9)
    return information_from_weights(w, r, av * a_w, Ta, Lam.reshape(n, 3, 3))


def gain_stack(gain, count, name):
    """The gains (count, 3, 3) as given, or identities for None; refuses
    another shape."""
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
