"""Online self-calibration of an inertial sensor array: a streaming filter
whose state is the array's slow parameters (accelerometer positions and,
optionally, every triad's gain and bias), built for real hand-held
recordings.

What it estimates
-----------------
``θ`` holds, in this order: the position ``r_k`` (m, relative to the
reference triad) of every non-reference accelerometer triad; with
``intrinsics="all"`` also every accelerometer triad's gain ``T_k`` (row
major; the reference's upper triangle only) and bias ``b_k`` (m/s²), and
every gyroscope triad's gain and bias (rad/s); with ``"accel_bias"`` the
accelerometer biases only. Readings follow ``y = T u + b`` with ``u`` from
Eq. 1 (:mod:`imuarray.fusion.model`). The gauge is the batch calibrator's
(H. Carlsson, I. Skog, J. Jaldén, "Self-Calibration of Inertial Sensor
Arrays", IEEE Sensors Journal 21(6), 2021): the reference triad at the
origin, the reference accelerometer's gain upper triangular, the mean of the
gyroscope gains' diagonals one (a pseudo-measurement of weight
``gauge_weight``), the magnitude of gravity known (static poses).

How one sample is used (and why)
--------------------------------
The motion ``m = [s, ω, ω̇]`` of each sample is *not* predicted from the
last one: it is re-estimated from that sample's readings alone, by
Gauss–Newton iterated to convergence at the current ``θ`` (so the bilinear
``ω̇ × r`` and ``ω × (ω × r)`` terms are linearised at the sample's own
motion, never at a prediction), and then eliminated by the Schur
complement. The sample adds its reduced information ``ΔΛ`` and score
``Δg`` to an information filter over ``θ`` (linearised at the current
estimate), and ``θ = Λ⁻¹ η``. With the motion free, the filter is the
streaming form of the batch maximum-likelihood problem
(``calibrate(log, model="full")``): on the five MIMU4444 runs its positions
end 14.2–26.1 µm RMS from the default batch's with the read-out timing on
both sides, 6.8–14.3 µm from ``timing="off"``'s with it off on both
(``benchmarks/bench_ekf_real.py``). A motion model does not help here: at
62.5 Hz a hand-held board's ω̇ changes by thousands of rad/s² from one
sample to the next (no white-jerk model predicts it) and eight
accelerometers and gyroscopes determine the motion of each sample by
themselves.

Weights and honesty
-------------------
The readings of moving samples misfit Eq. 1 by 30–50 times the white noise
(per-chip read-out timing, among others). The filter therefore keeps three
things apart:

* **relative weights**: every reading is weighted by its triad's white-noise
  variance (``accel_std``, ``gyro_std``, by default the within-pose scatter),
  the static poses included — the weighting of the batch calibrator, so the
  estimate follows the batch's;
* **scale**: that information is divided by the misfit scale ``κ̄``, the
  mean over the samples so far of the motion-fitted residual's
  ``χ²/dof`` (each sample's term clipped at 25 κ̄), so that it weighs
  honestly against the priors (the nominal layout, another run's
  calibration). Without it, on the real runs, the first hundred samples of
  slow motion claim a millimetre-level σ and drag the positions by
  centimetres;
* **reported covariance**: a sandwich over score blocks (0.5 s time
  segments and the static poses), as the batch calibrator's; a short record
  has few blocks for many parameters, so each block's score is taken at the
  estimate that leaves it out (CR3) and the sandwich is shrunk towards the
  model covariance scaled by the measured design effect, with the
  Ledoit–Wolf weight (:mod:`imuarray.fusion._online_sandwich`; derivation
  and measurements in ``docs/online_filter.md``). With the defaults
  (read-out timing, misfit weights) σ is 1.25–1.51 times the default
  batch's σ on the five real runs from the nominal layout (median) and
  0.64–0.76 from another run's calibration; on the simulator's
  ``mimu4444-handheld`` regime 95.0 % of the CI test's NEES checkpoints
  lie in the 95 % χ²(21) band (the plain sandwich, before the
  correction, gave a median NEES of 79–80 for 21).

The innovation statistics use a local misfit scale ``κ_t`` (an exponential
average of ``χ²/dof`` with time constant ``misfit_time_constant``): the NIS
is ``(χ² − gᵀ δθ)/κ_t`` over ``dof = rows − 9`` (the motion is fitted; the
information identity ``νᵀ S⁻¹ ν = νᵀ R⁻¹ ν − gᵀ Λ⁺⁻¹ g`` counts the
parameters' uncertainty), mean NIS/dof 1.09–1.21 on the five runs. A triad
whose whitened residual exceeds ``huber`` (in units of ``κ_t``) is
down-weighted by the Huber weight ``huber/z`` instead of being thrown away
(0.33–0.41 % of the triads on the real runs, none to a weight below 0.01);
the χ² gate of :class:`~imuarray.fusion.ekf.ArrayEKF` rejects 83–95 % of
them on the same runs.

What was measured to decide, against the timing-free batch
(``timing="off"``): ``docs/online_filter.md``.

Read-out timing (``timing="auto"``, the default): every chip of a real
board hands over its reading at its own instant, a sawtooth age
``τ_k(t) = P·frac(φ_k + ν_k t)`` behind the sample, and the accelerometers
lag the gyroscopes by ``c``. The filter acquires every chip's sawtooth from
the gyroscope residuals of the first fast samples, then tracks it, and
corrects each sample's readings to the sample's instant with the
first-order timed model before they update ``θ``, the correction's own
per-sample unknowns eliminated with the motion
(:mod:`imuarray.fusion._online_timed`, :mod:`imuarray.fusion._readout_tracker`);
readings taken at one instant leave it off and the result unchanged.
Figures and limits: ``docs/online_filter.md``.

Per-axis sensing points (``axis_offsets``): axis ``a`` of triad ``k`` is Eq. 1
at ``r_k + δ_ka`` in every sample's motion fit, Jacobian and timed fit; on the
real runs (five-run mean offsets) κ̄ falls by 13–22 % and the run-to-run
scatter of the positions from 30.3 to 24.8 µm (``benchmarks/RESULTS_ekf_real.md``).

Misfit weights (``misfit_weights="cells"``, the default unless
``timing="off"``): each moving sample weighted by one over the misfit the
samples before it showed in its cell of ``|ω|``, ``|ω̇|`` (the batch
calibrator's weights, streamed; :mod:`imuarray.fusion._online_weights`).
On the real runs the misfit grows with ``|ω|`` (1–19 times the white noise
below 10 rad/s, 137–416 times it above 20 rad/s), and the weights bring the
positions from nominal to 7.9–10.4 µm of the weighted batch with σ
1.25–1.51 times its σ, where uniform weights end 18.6–30.1 µm away with σ
2.9–3.6 times. Without the read-out timing the misfit is the timing's
unmodelled terms, not a variance, and weighting it makes σ too small
(``docs/online_filter.md``, "Misfit weights").

Static poses (:meth:`OnlineCalibrator.update_static`) enter the same way:
their mean readings ``ȳ_k = T_k g + b_k`` with the pose's gravity ``g`` on
the sphere of known radius as the nuisance, eliminated pose by pose.

This module imports numpy and scipy.
"""

from __future__ import annotations

import math
import numpy as np
from scipy.linalg import cho_factor, cho_solve

from imuarray.errors import FilterDivergence
from imuarray.fusion._checks import axis_offsets_array, noise_std
from imuarray.fusion._online_parts import (
    INTRINSICS, Layout, motion_start, theta_rows)
from imuarray.fusion._online_report import OnlineReport
from imuarray.fusion._online_sandwich import SegmentSandwich
from imuarray.fusion._online_static import StaticPoses
from imuarray.fusion._online_timed import OnlineTiming
from imuarray.fusion._online_weights import MisfitCells, MisfitWarmup
from imuarray.fusion.model import GRAVITY, accel_linearization, axis_offset_linearization
from imuarray.fusion.online_results import OnlineResult, OnlineUpdate

__all__ = ["OnlineCalibrator", "OnlineUpdate", "OnlineResult", "INTRINSICS"]

_RELINEARISE_EVERY = 10  # segments between two relinearisations of the static poses
#: doubles kept for the sandwich segments' informations (n² each, 64 MB):
#: 181 segments (90 s) for 8 + 8 triads with every intrinsic online
_SEGMENT_DOUBLES = 2 ** 23


class OnlineCalibrator(StaticPoses, SegmentSandwich, OnlineReport, OnlineTiming, MisfitWarmup):
    """Streaming self-calibration of an inertial sensor array (see the module).

    Parameters
    ----------
    positions : array_like, shape (K, 3)
        Initial accelerometer positions, m, board frame (the nominal layout
        or a calibration's; made relative to the reference).
    accel_std, gyro_std : float or array_like, shape (K,) / (G,), optional
        White-noise σ per axis and sample (m/s², rad/s): the relative weights.
        Default: the pooled within-pose scatter of the static poses given
        to :meth:`update_static` (or :meth:`run`) before the first moving
        sample; without poses they must be given.
    n_gyro : int, keyword-only — number of gyroscope triads G
    reference : int, keyword-only — the triad fixed at the origin (default 0)
    position_std : float or array_like, shape (K, 3, 3)
        Prior σ of the initial positions, m (default 1 mm), or the prior
        covariance blocks (m²), e.g. a calibration's ``position_cov``.
    intrinsics : {"fixed", "accel_bias", "all"}
        Which intrinsics are states; default ``"all"``. ``"fixed"`` takes
        ``accel_gain``... as known.
    accel_gain, accel_bias, gyro_gain, gyro_bias : array_like, optional
        Initial (or, with ``"fixed"``, known) intrinsics, shapes (K, 3, 3),
        (K, 3), (G, 3, 3), (G, 3); default identity and zero. The reference
        accelerometer gain's lower triangle is kept as given (rotation gauge).
    gyro_gain_std : float
        Prior σ of every gyroscope gain entry (the static poses say nothing
        about them); default 0.05.
    bias_std : float
        Prior σ of the biases that are states, m/s² and rad/s; default 1.0
        (the static poses determine them).
    huber : float or None
        Huber threshold on a triad's whitened residual norm per axis, in
        units of the local misfit; default 5.0. None: no down-weighting.
    misfit_time_constant : float — s, of the local misfit scale κ_t (default 2)
    initial_misfit : float — κ for the first sample (default 1000); from then on both
        scales come from the samples
    segment_seconds : float — s, score segments of the sandwich (default 0.5)
    motion_iterations : int — Gauss–Newton iterations of each sample's motion (3)
    gravity : float — m/s², magnitude of gravity in the static poses
    gauge_weight : float — weight of the gyroscope scale pseudo-measurement
    timing : {"auto", "on", "off"}
        Per-chip read-out timing: looked for in the first fast samples and
        used where the gyroscopes show it (default), always, or never.
        Needs one gyroscope per accelerometer.
    timing_beat : array_like, shape (K,), optional
        Every chip's beat frequency, Hz, e.g. from another recording's
        calibration (``cal.timing.beat``): searched within ±0.3 Hz of it
        instead of ``timing_beat_range``; the phases are acquired again.
    timing_lag, timing_lag_std : float — prior of the accelerometer lag c, s
        (default 0 ± 5 ms; ``cal.timing.lag`` from a calibration)
    timing_period : float — register update period P, s (default 1 ms)
    timing_beat_range : (float, float) — beats searched without ``timing_beat``, Hz
    timing_remainder_std : float — prior σ of each age's per-sample remainder, s
    axis_offsets : array_like, shape (K, 3, 3), optional
        ``δ_ka``, m, ``[triad, board axis, xyz]``: axis ``a`` of triad ``k``
        reads Eq. 1 at ``r_k + δ_ka`` (e.g. a board's ``axis_offsets``; see
        the module). None or zeros: the filter without them, bit for bit.
    misfit_weights : {"auto", "cells", "off"}
        ``"cells"``: each moving sample's accelerometer and gyroscope rows
        weighted by one over the misfit that the samples before it showed
        in its cell of ``|ω|`` and ``|ω̇|`` (the batch calibrator's weights,
        streamed; see the module, "Misfit weights"). ``"off"``: the
        white-noise weights and one misfit scale. Default ``"auto"``:
        ``"cells"``, or ``"off"`` where the filter runs without the read-out
        timing (``timing="off"``, or not one gyroscope per accelerometer, or
        the timing not acquired while the gyroscopes misfit the
        simultaneous model). The choice made is the attribute
        ``misfit_weights``.

    Examples
    --------
    Four triads with known intrinsics, one sample of a simulated spin; the
    motion is fitted and the sample enters:

    >>> import numpy as np
    >>> from imuarray.fusion.model import accel_physical
    >>> r = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]])
    >>> f = OnlineCalibrator(r, accel_std=0.01, gyro_std=0.001, n_gyro=2,
    ...                      intrinsics="fixed")
    >>> w, dw, s = np.array([3.0, -2, 1]), np.array([20.0, 5, -10]), np.array([0, 0, 9.81])
    >>> a = accel_physical(s[None], w[None], dw[None], r)[0]
    >>> res = f.update(a, np.tile(w, (2, 1)), time=0.0)
    >>> res.used, res.dof, np.round(res.motion[3:6], 6)
    (True, 9, array([ 3., -2.,  1.]))
    """

    def __init__(self, positions, *, accel_std=None, gyro_std=None, n_gyro, reference=0,
                 position_std=1e-3, intrinsics="all", accel_gain=None, accel_bias=None,
                 gyro_gain=None, gyro_bias=None, gyro_gain_std=0.05, bias_std=1.0,
                 huber=5.0, misfit_time_constant=2.0, initial_misfit=1000.0,
                 segment_seconds=0.5, motion_iterations=3, gravity=GRAVITY,
                 gauge_weight=1e12, min_rate=0.0, timing="auto", timing_beat=None,
                 timing_lag=None, timing_lag_std=5e-3, timing_period=1e-3,
                 timing_beat_range=(-3.0, 3.0), timing_remainder_std=0.06e-3,
                 axis_offsets=None, misfit_weights="auto"):
        r = np.asarray(positions, dtype=float)
        if r.ndim != 2 or r.shape[1] != 3 or r.shape[0] < 3 or not np.all(np.isfinite(r)):
            raise ValueError(f"positions must be finite metres of shape (K, 3) with K >= 3; "
                             f"got shape {r.shape}")
        K, G = r.shape[0], int(n_gyro)
        self.axis_offsets = axis_offsets_array(axis_offsets, K)  # (K, 3, 3) m or None
        if misfit_weights not in ("auto", "cells", "off"):
            raise ValueError(f"misfit_weights must be 'auto', 'cells' or 'off'; "
                             f"got {misfit_weights!r}")
        self._weights_auto = misfit_weights == "auto"
        if misfit_weights == "auto":
            # without the timing (a gyroscope per accelerometer needed) the
            # misfit is its unmodelled terms, not a variance (and where the
            # timing is looked for and not found, see _online_timed)
            misfit_weights = "off" if timing == "off" or K != G else "cells"
        self._cells = MisfitCells() if misfit_weights == "cells" else None
        self.white_misfit = float(initial_misfit)
        self._chi_white = 0.0
        if G < 1:
            raise ValueError(f"n_gyro must be >= 1; got {n_gyro}")
        if isinstance(reference, bool) or not 0 <= int(reference) < K:
            raise ValueError(f"reference={reference!r} is not a triad index in 0..{K - 1}")
        if intrinsics not in INTRINSICS:
            raise ValueError(f"intrinsics must be one of {INTRINSICS}; got {intrinsics!r}")
        if huber is not None and not (math.isfinite(huber) and huber > 0):
            raise ValueError(f"huber must be a positive number or None; got {huber!r}")
        for name, v in (("misfit_time_constant", misfit_time_constant),
                        ("initial_misfit", initial_misfit), ("segment_seconds", segment_seconds),
                        ("gyro_gain_std", gyro_gain_std), ("bias_std", bias_std),
                        ("gravity", gravity)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number; got {v!r}")
        self.reference = ref = int(reference)
        self.n_accel, self.n_gyro = K, G
        self.intrinsics = intrinsics
        self.min_rate = float(min_rate)
        self.n_slow = 0
        self.huber = huber
        self.gravity = float(gravity)
        self.segment_seconds = float(segment_seconds)
        self.motion_iterations = int(motion_iterations)
        self._alpha = 1.0 - math.exp(-1.0 / (62.5 * misfit_time_constant))
        self._tau = float(misfit_time_constant)
        lay = self._lay = Layout(K, G, ref, intrinsics)
        n = lay.n
        self._Ta = np.tile(np.eye(3), (K, 1, 1)) if accel_gain is None else np.array(accel_gain, float)
        self._ba = np.zeros((K, 3)) if accel_bias is None else np.array(accel_bias, float)
        self._Tg = np.tile(np.eye(3), (G, 1, 1)) if gyro_gain is None else np.array(gyro_gain, float)
        self._bg = np.zeros((G, 3)) if gyro_bias is None else np.array(gyro_bias, float)
        for name, a, shape in (("accel_gain", self._Ta, (K, 3, 3)), ("accel_bias", self._ba, (K, 3)),
                               ("gyro_gain", self._Tg, (G, 3, 3)), ("gyro_bias", self._bg, (G, 3))):
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite with shape {shape}; got {a.shape}")
        th = np.zeros(n)
        rel = r - r[ref]
        for k in range(K):
            th[lay.r[k][lay.r[k] >= 0]] = rel[k][lay.r[k] >= 0]
            th[lay.Ta[k][lay.has_Ta[k]]] = self._Ta[k].ravel()[lay.has_Ta[k]]
            th[lay.ba[k][lay.ba[k] >= 0]] = self._ba[k][lay.ba[k] >= 0]
        for j in range(G):
            th[lay.Tg[j][lay.Tg[j] >= 0]] = self._Tg[j].ravel()[lay.Tg[j] >= 0]
            th[lay.bg[j][lay.bg[j] >= 0]] = self._bg[j][lay.bg[j] >= 0]
        self._th = th
        # honest priors (information, not divided by the misfit scale)
        Lh = np.zeros((n, n))
        ps = np.asarray(position_std, float)
        if ps.shape == (K, 3, 3):
            for k in range(K):
                if k != ref:
                    c = lay.r[k]
                    Lh[np.ix_(c, c)] += np.linalg.inv(0.5 * (ps[k] + ps[k].T) + 1e-14 * np.eye(3))
        else:
            std = noise_std(ps, 1, "position_std")[0] if ps.ndim == 0 else None
            if std is None:
                raise ValueError(f"position_std must be a scalar (m) or have shape ({K}, 3, 3) "
                                 f"(m²); got shape {ps.shape}")
            idx = np.arange(lay.n_r)
            Lh[idx, idx] += 1.0 / std ** 2
        for j in range(G):
            c = lay.Tg[j][lay.Tg[j] >= 0]
            Lh[c, c] += 1.0 / gyro_gain_std ** 2
            c = lay.bg[j][lay.bg[j] >= 0]
            Lh[c, c] += 1.0 / bias_std ** 2
        for k in range(K):
            c = lay.ba[k][lay.ba[k] >= 0]
            Lh[c, c] += 1.0 / bias_std ** 2
            c = lay.Ta[k][lay.has_Ta[k]]
            Lh[c, c] += 1.0 / 0.05 ** 2
        self._prior_diag_var = 1.0 / np.diag(Lh).copy()
        if (lay.Tg >= 0).any():
            cg = np.zeros(n)
            for j in range(G):
                cg[lay.Tg[j, [0, 4, 8]]] = 1.0 / (3 * G)
            Lh += gauge_weight * np.outer(cg, cg)
        self._Lh = Lh
        self._eta_h = Lh @ th
        # white-weighted information of the data (divided by κ̄ when used)
        self._Lw = np.zeros((n, n))
        self._eta_w = np.zeros(n)
        self._cf = None
        self._accel_var = None if accel_std is None else noise_std(accel_std, K, "accel_std") ** 2
        self._gyro_var = None if gyro_std is None else noise_std(gyro_std, G, "gyro_std") ** 2
        self._noise_given = (accel_std is not None, gyro_std is not None)
        self._pose_ss = np.zeros(K)
        self._pose_dof = np.zeros(K)
        self._pose_ss_g = np.zeros(G)
        self._pose_dof_g = np.zeros(G)
        # misfit scales: κ̄ (cumulative, weights) and κ_t (local, NIS and Huber)
        self._kappa0 = float(initial_misfit)
        self._chi_sum = 0.0
        self._dof_sum = 0
        self.misfit_scale = self._kappa0
        self.local_misfit = self._kappa0
        # sandwich: every time segment's information S_g and the part a_g
        # of η_w it added (its score at θ is a_g − S_g θ), kept for the last
        # segments; of older ones, their corrected score when they left
        self._frozen = []  # (corrected in units of Λ, plain white) scores of the segments let go
        self._S_gone = np.zeros((n, n))  # their information, white scale
        self._segs = []  # closed segments (a_g, S_g), white scale
        self._seg_start = (np.zeros(n), np.zeros((n, n)))  # η_w, Λ_w when the open one began
        self._max_segs = max(8, _SEGMENT_DOUBLES // (n * n))
        self._seg_t0 = None
        self._n_seg = 0
        # excitation from the gyroscopes' motion (ω and its difference
        # quotient), not from the fitted ω̇, which follows the noise
        self._exc = np.zeros((K, 3, 3))
        self._w_prev = None
        self._poses = []  # (cols, Λ_p, g_p, θ_lin[cols]) at the last relinearisation
        self._pose_data = []  # (accel mean, counts, gyro mean, counts) of every pose
        self._Ls = np.zeros((n, n))
        self._eta_s = np.zeros(n)
        self._last_t = None
        self.n_used = 0
        self._n_triads = 0
        self._n_down = 0
        self._n_nothing = 0
        self._nis_sum = 0.0
        self._nis_dof = 0
        self._solve()
        self._timing_setup(timing, beat=timing_beat, lag=timing_lag, lag_std=timing_lag_std,
                           period=timing_period, beat_range=timing_beat_range,
                           remainder_std=timing_remainder_std)

    # ------------------------------------------------------------ state --
    def _params(self):
        """Current ``r, T_a, b_a, T_g, b_g`` from ``θ`` (and the fixed values)."""
        lay, th = self._lay, self._th
        K, G = self.n_accel, self.n_gyro
        r = np.zeros((K, 3))
        m = lay.r >= 0
        r[m] = th[lay.r[m]]
        Ta, ba, Tg, bg = self._Ta.copy(), self._ba.copy(), self._Tg.copy(), self._bg.copy()
        Ta.reshape(K, 9)[lay.has_Ta] = th[lay.Ta[lay.has_Ta]]
        m = lay.ba >= 0
        ba[m] = th[lay.ba[m]]
        m = lay.Tg >= 0
        Tg.reshape(G, 9)[m] = th[lay.Tg[m]]
        m = lay.bg >= 0
        bg[m] = th[lay.bg[m]]
        return r, Ta, ba, Tg, bg

    def _information(self):
        """Λ = Λ_white / κ̄ + Λ_prior and η likewise."""
        k = self.misfit_scale
        return (self._Lw + self._Ls) / k + self._Lh, (self._eta_w + self._eta_s) / k + self._eta_h

    def _solve(self):
        Lam, eta = self._information()
        try:
            self._cf = cho_factor(Lam, lower=True, check_finite=False)
        except np.linalg.LinAlgError as exc:
            raise FilterDivergence(
                "the information matrix of the parameters is not positive definite; "
                "re-initialise the filter (a prior σ of zero?)") from exc
        self._th = cho_solve(self._cf, eta, check_finite=False)

    @property
    def positions(self):
        """Position estimates, shape (K, 3), m; the reference row is zero."""
        return self._params()[0]

    @property
    def accel_gain(self):
        """Accelerometer gains, shape (K, 3, 3)."""
        return self._params()[1]

    @property
    def accel_bias(self):
        """Accelerometer biases, shape (K, 3), m/s²."""
        return self._params()[2]

    @property
    def gyro_gain(self):
        """Gyroscope gains, shape (G, 3, 3)."""
        return self._params()[3]

    @property
    def gyro_bias(self):
        """Gyroscope biases, shape (G, 3), rad/s."""
        return self._params()[4]

    @property
    def n_states(self):
        """Length of ``θ``."""
        return self._lay.n

    # --------------------------------------------------------- moving --
    def update(self, accel, gyro, *, time, accel_valid=None, gyro_valid=None):
        """Add one moving sample.

        Parameters
        ----------
        accel : array_like, shape (K, 3) — raw accelerometer readings, m/s²
        gyro : array_like, shape (G, 3) — raw gyroscope readings, rad/s
        time : float, keyword-only — s (segments of the sandwich)
        accel_valid, gyro_valid : array_like of bool, optional

        Returns
        -------
        OnlineUpdate
        """
        K, G = self.n_accel, self.n_gyro
        ya = np.asarray(accel, float)
        yg = np.asarray(gyro, float)
        if ya.shape != (K, 3) or yg.shape != (G, 3):
            raise ValueError(f"accel must have shape ({K}, 3) and gyro ({G}, 3); got "
                             f"{ya.shape}, {yg.shape}")
        av = np.ones(K, bool) if accel_valid is None else np.array(accel_valid, bool)
        gv = np.ones(G, bool) if gyro_valid is None else np.array(gyro_valid, bool)
        return self._timing_update(ya, yg, float(time), av, gv)

    def _update(self, ya, yg, time, av, gv, extra_dof=0, nuisance=None):
        """The update of :meth:`update` on readings at the sample's instant;
        ``extra_dof``: unknowns the readings' timing correction fitted to them
        (the residual has that many degrees of freedom fewer); ``nuisance``:
        their Jacobian and prior (a
        :class:`~imuarray.fusion._online_timed.TimingNuisance`), eliminated
        with the sample's motion."""
        K, G = self.n_accel, self.n_gyro
        av = av & np.isfinite(ya).all(axis=1)
        gv = gv & np.isfinite(yg).all(axis=1)
        ref = self.reference
        if not (gv.any() and av[ref] and av.sum() >= 3):
            return OnlineUpdate(False, np.full(9, np.nan), 0.0, 0, np.zeros(K), np.zeros(G))
        va, vg = self._noise()
        lay = self._lay
        r, Ta, ba, Tg, bg = self._params()
        ia, ig = np.flatnonzero(av), np.flatnonzero(gv)
        # the sample's motion: ω from the gyroscopes, [s, ω̇] linear least
        # squares, then Gauss–Newton on all nine (iterated to the sample)
        m = motion_start(ya, yg, av, gv, r, Ta, ba, Tg, bg, self.axis_offsets)
        wa = wg = 1.0
        if self._cells is not None:
            cell = self._cells.cell(m[3:6], m[6:9])
            if self._t_state not in ("acquire", "warmup"):
                # the buffer's first pass is unweighted: its readings are not
                # yet corrected, and it is taken again with the weights it taught
                wa, wg = self._cells.weights(cell)
        self._excitation(float(time), m[3:6], ia, wa)
        Wwhite = np.concatenate([np.repeat(1.0 / va[ia], 3), np.repeat(1.0 / vg[ig], 3)])
        W0 = Wwhite if self._cells is None else np.concatenate(
            [np.repeat(wa / va[ia], 3), np.repeat(wg / vg[ig], 3)])
        hw = np.ones(ia.size + ig.size)
        Hg_m = np.zeros((3 * ig.size, 9))
        Hg_m[:, 3:6] = Tg[ig].reshape(-1, 3)
        d = None if self.axis_offsets is None else self.axis_offsets[ia]
        for it in range(self.motion_iterations + 1):
            u, J, A = accel_linearization(m[0:3], m[3:6], m[6:9], r[ia])
            if d is not None:  # each axis at its own point: in u (T's rows too) and J
                u_off, J_off = axis_offset_linearization(m[3:6], m[6:9], d)
                u = u + u_off
                J = J + J_off
            ea = ya[ia] - np.einsum("kij,kj->ki", Ta[ia], u) - ba[ia]
            eg = yg[ig] - np.einsum("gij,j->gi", Tg[ig], m[3:6]) - bg[ig]
            e = np.concatenate([ea.ravel(), eg.ravel()])
            if self.huber is not None:
                z = np.sqrt((e * e * W0).reshape(-1, 3).sum(axis=1) / (3 * self.local_misfit))
                hw = np.minimum(1.0, self.huber / np.maximum(z, 1e-300))
            Wt = W0 * np.repeat(hw, 3)
            Hm = np.concatenate([np.einsum("kij,kjc->kic", Ta[ia], J).reshape(-1, 9), Hg_m])
            HmW = Hm * Wt[:, None]
            Nm = HmW.T @ Hm
            gm = HmW.T @ e
            if it == self.motion_iterations:
                break
            m = m + np.linalg.solve(Nm, gm)
        chi_prior = 0.0
        if nuisance is not None:
            # the timing unknowns the correction fitted: eliminated with the
            # motion (the corrected readings say that much less about θ)
            Xn = np.concatenate([nuisance.accel[ia].reshape(-1, nuisance.prior_info.size),
                                 nuisance.gyro[ig].reshape(-1, nuisance.prior_info.size)])
            Hm = np.concatenate([Hm, Xn], axis=1)
            HmW = Hm * Wt[:, None]
            Nm = HmW.T @ Hm
            pi = np.r_[np.zeros(9), nuisance.prior_info]
            Nm[np.diag_indices_from(Nm)] += pi + 1e-12 * np.diag(Nm) + 1e-300
            gm = HmW.T @ e + pi * np.r_[np.zeros(9), nuisance.prior_residual]
            chi_prior = float(nuisance.prior_info @ nuisance.prior_residual ** 2)
        if float(np.linalg.norm(m[3:6])) < self.min_rate:
            self.n_slow += 1
            return OnlineUpdate(False, m, 0.0, 0, np.zeros(K), np.zeros(G))
        # the sample's rows of the Jacobian in θ (only its own columns)
        nr = e.size
        Ht = theta_rows(lay, ia, ig, Ta, A, u, m[3:6], nr)
        used = np.flatnonzero(np.abs(Ht).sum(axis=0) > 0)
        Hu = Ht[:, used]
        HuW = Hu * Wt[:, None]
        Ntm = HuW.T @ Hm
        Xs = np.linalg.solve(Nm, Ntm.T)  # (9 + timing unknowns, nu)
        dL = HuW.T @ Hu - Ntm @ Xs
        dg = HuW.T @ e - Xs.T @ gm
        chi = float(e @ (Wt * e) + chi_prior - gm @ np.linalg.solve(Nm, gm))
        dof = nr - 9 - int(extra_dof)
        # a new sandwich segment begins every segment_seconds
        t = float(time)
        if self._seg_t0 is None:
            self._seg_t0 = t
        elif t - self._seg_t0 >= self.segment_seconds or t < self._seg_t0:
            self._close_segment()
            self._seg_t0 = t
            if self._pose_data and self._n_seg % _RELINEARISE_EVERY == 0:
                self._relinearise_static()
        th_lin = self._th.copy()
        self._Lw[np.ix_(used, used)] += dL
        self._eta_w[used] += dL @ th_lin[used] + dg
        self._solve()
        dth = self._th[used] - th_lin[used]
        if self._cells is not None:
            # the residual at the updated θ (the motion refitted to it), white scale
            e_post = e - Hu @ dth - Hm @ np.linalg.solve(Nm, gm - Ntm.T @ dth)
            na3 = 3 * ia.size
            self._cells.add(cell, float(np.mean(e_post[:na3] ** 2 * Wwhite[:na3])),
                            float(np.mean(e_post[na3:] ** 2 * Wwhite[na3:])))
        # misfit scales (each term clipped at 25 κ): κ_t from the innovation,
        # κ̄ from the posterior residual (the positions' transient left out)
        # NIS against the innovation covariance R + H P Hᵀ (the parameters'
        # uncertainty included), by the information identity
        # νᵀ S⁻¹ ν = νᵀ R⁻¹ ν − gᵀ Λ⁺⁻¹ g, with Λ⁺⁻¹ g the step just taken
        chi_fit = max(chi - dth @ dg, 0.0)
        nis = chi_fit / self.local_misfit if dof > 0 else 0.0
        if dof > 0:
            chi_post = max(chi - 2.0 * dth @ dg + dth @ dL @ dth, 0.0)
            first = self._dof_sum == 0
            self._chi_sum += chi_post if first else min(chi_post, 25.0 * self.misfit_scale * dof)
            self._dof_sum += dof
            self.misfit_scale = max(self._chi_sum / self._dof_sum, 1e-12)
            if self._cells is None:
                self.white_misfit = self.misfit_scale
            else:
                chi_w = float(e_post @ (Wwhite * e_post))
                self._chi_white += chi_w if first else min(chi_w, 25.0 * self.white_misfit * dof)
                self.white_misfit = max(self._chi_white / self._dof_sum, 1e-12)
            if self._dof_sum == dof:  # the first sample replaces the initial guess
                self.local_misfit = max(chi / dof, 1e-12)
            else:
                self.local_misfit += self._alpha * (min(chi / dof, 25.0 * self.local_misfit)
                                                    - self.local_misfit)
        self.n_used += 1
        self._n_triads += hw.size
        self._n_down += int(np.sum(hw < 1.0))
        self._n_nothing += int(np.sum(hw < 0.01))
        self._nis_sum += nis
        self._nis_dof += max(dof, 0)
        aw = np.zeros(K)
        aw[ia] = hw[:ia.size]
        gw = np.zeros(G)
        gw[ig] = hw[ia.size:]
        return OnlineUpdate(True, m, nis, dof, aw, gw)

    @property
    def misfit_weights(self):
        """``"cells"`` or ``"off"``: the misfit weights in use (see the
        constructor's ``misfit_weights``)."""
        return "off" if self._cells is None else "cells"

    def run(self, log_, *, decimate=62, cov_every=10, progress=False, excitation_std=1e-4):
        """Filter a whole recording in time order.

        Samples with a pose label (``log_.pose >= 0``) are gathered pose by
        pose and enter as static poses when the pose ends; the others are
        moving samples (:meth:`update`).

        Parameters
        ----------
        log_ : object
            With ``time`` (n,) s, ``accel`` (n, K, 3) m/s², ``gyro`` (n, G, 3)
            rad/s, ``accel_valid`` (n, K), ``gyro_valid`` (n, G) and
            ``pose`` (n,) int or None (an ``imuarray.datasets.ArrayLog``).
        decimate : int, keyword-only — keep one estimate in this many used samples
        cov_every : int — recompute σ at one kept estimate in this many (the
            final covariance is always exact)
        progress : bool — a tqdm bar on stderr
        excitation_std : float — m, see :meth:`not_excited`

        Returns
        -------
        OnlineResult
            One row per kept estimate; where the recording ends while the
            filter still buffers (:meth:`settle_timing` then takes the
            buffer again), the last row is the state that leaves, at the
            last used sample (a row of its own when decimation kept none
            there).
        """
        from imuarray.fusion.online_run import run_online  # the loop lives there

        return run_online(self, log_, decimate=decimate, cov_every=cov_every, progress=progress,
                          excitation_std=excitation_std)
