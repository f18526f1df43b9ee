"""The streaming extended Kalman filter of an inertial sensor array, its state
augmented with the accelerometer positions.

State vector (board frame, SI units), in this order::

    x = [ s (3), w (3), dw (3), r_k for every k != reference (3 each),
          b_k for every k (3 each, only with ``accel_bias_std``) ]

The motion block ``[s, w, dw]`` is in the order of the shared model
(:data:`imuarray.fusion.model.MOTION_SLICES`); the positions and biases are
in increasing triad index with the reference left out of the positions and
(for the biases) put last.

``w`` angular velocity (rad/s), ``dw`` angular acceleration (rad/s²), ``s``
specific force at the reference triad (m/s²), ``r_k`` the position of
accelerometer triad ``k`` relative to the reference triad (m), ``b_k`` its
bias (m/s²). The reference triad is the gauge: its position is the origin
and is not a state.

Process model (continuous time, exactly discretised with the sample interval
taken from the timestamps): ``dw`` is a random walk driven by angular jerk of
spectral density ``jerk_density``, ``w`` its integral, ``s`` a random walk of
density ``specific_force_density``, the positions (and biases) constant with
an optional random walk. The motion block is a chain of integrators
(``A @ A == 0``), so ``Phi = I + A dt`` and the Van Loan integral is a cubic
in ``dt``; :meth:`ArrayEKF.discretize` computes the same pair with
``control.sample_system`` and ``scipy.linalg.expm`` (Van Loan) and the tests
hold the two equal.

Measurements: every valid accelerometer triad through Eq. 1
(:mod:`imuarray.fusion.model`) and every valid gyroscope triad. The gyroscope
triads all measure ``w``; their readings are fused into one inverse-variance
weighted triad before the update, which is exact (the information adds up).
The update is one Cholesky factorisation of the innovation covariance with
structured products: each accelerometer row touches only the nine motion
states, its own position and its own bias, so ``H P`` costs
``O(rows · 12 · n)``, never a dense ``O(rows · n²)`` product, and ``H P Hᵀ``
is ``H`` applied to the columns of ``H P``. The covariance update is
``P − W Wᵀ`` with ``W = (H P)ᵀ L⁻ᵀ`` (``S = L Lᵀ``); ``W Wᵀ`` is a
symmetric rank-m product and the prediction symmetrises the one block it
could make asymmetric, so ``P`` stays exactly symmetric. This stands in for
the Joseph form: Joseph guards against a gain that is not the optimal one,
whereas here the gain comes from the same Cholesky factor as the update, and
``P − W Wᵀ`` is the Schur complement that the Cholesky factorisation of the
joint covariance of (innovation, state) forms; Joseph's two extra dense
products (≈ 4 n³ flops) would buy nothing, and the divergence guard checks
the diagonal of ``P`` after every update.

Gating, in two stages: each triad's innovation against its prior covariance
(a χ²(3) bound); then, if the NIS of the whole update exceeds its χ²(dof)
bound, the triad that fits worst with all the others (its leave-one-out
statistic ``εᵀ (R − H P⁺ Hᵀ)⁻¹ ε`` above the χ²(3) bound) is left out and the
update redone. The second stage finds a glitch on one accelerometer even
when the prior of ``s`` is too vague for the first stage to see it.

This module imports numpy and scipy; python-control, threadpoolctl and tqdm
are imported only by the functions that need them.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dtrsm
from scipy.linalg.lapack import dpotrf
from scipy.special import gammaincinv

from imuarray.fusion.errors import FilterDivergence
from imuarray.fusion.model import (MOTION_SLICES, accel_jacobian_motion,
                                   accel_jacobian_position, accel_physical,
                                   remove_intrinsics)

__all__ = ["ArrayEKF", "UpdateResult", "FilterResult", "ObservabilityReport",
           "motion_state_space", "observability"]

log = logging.getLogger(__name__)

_N_MOTION = 9
_I3_IDX = np.arange(3)
_S, _W, _DW = MOTION_SLICES["s"], MOTION_SLICES["w"], MOTION_SLICES["dw"]


def _chi2_ppf(p, dof):
    """Quantile of the χ² distribution (scipy.stats is slow to import)."""
    return 2.0 * float(gammaincinv(0.5 * dof, p))


def _per_triad_var(std, count, name):
    """Standard deviations (scalar, (count,) or (count, 3)) as variances of
    shape (count, 3)."""
    a = np.asarray(std, dtype=float)
    if a.ndim == 0:
        a = np.full((count, 3), float(a))
    elif a.shape == (count,):
        a = np.repeat(a[:, None], 3, axis=1)
    elif a.shape != (count, 3):
        raise ValueError(f"{name} must be a scalar or have shape ({count},) or "
                         f"({count}, 3); got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"{name} must be positive and finite")
    return a * a


# ---------------------------------------------------------------- the model --

def _continuous_motion(jerk_density, specific_force_density):
    """Continuous-time motion model ``dx = A x dt + B dβ`` of the state
    ``[s, w, dw]`` with noise intensity ``Qc`` for ``β = [ds, jerk]``.

    Returns
    -------
    A : ndarray, shape (9, 9)
    B : ndarray, shape (9, 6)
    Qc : ndarray, shape (6, 6) — (rad/s³)²/Hz and (m/s³)²/Hz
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

    A, B, _ = _continuous_motion(jerk_density, specific_force_density)
    if C is None:
        C = np.zeros((3, 9))
        C[:, _W] = np.eye(3)
    return control.StateSpace(A, B, C, np.zeros((C.shape[0], B.shape[1])))


def _van_loan(A, BQB, dt):
    """Exact discrete transition and process noise (Van Loan, 1978)."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = BQB
    M[n:, n:] = A.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


# ------------------------------------------------------------ observability --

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
    biases constant) is built as one ``control.StateSpace`` holding a copy
    of the motion states for every operating point ``(w_i, dw_i)`` (the
    motion changes between samples, the positions and biases do not), with
    the measurement Jacobians at those points as outputs; the rank of its
    ``control.obsv`` matrix is reported, as the filter's state count minus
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
    sys = control.StateSpace(A, np.zeros((n_all, 1)), C, np.zeros((C.shape[0], 1)))
    O = control.obsv(sys.A, sys.C)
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


# ----------------------------------------------------------------- results --

@dataclass(frozen=True)
class UpdateResult:
    """What one :meth:`ArrayEKF.update` computed. Entries of triads that were
    masked are zero (and ``*_used`` False).

    Attributes
    ----------
    accel_innovation : ndarray, shape (K, 3) — reading minus prediction, m/s²
    gyro_innovation : ndarray, shape (G, 3) — rad/s
    accel_innovation_cov : ndarray, shape (K, 3, 3) — prior covariance of each
        triad's innovation, (m/s²)²
    accel_nis : ndarray, shape (K,) — per-triad NIS against the prior
    gyro_nis : ndarray, shape (G,)
    accel_used, gyro_used : ndarray of bool, shape (K,), (G,) — valid and
        not gated, i.e. in the update
    accel_gated, gyro_gated : ndarray of bool — valid but rejected by the gate
    nis : float — NIS of everything that entered the update
    dof : int — its degrees of freedom (3 per accel triad + 3 for the fused
        gyroscope triads)
    """

    accel_innovation: np.ndarray
    gyro_innovation: np.ndarray
    accel_innovation_cov: np.ndarray
    accel_nis: np.ndarray
    gyro_nis: np.ndarray
    accel_used: np.ndarray
    gyro_used: np.ndarray
    accel_gated: np.ndarray
    gyro_gated: np.ndarray
    nis: float
    dof: int


@dataclass(frozen=True)
class FilterResult:
    """The output of :meth:`ArrayEKF.run`, kept at the chosen decimation.

    Attributes
    ----------
    time : ndarray, shape (n,) — s
    omega : ndarray, shape (n, 3) — angular velocity, rad/s
    domega : ndarray, shape (n, 3) — angular acceleration, rad/s²
    specific_force : ndarray, shape (n, 3) — at the reference triad, m/s²
    positions : ndarray, shape (n, K, 3) — m, relative to the reference
    position_std : ndarray, shape (n, K, 3) — m, one σ per axis
    nis : ndarray, shape (n,) — NIS of each kept update
    dof : ndarray of int, shape (n,)
    accel_gated : ndarray of int, shape (K,) — updates in which each accel
        triad was rejected by the gate (over all samples, not only kept ones)
    gyro_gated : ndarray of int, shape (G,)
    n_samples : int — samples filtered
    n_skipped : int — samples skipped (time not increasing)
    final_positions : ndarray, shape (K, 3) — m
    final_position_cov : ndarray, shape (K, 3, 3) — m²
    """

    time: np.ndarray
    omega: np.ndarray
    domega: np.ndarray
    specific_force: np.ndarray
    positions: np.ndarray
    position_std: np.ndarray
    nis: np.ndarray
    dof: np.ndarray
    accel_gated: np.ndarray
    gyro_gated: np.ndarray
    n_samples: int
    n_skipped: int
    final_positions: np.ndarray
    final_position_cov: np.ndarray


# ------------------------------------------------------------------ filter --

class ArrayEKF:
    """Streaming EKF of the motion and the accelerometer positions.

    Parameters
    ----------
    positions : array_like, shape (K, 3)
        Initial accelerometer triad positions, m, board frame (made relative
        to the reference triad).
    accel_std : float or array_like, shape (K,) or (K, 3), keyword-only
        White-noise σ of the (intrinsics-corrected) accelerometer readings,
        m/s².
    gyro_std : float or array_like, shape (G,) or (G, 3), keyword-only
        White-noise σ of the gyroscope readings, rad/s (a scalar serves any G).
    position_std : float or array_like, shape (K,), (K, 3) or (K, 3, 3)
        Prior σ of the initial positions (m); a (K, 3, 3) array is taken as
        the prior covariance (m²). Default 1 mm.
    jerk_density : float
        Spectral density of the angular jerk, (rad/s³)²/Hz. Default 1e5,
        for hand-held motion at several hundred °/s sampled at 100 Hz to
        1 kHz.
    specific_force_density : float
        Spectral density of ``ds/dt``, (m/s³)²/Hz. Default 1e4: the
        specific force changes freely, the accelerometers pin it down.
    position_density : float
        Random walk of the positions, m²/s. Default 0 (constant).
    reference : int, keyword-only
        Triad fixed at the origin (the gauge). Default 0.
    accel_bias_std : float, optional
        If given, the K accelerometer biases are states with this prior σ
        (m/s²). A bias common to all triads is then only fixed by this prior
        (it is indistinguishable from ``s``).
    accel_bias_density : float
        Random walk of the biases, (m/s²)²/s. Default 0.
    omega_std, domega_std, specific_force_std : float
        Prior σ of the initial motion (rad/s, rad/s², m/s²). Defaults 10,
        1000, 30: nothing is known, the first update decides.
    gate_probability : float or None
        Probability of the χ² bounds of the gate (see the module): a triad
        whose NIS against the prior, or whose leave-one-out statistic when
        the whole update fails its bound, exceeds the χ²(3) quantile is
        left out of the update and counted. ``None`` disables gating.
        Default 0.9999.
    accel_gain, accel_bias : array_like, shapes (K, 3, 3), (K, 3), optional
        Known intrinsics, removed from every incoming accelerometer reading
        (``u = T⁻¹ (y − b)``).
    gyro_gain, gyro_bias : array_like, shapes (G, 3, 3), (G, 3), optional

    Examples
    --------
    >>> import numpy as np
    >>> from imuarray.fusion.model import accel_physical
    >>> r = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]])
    >>> ekf = ArrayEKF(r, accel_std=0.01, gyro_std=0.001)
    >>> w, dw, s = np.array([3.0, -2, 1]), np.array([20.0, 5, -10]), np.array([0, 0, 9.81])
    >>> a = accel_physical(s[None], w[None], dw[None], r)[0]
    >>> g = np.tile(w, (2, 1))
    >>> ekf.initialize(a, g)  # the motion from this sample (run() does it)
    >>> res = ekf.update(a, g)
    >>> bool(res.accel_used.all()), res.dof
    (True, 15)
    >>> ekf.predict(0.001)
    >>> ekf.positions.shape, ekf.position_cov.shape
    ((4, 3), (4, 3, 3))
    """

    def __init__(self, positions, *, accel_std, gyro_std, position_std=1e-3,
                 jerk_density=1e5, specific_force_density=1e4, position_density=0.0,
                 reference=0, accel_bias_std=None, accel_bias_density=0.0,
                 omega_std=10.0, domega_std=1000.0, specific_force_std=30.0,
                 gate_probability=0.9999, accel_gain=None, accel_bias=None,
                 gyro_gain=None, gyro_bias=None):
        r = np.asarray(positions, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 1:
            raise ValueError(f"positions must have shape (K, 3) in metres; got {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError("positions contain NaN or inf; pass finite metres")
        K = r.shape[0]
        if not 0 <= int(reference) < K:
            raise ValueError(f"reference={reference} is not a triad index in 0..{K - 1}")
        for name, v in (("jerk_density", jerk_density),
                        ("specific_force_density", specific_force_density),
                        ("position_density", position_density),
                        ("accel_bias_density", accel_bias_density)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0; got {v}")
        self.reference = int(reference)
        self.n_accel = K
        self._accel_var = _per_triad_var(accel_std, K, "accel_std")
        self._gyro_std = np.asarray(gyro_std, dtype=float)
        self._gyro_var = None  # (G, 3), fixed at the first update if scalar
        if self._gyro_std.ndim > 0:
            self._gyro_var = _per_triad_var(self._gyro_std, self._gyro_std.shape[0],
                                            "gyro_std")
        else:
            _per_triad_var(self._gyro_std, 1, "gyro_std")
        self.jerk_density = float(jerk_density)
        self.specific_force_density = float(specific_force_density)
        self.position_density = float(position_density)
        self.accel_bias_density = float(accel_bias_density)
        self.estimate_accel_bias = accel_bias_std is not None
        self._gate = None if gate_probability is None else _chi2_ppf(gate_probability, 3)
        self.gate_probability = gate_probability
        self._intrinsics = tuple(None if a is None else np.asarray(a, dtype=float)
                                 for a in (accel_gain, accel_bias, gyro_gain, gyro_bias))

        # state layout: triads are handled internally in the order
        # ``_order`` = non-reference triads ascending, then the reference, so
        # that ordered triad j < K - 1 owns position slot j (and bias slot j)
        self._nonref = np.array([k for k in range(K) if k != self.reference], dtype=int)
        self._order = np.r_[self._nonref, self.reference]
        self._n_pos = 3 * (K - 1)
        n = _N_MOTION + self._n_pos + (3 * K if self.estimate_accel_bias else 0)
        self.n_states = n
        self._pos = slice(_N_MOTION, _N_MOTION + self._n_pos)
        self._bias = slice(_N_MOTION + self._n_pos, n) if self.estimate_accel_bias else None
        self._accel_var_o = self._accel_var[self._order]
        # flat indices of P's process-noise entries (see predict)
        i3 = np.arange(3)
        rows = np.r_[i3, i3 + 3, i3 + 3, i3 + 6, i3 + 6]
        cols = np.r_[i3, i3 + 3, i3 + 6, i3 + 3, i3 + 6]
        self._q_flat = rows * n + cols
        qj, qs = self.jerk_density, self.specific_force_density
        self._q_c1 = np.repeat([qs, 0.0, 0.0, 0.0, qj], 3)
        self._q_c2 = np.repeat([0.0, 0.0, qj / 2, qj / 2, 0.0], 3)
        self._q_c3 = np.repeat([0.0, qj / 3, 0.0, 0.0, 0.0], 3)
        self._r_o = np.zeros((K, 3))  # ordered positions, reference last
        # per ordered triad: the state indices its rows touch, and H there
        d = 12 + (3 if self.estimate_accel_bias else 0)
        blk = np.zeros((K, d), dtype=int)
        blk[:, :9] = np.arange(9)
        blk[:K - 1, 9:12] = _N_MOTION + 3 * np.arange(K - 1)[:, None] + i3
        if self.estimate_accel_bias:
            blk[:, 12:15] = self._bias.start + 3 * np.arange(K)[:, None] + i3
        self._blk_idx = blk
        self._blk_H = np.zeros((K, 3, d))
        if self.estimate_accel_bias:
            self._blk_H[:, :, 12:15] = np.eye(3)

        rel = r - r[self.reference]
        x = np.zeros(n)
        x[self._pos] = rel[self._nonref].ravel()
        P = np.zeros((n, n))
        P[_S, _S] = np.eye(3) * specific_force_std ** 2
        P[_W, _W] = np.eye(3) * omega_std ** 2
        P[_DW, _DW] = np.eye(3) * domega_std ** 2
        Pr = self._prior_position_cov(position_std, K)
        for j, k in enumerate(self._nonref):
            i = _N_MOTION + 3 * j
            P[i:i + 3, i:i + 3] = Pr[k]
        if self.estimate_accel_bias:
            b = self._bias.start
            P[b:, b:] = np.eye(3 * K) * float(accel_bias_std) ** 2
        self._x = x
        self._P = P
        self._rejected_streak = 0
        self._total_gates = {}
        self._has_intrinsics = any(a is not None for a in self._intrinsics)

    # ------------------------------------------------------------ builders --
    @classmethod
    def from_calibration(cls, cal, *, position_std_scale=1.0, accel_std=None,
                         gyro_std=None, jerk_density=1e5, specific_force_density=1e4,
                         position_density=0.0, accel_bias_std=None,
                         gate_probability=0.9999):
        """Build a filter from a batch calibration result.

        Positions and their covariance (the prior) come from ``cal``, as do
        the reference triad, the noise levels and the intrinsics, which the
        filter removes from every incoming reading.

        Parameters
        ----------
        cal : object
            With ``positions`` (K, 3) m relative to the reference,
            ``position_cov`` (K, 3, 3) m², ``reference`` int, ``accel_gain``
            (K, 3, 3) or None, ``accel_bias`` (K, 3) or None, ``gyro_gain``
            (G, 3, 3) or None, ``gyro_bias`` (G, 3) or None, ``accel_std`` and
            ``gyro_std`` (scalar or per triad).
        position_std_scale : float, keyword-only
            Inflate the calibration's position σ by this factor (1 trusts it).
        accel_std, gyro_std : float or array_like, optional
            Override the calibration's noise levels.
        jerk_density, specific_force_density, position_density, accel_bias_std, gate_probability
            As for :class:`ArrayEKF`.

        Returns
        -------
        ArrayEKF

        Examples
        --------
        >>> import numpy as np
        >>> from types import SimpleNamespace
        >>> cal = SimpleNamespace(positions=np.array([[0, 0, 0], [0.01, 0, 0.0]]),
        ...                       position_cov=np.full((2, 3, 3), 0.0) + 1e-10 * np.eye(3),
        ...                       reference=0, accel_gain=None, accel_bias=None,
        ...                       gyro_gain=None, gyro_bias=None, accel_std=0.01,
        ...                       gyro_std=0.002)
        >>> ArrayEKF.from_calibration(cal).n_states
        12
        """
        r = np.asarray(cal.positions, dtype=float)
        ref = int(getattr(cal, "reference", 0))
        cov = getattr(cal, "position_cov", None)
        if cov is None:
            position_std = 1e-3
        else:
            cov = np.array(cov, dtype=float) * float(position_std_scale) ** 2
            cov[ref] = np.eye(3)  # the gauge: not a state, any prior will do
            # a σ of exactly 0 would freeze a state: floor at 1 µm
            position_std = cov + 1e-12 * np.eye(3)
        accel_std = getattr(cal, "accel_std", None) if accel_std is None else accel_std
        gyro_std = getattr(cal, "gyro_std", None) if gyro_std is None else gyro_std
        if accel_std is None or gyro_std is None:
            raise ValueError("the calibration carries no accel_std/gyro_std; "
                             "pass accel_std= and gyro_std=")
        return cls(r, accel_std=accel_std, gyro_std=gyro_std, position_std=position_std,
                   jerk_density=jerk_density, specific_force_density=specific_force_density,
                   position_density=position_density, reference=ref,
                   accel_bias_std=accel_bias_std, gate_probability=gate_probability,
                   accel_gain=getattr(cal, "accel_gain", None),
                   accel_bias=getattr(cal, "accel_bias", None),
                   gyro_gain=getattr(cal, "gyro_gain", None),
                   gyro_bias=getattr(cal, "gyro_bias", None))

    @staticmethod
    def _prior_position_cov(position_std, K):
        a = np.asarray(position_std, dtype=float)
        if a.shape == (K, 3, 3):
            cov = 0.5 * (a + np.swapaxes(a, 1, 2))
        else:
            var = _per_triad_var(a, K, "position_std")
            cov = var[:, :, None] * np.eye(3)
        return cov

    # ----------------------------------------------------------- properties --
    @property
    def x(self):
        """State vector, shape (n_states,) (a copy). Order: see the module."""
        return self._x.copy()

    @x.setter
    def x(self, value):
        v = np.array(value, dtype=float)
        if v.shape != (self.n_states,) or not np.all(np.isfinite(v)):
            raise ValueError(f"x must be finite with shape ({self.n_states},); got {v.shape}")
        self._x = v

    @property
    def P(self):
        """State covariance, shape (n_states, n_states) (a copy)."""
        return self._P.copy()

    @P.setter
    def P(self, value):
        v = np.array(value, dtype=float)
        n = self.n_states
        if v.shape != (n, n) or not np.all(np.isfinite(v)):
            raise ValueError(f"P must be finite with shape ({n}, {n}); got {v.shape}")
        self._P = np.ascontiguousarray(0.5 * (v + v.T))

    @property
    def specific_force(self):
        """Specific force at the reference triad, shape (3,), m/s²."""
        return self._x[_S].copy()

    @property
    def omega(self):
        """Angular velocity estimate, shape (3,), rad/s."""
        return self._x[_W].copy()

    @property
    def domega(self):
        """Angular acceleration estimate, shape (3,), rad/s²."""
        return self._x[_DW].copy()

    @property
    def positions(self):
        """Position estimates, shape (K, 3), m; the reference row is zero."""
        out = np.zeros((self.n_accel, 3))
        out[self._nonref] = self._x[self._pos].reshape(-1, 3)
        return out

    @property
    def position_cov(self):
        """Covariance of each position estimate, shape (K, 3, 3), m²; the
        reference block is zero."""
        out = np.zeros((self.n_accel, 3, 3))
        Prr = self._P[self._pos, self._pos].reshape(self.n_accel - 1, 3, self.n_accel - 1, 3)
        out[self._nonref] = np.einsum("kikj->kij", Prr)
        return out

    @property
    def accel_bias_estimate(self):
        """Accelerometer bias estimates, shape (K, 3), m/s² (None unless
        the biases are states)."""
        if self._bias is None:
            return None
        out = np.empty((self.n_accel, 3))
        out[self._order] = self._x[self._bias].reshape(-1, 3)
        return out

    def state_slices(self):
        """Named slices of the state vector: ``s``, ``w``, ``dw``,
        ``positions`` (the K − 1 non-reference triads in index order) and,
        with biases, ``accel_bias`` (non-reference triads, then the
        reference)."""
        out = dict(MOTION_SLICES, positions=self._pos)
        if self._bias is not None:
            out["accel_bias"] = self._bias
        return out

    # ----------------------------------------------------------- discretise --
    def discretize(self, dt):
        """Transition and process noise of the motion block ``[s, w, dw]``
        over ``dt`` seconds, computed with python-control's
        ``sample_system`` (transition) and Van Loan's matrix exponential
        (noise). :meth:`predict` applies the closed form of the same pair.

        Parameters
        ----------
        dt : float — s

        Returns
        -------
        Phi : ndarray, shape (9, 9)
        Q : ndarray, shape (9, 9)
        """
        import control  # lazy

        sys = motion_state_space(self.jerk_density, self.specific_force_density)
        Phi = control.sample_system(sys, dt, method="zoh").A
        A, B, Qc = _continuous_motion(self.jerk_density, self.specific_force_density)
        _, Q = _van_loan(A, B @ Qc @ B.T, dt)
        return np.asarray(Phi), 0.5 * (Q + Q.T)

    # -------------------------------------------------------------- predict --
    def predict(self, dt):
        """Propagate the state and covariance over ``dt`` seconds.

        ``Phi = I + A dt`` (the motion model is a chain of integrators), so
        ``Phi P Phiᵀ`` is two row/column axpys; the noise is the exact Van
        Loan integral (``q dt³/3``, ``q dt²/2``, ``q dt`` for ``w``/``dw``).

        Parameters
        ----------
        dt : float — s, > 0 (from the timestamps: jitter and dropped samples
            just change it)
        """
        dt = float(dt)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds; got {dt}")
        x, P = self._x, self._P
        x[_W] += dt * x[_DW]
        P[_W, :] += dt * P[_DW, :]
        P[:, _W] += dt * P[:, _DW]
        # every entry but the w-w block was computed the same way on both
        # sides of the diagonal; symmetrising that block keeps P exactly
        # symmetric
        Pww = P[_W, _W]
        Pww += Pww.T.copy()
        Pww *= 0.5
        # noise entries s-s, w-w, w-dw, dw-w, dw-dw: qs dt, qj dt³/3, qj dt²/2, qj dt
        P.ravel()[self._q_flat] += ((self._q_c3 * dt + self._q_c2) * dt + self._q_c1) * dt
        if self.position_density > 0:
            i = np.arange(self._pos.start, self._pos.stop)
            P[i, i] += self.position_density * dt
        if self._bias is not None and self.accel_bias_density > 0:
            i = np.arange(self._bias.start, self._bias.stop)
            P[i, i] += self.accel_bias_density * dt

    # --------------------------------------------------------------- update --
    def _gyro_variances(self, G):
        if self._gyro_var is None or self._gyro_var.shape[0] != G:
            if self._gyro_std.ndim > 0:
                raise ValueError(f"gyro_std has {self._gyro_std.shape[0]} triads but "
                                 f"the reading has {G}")
            self._gyro_var = _per_triad_var(self._gyro_std, G, "gyro_std")
        return self._gyro_var

    def _correct(self, accel, gyro):
        ag, ab, gg, gb = self._intrinsics
        if ag is not None or ab is not None:
            accel = remove_intrinsics(accel[None], ag, ab)[0]
        if gg is not None or gb is not None:
            gyro = remove_intrinsics(gyro[None], gg, gb)[0]
        return accel, gyro

    def _linearize_ordered(self):
        """Eq. 1 and its Jacobians at the state, triads in ``_order``."""
        x = self._x
        K = self.n_accel
        self._r_o[:K - 1] = x[self._pos].reshape(K - 1, 3)
        s, w, dw = x[None, _S], x[None, _W], x[None, _DW]
        a_pred = accel_physical(s, w, dw, self._r_o)[0]
        if self._bias is not None:
            a_pred += x[self._bias].reshape(K, 3)
        J = accel_jacobian_motion(w, self._r_o)[0]
        Ar = accel_jacobian_position(w, dw)[0]
        return a_pred, J, Ar

    def linearize(self):
        """Prediction and Jacobian blocks of Eq. 1 at the current state.

        Returns
        -------
        a_pred : ndarray, shape (K, 3) — predicted specific force at every
            triad (plus the bias states, if any), m/s²
        J_motion : ndarray, shape (K, 3, 9) — d a_k / d[s, w, dw]
        J_position : ndarray, shape (3, 3) — d a_k / d r_k, the same for all k
        """
        a_o, J_o, Ar = self._linearize_ordered()
        a_pred = np.empty_like(a_o)
        J = np.empty_like(J_o)
        a_pred[self._order] = a_o
        J[self._order] = J_o
        return a_pred, J, Ar

    def measurement_matrix(self, gyro_count=1):
        """The dense Jacobian ``H`` of all triads at the current state, for
        comparisons and tests (the filter itself never forms it).

        Parameters
        ----------
        gyro_count : int — number of gyroscope triads G

        Returns
        -------
        ndarray, shape (3 K + 3 G, n_states) — accel rows in triad order,
        then the gyro rows
        """
        _, J, Ar = self.linearize()
        K = self.n_accel
        H = np.zeros((3 * K + 3 * gyro_count, self.n_states))
        for j, k in enumerate(self._order):
            H[3 * k:3 * k + 3, :9] = J[k]
            if j < K - 1:
                i = _N_MOTION + 3 * j
                H[3 * k:3 * k + 3, i:i + 3] = Ar
            if self._bias is not None:
                i = self._bias.start + 3 * j
                H[3 * k:3 * k + 3, i:i + 3] = np.eye(3)
        for g in range(gyro_count):
            H[3 * K + 3 * g:3 * K + 3 * g + 3, _W] = np.eye(3)
        return H

    def _apply_H(self, M, J, Ar, sel):
        """``H M`` for the rows of the ordered accel triads ``sel`` (None:
        all) followed by the three rows of the (fused) gyroscope triad.

        ``M`` has n_states rows (``P``, or ``(H P)ᵀ`` to get ``H P Hᵀ``).
        Each accel row touches the motion rows of ``M``, the rows of its own
        position (through ``Ar``) and of its own bias only.
        """
        K = self.n_accel
        c = M.shape[1]
        if sel is None:
            T, n_nr = K, K - 1
            Ja = J.reshape(3 * K, 9)
            Mr = M[self._pos]
            Mb = None if self._bias is None else M[self._bias]
        else:
            T = sel.size
            n_nr = int(np.count_nonzero(sel < K - 1))
            Ja = J[sel].reshape(3 * T, 9)
            rows3 = 3 * sel[:, None] + np.arange(3)
            Mr = M[(_N_MOTION + rows3[:n_nr]).ravel()]
            Mb = None if self._bias is None else M[(self._bias.start + rows3).ravel()]
        out = np.empty((3 * T + 3, c))
        np.matmul(Ja, M[:9], out=out[:3 * T])
        if n_nr:
            out[:3 * n_nr] += np.matmul(Ar, Mr.reshape(n_nr, 3, c)).reshape(3 * n_nr, c)
        if Mb is not None:
            out[:3 * T] += Mb
        out[3 * T:] = M[_W]
        return out

    def update(self, accel, gyro, *, accel_valid=None, gyro_valid=None):
        """Measurement update with one sample of the array.

        The readings are not changed. Triads that are masked (or hold NaN)
        are left out. The gate: a triad whose NIS against the prior exceeds
        the χ²(3) bound is left out; and when the NIS of the whole update
        exceeds its χ² bound, the triad that fits worst with all the others
        (its leave-one-out statistic above the χ²(3) bound) is left out and
        the update redone, until none is left or half the triads are out.

        Parameters
        ----------
        accel : array_like, shape (K, 3) — accelerometer readings, m/s²
        gyro : array_like, shape (G, 3) — gyroscope readings, rad/s
        accel_valid : array_like of bool, shape (K,), optional — False masks
            a triad out of this update (default all valid)
        gyro_valid : array_like of bool, shape (G,), optional

        Returns
        -------
        UpdateResult

        Raises
        ------
        FilterDivergence
            If an innovation covariance or the state covariance lost positive
            definiteness, the state became non-finite, or every valid
            accelerometer triad was gated for 100 updates in a row.
        """
        K = self.n_accel
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        if accel.shape != (K, 3):
            raise ValueError(f"accel must have shape ({K}, 3); got {accel.shape}")
        if gyro.ndim != 2 or gyro.shape[1] != 3:
            raise ValueError(f"gyro must have shape (G, 3); got {gyro.shape}")
        G = gyro.shape[0]
        av = _valid_mask(accel_valid, accel, "accel_valid")
        gv = _valid_mask(gyro_valid, gyro, "gyro_valid")
        if self._has_intrinsics:
            accel, gyro = self._correct(accel, gyro)
        gvar = self._gyro_variances(G)
        o = self._order

        a_pred, J, Ar = self._linearize_ordered()
        av_o = av[o]
        if av_o.all():
            sel, T = None, K
            nu_o = accel[o] - a_pred
            var_o = self._accel_var_o
        else:
            sel = np.flatnonzero(av_o)
            T = sel.size
            nu_o = accel[o[sel]] - a_pred[sel]
            var_o = self._accel_var_o[sel]
        nu_g = gyro - self._x[_W]
        all_g = gv.all()
        if not all_g:
            nu_g[~gv] = 0.0

        # H P and H P Hᵀ of every valid triad and the gyro rows, no noise
        HP = self._apply_H(self._P, J, Ar, sel)
        S = self._apply_H(np.ascontiguousarray(HP.T), J, Ar, sel)
        m_a = 3 * T
        # per-triad NIS against the prior, accel and gyro in one solve
        blk = np.empty((T + G, 3, 3))
        blk[:T] = np.einsum("kikj->kij", S[:m_a, :m_a].reshape(T, 3, T, 3))
        blk[T:] = S[m_a:, m_a:]
        blk[:, _I3_IDX, _I3_IDX] += np.concatenate([var_o, gvar])
        nus = np.concatenate([nu_o, nu_g])
        nis = _quadratic_3x3(blk, nus)
        nis_o, nis_g = nis[:T], nis[T:]
        if not all_g:
            nis_g[~gv] = 0.0
        gate = self._gate
        if gate is not None:
            keep = nis_o <= gate
            gated_g = nis_g > gate
            use_g = gv & ~gated_g if gated_g.any() else gv
        else:
            keep = np.ones(T, bool)
            gated_g = np.zeros(G, bool)
            use_g = gv
        if T and not keep.any():
            self._rejected_streak += 1
            if self._rejected_streak >= 100:
                raise FilterDivergence(
                    "every valid accelerometer triad was rejected by the gate for 100 "
                    "updates in a row: the filter lost the motion; re-initialise it, or "
                    "raise jerk_density / gate_probability")
        else:
            self._rejected_streak = 0

        # the gyro triads in the update are fused into one
        if use_g.any():
            if use_g.all():
                wgt = 1.0 / gvar
            else:
                wgt = np.where(use_g[:, None], 1.0 / gvar, 0.0)
            r_g = 1.0 / wgt.sum(axis=0)
            z_g = r_g * np.einsum("gi,gi->i", wgt, nu_g)
        else:
            r_g = z_g = None
        x_new, P_new, nis_total, dof, dx = self._solve(HP, S, keep, m_a, nu_o, var_o, z_g, r_g)
        if gate is not None and keep.any() and nis_total > self._total_gate(dof):
            # something does not fit: leave out the worst triad (if it is
            # bad by itself) and redo, at most K // 2 times
            for _ in range(K // 2):
                loo = self._leave_one_out(P_new, dx, J, Ar, sel, keep, nu_o, var_o)
                worst = int(np.argmax(loo))
                if loo[worst] <= gate:
                    break
                keep[worst] = False
                S = self._apply_H(HP.T, J, Ar, sel)
                x_new, P_new, nis_total, dof, dx = self._solve(
                    HP, S, keep, m_a, nu_o, var_o, z_g, r_g)
                if not keep.any() or nis_total <= self._total_gate(dof):
                    break
        if not (math.isfinite(nis_total) and math.isfinite(float(dx.sum()))
                and np.diagonal(P_new).min() > 0):
            raise FilterDivergence(
                "the state became non-finite or the covariance lost positive "
                "definiteness; check the readings' units and noise levels")
        self._x, self._P = x_new, P_new

        # results in triad order
        idx = o if sel is None else o[sel]
        accel_nu = np.zeros((K, 3))
        accel_nu[idx] = nu_o
        accel_S = np.zeros((K, 3, 3))
        accel_S[idx] = blk[:T]
        accel_nis = np.zeros(K)
        accel_nis[idx] = nis_o
        used = np.zeros(K, bool)
        used[idx] = keep
        return UpdateResult(
            accel_innovation=accel_nu, gyro_innovation=nu_g,
            accel_innovation_cov=accel_S, accel_nis=accel_nis, gyro_nis=nis_g,
            accel_used=used, gyro_used=use_g, accel_gated=av & ~used,
            gyro_gated=gated_g, nis=nis_total, dof=dof)

    def _total_gate(self, dof):
        """χ²(dof) bound of the whole update's NIS at the gate probability."""
        bound = self._total_gates.get(dof)
        if bound is None:
            bound = self._total_gates[dof] = _chi2_ppf(self.gate_probability, dof)
        return bound

    def _solve(self, HP, S, keep, m_a, nu_o, var_o, z_g, r_g):
        """One Cholesky update with the kept accel triads and the fused gyro
        triad (if ``z_g`` is not None). ``S`` (no noise yet) may be
        overwritten; ``HP`` is not. Returns the new state, covariance, NIS,
        its dof and the state change."""
        all_kept = keep.all()
        if all_kept and z_g is not None:
            nu = np.concatenate([nu_o.ravel(), z_g])
            rvar = np.concatenate([var_o.ravel(), r_g])
        else:
            rows = (3 * np.flatnonzero(keep)[:, None] + _I3_IDX).ravel()
            if z_g is not None:
                rows = np.r_[rows, m_a + _I3_IDX]
            else:
                z_g = r_g = np.zeros(0)
            HP = HP[rows]
            S = S[np.ix_(rows, rows)]
            nu = np.concatenate([nu_o[keep].ravel(), z_g])
            rvar = np.concatenate([var_o[keep].ravel(), r_g])
        m = nu.size
        if m == 0:
            return self._x.copy(), self._P.copy(), 0.0, 0, np.zeros(self.n_states)
        S.ravel()[::m + 1] += rvar
        L, info = dpotrf(S.T, lower=1, clean=0, overwrite_a=1)
        if info != 0:
            raise FilterDivergence(
                f"innovation covariance is not positive definite (LAPACK info {info}); "
                "the covariance has degenerated: re-initialise the filter")
        W = dtrsm(1.0, L, HP.T, side=1, lower=1, trans_a=1)  # (HP)ᵀ L⁻ᵀ, (n, m)
        e = dtrsm(1.0, L, nu[:, None], side=0, lower=1)[:, 0]  # L⁻¹ ν
        dx = W @ e
        # P − K S Kᵀ with K = W L⁻¹ (the optimal-gain form). W @ W.T is a
        # symmetric rank-m product (numpy calls syrk), so P stays exactly
        # symmetric without a separate symmetrisation pass
        P = self._P - W @ W.T
        return self._x + dx, P, float(e @ e), m, dx

    def _leave_one_out(self, P_new, dx, J, Ar, sel, keep, nu_o, var_o):
        """χ²(3) statistic of each kept accel triad against the estimate from
        all the other readings: the posterior residual ``ε = ν − H δx`` over
        its covariance ``R_k − H_k P⁺ H_kᵀ`` (zero for triads not kept)."""
        I, Hb = self._blk_idx, self._blk_H
        Hb[:, :, :9] = J
        Hb[:self.n_accel - 1, :, 9:12] = Ar
        if sel is not None:
            I, Hb = I[sel], Hb[sel]
        Pb = P_new[I[:, :, None], I[:, None, :]]
        HPH = np.matmul(np.matmul(Hb, Pb), np.swapaxes(Hb, 1, 2))
        eps = nu_o - np.einsum("kid,kd->ki", Hb, dx[I])
        D = var_o[:, :, None] * np.eye(3) - HPH
        out = np.zeros(nu_o.shape[0])
        out[keep] = np.einsum("ki,ki->k", eps[keep],
                              np.linalg.solve(D[keep], eps[keep][..., None])[..., 0])
        return out

    # ------------------------------------------------------------------ run --
    def run(self, source, *, progress=False, decimate=1, initialize=True):
        """Filter a whole recording, keeping every ``decimate``-th state.

        Parameters
        ----------
        source : iterable
            An ``ArrayLog`` or any iterator of samples with attributes
            ``time`` (s), ``accel`` (K, 3), ``gyro`` (G, 3), ``accel_valid``
            (K,), ``gyro_valid`` (G,).
        progress : bool, keyword-only
            Show a tqdm progress bar on stderr.
        decimate : int, keyword-only
            Keep one filtered state in ``decimate`` (memory is bounded by the
            kept states; the gate counts cover every sample).
        initialize : bool, keyword-only
            Set ``w`` from the first sample's gyroscopes and ``s``, ``dw``
            from its accelerometers (least squares) before filtering, keeping
            the prior covariance. Default True.

        Returns
        -------
        FilterResult

        Raises
        ------
        FilterDivergence
            With the time of the sample at which it happened.
        """
        from threadpoolctl import threadpool_limits  # lazy

        decimate = int(decimate)
        if decimate < 1:
            raise ValueError(f"decimate must be >= 1; got {decimate}")
        it = iter(source)
        if progress:
            import sys

            from tqdm import tqdm
            it = tqdm(it, total=_length(source), file=sys.stderr, unit="sample",
                      desc="filter")
        K = self.n_accel
        rec = {k: [] for k in ("t", "w", "dw", "s", "r", "sd", "nis", "dof")}
        gated_a = np.zeros(K, int)
        gated_g = None
        t_prev = None
        n_done = n_skipped = 0
        with threadpool_limits(limits=1, user_api="blas"):
            for sample in it:
                t = float(sample.time)
                if t_prev is not None:
                    if not t > t_prev:
                        n_skipped += 1
                        log.warning("sample at t=%.9f s is not after t=%.9f s; skipped",
                                    t, t_prev)
                        continue
                    self.predict(t - t_prev)
                elif initialize:
                    self.initialize(sample.accel, sample.gyro,
                                    accel_valid=sample.accel_valid,
                                    gyro_valid=sample.gyro_valid)
                try:
                    res = self.update(sample.accel, sample.gyro,
                                      accel_valid=sample.accel_valid,
                                      gyro_valid=sample.gyro_valid)
                except FilterDivergence as exc:
                    raise FilterDivergence(f"at t={t:.6f} s: {exc}") from exc
                if gated_g is None:
                    gated_g = np.zeros(res.gyro_gated.size, int)
                gated_a += res.accel_gated
                gated_g += res.gyro_gated
                if n_done % decimate == 0:
                    x = self._x
                    rec["t"].append(t)
                    rec["w"].append(x[_W].copy())
                    rec["dw"].append(x[_DW].copy())
                    rec["s"].append(x[_S].copy())
                    rec["r"].append(x[self._pos].copy())
                    rec["sd"].append(np.sqrt(np.diagonal(self._P)[self._pos]))
                    rec["nis"].append(res.nis)
                    rec["dof"].append(res.dof)
                n_done += 1
                t_prev = t
        n_out = len(rec["t"])
        pos = np.zeros((n_out, K, 3))
        sd = np.zeros((n_out, K, 3))
        if n_out:
            pos[:, self._nonref] = np.reshape(rec["r"], (n_out, K - 1, 3))
            sd[:, self._nonref] = np.reshape(rec["sd"], (n_out, K - 1, 3))
        return FilterResult(
            time=np.asarray(rec["t"], float), omega=np.reshape(rec["w"], (n_out, 3)),
            domega=np.reshape(rec["dw"], (n_out, 3)),
            specific_force=np.reshape(rec["s"], (n_out, 3)), positions=pos,
            position_std=sd, nis=np.asarray(rec["nis"], float),
            dof=np.asarray(rec["dof"], int), accel_gated=gated_a,
            gyro_gated=np.zeros(0, int) if gated_g is None else gated_g,
            n_samples=n_done, n_skipped=n_skipped, final_positions=self.positions,
            final_position_cov=self.position_cov)

    def initialize(self, accel, gyro, *, accel_valid=None, gyro_valid=None):
        """Set the motion states from one sample, keeping the covariance.

        ``w`` becomes the mean of the valid gyroscope triads; ``s`` and
        ``dw`` the least-squares solution of Eq. 1 at the current positions
        given that ``w``. Positions and biases are left alone.

        Parameters
        ----------
        accel : array_like, shape (K, 3) — m/s²
        gyro : array_like, shape (G, 3) — rad/s
        accel_valid, gyro_valid : array_like of bool, optional
        """
        accel = np.asarray(accel, dtype=float)
        gyro = np.asarray(gyro, dtype=float)
        av = np.ones(accel.shape[0], bool) if accel_valid is None else np.asarray(accel_valid, bool)
        gv = np.ones(gyro.shape[0], bool) if gyro_valid is None else np.asarray(gyro_valid, bool)
        av = av & np.all(np.isfinite(accel), axis=1)
        gv = gv & np.all(np.isfinite(gyro), axis=1)
        accel, gyro = self._correct(accel, gyro)
        if gv.any():
            self._x[_W] = gyro[gv].mean(axis=0)
        if av.any():
            r = self.positions[av]
            w = self._x[None, _W]
            y = accel[av] - accel_physical(np.zeros((1, 3)), w, np.zeros((1, 3)), r)[0]
            if self._bias is not None:
                y = y - self.accel_bias_estimate[av]
            if av.sum() < 3:  # dw is not determined: set s only
                self._x[_S] = y.mean(axis=0)
            else:
                # y_k = s + dw x r_k is linear in [s, dw]: least squares
                Jm = accel_jacobian_motion(w, r)[0]
                M = np.concatenate([Jm[..., _S], Jm[..., _DW]], axis=2).reshape(-1, 6)
                sol = np.linalg.lstsq(M, y.ravel(), rcond=None)[0]
                self._x[_S] = sol[:3]
                self._x[_DW] = sol[3:]

    def observability(self, w, dw, *, reference_free=False, n_gyro=1):
        """:func:`observability` at this filter's positions and layout."""
        return observability(self.positions, w, dw, reference=self.reference,
                             reference_free=reference_free, n_gyro=n_gyro,
                             estimate_accel_bias=self.estimate_accel_bias)


def _quadratic_3x3(B, v):
    """``v_iᵀ B_i⁻¹ v_i`` for a stack of 3×3 SPD matrices, by an LDLᵀ
    factorisation written out over the stack (no inverse; numpy's batched
    solve costs more for small 3×3 blocks).

    Parameters
    ----------
    B : ndarray, shape (N, 3, 3) — symmetric positive definite
    v : ndarray, shape (N, 3)

    Returns
    -------
    ndarray, shape (N,)
    """
    d0 = B[:, 0, 0]
    l10 = B[:, 1, 0] / d0
    l20 = B[:, 2, 0] / d0
    d1 = B[:, 1, 1] - l10 * B[:, 1, 0]
    l21 = (B[:, 2, 1] - l20 * B[:, 1, 0]) / d1
    d2 = B[:, 2, 2] - l20 * B[:, 2, 0] - l21 * l21 * d1
    y0 = v[:, 0]
    y1 = v[:, 1] - l10 * y0
    y2 = v[:, 2] - l20 * y0 - l21 * y1
    return y0 * y0 / d0 + y1 * y1 / d1 + y2 * y2 / d2


def _valid_mask(valid, readings, name):
    """Validity mask of shape (count,), also False where a reading is not
    finite."""
    count = readings.shape[0]
    finite = np.isfinite(readings).all(axis=1)
    if valid is None:
        return finite
    v = np.asarray(valid, dtype=bool)
    if v.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},); got {v.shape}")
    return v & finite


def _length(source):
    try:
        return len(source)
    except TypeError:
        return None
