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

Process model (:mod:`imuarray.fusion.process`, exactly discretised with the
sample interval taken from the timestamps): ``dw`` a random walk driven by
angular jerk, ``w`` its integral, ``s`` a random walk, the positions (and
biases) constant with an optional random walk.

On real hand-held recordings (62.5 Hz, ω̇ bursts no white-jerk model
predicts, a misfit 30–50 times the white noise, gains off by 1 %) this
filter drifts by millimetres, reports σ 10–100 times too small and its gate
rejects most triads; use :class:`imuarray.fusion.online.OnlineCalibrator`
there, whose module says what was chosen instead and the measurements that
decided it (each sample's motion fitted alone, the gains and biases in the
state, the information divided by the misfit scale, Huber down-weighting, a
sandwich σ). ``ArrayEKF`` remains the fast filter for known intrinsics and
motion its process model describes.

Measurements: every valid accelerometer triad through Eq. 1
(:mod:`imuarray.fusion.model`, its one-sample form
:func:`~imuarray.fusion.model.accel_linearization`) and every valid
gyroscope triad. The gyroscope triads all measure ``w``; their readings are
fused into one inverse-variance weighted triad before the update, which is
exact (the information adds up).

Numerics: the filter keeps the information matrix ``Λ = P⁻¹`` of the
state, not ``P`` (:mod:`imuarray.fusion._ekf_state`); the per-triad loops
run compiled (numba, :mod:`imuarray.fusion._ekf_kernels`, compiled on first
use and cached) or, without numba, in numpy
(:mod:`imuarray.fusion._ekf_numpy`, their test oracle); BLAS is held at one
thread around :meth:`ArrayEKF.run`.

Gating, in two stages: each triad's innovation against its prior covariance
(a χ²(3) bound); then, if the NIS of the whole update exceeds its χ²(dof)
bound, the triad that fits worst with all the others (its leave-one-out
statistic ``εᵀ (R − H P⁺ Hᵀ)⁻¹ ε`` above the χ²(3) bound) is left out and the
update redone. The second stage finds a glitch on one accelerometer even
when the prior of ``s`` is too vague for the first stage to see it. The
first stage's ``S_k = H_k P H_kᵀ + R_k`` uses the exact motion rows of ``P``
(kept up to date at every step) and the covariance blocks of the triad's own
position and bias as recovered at most 16 updates before (recovering them at
every step, from the update's Cholesky factor, would add half a step at
32 + 32 triads: 73 µs against a 140 µs step, ``benchmarks/RESULTS_ekf.md``).
With constant positions (and biases)
those blocks only shrink with time, so ``S_k`` is then the exact one or
slightly larger: the gate errs towards keeping a reading, never towards
rejecting a good one. With a position or bias random walk the blocks are
recovered at every step.

Read-out timing: a chip of a real array reads its sensors at its own
instant (on the MIMU4444 a sawtooth age ``τ_k(t) = P·frac(φ_k + ν_k t)``
and accelerometers ``c`` ≈ 1.5 ms behind the gyroscopes). Built from a
calibration that carries it (``from_calibration``, ``cal.timing``), the
filter brings every sample's readings to the frame's instant before the
update, at first order, with the batch's own per-sample fit
(:mod:`imuarray.fusion._ekf_timing`; ``Calibration.apply`` does the same).
Chosen over states for ``ṡ``, ``ω̇_g`` and the ages because ``ṡ`` carries
aliased vibration (41 % of the power of ``s`` lies at 20–31 Hz on the real
runs) that no process model predicts, so a state would hold nothing beyond
the sample itself, and because the filter's state, step and gate stay as
they are. On the calibration's recording the calibration's sawtooth is used
(the corrected readings are then the batch's, exactly); on another one the
beats and ``c`` hold (properties of the board) but the phases do not: they
are acquired from the first fast samples and tracked. ``timing="auto"``
tells the two apart by the acquired phases; ``timing=False`` switches the
correction off (the filter is then the one without timing, bit for bit).

Per-axis sensing points (``axis_offsets``, the accelerometer size effect):
axis ``a`` of triad ``k`` is Eq. 1 at ``r_k + δ_ka``, its term and motion
Jacobian added to the prediction and ``H`` at the state
(:func:`~imuarray.fusion.model.axis_offset_linearization`); the position
Jacobian is unchanged. Chosen over correcting the readings at the predicted
motion (the term without its Jacobian), at the same cost: on 30 s at
62.5 Hz with the bottom triads' x and y axes 0.5 mm out both end 13–32 µm
from the truth (without the offsets 129–165 µm, seeds 0–3), their errors
within 0.5 µm of each other; in the online filter with read-out timing the
exact term ends 7–13 µm closer (``benchmarks/RESULTS_ekf_real.md``). The
read-out timing correction fits each sample without them.

This module imports numpy and scipy; numba, python-control, threadpoolctl and
tqdm are imported only by the functions that need them.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from imuarray.fusion._checks import axis_offsets_array
from imuarray.fusion.model import positions_array
from imuarray.fusion._ekf_state import InformationState, per_triad_var, prior_position_cov
from imuarray.fusion._ekf_update import (KERNELS, GatedUpdate, check_mask, chi2_ppf,
                                         load_kernels, update_buffers)
from imuarray.fusion.model import MOTION_SLICES, gain_inverse, remove_intrinsics
from imuarray.fusion.ekf_observability import ObservabilityReport, observability
from imuarray.fusion.process import discretize_motion, motion_noise, motion_state_space
from imuarray.fusion.results import FilterResult, UpdateResult

__all__ = ["ArrayEKF", "UpdateResult", "FilterResult", "ObservabilityReport",
           "motion_state_space", "observability"]

log = logging.getLogger(__name__)

_N_MOTION = 9
_S, _W, _DW = MOTION_SLICES["s"], MOTION_SLICES["w"], MOTION_SLICES["dw"]
# sample intervals whose process noise is kept (see ArrayEKF._noise_factors)
_NOISE_CACHE = 64


# ------------------------------------------------------------------ filter --

class ArrayEKF(InformationState, GatedUpdate):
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
    kernels : {"auto", "numba", "numpy"}, keyword-only
        The per-step loops: compiled (numba) or their numpy reference.
        ``"auto"`` (default) takes numba unless it is not installed or
        ``NUMBA_DISABLE_JIT=1`` is set. Both compute the same filter.
    readout_timing : object, optional, keyword-only
        Per-chip read-out timing of the array (a ``TimingEstimate``:
        ``period`` s, ``phase`` (K,) cycles, ``beat`` (K,) Hz, ``lag`` s,
        ``remainder_std`` s): the readings of every sample are brought to
        the frame's instant before the update (see the module).
    timing : {"auto", "recording", "track", "off"} or bool, keyword-only
        Where the ages come from with ``readout_timing``: ``"recording"``
        its sawtooth on the log's time axis (the recording it was estimated
        on); ``"track"`` its beats and lag, the phases acquired from the
        log and tracked; ``"auto"`` (default, or True) the acquired phases
        decide between the two; ``"off"`` (or False) no correction.
    axis_offsets : array_like, shape (K, 3, 3), optional, keyword-only
        Each accelerometer axis's sensing point, m, board frame, indexed
        ``[triad, board axis, xyz]``: axis ``a`` of triad ``k`` is Eq. 1
        at ``r_k + δ_ka`` (see the module). None or zeros: one point per
        triad (the filter is then the one without offsets, bit for bit).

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
                 gyro_gain=None, gyro_bias=None, kernels="auto", readout_timing=None,
                 timing="auto", axis_offsets=None):
        r = positions_array(positions, reference)
        K = r.shape[0]
        offsets = axis_offsets_array(axis_offsets, K)
        if kernels not in KERNELS:
            raise ValueError(f"kernels must be one of {KERNELS}; got {kernels!r}")
        self.kernels = kernels
        for name, v in (("jerk_density", jerk_density),
                        ("specific_force_density", specific_force_density),
                        ("position_density", position_density),
                        ("accel_bias_density", accel_bias_density)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0; got {v}")
        self._accel_var = per_triad_var(accel_std, K, "accel_std")
        self._gyro_std = np.asarray(gyro_std, dtype=float)
        self._gyro_var = None  # (G, 3), fixed at the first update if scalar
        if self._gyro_std.ndim > 0:
            self._gyro_var = per_triad_var(self._gyro_std, self._gyro_std.shape[0],
                                            "gyro_std")
        else:
            per_triad_var(self._gyro_std, 1, "gyro_std")
        self.jerk_density = float(jerk_density)
        self.specific_force_density = float(specific_force_density)
        self.position_density = float(position_density)
        self.accel_bias_density = float(accel_bias_density)
        self._gate = None if gate_probability is None else chi2_ppf(gate_probability, 3)
        self.gate_probability = gate_probability
        self._intrinsics = tuple(None if a is None else np.asarray(a, dtype=float)
                                 for a in (accel_gain, accel_bias, gyro_gain, gyro_bias))
        # T⁻¹ once, not at every sample
        self._gain_inv = tuple(None if g is None else gain_inverse(g)
                               for g in (self._intrinsics[0], self._intrinsics[2]))

        InformationState.__init__(self, K, reference, accel_bias_std is not None, offsets)
        n = self.n_states
        rel = r - r[self.reference]
        x = np.zeros(n)
        x[self._pos] = rel[self._nonref].ravel()
        P = np.zeros((n, n))
        P[_S, _S] = np.eye(3) * specific_force_std ** 2
        P[_W, _W] = np.eye(3) * omega_std ** 2
        P[_DW, _DW] = np.eye(3) * domega_std ** 2
        Pr = prior_position_cov(position_std, K)
        for j, k in enumerate(self._nonref):
            i = _N_MOTION + 3 * j
            P[i:i + 3, i:i + 3] = Pr[k]
        if self.estimate_accel_bias:
            b = self._bias.start
            P[b:, b:] = np.eye(3 * K) * float(accel_bias_std) ** 2
        # workspace of the update's triangular solves (see _ekf_kernels)
        self._rhs = np.zeros((10, n))
        self._work_nn = np.empty((n, n))
        # an update writes its information matrix, factor, state change and
        # covariance rows into the set of these that does not hold the prior
        self._solution_buffers = tuple(
            (np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty((9, n)))
            for _ in range(2))
        # the Cholesky factor of the last update while the state has not
        # moved since (see position_var), and blocks computed from it
        self._factor = None
        self._factor_blocks = None
        self._noise_cache = {}  # dt -> (Lq, Q), see _noise_factors
        self._all_true = {}
        self._x = x
        self._set_pending(P)
        self._rejected_streak = 0
        self._total_gates = {}
        self._has_intrinsics = any(a is not None for a in self._intrinsics)
        self._readout = None
        if readout_timing is not None or timing not in ("auto", True, False, None, "off"):
            from imuarray.fusion._ekf_timing import readout_correction  # lazy

            self._readout = readout_correction(
                readout_timing, timing, positions=r, reference=self.reference,
                intrinsics=self._intrinsics, accel_std=accel_std, gyro_std=gyro_std)

    # ------------------------------------------------------------ builders --
    @classmethod
    def from_calibration(cls, cal, *, position_std_scale=1.0, accel_std=None,
                         gyro_std=None, jerk_density=1e5, specific_force_density=1e4,
                         position_density=0.0, accel_bias_std=None,
                         gate_probability=0.9999, timing="auto"):
        """Build a filter from a batch calibration result.

        Positions and their covariance (the prior) come from ``cal``, as do
        the reference triad, the noise levels and the intrinsics, which the
        filter removes from every incoming reading, and the read-out timing
        (``cal.timing``) where it has one.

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
        timing : {"auto", "recording", "track", "off"} or bool, keyword-only
            As for :class:`ArrayEKF`, ``cal.timing`` the read-out timing
            (a calibration without one gives the filter without timing).

        The calibration's ``axis_offsets`` (each accelerometer axis's sensing
        point, (K, 3, 3) m), if it has them, are the filter's.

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
                   gyro_bias=getattr(cal, "gyro_bias", None),
                   readout_timing=getattr(cal, "timing", None), timing=timing,
                   axis_offsets=getattr(cal, "axis_offsets", None))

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
        return discretize_motion(self.jerk_density, self.specific_force_density, dt)

    # -------------------------------------------------------------- predict --
    def _kernels(self):
        return load_kernels(self.kernels)

    @property
    def kernels_in_use(self):
        """``"numba"`` or ``"numpy"``: the per-step loops this filter runs
        (``kernels="auto"`` resolved; loads them)."""
        return "numba" if self._kernels().__name__.endswith("_ekf_kernels") else "numpy"

    def _noise_factors(self, dt):
        """``Lq`` (lower triangular, ``Q = Lq Lqᵀ``) and ``Q`` of the motion
        block over ``dt`` (closed form of the Van Loan integral), cached by
        the exact value of ``dt``.

        Differences of timestamps ``i / rate`` take a handful of values that
        differ in their last bits (8 at 1 kHz), so a cache of the last
        ``dt`` alone misses at every other step; the cache keeps up to
        ``_NOISE_CACHE`` values and starts afresh when full (a log with
        jitter)."""
        cache = self._noise_cache
        hit = cache.get(dt)
        if hit is not None:
            return hit
        if len(cache) >= _NOISE_CACHE:
            cache.clear()
        hit = cache[dt] = motion_noise(self.jerk_density, self.specific_force_density, dt)
        return hit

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
        noise = self._noise_cache.get(dt)
        Lq, Q = self._noise_factors(dt) if noise is None else noise
        self._kernels().predict_motion(self._lam, self._Pm, self._x, dt, Lq, Q)
        self._P_cache = None
        self._factor = self._factor_blocks = None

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
            self._gyro_var = per_triad_var(self._gyro_std, G, "gyro_std")
        return self._gyro_var

    def _correct(self, accel, gyro):
        ag, ab, gg, gb = self._intrinsics
        if ag is not None or ab is not None:
            accel = remove_intrinsics(accel[None], bias=ab, gain_inv=self._gain_inv[0])[0]
        if gg is not None or gb is not None:
            gyro = remove_intrinsics(gyro[None], bias=gb, gain_inv=self._gain_inv[1])[0]
        return accel, gyro

    def update(self, accel, gyro, *, accel_valid=None, gyro_valid=None, time=None):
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
        time : float, optional — the sample's time, s. With read-out timing
            (:attr:`readout`) the readings are first brought to it; without
            ``time`` they are taken as given (already at the frame instant,
            e.g. from ``readout.correct_log``, as :meth:`run` does)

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
        av = (self._all_valid(K) if accel_valid is None
              else check_mask(accel_valid, K, "accel_valid"))
        gv = self._all_valid(G) if gyro_valid is None else check_mask(gyro_valid, G, "gyro_valid")
        if self._readout is not None and time is not None:
            accel, gyro = self._readout.correct_sample(time, accel, gyro, av, gv)
        out = update_buffers(K, G)
        nu, nu_g, S, nis, nis_g, keep, use_g, gated, gated_g = out
        nis_total, dof = self._update_core(accel, gyro, av, gv, out)
        return UpdateResult(
            accel_innovation=nu, gyro_innovation=nu_g, accel_innovation_cov=S,
            accel_nis=nis, gyro_nis=nis_g, accel_used=keep, gyro_used=use_g,
            accel_gated=gated, gyro_gated=gated_g, nis=nis_total, dof=dof)

    # ------------------------------------------------------------------ run --
    def run(self, source, *, progress=False, decimate=1, initialize=True, std_every=100):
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
        std_every : int, keyword-only
            Recover the position σ at one kept state in ``std_every`` (the
            first one always) and hold it in between. The σ comes from the
            update's Cholesky factor (one triangular inversion, without the
            whole covariance) and changes nothing in the filter; at every
            sample it makes ``run`` about 1.7× slower at 32 + 32 triads and
            1.25× at 8 + 8 (``benchmarks/RESULTS_ekf.md``).
            ``final_position_cov`` is always exact. Default 100; 1 recovers
            it at every kept state.

        Returns
        -------
        FilterResult

        Raises
        ------
        FilterDivergence
            With the time of the sample at which it happened.
        """
        from imuarray.fusion.ekf_run import run_filter

        return run_filter(self, source, progress=progress, decimate=decimate,
                          initialize=initialize, std_every=std_every)

    @property
    def readout(self):
        """The read-out timing correction in use, or None: its ``source``
        ("recording", "acquired", "acquire" before the phases are in, "none"
        without fast motion), ``phase``, ``beat``, ``lag``, ``n_corrected``."""
        return self._readout

    def observability(self, w, dw, *, reference_free=False, n_gyro=1):
        """:func:`observability` at this filter's positions and layout."""
        return observability(self.positions, w, dw, reference=self.reference,
                             reference_free=reference_free, n_gyro=n_gyro,
                             estimate_accel_bias=self.estimate_accel_bias)
