"""Observability of the streaming filter's model, linearised at given
motions: which states (positions, biases, motion) the accelerometer and
gyroscope readings determine.

This module imports numpy; python-control only in :func:`observability`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.fusion.model import accel_jacobian_motion, accel_jacobian_position

__all__ = ["ObservabilityReport", "observability"]

_N_MOTION = 9


@dataclass(frozen=True)
class ObservabilityReport:
    """Result of :func:`observability`.

    Attributes
    ----------
    rank : int — numerical rank of the stacked observability matrix
    n_states : int
    singular_values : ndarray — of the stacked observability matrix,
        descending (one per state of the model with a motion copy per point)
    unobservable : ndarray, shape (n_states, n_states - rank) — an orthonormal
        basis of the unobservable subspace, rows in state order
    state_names : tuple of str — one name per state, e.g. ``'r3.z'``
    """

    rank: int
    n_states: int
    singular_values: np.ndarray
    unobservable: np.ndarray
    state_names: tuple

    @property
    def full_rank(self):
        """True when every state is observable."""
        return self.rank == self.n_states

    def unobservable_states(self, tol=1e-6):
        """Names of the states that take part in the unobservable subspace."""
        weight = np.sum(self.unobservable ** 2, axis=1)
        return [n for n, w in zip(self.state_names, weight) if w > tol]


def _state_names(K, reference, free, with_bias):
    names = [f"{q}.{c}" for q in ("s", "w", "dw") for c in "xyz"]
    names += [f"r{k}.{c}" for k in range(K) if free or k != reference for c in "xyz"]
    if with_bias:
        order = [k for k in range(K) if k != reference] + [reference]
        names += [f"b{k}.{c}" for k in order for c in "xyz"]
    return tuple(names)


def observability(positions, w, dw, *, reference=0, reference_free=False,
                  n_gyro=1, estimate_accel_bias=False, rtol=1e-9):
    """Observability of the filter's model linearised at given motions.

    The continuous-time model (motion a chain of integrators, positions and
    biases constant) is built as one pair ``(A, C)`` holding a copy of the
    motion states for every operating point ``(w_i, dw_i)`` (the motion
    changes between samples, the positions and biases do not), with the
    measurement Jacobians at those points as outputs; the rank of its
    observability matrix (``control.obsv``) is reported, as the filter's state count minus
    the unobservable dimension. With the reference fixed and a motion that
    is not a rotation about one axis the rank is full. With
    ``reference_free=True`` (the reference triad's position a state too) the
    rank drops by 3: shifting every triad by ``c`` and each ``s_i`` by
    ``-A_i c`` changes nothing. A rotation about one fixed axis ``u``
    (``w`` and ``dw`` parallel to ``u``) leaves the component along ``u`` of
    every position unobservable (rank loss K − 1). With accelerometer biases
    in the state, a bias common to every triad is indistinguishable from
    ``s`` (rank loss 3).

    Parameters
    ----------
    positions : array_like, shape (K, 3) — m, relative to the reference
    w, dw : array_like, shape (n_points, 3) or (3,) — rad/s, rad/s²
    reference : int, keyword-only
    reference_free : bool — also make the reference's position a state
    n_gyro : int — gyroscope triads (the rank does not depend on it, >= 1)
    estimate_accel_bias : bool
    rtol : float — singular values below ``rtol * max`` count as zero

    Returns
    -------
    ObservabilityReport

    Examples
    --------
    >>> import numpy as np
    >>> r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    >>> observability(r, [1.0, 2.0, 3.0], [-3.0, 1.0, 2.0]).full_rank
    True
    >>> rep = observability(r, [0, 0, 5.0], [0, 0, 2.0])
    >>> rep.n_states - rep.rank, rep.unobservable_states()
    (3, ['r1.z', 'r2.z', 'r3.z'])
    """
    import control  # lazy

    r = np.asarray(positions, dtype=float)
    K = r.shape[0]
    r = r - r[reference]
    w = np.atleast_2d(np.asarray(w, dtype=float))
    dw = np.atleast_2d(np.asarray(dw, dtype=float))
    pos_idx = [k for k in range(K) if reference_free or k != reference]
    n_const = 3 * len(pos_idx) + (3 * K if estimate_accel_bias else 0)
    n_pts = w.shape[0]
    n_all = _N_MOTION * n_pts + n_const
    A = np.zeros((n_all, n_all))
    Cs = []
    for i, (wi, dwi) in enumerate(zip(w, dw)):
        m0 = _N_MOTION * i
        A[m0 + 3:m0 + 6, m0 + 6:m0 + 9] = np.eye(3)  # w' = dw
        Jm = accel_jacobian_motion(wi[None], r)[0]  # (K, 3, 9)
        Ar = accel_jacobian_position(wi[None], dwi[None])[0]
        C = np.zeros((3 * K + 3 * n_gyro, n_all))
        c0 = _N_MOTION * n_pts
        for k in range(K):
            C[3 * k:3 * k + 3, m0:m0 + 9] = Jm[k]
            if k in pos_idx:
                j = c0 + 3 * pos_idx.index(k)
                C[3 * k:3 * k + 3, j:j + 3] = Ar
            if estimate_accel_bias:
                kb = k - (k > reference) if k != reference else K - 1
                j = n_all - 3 * K + 3 * kb
                C[3 * k:3 * k + 3, j:j + 3] = np.eye(3)
        for g in range(n_gyro):
            C[3 * K + 3 * g:3 * K + 3 * g + 3, m0 + 3:m0 + 6] = np.eye(3)
        Cs.append(C)
    C = np.vstack(Cs)
    O = control.obsv(A, C)
    if O.shape[0] < n_all:  # fewer rows than states: pad so that Vt is square
        O = np.vstack([O, np.zeros((n_all - O.shape[0], n_all))])
    _, sv, Vt = np.linalg.svd(O, full_matrices=False)
    loss = int(np.sum(sv <= rtol * sv[0]))
    n = _N_MOTION + n_const
    # the unobservable directions seen in the filter's layout: the motion
    # copy of the first point and the constant states
    null = Vt[n_all - loss:].T
    null = np.vstack([null[:_N_MOTION], null[_N_MOTION * n_pts:]])
    basis = np.linalg.qr(null)[0] if loss else np.zeros((n, 0))
    rank = n - loss
    return ObservabilityReport(rank=rank, n_states=n, singular_values=sv,
                               unobservable=basis,
                               state_names=_state_names(K, reference, reference_free,
                                                        estimate_accel_bias))
