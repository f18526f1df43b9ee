"""The Cramér–Rao bound of the accelerometer positions, and the excitation
report that reads the same information matrix.

The joint problem has the per-sample motion ``[s, ω, ω̇]`` as nuisance
parameters. Its Fisher information, with the motion eliminated by the Schur
complement, is exactly the reduced normal matrix that the Gauss–Newton
calibrator accumulates (:class:`imuarray.calibration._schur.Accumulator`)
evaluated at the true motion: the bound is its inverse. It does not depend
on ``s`` (Eq. 1 is linear in ``s`` with a constant Jacobian) nor on the
readings, only on ω, ω̇, the positions and the noise levels.
"""

from __future__ import annotations

import numpy as np

from imuarray.calibration.problem import Data, Layout, Params, reduced_covariance
from imuarray.calibration.result import Excitation
from imuarray.fusion._checks import noise_std

__all__ = ["position_crb", "position_information", "excitation_report"]

_AXES = "xyz"


def position_information(w, dw, positions, *, accel_std, gyro_std, n_gyro, reference=0,
                         accel_valid=None, gyro_valid=None, gyro_axis_valid=None, workers=None,
                         accel_weight=None, gyro_weight=None):
    """Fisher information of the positions with the motion as nuisance.

    Parameters
    ----------
    w, dw : array_like, shape (n, 3) — rad/s, rad/s²
    positions : array_like, shape (K, 3) — m
    accel_std : float or (K,) — m/s²; gyro_std : float or (G,) — rad/s
    n_gyro : int — G
    reference : int, keyword-only
    accel_valid, gyro_valid : optional masks (n, K), (n, G)
    gyro_axis_valid : optional mask (n, G, 3) — per gyroscope axis (a
        partly valid triad fits its valid axes); ``gyro_valid`` is then its
        ``all(axis=-1)`` and need not be given
    workers : int, optional — threads for the accumulation (the result does
        not depend on it; default as :func:`imuarray.calibration.calibrate`)
    accel_weight, gyro_weight : optional (n,) — per-sample weights of the
        readings' inverse variance (as ``calibrate``'s misfit weights)

    Returns
    -------
    ndarray, shape (3K, 3K) — 1/m², rows and columns of the reference zero
    """
    from imuarray.calibration.solvers import State, accumulate

    r = np.asarray(positions, float)
    r = r - r[reference]
    w = np.atleast_2d(np.asarray(w, float))
    dw = np.atleast_2d(np.asarray(dw, float))
    n, K, G = w.shape[0], r.shape[0], int(n_gyro)
    gvx = None
    if gyro_axis_valid is not None:
        gvx = np.asarray(gyro_axis_valid, bool)
        if gvx.shape != (n, G, 3):
            raise ValueError(f"gyro_axis_valid must have shape ({n}, {G}, 3); got {gvx.shape}")
        if gyro_valid is not None:  # a triad masked whole (as ArrayLog combines them)
            gvx = gvx & (np.asarray(gyro_valid, bool) | ~gvx.all(axis=-1))[..., None]
        gv = gvx.all(axis=-1)
    else:
        gv = np.ones((n, G), bool) if gyro_valid is None else np.asarray(gyro_valid, bool)
    data = Data(np.zeros((n, K, 3)), np.zeros((n, G, 3)),
                np.ones((n, K), bool) if accel_valid is None else np.asarray(accel_valid, bool),
                gv, noise_std(accel_std, K, "accel_std"), noise_std(gyro_std, G, "gyro_std"),
                gyro_axis_valid=gvx,
                accel_weight=None if accel_weight is None else np.asarray(accel_weight, float),
                gyro_weight=None if gyro_weight is None else np.asarray(gyro_weight, float))
    layout = Layout(K, G, full=False, reference=reference)
    x = np.concatenate([np.zeros((n, 3)), w, dw], axis=1)
    acc = accumulate(data, State(Params.identity(r, G), x, None), layout, full=False,
                     workers=workers)
    S = acc.S.copy()
    fixed = ~layout.free
    S[fixed] = 0.0
    S[:, fixed] = 0.0
    return S


def position_crb(w, dw, positions, *, accel_std, gyro_std, n_gyro, reference=0, full=False,
                 accel_valid=None, gyro_valid=None, gyro_axis_valid=None, accel_weight=None,
                 gyro_weight=None):
    """Cramér–Rao bound of the accelerometer positions for a given motion.

    The position block of the inverse Fisher information of the joint
    problem (positions and every sample's ``[s, ω, ω̇]``), the reference
    fixed at the origin.

    Parameters
    ----------
    w : array_like, shape (n, 3) — angular velocity, rad/s
    dw : array_like, shape (n, 3) — angular acceleration, rad/s²
    positions : array_like, shape (K, 3) — m, board frame
    accel_std : float or array_like (K,) — m/s² per axis and sample
    gyro_std : float or array_like (G,) — rad/s per axis and sample
    n_gyro : int — number of gyroscope triads G
    reference : int, keyword-only
    full : bool, keyword-only
        False: the (K, 3, 3) diagonal blocks; True: the whole (3K, 3K) matrix.
    accel_valid, gyro_valid, gyro_axis_valid : optional masks
        As :func:`position_information`: the readings a calibration fits.
    accel_weight, gyro_weight : optional (n,) — as :func:`position_information`

    Returns
    -------
    ndarray, shape (K, 3, 3) or (3K, 3K) — m²; the reference's block is zero

    Raises
    ------
    numpy.linalg.LinAlgError
        When the motion does not make the positions identifiable (use
        :func:`excitation_report` to see which directions are missing).

    Examples
    --------
    >>> import numpy as np
    >>> r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    >>> rng = np.random.default_rng(0)
    >>> w, dw = 10 * rng.normal(size=(200, 3)), 100 * rng.normal(size=(200, 3))
    >>> crb = position_crb(w, dw, r, accel_std=0.04, gyro_std=0.0035, n_gyro=4)
    >>> crb.shape, bool(crb[0].any())
    ((4, 3, 3), False)
    """
    K = np.asarray(positions).shape[0]
    S = position_information(w, dw, positions, accel_std=accel_std, gyro_std=gyro_std,
                             n_gyro=n_gyro, reference=reference, accel_valid=accel_valid,
                             gyro_valid=gyro_valid, gyro_axis_valid=gyro_axis_valid,
                             accel_weight=accel_weight, gyro_weight=gyro_weight)
    layout = Layout(K, int(n_gyro), full=False, reference=reference)
    C = reduced_covariance(S, layout)
    if full:
        return C
    idx = layout.position_columns()
    return C[idx[:, :, None], idx[:, None, :]]


def excitation_report(S, layout, *, threshold=1e-3, names=None):
    """Which position coordinates the motion determined.

    From the reduced information ``S`` (white noise): its eigenvectors
    whose σ (``1/√λ``) exceeds ``threshold`` m, or whose eigenvalue is
    numerically zero, span the weak subspace; a position coordinate that
    lies mostly in it (squared projection above 1/4) is weak, and its
    predicted σ is reported as infinite (capped at 1 km). The others get the
    σ of the pseudo-inverse over the well-determined directions.

    Parameters
    ----------
    S : ndarray, shape (P, P) — reduced information of the sensor parameters
    layout : Layout
    threshold : float — m
    names : list of str, optional — one per triad (default "index k")

    Returns
    -------
    Excitation
    """
    if not threshold > 0:  # 0 divides by zero, a negative one acts as its magnitude
        raise ValueError(f"threshold must be a positive distance in metres; got {threshold!r}")
    K = layout.K
    names = names or [f"index {k}" for k in range(K)]
    f = layout.free_index
    Sf = S[np.ix_(f, f)]
    vals, vecs = np.linalg.eigh(0.5 * (Sf + Sf.T))
    top = max(vals[-1], 1e-300)
    null = vals <= 1e-12 * top
    weak_dir = null | (vals < 1.0 / threshold ** 2)
    # σ from the well-determined directions only: a weak direction's huge
    # 1/λ would otherwise leak into every coordinate it grazes numerically
    inv = np.where(weak_dir, 0.0, 1.0 / np.where(weak_dir, 1.0, vals))
    var = np.full(layout.size, np.inf)
    var[f] = (vecs ** 2 * inv[None, :]).sum(axis=1)
    in_weak = np.zeros(layout.size)
    in_weak[f] = (vecs[:, weak_dir] ** 2).sum(axis=1)
    idx = layout.position_columns()
    predicted = np.sqrt(var[idx])
    predicted[in_weak[idx] > 0.25] = np.inf
    predicted[layout.reference] = 0.0
    weak = []
    for k in range(K):
        if k == layout.reference:
            continue
        for a in range(3):
            if in_weak[idx[k, a]] > 0.25:
                weak.append(f"{names[k]} {_AXES[a]}")
    return Excitation(predicted_std=np.minimum(predicted, 1e3), weak=weak, threshold=float(threshold),
                      ok=not weak)


def advice(weak):
    """What motion would fix the weak directions, in words."""
    axes = sorted({w.split()[-1] for w in weak})
    if len(axes) == 1:
        others = [a for a in _AXES if a not in axes]
        return (f"the {axes[0]} coordinates are not excited: rotate the board about its "
                f"{' and '.join(others)} axes too (a rotation about one axis leaves the "
                f"positions along it unobservable)")
    return ("rotate the board about all three of its axes with varying speed "
            "(fast turns and quick stops), for longer")
