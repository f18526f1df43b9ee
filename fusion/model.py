"""The shared measurement model of an inertial sensor array (Eq. 1).

For accelerometer triad ``k`` at sample ``i``, in the board frame, with the
position ``r_k`` measured from the reference triad (fixed at the origin)::

    a_k(i) = s(i) + w(i) x (w(i) x r_k) + dw(i) x r_k
    g_j(i) = w(i)

``s`` is the specific force at the reference point (m/s²), ``w`` the angular
velocity (rad/s), ``dw`` the angular acceleration (rad/s²), ``r_k`` in metres.

Every estimator of the library (the simulator, the per-sample ML motion
estimator, the batch calibrators and the streaming filter) evaluates readings
and Jacobians through the functions of this module; none writes Eq. 1 again.

The intrinsic sensor model ``y = T u + b`` (gain/misalignment ``T``, bias
``b``, ``u`` the physical quantity of Eq. 1) lives in one place too:
:func:`apply_intrinsics` and :func:`remove_intrinsics`, which
:class:`ArrayModel` uses when it is given gains and biases.

Read-out timing (chips read at their own instants, first order in the
delay): :func:`readout_delay` (a sawtooth per chip), :func:`accel_timed`
and :func:`gyro_timed` with their Jacobians; with every delay zero they are
Eq. 1 and ``g = ω``.

This module imports numpy and nothing of the library.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "GRAVITY",
    "positions_array",
    "skew",
    "centripetal_matrix",
    "accel_physical",
    "axis_offset_accel",
    "axis_offset_linearization",
    "accel_jacobian_motion",
    "accel_jacobian_position",
    "accel_linearization",
    "centripetal_basis",
    "quadratic_monomials",
    "apply_intrinsics",
    "remove_intrinsics",
    "gain_inverse",
    "readout_delay",
    "accel_timed",
    "accel_timed_jacobian",
    "gyro_timed",
    "gyro_timed_jacobian",
    "ArrayModel",
    "MOTION_SLICES",
]

#: Standard gravity, m/s² (ISO 80000-3): the simulator's field and the
#: calibrators' default known magnitude of the specific force at rest.
GRAVITY = 9.80665

#: Order of the 9 motion parameters of one sample: [s, w, dw].
MOTION_SLICES = {"s": slice(0, 3), "w": slice(3, 6), "dw": slice(6, 9)}


def positions_array(positions, reference):
    """Sensor positions as a float array of shape (K, 3), checked.

    Parameters
    ----------
    positions : array_like, shape (K, 3) — m, board frame
    reference : int — index of the triad that fixes the origin

    Returns
    -------
    ndarray, shape (K, 3) — the positions as given (not made relative)

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite coordinate or a reference that is not
        a triad index.

    Examples
    --------
    >>> positions_array([[0, 0, 0], [0.01, 0, 0]], 0).shape
    (2, 3)
    >>> positions_array([[0, 0, 0]], 1)
    Traceback (most recent call last):
    ...
    ValueError: reference=1 is not a triad index in 0..0
    """
    r = np.asarray(positions, dtype=float)
    if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
        raise ValueError(
            f"positions must have shape (K, 3) in metres; got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("positions contain NaN or inf; pass finite metres")
    if not (0 <= int(reference) < r.shape[0]):
        raise ValueError(
            f"reference={reference} is not a triad index in 0..{r.shape[0] - 1}")
    return r


def skew(v):
    """Cross-product matrix: ``skew(v) @ u == np.cross(v, u)``.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Examples
    --------
    >>> import numpy as np
    >>> skew([1.0, 2.0, 3.0]) @ np.array([0.0, 0.0, 1.0])
    array([ 2., -1.,  0.])
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def centripetal_matrix(w, dw):
    """The matrix ``[w]x² + [dw]x`` that maps a position to its rotational
    acceleration, ``w x (w x r) + dw x r``; it is also the Jacobian of Eq. 1
    with respect to ``r_k``.

    Parameters
    ----------
    w : array_like, shape (..., 3) — angular velocity, rad/s
    dw : array_like, shape (..., 3) — angular acceleration, rad/s²

    Returns
    -------
    ndarray, shape (..., 3, 3) — in 1/s²
    """
    w = np.asarray(w, dtype=float)
    dw = np.asarray(dw, dtype=float)
    out = w[..., :, None] * w[..., None, :]
    nw2 = np.einsum("...i,...i->...", w, w)
    out[..., 0, 0] -= nw2
    out[..., 1, 1] -= nw2
    out[..., 2, 2] -= nw2
    out += skew(dw)
    return out


def accel_physical(s, w, dw, positions):
    """Eq. 1: the true specific force at every accelerometer triad.

    Parameters
    ----------
    s : array_like, shape (n, 3) — specific force at the reference point, m/s²
    w : array_like, shape (n, 3) — angular velocity, rad/s, board frame
    dw : array_like, shape (n, 3) — angular acceleration, rad/s², board frame
    positions : array_like, shape (K, 3) — triad positions, m, board frame,
        relative to the reference triad

    Returns
    -------
    ndarray, shape (n, K, 3) — m/s², board frame

    Examples
    --------
    Spinning at 10 rad/s about z, a triad 1 cm out along x feels 1 m/s²
    towards the axis:

    >>> import numpy as np
    >>> a = accel_physical(np.zeros((1, 3)), [[0, 0, 10.0]], np.zeros((1, 3)),
    ...                    [[0.0, 0, 0], [0.01, 0, 0]])
    >>> np.round(a[0, 1], 12)
    array([-1.,  0.,  0.])
    """
    s = np.atleast_2d(np.asarray(s, dtype=float))
    positions = np.asarray(positions, dtype=float)
    A = centripetal_matrix(np.atleast_2d(w), np.atleast_2d(dw))  # (n, 3, 3)
    # (n, K, 3) = s[:, None, :] + A @ r_k for every k, as one batched product
    return s[:, None, :] + np.swapaxes(A @ positions.T, 1, 2)


def axis_offset_accel(w, dw, offsets):
    """What per-axis sensing points add to Eq. 1: axis ``a`` of triad ``k``
    senses at ``r_k + δ_ka`` instead of ``r_k`` (the accelerometer size
    effect: a chip's three proof masses do not sit at one point; P. G.
    Savage, "Strapdown Analytics", Strapdown Associates, 2000), so its
    reading gains ``e_aᵀ (ω̇ × δ_ka + ω × (ω × δ_ka))``.

    Parameters
    ----------
    w : array_like, shape (n, 3) — angular velocity, rad/s, board frame
    dw : array_like, shape (n, 3) — angular acceleration, rad/s², board frame
    offsets : array_like, shape (K, 3, 3)
        ``δ_ka`` in m, board frame, indexed ``[triad, board axis, xyz]``.

    Returns
    -------
    ndarray, shape (n, K, 3) — m/s², to add to :func:`accel_physical`

    Examples
    --------
    Spinning at 10 rad/s about z, an x axis that senses 1 mm further out
    along x reads 0.1 m/s² more towards the axis; its y and z axes nothing:

    >>> import numpy as np
    >>> d = np.zeros((1, 3, 3)); d[0, 0, 0] = 1e-3
    >>> np.round(axis_offset_accel([[0, 0, 10.0]], np.zeros((1, 3)), d)[0, 0], 12)
    array([-0.1,  0. ,  0. ])
    """
    A = centripetal_matrix(np.atleast_2d(w), np.atleast_2d(dw))  # (n, 3, 3)
    return np.einsum("nab,kab->nka", A, np.asarray(offsets, dtype=float))


def accel_jacobian_motion(w, positions):
    """Jacobian of Eq. 1 with respect to the motion ``[s, w, dw]``.

    ``d a_k / d s = I``, ``d a_k / d w = (w·r_k) I + w r_kᵀ − 2 r_k wᵀ``,
    ``d a_k / d dw = −[r_k]x``. It does not depend on ``s`` or ``dw``.

    Parameters
    ----------
    w : array_like, shape (n, 3) — angular velocity, rad/s
    positions : array_like, shape (K, 3) — m

    Returns
    -------
    ndarray, shape (n, K, 3, 9)
    """
    w = np.atleast_2d(np.asarray(w, dtype=float))
    r = np.asarray(positions, dtype=float)
    n, K = w.shape[0], r.shape[0]
    J = np.zeros((n, K, 3, 9))
    J[:, :, 0, 0] = J[:, :, 1, 1] = J[:, :, 2, 2] = 1.0
    wr = w @ r.T  # (n, K)
    Jw = -2.0 * r[None, :, :, None] * w[:, None, None, :]  # -2 r wᵀ
    Jw += w[:, None, :, None] * r[None, :, None, :]  # + w rᵀ
    idx = np.arange(3)
    Jw[:, :, idx, idx] += wr[:, :, None]
    J[:, :, :, 3:6] = Jw
    J[:, :, :, 6:9] = -skew(r)[None]
    return J


def centripetal_basis(positions):
    """Eq. 1's centripetal term as a linear map of the six quadratic
    monomials of ω: ``w x (w x r_k) = M_k q(w)`` with
    ``q = [w0², w1², w2², w0 w1, w0 w2, w1 w2]``.

    ``M`` is derived from :func:`accel_physical` itself by polarisation
    (the term is a quadratic form in ω), so it cannot drift from Eq. 1.

    Parameters
    ----------
    positions : array_like, shape (K, 3) — m

    Returns
    -------
    ndarray, shape (K, 3, 6) — m
    """
    r = np.asarray(positions, dtype=float)
    e = np.eye(3)
    probes = np.array([e[0], e[1], e[2], e[0] + e[1], e[0] + e[2], e[1] + e[2]])
    zero = np.zeros((6, 3))
    c = accel_physical(zero, probes, zero, r)  # (6, K, 3)
    M = np.empty((r.shape[0], 3, 6))
    M[:, :, 0:3] = np.moveaxis(c[0:3], 0, -1)
    for col, (i, j) in zip((3, 4, 5), ((0, 1), (0, 2), (1, 2))):
        M[:, :, col] = c[col] - c[i] - c[j]
    return M


def quadratic_monomials(w):
    """``q(w) = [w0², w1², w2², w0 w1, w0 w2, w1 w2]``, shape (..., 6), and
    its Jacobian ``dq/dw``, shape (..., 6, 3)."""
    w = np.asarray(w, dtype=float)
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    q = np.empty(w.shape[:-1] + (6,))
    q[..., 0] = w0 * w0
    q[..., 1] = w1 * w1
    q[..., 2] = w2 * w2
    q[..., 3] = w0 * w1
    q[..., 4] = w0 * w2
    q[..., 5] = w1 * w2
    dq = np.zeros(w.shape[:-1] + (6, 3))
    dq[..., 0, 0] = 2 * w0
    dq[..., 1, 1] = 2 * w1
    dq[..., 2, 2] = 2 * w2
    dq[..., 3, 0], dq[..., 3, 1] = w1, w0
    dq[..., 4, 0], dq[..., 4, 2] = w2, w0
    dq[..., 5, 1], dq[..., 5, 2] = w2, w1
    return q, dq


def accel_jacobian_position(w, dw):
    """Jacobian of Eq. 1 for triad ``k`` with respect to its own position
    ``r_k`` (the same matrix for every triad): ``[w]x² + [dw]x``.

    Parameters
    ----------
    w, dw : array_like, shape (n, 3)

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    return centripetal_matrix(np.atleast_2d(w), np.atleast_2d(dw))


def _linearization_basis():
    """``T`` (16, 63) with ``[J_w | J_dw | Cᵀ]`` of one triad at position
    ``r`` equal to ``r @ (f @ T).reshape(3, 21)``, where ``f = [w, 1, w⊗w,
    dw]`` (3 + 1 + 9 + 3 features of the motion): ``J_w = (w·r) I + w rᵀ −
    2 r wᵀ`` (d/dw of ``w x (w x r)``), ``J_dw = −[r]x`` and ``C = w wᵀ −
    |w|² I + [dw]x`` (so that ``C r`` is the rotational term of Eq. 1).
    Columns of the reshaped (3, 21) block: ``6 i + c`` holds entry
    ``(i, c)`` of ``[J_w | J_dw]`` (3 × 6), ``18 + i`` column ``i`` of
    ``Cᵀ``; rows are the components of ``r``."""
    e = np.eye(3)
    T = np.zeros((16, 3, 21))
    for k in range(3):  # component of r
        for i in range(3):  # row of the Jacobians
            for j in range(3):  # column
                # J_w[i, j] = w_k δ_ij (for r = e_k) + w_i δ_jk − 2 δ_ik w_j
                T[k, k, 6 * i + j] += e[i, j]
                T[i, k, 6 * i + j] += e[j, k]
                T[j, k, 6 * i + j] -= 2.0 * e[i, k]
                # J_dw = −[r]x: −[e_k]x[i, j], a constant (feature "1")
                T[3, k, 6 * i + 3 + j] = -skew(e[k])[i, j]
            # (Cᵀ)[k, i] = C[i, k] = w_i w_k − δ_ik |w|² + [dw]x[i, k]
            T[4 + 3 * i + k, k, 18 + i] += 1.0
            if i == k:
                for m in range(3):
                    T[4 + 3 * m + m, k, 18 + i] -= 1.0
            for m in range(3):
                T[13 + m, k, 18 + i] += skew(e[m])[i, k]
    return T.reshape(16, 63)


_LIN_BASIS = _linearization_basis()
_ONE = np.ones(1)
_E3 = np.eye(3)
_ZERO3 = np.zeros(3)
_AXES = np.arange(3)


def accel_linearization(s, w, dw, positions):
    """Eq. 1 and both of its Jacobians at one sample, for every triad.

    The same quantities as :func:`accel_physical`,
    :func:`accel_jacobian_motion` and :func:`accel_jacobian_position` at
    ``n = 1`` (the tests hold them equal), in a handful of array operations:
    the streaming filter evaluates this at every step.

    Parameters
    ----------
    s, w, dw : array_like, shape (3,) — specific force (m/s²), angular
        velocity (rad/s), angular acceleration (rad/s²), board frame
    positions : array_like, shape (K, 3) — m, relative to the reference

    Returns
    -------
    a : ndarray, shape (K, 3) — specific force at every triad, m/s²
    J_motion : ndarray, shape (K, 3, 9) — ``d a_k / d[s, w, dw]``
    J_position : ndarray, shape (3, 3) — ``d a_k / d r_k`` (all k), 1/s²

    Examples
    --------
    >>> import numpy as np
    >>> a, J, C = accel_linearization([0, 0, 9.81], [0, 0, 10.0], [0, 0, 0],
    ...                               [[0.0, 0, 0], [0.01, 0, 0]])
    >>> np.round(a[1], 12), J.shape, np.round(C[0, 0], 12)
    (array([-1.  ,  0.  ,  9.81]), (2, 3, 9), np.float64(-100.0))
    """
    w = np.asarray(w, dtype=float)
    r = np.asarray(positions, dtype=float)
    f = np.concatenate((w, _ONE, np.multiply.outer(w, w).ravel(), np.asarray(dw, float)))
    M = (f @ _LIN_BASIS).reshape(3, 21)
    R = r @ M  # (K, 21): [J_w | J_dw] of every triad, then C r_k
    K = r.shape[0]
    J = np.empty((K, 3, 9))
    J[:, :, 0:3] = _E3
    J[:, :, 3:9] = R[:, :18].reshape(K, 3, 6)
    a = R[:, 18:]
    a += s
    C = np.ascontiguousarray(M[:, 18:].T)
    return a, J, C



def axis_offset_linearization(w, dw, offsets):
    """:func:`axis_offset_accel` at one sample and its Jacobian in the
    motion, for every triad: what the streaming filters add to
    :func:`accel_linearization` when each axis senses at its own point.

    Axis ``a`` of triad ``k`` reads Eq. 1 at ``r_k + δ_ka``; the term is row
    ``a`` of Eq. 1's rotational part at the point ``δ_ka``, so both come
    from :func:`accel_linearization` at the ``3 K`` points ``δ_ka``. The
    term does not depend on ``s`` (its columns are zero) nor on ``r_k``
    (the position Jacobian of Eq. 1 is unchanged).

    Parameters
    ----------
    w : array_like, shape (3,) — angular velocity, rad/s, board frame
    dw : array_like, shape (3,) — angular acceleration, rad/s², board frame
    offsets : array_like, shape (K, 3, 3)
        ``δ_ka`` in m, board frame, indexed ``[triad, board axis, xyz]``.

    Returns
    -------
    a : ndarray, shape (K, 3) — m/s², to add to Eq. 1's value
    J_motion : ndarray, shape (K, 3, 9) — ``d a / d[s, w, dw]``, to add to
        Eq. 1's (``s`` columns zero)

    Examples
    --------
    Spinning at 10 rad/s about z, an x axis 1 mm further out along x reads
    0.1 m/s² more towards the axis, and 0.02 m/s² more per rad/s of ω_z:

    >>> import numpy as np
    >>> d = np.zeros((1, 3, 3)); d[0, 0, 0] = 1e-3
    >>> a, J = axis_offset_linearization([0, 0, 10.0], [0, 0, 0], d)
    >>> np.round(a[0], 12), np.round(J[0, 0, 3:6], 12)
    (array([-0.1,  0. ,  0. ]), array([ 0.  ,  0.  , -0.02]))
    """
    d = np.asarray(offsets, dtype=float)
    K = d.shape[0]
    a, J, _ = accel_linearization(_ZERO3, w, dw, d.reshape(3 * K, 3))
    a = a.reshape(K, 3, 3)[:, _AXES, _AXES]  # row a of the point of axis a
    J = J.reshape(K, 3, 3, 9)[:, _AXES, _AXES]  # (K, 3, 9), a copy
    J[:, :, 0:3] = 0.0
    return a, J


# ---------------------------------------------------------------------------
# Read-out timing: every chip reads its sensors at its own instant
# ---------------------------------------------------------------------------

def readout_delay(time, phase, beat, *, period):
    """Age of every chip's reading at every sample: a sawtooth.

    A chip that updates its output register every ``period`` seconds, read
    by a host at another rate, hands over a value whose age runs down (or
    up) linearly and wraps every ``1 / |beat|`` seconds::

        τ_k(i) = period · frac(phase_k + beat_k · t_i)

    Parameters
    ----------
    time : array_like, shape (n,) — sample times, s
    phase : array_like, shape (K,) — phase of each chip's sawtooth, cycles
    beat : array_like, shape (K,) — beat frequency of each chip, Hz
    period : float, keyword-only — register update period, s

    Returns
    -------
    ndarray, shape (n, K) — read-out age in s, in ``[0, period)``

    Examples
    --------
    A chip updating at 1 kHz, read at 62.5 Hz with a 0.5 Hz beat: its
    reading is 0.25 ms old at t = 0 and 0.5 ms old half a second later.

    >>> import numpy as np
    >>> readout_delay([0.0, 0.5], [0.25], [0.5], period=1e-3) * 1e3
    array([[0.25],
           [0.5 ]])
    """
    t = np.asarray(time, dtype=float)
    phase = np.asarray(phase, dtype=float)
    beat = np.asarray(beat, dtype=float)
    return float(period) * np.mod(phase[None, :] + beat[None, :] * t[:, None], 1.0)


def accel_timed(s, w, dw, sdot, positions, delay):
    """Eq. 1 read at each triad's own instant ``t_i − τ_k(i)``, to first
    order in ``τ``::

        a_k = s + ω×(ω×r_k) + ω̇×r_k − τ_k (ṡ + J_ω(ω, r_k) ω̇)

    with ``J_ω(ω, r) = d(ω×(ω×r))/dω``; ``s, ω, ω̇`` refer to the instant
    ``t_i`` and ``ṡ`` is the rate of change of the specific force at the
    reference point (the rate of the ``ω̇×r_k`` term, which needs the third
    derivative of the attitude, is left out). With ``delay`` zero this is
    :func:`accel_physical`.

    Parameters
    ----------
    s, w, dw : array_like, shape (n, 3) — m/s², rad/s, rad/s²
    sdot : array_like, shape (n, 3) — m/s³
    positions : array_like, shape (K, 3) — m, relative to the reference
    delay : array_like, shape (n, K) — read-out age of every triad, s

    Returns
    -------
    ndarray, shape (n, K, 3) — m/s²

    Examples
    --------
    A specific force rising at 1000 m/s³, read 1 ms late, reads 1 m/s² low:

    >>> import numpy as np
    >>> z = np.zeros((1, 3))
    >>> accel_timed(z, z, z, [[1000.0, 0, 0]], np.zeros((1, 3)), [[1e-3]])[0, 0]
    array([-1.,  0.,  0.])
    """
    w = np.atleast_2d(np.asarray(w, dtype=float))
    dw = np.atleast_2d(np.asarray(dw, dtype=float))
    tau = np.asarray(delay, dtype=float)
    a = accel_physical(s, w, dw, positions)
    Jw = accel_jacobian_motion(w, positions)[..., 3:6]  # (n, K, 3, 3)
    rate = np.atleast_2d(np.asarray(sdot, float))[:, None, :] + (Jw @ dw[:, None, :, None])[..., 0]
    return a - tau[..., None] * rate


def accel_timed_jacobian(w, dw, sdot, positions, delay):
    """Jacobians of :func:`accel_timed`.

    Returns
    -------
    J_motion : ndarray, shape (n, K, 3, 12) — ``d a_k / d[s, ω, ω̇, ṡ]``
    J_delay : ndarray, shape (n, K, 3) — ``d a_k / d τ_k``, m/s³
    J_position : ndarray, shape (n, K, 3, 3) — ``d a_k / d r_k``, 1/s²
    """
    w = np.atleast_2d(np.asarray(w, dtype=float))
    dw = np.atleast_2d(np.asarray(dw, dtype=float))
    sdot = np.atleast_2d(np.asarray(sdot, dtype=float))
    tau = np.asarray(delay, dtype=float)[..., None, None]
    r = np.asarray(positions, dtype=float)
    n, K = w.shape[0], r.shape[0]
    Jm = accel_jacobian_motion(w, r)  # (n, K, 3, 9)
    Jw = Jm[..., 3:6]
    # J_ω(ω, r) ω̇ is bilinear and symmetric in (ω, ω̇): its ω-derivative is J_ω(ω̇, r)
    Jd = accel_jacobian_motion(dw, r)[..., 3:6]
    J = np.zeros((n, K, 3, 12))
    J[..., 0:9] = Jm
    J[..., 3:6] -= tau * Jd
    J[..., 6:9] -= tau * Jw
    J[..., 9:12] = -tau * np.eye(3)
    J_delay = -(sdot[:, None, :] + (Jw @ dw[:, None, :, None])[..., 0])
    # position: ω×(ω×r) + ω̇×r is C r; its ω-derivative applied to ω̇ is linear
    # in r too: J_ω(ω, r) ω̇ = (ω̇·r) ω + (ω·r) ω̇ − 2 (ω·ω̇) r
    C = centripetal_matrix(w, dw)  # (n, 3, 3)
    D = (w[:, :, None] * dw[:, None, :] + dw[:, :, None] * w[:, None, :]
         - 2.0 * np.einsum("ni,ni->n", w, dw)[:, None, None] * np.eye(3))
    J_position = C[:, None] - tau * D[:, None]
    return J, J_delay, J_position


def gyro_timed(w, dw_gyro, delay, lag):
    """Angular velocity read by every gyroscope at its own instant, to first
    order: ``g_k = ω + (c − τ_k) ω̇_g``.

    The sample's motion refers to the accelerometers' instant; a chip's
    gyroscope reads ``c`` before its accelerometer (``c`` the lag of the
    accelerometers behind the gyroscopes), both ``τ_k`` after the chip's
    register update. ``ω̇_g`` is the angular acceleration at the gyroscopes'
    instant (it differs from the accelerometers' ``ω̇`` when the motion has
    content above the sampling rate).

    Parameters
    ----------
    w, dw_gyro : array_like, shape (n, 3) — rad/s, rad/s²
    delay : array_like, shape (n, G) — read-out age of every gyroscope, s
    lag : float — accelerometer-to-gyroscope lag ``c``, s

    Returns
    -------
    ndarray, shape (n, G, 3) — rad/s

    Examples
    --------
    >>> import numpy as np
    >>> gyro_timed([[0, 0, 1.0]], [[0, 0, 100.0]], [[0.0, 1e-3]], 1e-3)[0, :, 2]
    array([1.1, 1. ])
    """
    w = np.atleast_2d(np.asarray(w, dtype=float))
    dwg = np.atleast_2d(np.asarray(dw_gyro, dtype=float))
    tau = np.asarray(delay, dtype=float)
    return w[:, None, :] + (float(lag) - tau)[..., None] * dwg[:, None, :]


def gyro_timed_jacobian(dw_gyro, delay, lag):
    """Jacobians of :func:`gyro_timed`.

    Returns
    -------
    J_motion : ndarray, shape (n, G, 3, 6) — ``d g_k / d[ω, ω̇_g]``
    J_delay : ndarray, shape (n, G, 3) — ``d g_k / d τ_k``, rad/s²
    J_lag : ndarray, shape (n, G, 3) — ``d g_k / d c``, rad/s²
    """
    dwg = np.atleast_2d(np.asarray(dw_gyro, dtype=float))
    tau = np.asarray(delay, dtype=float)
    n, G = tau.shape
    J = np.zeros((n, G, 3, 6))
    J[..., 0:3] = np.eye(3)
    J[..., 3:6] = (float(lag) - tau)[..., None, None] * np.eye(3)
    J_lag = np.broadcast_to(dwg[:, None, :], (n, G, 3)).copy()
    return J, -J_lag, J_lag


def apply_intrinsics(u, gain=None, bias=None):
    """Sensor readings from physical quantities: ``y = T u + b`` per triad.

    Parameters
    ----------
    u : array_like, shape (n, K, 3) — physical quantity per triad (SI)
    gain : array_like, shape (K, 3, 3), optional — ``T`` (identity if None)
    bias : array_like, shape (K, 3), optional — ``b`` in the unit of ``u``

    Returns
    -------
    ndarray, shape (n, K, 3)
    """
    y = np.asarray(u, dtype=float)
    if gain is not None:
        y = (np.asarray(gain, dtype=float)[None] @ y[..., None])[..., 0]
    if bias is not None:
        y = y + np.asarray(bias, dtype=float)[None]
    return y


def gain_inverse(gain):
    """``T_k⁻¹`` of every triad's gain matrix, from one 3 × 3 solve each
    (``T_k X = I``).

    Parameters
    ----------
    gain : array_like, shape (K, 3, 3)

    Returns
    -------
    ndarray, shape (K, 3, 3)
    """
    T = np.asarray(gain, dtype=float)
    return np.linalg.solve(T, np.broadcast_to(np.eye(3), T.shape))


def remove_intrinsics(y, gain=None, bias=None, *, gain_inv=None):
    """Physical quantities from readings: ``u = T⁻¹ (y − b)`` per triad.

    ``T_k⁻¹`` (:func:`gain_inverse`, or ``gain_inv`` when the caller has it
    already, as the streaming filter does) multiplies every sample in one
    contraction: 3× faster than a solve with ``n`` right-hand sides at 32
    triads × 100,000 samples, and as accurate for a gain matrix (condition
    number near 1; the round trip is tested).

    Parameters
    ----------
    y : array_like, shape (n, K, 3)
    gain : array_like, shape (K, 3, 3), optional
    bias : array_like, shape (K, 3), optional
    gain_inv : array_like, shape (K, 3, 3), optional, keyword-only — ``T⁻¹``
        (used instead of ``gain``)

    Returns
    -------
    ndarray, shape (n, K, 3)
    """
    u = np.asarray(y, dtype=float)
    if bias is not None:
        u = u - np.asarray(bias, dtype=float)[None]
    if gain_inv is None and gain is not None:
        gain_inv = gain_inverse(gain)
    if gain_inv is not None:
        # numpy's contraction path pays off on large arrays only
        path = ["einsum_path", (0, 1)] if u.size > 3000 else False
        u = np.einsum("kij,nkj->nki", np.asarray(gain_inv, dtype=float), u, optimize=path)
    return u


class ArrayModel:
    """Eq. 1 for one array: positions, the reference triad and (optionally)
    the intrinsics of every triad.

    Positions are stored relative to the reference triad: whatever is passed,
    ``model.positions[reference]`` is the origin.

    Parameters
    ----------
    positions : array_like, shape (K, 3)
        Accelerometer triad positions in metres, board frame.
    reference : int, keyword-only
        Index of the triad fixed at the origin (the gauge). Default 0.
    accel_gain : array_like, shape (K, 3, 3), optional
    accel_bias : array_like, shape (K, 3), optional — m/s²
    gyro_gain : array_like, shape (G, 3, 3), optional
    gyro_bias : array_like, shape (G, 3), optional — rad/s

    Examples
    --------
    >>> import numpy as np
    >>> m = ArrayModel([[0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    >>> m.accel(np.zeros((2, 3)), [[0, 0, 10.0]] * 2, np.zeros((2, 3))).shape
    (2, 3, 3)
    """

    def __init__(self, positions, *, reference=0, accel_gain=None,
                 accel_bias=None, gyro_gain=None, gyro_bias=None):
        r = positions_array(positions, reference)
        self.reference = int(reference)
        self.positions = r - r[self.reference]
        self.accel_gain = None if accel_gain is None else np.asarray(accel_gain, float)
        self.accel_bias = None if accel_bias is None else np.asarray(accel_bias, float)
        self.gyro_gain = None if gyro_gain is None else np.asarray(gyro_gain, float)
        self.gyro_bias = None if gyro_bias is None else np.asarray(gyro_bias, float)

    @property
    def n_accel(self):
        """Number of accelerometer triads K."""
        return self.positions.shape[0]

    def accel(self, s, w, dw):
        """Accelerometer readings (intrinsics applied if the model has them).

        Parameters
        ----------
        s, w, dw : array_like, shape (n, 3) — m/s², rad/s, rad/s²

        Returns
        -------
        ndarray, shape (n, K, 3) — m/s²
        """
        u = accel_physical(s, w, dw, self.positions)
        return apply_intrinsics(u, self.accel_gain, self.accel_bias)

    def gyro(self, w, n_gyro):
        """Gyroscope readings of ``n_gyro`` triads (intrinsics applied).

        Parameters
        ----------
        w : array_like, shape (n, 3) — rad/s
        n_gyro : int

        Returns
        -------
        ndarray, shape (n, n_gyro, 3) — rad/s
        """
        w = np.atleast_2d(np.asarray(w, dtype=float))
        u = np.broadcast_to(w[:, None, :], (w.shape[0], n_gyro, 3))
        return apply_intrinsics(u, self.gyro_gain, self.gyro_bias)

    def jacobian_motion(self, w):
        """d(physical accel)/d[s, w, dw], shape (n, K, 3, 9); with gains,
        left-multiply each triad's block by its ``T_k``."""
        J = accel_jacobian_motion(w, self.positions)
        if self.accel_gain is not None:
            J = np.einsum("kij,nkjm->nkim", self.accel_gain, J)
        return J

    def jacobian_position(self, w, dw):
        """d a_k / d r_k, shape (n, K, 3, 3) (gains applied per triad)."""
        A = accel_jacobian_position(w, dw)
        if self.accel_gain is None:
            return np.broadcast_to(A[:, None], (A.shape[0], self.n_accel, 3, 3))
        return np.einsum("kij,njm->nkim", self.accel_gain, A)
