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
(:mod:`imuarray.fusion.model`, its one-sample form
:func:`~imuarray.fusion.model.accel_linearization`) and every valid
gyroscope triad. The gyroscope triads all measure ``w``; their readings are
fused into one inverse-variance weighted triad before the update, which is
exact (the information adds up).

Numerics: the filter keeps the **information matrix** ``Λ = P⁻¹`` of the
state, not ``P``. Each accelerometer row touches only the nine motion
states, its own position and its own bias, so the update ``Λ⁺ = Λ + Hᵀ R⁻¹
H`` is a sum of 12 × 12 (15 × 15) blocks, ``O(K)`` work; the state change
``δx = Λ⁺⁻¹ Hᵀ R⁻¹ ν`` costs one Cholesky factorisation of ``Λ⁺`` and
triangular solves — no explicit inverse, no ``n × m`` gain, no ``O(n² m)``
covariance product (with m ≈ n rows per sample, that product is what makes a
covariance-form EKF slow here). The factorisation is of ``Λ⁺`` with its rows
and columns reversed, so that the motion states come last and the motion
rows of ``P⁺`` cost one triangular solve. The prediction is exact in
information form: ``Λ ← F⁻ᵀ Λ F⁻¹`` (row and column axpys, ``F = I + A
dt``), then the process noise by the Woodbury identity, a rank-9 downdate
``Λ − Bᵀ B`` computed so that ``Λ`` stays exactly symmetric. ``P`` itself is
recovered only when asked for (:attr:`ArrayEKF.P`, ``position_cov``, the σ
kept by :meth:`ArrayEKF.run`), with ``dpotri``. The information form is the
same filter as the covariance form in exact arithmetic (the tests hold it
to filterpy's ``ExtendedKalmanFilter.update`` to 1e-9 in units of σ); it
replaces the Joseph form: ``Λ + Hᵀ R⁻¹ H`` is a sum of positive
semi-definite terms, and positive definiteness is checked by the Cholesky
factorisation of every update. The per-triad loops run compiled (numba,
:mod:`imuarray.fusion._ekf_kernels`, compiled on first use and cached);
BLAS is held at one thread around :meth:`ArrayEKF.run`.

Gating, in two stages: each triad's innovation against its prior covariance
(a χ²(3) bound); then, if the NIS of the whole update exceeds its χ²(dof)
bound, the triad that fits worst with all the others (its leave-one-out
statistic ``εᵀ (R − H P⁺ Hᵀ)⁻¹ ε`` above the χ²(3) bound) is left out and the
update redone. The second stage finds a glitch on one accelerometer even
when the prior of ``s`` is too vague for the first stage to see it. The
first stage's ``S_k = H_k P H_kᵀ + R_k`` uses the exact motion rows of ``P``
(kept up to date at every step) and the covariance blocks of the triad's own
position and bias as recovered at most 16 updates before (recovering them at
every step would double its cost). With constant positions (and biases)
those blocks only shrink with time, so ``S_k`` is then the exact one or
slightly larger: the gate errs towards keeping a reading, never towards
rejecting a good one. With a position or bias random walk the blocks are
recovered at every step.

This module imports numpy and scipy; numba, python-control, threadpoolctl and
tqdm are imported only by the functions that need them.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotri
from scipy.special import gammaincinv

from imuarray.errors import FilterDivergence
from imuarray.fusion.model import (MOTION_SLICES, accel_jacobian_motion,
                                   accel_jacobian_position, accel_linearization,
                                   accel_physical, gain_inverse, remove_intrinsics)

__all__ = ["ArrayEKF", "UpdateResult", "FilterResult", "ObservabilityReport",
           "motion_state_space", "observability"]

log = logging.getLogger(__name__)

_N_MOTION = 9
_I3_IDX = np.arange(3)
_S, _W, _DW = MOTION_SLICES["s"], MOTION_SLICES["w"], MOTION_SLICES["dw"]
# updates between two recoveries of the own-state covariance blocks that the
# per-triad gate uses (see the module docstring)
_OWN_REFRESH = 16


_KERNELS = []


def _kernels():
    """The compiled per-step loops (numba, imported and compiled on first
    use so that importing the library stays fast)."""
    if not _KERNELS:
        from imuarray.fusion import _ekf_kernels  # lazy

        _KERNELS.append(_ekf_kernels)
    return _KERNELS[0]


def _spd_inverse_from_factor(L, reversed_order=False):
    """``(L Lᵀ)⁻¹`` from the lower Cholesky factor ``L`` (LAPACK ``dpotri``),
    both triangles filled, exactly symmetric; with ``reversed_order`` ``L``
    is the factor of the matrix with its rows and columns reversed, and the
    inverse is returned in the original order."""
    X, info = dpotri(L, lower=1)
    if info != 0:
        raise FilterDivergence(f"covariance recovery failed (LAPACK info {info})")
    low = np.tril(X)
    out = low + np.tril(X, -1).T
    return np.ascontiguousarray(out[::-1, ::-1]) if reversed_order else out


class _Solution(tuple):
    """One information update: ``(lam, L, dx, Pm, nis, dof)`` — the new
    information matrix, the Cholesky factor of its reversal, the state
    change, the motion rows of the new covariance, the NIS and its degrees of
    freedom. A plain tuple underneath: built once per step."""

    __slots__ = ()
    lam = property(lambda self: self[0])
    L = property(lambda self: self[1])
    dx = property(lambda self: self[2])
    Pm = property(lambda self: self[3])
    nis = property(lambda self: self[4])
    dof = property(lambda self: self[5])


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
        triad's innovation, (m/s²)² (its own-position block may be up to 16
        updates old, never smaller than the exact one: see the module)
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
        # T⁻¹ once, not at every sample
        self._gain_inv = tuple(None if g is None else gain_inverse(g)
                               for g in (self._intrinsics[0], self._intrinsics[2]))

        # state layout: positions of the non-reference triads ascending,
        # biases of ``_order`` = non-reference triads ascending, then the
        # reference (see the module docstring)
        self._nonref = np.array([k for k in range(K) if k != self.reference], dtype=int)
        self._order = np.r_[self._nonref, self.reference]
        self._n_pos = 3 * (K - 1)
        n = _N_MOTION + self._n_pos + (3 * K if self.estimate_accel_bias else 0)
        self.n_states = n
        self._pos = slice(_N_MOTION, _N_MOTION + self._n_pos)
        self._bias = slice(_N_MOTION + self._n_pos, n) if self.estimate_accel_bias else None
        self._r_t = np.zeros((K, 3))  # positions in triad order (reference 0)
        # the own states of every triad (triad order) for the compiled
        # loops: columns [position (3), bias (3)], -1 where absent (the
        # reference's position)
        i3 = np.arange(3)
        n_grp = 2 if self.estimate_accel_bias else 1
        own = -np.ones((K, 3 * n_grp), dtype=np.int64)
        own[self._nonref, :3] = _N_MOTION + 3 * np.arange(K - 1)[:, None] + i3
        if self.estimate_accel_bias:
            own[self._order, 3:6] = self._bias.start + 3 * np.arange(K)[:, None] + i3
        self._own = own
        self._own_kind = np.arange(n_grp, dtype=np.int64)  # 0 position, 1 bias
        # the same, compacted (present states first), for the covariance blocks
        own_c = -np.ones_like(own)
        for k in range(K):
            present = own[k][own[k] >= 0]
            own_c[k, :present.size] = present
        self._own_c = own_c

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
        # workspace of the update's triangular solves (see _ekf_kernels)
        self._rhs = np.zeros((10, n))
        self._noise_cache = None
        self._all_true = {}
        self._x = x
        self._lam = None
        self._P_cache = None
        self._Pm = None
        self._Pown = None
        self._since_refresh = 0
        self._set_pending(P)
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
        """State covariance, shape (n_states, n_states) (a copy), recovered
        from the information matrix the filter keeps (one ``dpotrf`` and
        one ``dpotri``, cached until the state changes)."""
        return self._covariance().copy()

    @P.setter
    def P(self, value):
        v = np.array(value, dtype=float)
        n = self.n_states
        if v.shape != (n, n) or not np.all(np.isfinite(v)):
            raise ValueError(f"P must be finite with shape ({n}, {n}); got {v.shape}")
        self._set_pending(np.ascontiguousarray(0.5 * (v + v.T)))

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
        P = self._covariance()
        Prr = P[self._pos, self._pos].reshape(self.n_accel - 1, 3, self.n_accel - 1, 3)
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
    def _noise_factors(self, dt):
        """``Lq`` (lower triangular, ``Q = Lq Lqᵀ``) and ``Q`` of the motion
        block over ``dt`` (closed form of the Van Loan integral), cached for
        the last ``dt``."""
        cached = self._noise_cache
        if cached is not None and cached[0] == dt:
            return cached[1], cached[2]
        qj, qs = self.jerk_density, self.specific_force_density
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
        self._noise_cache = (dt, Lq, Q)
        return Lq, Q

    def predict(self, dt):
        """Propagate the state and its information over ``dt`` seconds.

        ``Phi = I + A dt`` (the motion model is a chain of integrators) and
        the exact Van Loan noise ``Q`` of the motion block. In information
        form: ``Λ ← F⁻ᵀ Λ F⁻¹`` (row and column axpys), then the noise by
        the Woodbury identity, a rank-9 downdate ``Λ − Bᵀ B``. A random walk
        of the positions or biases (``position_density``,
        ``accel_bias_density`` > 0) goes through the covariance instead
        (two factorisations more per step).

        Parameters
        ----------
        dt : float — s, > 0 (from the timestamps: jitter and dropped samples
            just change it)
        """
        dt = float(dt)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds; got {dt}")
        self._ensure_information()
        walk_r = self.position_density > 0
        walk_b = self._bias is not None and self.accel_bias_density > 0
        if walk_r or walk_b:
            P = self._covariance().copy()
            if walk_r:
                i = np.arange(self._pos.start, self._pos.stop)
                P[i, i] += self.position_density * dt
            if walk_b:
                i = np.arange(self._bias.start, self._bias.stop)
                P[i, i] += self.accel_bias_density * dt
            self._set_pending(P)
            self._ensure_information()
        Lq, Q = self._noise_factors(dt)
        _kernels().predict_motion(self._lam, self._Pm, self._x, dt, Lq, Q)
        self._P_cache = None

    # --------------------------------------------------------------- update --
    def _all_valid(self, count):
        """An all-True mask of shape (count,), made once (nothing writes it;
        not flagged read-only, which would make numba compile a second
        version of the loops for it)."""
        m = self._all_true.get(count)
        if m is None:
            m = self._all_true[count] = np.ones(count, bool)
        return m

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
            accel = remove_intrinsics(accel[None], bias=ab, gain_inv=self._gain_inv[0])[0]
        if gg is not None or gb is not None:
            gyro = remove_intrinsics(gyro[None], bias=gb, gain_inv=self._gain_inv[1])[0]
        return accel, gyro

    def linearize(self):
        """Prediction and Jacobian blocks of Eq. 1 at the current state.

        Returns
        -------
        a_pred : ndarray, shape (K, 3) — predicted specific force at every
            triad (plus the bias states, if any), m/s²
        J_motion : ndarray, shape (K, 3, 9) — d a_k / d[s, w, dw]
        J_position : ndarray, shape (3, 3) — d a_k / d r_k, the same for all k
        """
        x = self._x
        self._r_t[self._nonref] = x[self._pos].reshape(-1, 3)
        a_pred, J, C = accel_linearization(x[_S], x[_W], x[_DW], self._r_t)
        if self._bias is not None:
            a_pred += x[self._own[:, 3:6]]
        return a_pred, J, C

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
        for k in range(K):
            H[3 * k:3 * k + 3, :9] = J[k]
            if k != self.reference:
                i = self._own[k, 0]
                H[3 * k:3 * k + 3, i:i + 3] = Ar
            if self._bias is not None:
                i = self._own[k, 3]
                H[3 * k:3 * k + 3, i:i + 3] = np.eye(3)
        for g in range(gyro_count):
            H[3 * K + 3 * g:3 * K + 3 * g + 3, _W] = np.eye(3)
        return H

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
            If the covariance (or information) matrix lost positive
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
        av = self._all_valid(K) if accel_valid is None else _mask(accel_valid, K, "accel_valid")
        gv = self._all_valid(G) if gyro_valid is None else _mask(gyro_valid, G, "gyro_valid")
        if self._has_intrinsics:
            accel, gyro = self._correct(accel, gyro)
        gvar = self._gyro_variances(G)
        self._ensure_information()
        kern = _kernels()

        a_pred, J, C = self.linearize()
        # innovations, per-triad NIS against the prior, the first stage of
        # the gate (invalid or non-finite readings: zeros, not used)
        gate = self._gate
        nu, S, nis = np.empty((K, 3)), np.empty((K, 3, 3)), np.empty(K)
        keep, gated = np.empty(K, bool), np.empty(K, bool)
        nu_g, nis_g = np.empty((G, 3)), np.empty(G)
        use_g, gated_g = np.empty(G, bool), np.empty(G, bool)
        n_valid, n_keep = kern.prior_stats(
            accel, a_pred, av, J, C, self._accel_var, self._Pm, self._Pown, self._own,
            self._own_kind, gyro, self._x[_W], gv, gvar, math.inf if gate is None else gate,
            nu, S, nis, keep, gated, nu_g, nis_g, use_g, gated_g)
        if n_valid and not n_keep:
            self._rejected_streak += 1
            if self._rejected_streak >= 100:
                raise FilterDivergence(
                    "every valid accelerometer triad was rejected by the gate for 100 "
                    "updates in a row: the filter lost the motion; re-initialise it, or "
                    "raise jerk_density / gate_probability")
        else:
            self._rejected_streak = 0

        sol = self._solve(J, C, nu, keep, nu_g, gvar, use_g)
        if gate is not None and sol.dof and sol.nis > self._total_gate(sol.dof):
            # something does not fit: leave out the worst triad (if it is
            # bad by itself) and redo, at most K // 2 times
            for _ in range(K // 2):
                loo = self._leave_one_out(sol, J, C, keep, nu)
                worst = int(np.argmax(loo))
                if loo[worst] <= gate:
                    break
                keep[worst] = False
                gated[worst] = True
                sol = self._solve(J, C, nu, keep, nu_g, gvar, use_g)
                if not keep.any() or sol.nis <= self._total_gate(sol.dof):
                    break
        # a non-finite δx makes the NIS non-finite too (0 · NaN is NaN)
        if not math.isfinite(sol.nis):
            raise FilterDivergence(
                "the state became non-finite; check the readings' units and noise levels")
        self._x = self._x + sol.dx
        self._lam, self._Pm = sol.lam, sol.Pm
        self._P_cache = None
        if sol.dof:
            self._since_refresh += 1
            if self._since_refresh >= _OWN_REFRESH:
                self._P_cache = _spd_inverse_from_factor(sol.L, reversed_order=True)
                self._refresh_blocks(self._P_cache)

        return UpdateResult(
            accel_innovation=nu, gyro_innovation=nu_g, accel_innovation_cov=S,
            accel_nis=nis, gyro_nis=nis_g, accel_used=keep, gyro_used=use_g,
            accel_gated=gated, gyro_gated=gated_g, nis=sol.nis, dof=sol.dof)

    def _total_gate(self, dof):
        """χ²(dof) bound of the whole update's NIS at the gate probability."""
        bound = self._total_gates.get(dof)
        if bound is None:
            bound = self._total_gates[dof] = _chi2_ppf(self.gate_probability, dof)
        return bound

    def _solve(self, J, C, nu, keep, nu_g, gvar, use_g):
        """The information update with the kept accel triads and the used
        gyro triads: ``Λ⁺ = Λ + Hᵀ R⁻¹ H``, one Cholesky factorisation
        ``Λ⁺ = L Lᵀ`` (reversed order), and triangular solves for the state
        change ``δx = Λ⁺⁻¹ Hᵀ R⁻¹ ν`` and the motion rows of ``P⁺``, all in
        one compiled call (:func:`_ekf_kernels.solve_update`). The NIS
        of the update is ``νᵀ S⁻¹ ν = νᵀ R⁻¹ ν − (Hᵀ R⁻¹ ν)ᵀ δx``
        (Woodbury), without forming ``S``."""
        n = self.n_states
        lam, Lr, dx, Pm = np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty((9, n))
        nis, dof, info = _kernels().solve_update(
            self._lam, J, C, nu, self._accel_var, keep, self._own, self._own_kind, nu_g,
            gvar, use_g, _W.start, lam, Lr, self._rhs, dx, Pm)
        if dof == 0:
            return _Solution((lam, None, dx, self._Pm.copy(), 0.0, 0))
        if info != 0:
            raise FilterDivergence(
                f"the information matrix is not positive definite after the update "
                f"(LAPACK info {info}): the covariance has degenerated; re-initialise "
                "the filter")
        # Lr holds the factor column-major: Lr.T is the lower factor L of the
        # reversed information matrix
        return _Solution((lam, Lr.T, dx, Pm, nis, dof))

    def _leave_one_out(self, sol, J, C, keep, nu):
        """χ²(3) statistic of each kept accel triad against the estimate from
        all the other readings: the posterior residual ``ε = ν − H δx`` over
        its covariance ``R_k − H_k P⁺ H_kᵀ`` (zero for triads not kept)."""
        K = self.n_accel
        P_new = _spd_inverse_from_factor(sol.L, reversed_order=True)
        dx = sol.dx
        eps = nu - J @ dx[:9]
        dr = np.zeros((K, 3))
        dr[self._nonref] = dx[self._pos].reshape(-1, 3)
        eps -= dr @ C.T
        if self._bias is not None:
            eps -= dx[self._own[:, 3:6]]
        S_post = np.empty((K, 3, 3))
        var = self._accel_var
        # H P⁺ Hᵀ + R from the same loop as the prior statistics, then
        # R − H P⁺ Hᵀ = 2 R − (H P⁺ Hᵀ + R)
        _kernels().triad_stats(J, C, np.zeros((K, 3)), var, keep,
                               np.ascontiguousarray(P_new[:9]), self._own_blocks(P_new),
                               self._own, self._own_kind, S_post, np.empty(K))
        D = -S_post[keep]
        D[:, _I3_IDX, _I3_IDX] += 2.0 * var[keep]
        out = np.zeros(K)
        out[keep] = _quadratic_3x3(D, eps[keep])
        return out

    # -------------------------------------------------- covariance recovery --
    def _set_pending(self, P):
        """Take ``P`` as the covariance; it becomes the information matrix
        at the next predict or update (where a non-positive-definite ``P`` is
        reported as a divergence)."""
        self._P_pending = P
        self._lam = None
        self._P_cache = None

    def _ensure_information(self):
        P = self._P_pending
        if P is None:
            return
        L, info = dpotrf(P, lower=1, clean=0, overwrite_a=0)
        if info != 0:
            raise FilterDivergence(
                f"the state covariance is not positive definite (LAPACK info {info}); "
                "re-initialise the filter")
        self._lam = np.ascontiguousarray(_spd_inverse_from_factor(L))
        self._P_pending = None
        self._P_cache = P
        self._Pm = np.ascontiguousarray(P[:9])
        self._refresh_blocks(P)

    def _covariance(self):
        """The full state covariance (recovered from the information matrix
        with one Cholesky factorisation and ``dpotri``, cached until the
        state changes)."""
        if self._P_pending is not None:
            return self._P_pending
        if self._P_cache is None:
            L, info = dpotrf(self._lam.T, lower=1, clean=0, overwrite_a=0)
            if info != 0:
                raise FilterDivergence(
                    f"the information matrix is not positive definite (LAPACK info "
                    f"{info}); re-initialise the filter")
            self._P_cache = _spd_inverse_from_factor(L)
            self._refresh_blocks(self._P_cache)
        return self._P_cache

    def _own_blocks(self, P):
        """The covariance block of each ordered triad's own states (position,
        then bias), shape (K, m, m), zero where a triad has fewer."""
        oc = self._own_c
        valid = oc >= 0
        i = np.where(valid, oc, 0)
        return P[i[:, :, None], i[:, None, :]] * (valid[:, :, None] & valid[:, None, :])

    def _refresh_blocks(self, P):
        self._Pown = self._own_blocks(P)
        self._since_refresh = 0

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
                elif initialize:
                    self.initialize(sample.accel, sample.gyro,
                                    accel_valid=sample.accel_valid,
                                    gyro_valid=sample.gyro_valid)
                try:
                    if t_prev is not None:
                        self.predict(t - t_prev)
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
                    rec["sd"].append(np.sqrt(np.diagonal(self._covariance())[self._pos]))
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


def _mask(valid, count, name):
    """A caller's validity mask as a bool array of shape (count,)."""
    v = np.asarray(valid, dtype=bool)
    if v.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},); got {v.shape}")
    return v


def _length(source):
    try:
        return len(source)
    except TypeError:
        return None
