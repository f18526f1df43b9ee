"""The process model of the streaming filter: the motion ``[s, w, dw]`` as a
chain of integrators driven by white noise, and its exact discretisation.

``dw`` is a random walk driven by angular jerk of spectral density
``jerk_density``, ``w`` its integral, ``s`` a random walk of density
``specific_force_density``. Because ``A @ A == 0`` the transition over
``dt`` is ``Phi = I + A dt`` and the Van Loan noise integral is a cubic in
``dt`` (:func:`motion_noise`); :func:`discretize_motion` computes the same
pair with python-control's ``sample_system`` and Van Loan's matrix
exponential (C. F. Van Loan, "Computing integrals involving the matrix
exponential", IEEE Transactions on Automatic Control 23(3), 1978), and the
tests hold the two equal.

This module imports numpy; python-control and scipy's ``expm`` only in the
functions that need them.
"""

from __future__ import annotations

import math

import numpy as np

from imuarray.fusion.model import MOTION_SLICES

__all__ = ["continuous_motion", "motion_state_space", "discretize_motion", "motion_noise",
           "van_loan"]

_S, _W, _DW = MOTION_SLICES["s"], MOTION_SLICES["w"], MOTION_SLICES["dw"]


def continuous_motion(jerk_density, specific_force_density):
    """Continuous-time motion model ``dx = A x dt + B dβ`` of the state
    ``[s, w, dw]`` with noise intensity ``Qc`` for ``β = [ds, jerk]``.

    Parameters
    ----------
    jerk_density : float — spectral density of the angular jerk, (rad/s³)²/Hz
    specific_force_density : float — spectral density of ``ds/dt``, (m/s³)²/Hz

    Returns
    -------
    A : ndarray, shape (9, 9)
    B : ndarray, shape (9, 6)
    Qc : ndarray, shape (6, 6) — (m/s³)²/Hz, then (rad/s³)²/Hz

    Examples
    --------
    >>> import numpy as np
    >>> A, B, Qc = continuous_motion(1e4, 1e3)
    >>> bool(np.all(A @ A == 0)), B.shape, float(Qc[3, 3])
    (True, (9, 6), 10000.0)
    """
    A = np.zeros((9, 9))
    A[_W, _DW] = np.eye(3)
    B = np.zeros((9, 6))
    B[_S, 0:3] = np.eye(3)
    B[_DW, 3:6] = np.eye(3)
    Qc = np.diag([specific_force_density] * 3 + [jerk_density] * 3)
    return A, B, Qc


def motion_state_space(jerk_density, specific_force_density, C=None):
    """The continuous-time motion model as a ``control.StateSpace``.

    Parameters
    ----------
    jerk_density : float — spectral density of the angular jerk, (rad/s³)²/Hz
    specific_force_density : float — spectral density of ``ds/dt``, (m/s³)²/Hz
    C : ndarray, shape (p, 9), optional — output matrix (default: the gyro,
        ``y = w``)

    Returns
    -------
    control.StateSpace — states ``[s, w, dw]``, inputs the six white noises
    ``[ds/dt, jerk]``

    Examples
    --------
    >>> sys = motion_state_space(1e4, 1e3)
    >>> sys.nstates, sys.ninputs
    (9, 6)
    """
    import control  # lazy: python-control is slow to import

    A, B, _ = continuous_motion(jerk_density, specific_force_density)
    if C is None:
        C = np.zeros((3, 9))
        C[:, _W] = np.eye(3)
    return control.StateSpace(A, B, C, np.zeros((C.shape[0], B.shape[1])))


def van_loan(A, BQB, dt):
    """Exact discrete transition and process noise of ``dx = A x dt + dβ``
    with ``E[dβ dβᵀ] = BQB dt``, by Van Loan's matrix exponential.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    BQB : ndarray, shape (n, n) — ``B Qc Bᵀ``
    dt : float — s

    Returns
    -------
    Phi : ndarray, shape (n, n)
    Q : ndarray, shape (n, n)
    """
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = BQB
    M[n:, n:] = A.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def discretize_motion(jerk_density, specific_force_density, dt):
    """Transition and process noise of the motion block over ``dt``,
    computed with python-control's ``sample_system`` (zero-order hold,
    transition) and :func:`van_loan` (noise).

    Parameters
    ----------
    jerk_density, specific_force_density : float — as :func:`continuous_motion`
    dt : float — s

    Returns
    -------
    Phi : ndarray, shape (9, 9)
    Q : ndarray, shape (9, 9) — exactly symmetric

    Examples
    --------
    >>> import numpy as np
    >>> Phi, Q = discretize_motion(1e4, 1e3, 0.01)
    >>> bool(np.allclose(Phi, np.eye(9) + continuous_motion(1e4, 1e3)[0] * 0.01))
    True
    >>> bool(np.allclose(Q, motion_noise(1e4, 1e3, 0.01)[1]))
    True
    """
    import control  # lazy

    sys = motion_state_space(jerk_density, specific_force_density)
    Phi = control.sample_system(sys, dt, method="zoh").A
    A, B, Qc = continuous_motion(jerk_density, specific_force_density)
    _, Q = van_loan(A, B @ Qc @ B.T, dt)
    return np.asarray(Phi), 0.5 * (Q + Q.T)


def motion_noise(jerk_density, specific_force_density, dt):
    """Closed form of the Van Loan noise of the motion block over ``dt``,
    with its lower-triangular factor.

    Parameters
    ----------
    jerk_density, specific_force_density : float — as :func:`continuous_motion`
    dt : float — s

    Returns
    -------
    Lq : ndarray, shape (9, 9) — lower triangular, ``Q = Lq Lqᵀ``
    Q : ndarray, shape (9, 9)

    Examples
    --------
    >>> import numpy as np
    >>> Lq, Q = motion_noise(1e4, 1e3, 0.01)
    >>> bool(np.allclose(Lq @ Lq.T, Q)), round(float(Q[3, 3]), 9)  # qj dt³ / 3
    (True, 0.003333333)
    """
    qj, qs = jerk_density, specific_force_density
    Lq = np.zeros((9, 9))
    Q = np.zeros((9, 9))
    i3 = np.arange(3)
    w, dw = 3 + i3, 6 + i3
    Lq[i3, i3] = math.sqrt(qs * dt)
    Lq[w, w] = math.sqrt(qj * dt ** 3 / 3.0)
    Lq[dw, w] = 0.5 * math.sqrt(3.0 * qj * dt)
    Lq[dw, dw] = 0.5 * math.sqrt(qj * dt)
    Q[i3, i3] = qs * dt
    Q[w, w] = qj * dt ** 3 / 3.0
    Q[w, dw] = Q[dw, w] = qj * dt ** 2 / 2.0
    Q[dw, dw] = qj * dt
    return Lq, Q
