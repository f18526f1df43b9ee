"""Per-chip read-out timing: estimation from the residuals of a calibration.

The chips of an array are not read at the instant the host stamps a sample
frame: each hands over the value its output register holds, and the register
is updated on the chip's own clock. On the MIMU4444 (MPU-9150 chips updating
at about 1 kHz, read at 62.5 Hz) the age of a chip's reading is a sawtooth
over time, ``τ_k(i) = P·frac(φ_k + ν_k t_i)`` (:func:`~imuarray.fusion.model.readout_delay`),
with a beat frequency ``ν_k`` that is a property of the chip, and the
accelerometers lag the gyroscopes by one delay ``c``. At 2000 °/s and
1500 rad/s² a millisecond is worth 26 °/s of gyroscope reading and several
m/s² of accelerometer reading, far above the noise.

The model (:func:`~imuarray.fusion.model.accel_timed`,
:func:`~imuarray.fusion.model.gyro_timed`), first order in ``τ``, adds per
sample the rate of change of the specific force ``ṡ`` and the angular
acceleration at the gyroscopes' instant ``ω̇_g`` to the motion, and per
sample and chip a remainder ``ε_k(i)`` of the sawtooth with a Gaussian prior
(``remainder_std``)::

    accel_k = T_k (s + ω×(ω×r_k) + ω̇×r_k − τ'_k (ṡ + J_ω ω̇)) + b_k
    gyro_k  = T_k (ω + (c − τ'_k) ω̇_g) + b_k,      τ'_k = τ_k + ε_k

Estimation (:func:`estimate_timing`), given a calibration:

1. a delay per reading from the gyroscope residual, ``τ̂ = −(T ω̇)·e/|T ω̇|²``
   (samples with |ω̇| above ``dw_min``); the beat and phase of each chip as
   the peak of the weighted periodogram of ``exp(2πi τ̂/P)`` (a pure tone
   at ``ν_k``); the common ω absorbs the mean of ``τ̂`` over chips, so the
   model's mean is added back and the tones fitted again;
2. per sample, ``[s, ω, ω̇, ṡ, ω̇_g]`` and ``ε`` by block coordinate
   descent (the motion by Gauss–Newton with ``ε`` fixed, then ``ε`` in
   closed form: the model is linear in it), so the cost never rises
   (:mod:`imuarray.fusion.timed_motion`, which
   :func:`~imuarray.fusion.motion.estimate_motion` uses too);
3. ``c`` by a parabola through three values of the concentrated cost;
   the tones fitted again to ``τ + ε``.

A phase shift common to all chips with the same shift of ``c`` leaves the
first-order model unchanged: only the wraps of the sawtooth (where the age
jumps from ``P`` to 0) fix it, which is why ``τ`` is an age in ``[0, P)``
and ``c`` is the lag at age 0.

σ of the beats and phases: the weighted least-squares line of the
demodulated phase on ``[1, t]``, its residual modelled per 1 s bin as white
within the bin, a nugget per bin and a random walk of the phase across bins
(each chip's clock drifts: ±50 µs within a MIMU4444 run), fitted to the
residual's semivariogram at short lags; the beats relative to the other
chips' mean, plus the between-run instability of a chip's beat
(``BEAT_INSTABILITY``). σ of ``c``: the sandwich of the concentrated cost
over time segments (``segment_seconds``, at least 20 of them); the phases'
σ holds that of ``c`` as a common part (the two trade).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from imuarray.calibration._timing_sigma import timing_sigma
from imuarray.calibration.axis_points import (axis_offset_terms, masked_offset_terms,
                                              misfit_weights,
                                              offset_position_sensitivity,
                                              with_offset_uncertainty)
from imuarray.fusion._readout_tracker import DW_MIN, explained_share, gyro_delays
from imuarray.fusion.model import accel_physical, accel_timed, gyro_timed, readout_delay
from imuarray.fusion.timed_motion import remainder, timed_operators, timed_residuals
from imuarray.fusion.timed_motion import timed_motion as _timed_motion

log = logging.getLogger(__name__)

__all__ = ["TimingEstimate", "TimingData", "moving_timing_data", "determined_timing_data",
           "estimate_timing",
           "tone_periodogram", "gyro_delays",
           "calibrate_with_timing", "check_timing", "TIMING_MODES", "EXPLAINED_MIN",
           "timed_readings", "readings_at_ages", "without_offsets",
           "timed_motion", "timing_corrections", "BEAT_INSTABILITY", "TIMING_PASSES",
           "ESTIMATE_ROUNDS", "READINGS_ROUNDS", "GAUSS_NEWTON_STEPS"]


@dataclass(frozen=True, eq=False)
class TimingEstimate:
    """Read-out timing of every chip of an array, as estimated by :func:`calibrate`.

    Convention: the *age* of a reading. Chip k's gyroscope reading of frame i
    was taken at ``t_i − τ_k(i)`` and its accelerometer reading at
    ``t_i − τ_k(i) − c``, ``τ_k(i) = P·frac(φ_k + ν_k t_i)``. The simulator's
    :class:`imuarray.datasets.simulator.ReadoutTiming` describes the same
    physics as a delay after the frame (``t_i + τ``): its beat frequencies
    and phases map to these exactly as ``ν ↦ −ν``, ``φ ↦ −φ`` (mod 1), with
    the same ``c`` (a delay ``P·frac(θ)`` is the age ``P·frac(−θ)`` less one
    period, a shift of every reading alike, which the sample's motion
    absorbs; the wraps stay where they are).

    Attributes
    ----------
    period : float — register update period ``P``, s
    phase, phase_std : ndarray, shape (K,) — sawtooth phase of each chip at
        ``t = 0`` of the log, cycles in ``[0, 1)``, and its σ
    beat, beat_std : ndarray, shape (K,) — beat frequency ``ν_k``, Hz (the
        mean over the record), and its σ relative to the other chips, as a
        property of the chip: the fit's (with the drift of the chip's phase)
        and the chip's change between runs (``BEAT_INSTABILITY``). A beat
        shift common to every chip (the host clock's rate) moves every age
        alike, which only the accelerometer lag's weak information sees
        (``lag_std``); the beats of one chip in two runs agree within these
        σ plus a common shift
    lag, lag_std : float — accelerometer lag behind the gyroscopes ``c``
        at read-out age 0, s, and σ
    remainder_std : float — prior σ of the per-sample remainder ``ε``, s
    remainder_rms : float — RMS of the fitted remainder, s
    explained : float — share of the gyroscope residual variance of the
        calibration without timing (after a common ω offset per sample) that
        the sawtooth explains, minus that of a null test (the sawtooth taken
        40 samples away)
    """

    period: float
    phase: np.ndarray
    phase_std: np.ndarray
    beat: np.ndarray
    beat_std: np.ndarray
    lag: float
    lag_std: float
    remainder_std: float
    remainder_rms: float = float("nan")
    explained: float = float("nan")

    def __post_init__(self):
        for name in ("phase", "phase_std", "beat", "beat_std"):
            a = np.array(getattr(self, name), dtype=float)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        K = self.phase.shape
        if any(getattr(self, n).shape != K for n in ("phase_std", "beat", "beat_std")) \
                or len(K) != 1:
            raise ValueError("phase, phase_std, beat and beat_std must have one shape (K,)")
        if not (np.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period must be a positive number of seconds; got {self.period!r}")

    @property
    def n_chips(self):
        return self.phase.shape[0]

    def delay(self, time):
        """Read-out age ``τ_k(i)``, shape (n, K), s, at the times ``time`` (n,)."""
        return readout_delay(time, self.phase, self.beat, period=self.period)

    def to_dict(self):
        """Plain Python (the ``timing`` block of the calibration file)."""
        return {"period": float(self.period), "phase": self.phase.tolist(),
                "phase_std": self.phase_std.tolist(), "beat": self.beat.tolist(),
                "beat_std": self.beat_std.tolist(), "lag": float(self.lag),
                "lag_std": float(self.lag_std), "remainder_std": float(self.remainder_std),
                "remainder_rms": float(self.remainder_rms), "explained": float(self.explained)}

    @classmethod
    def from_dict(cls, d):
        return cls(**{k: d[k] for k in ("period", "phase", "phase_std", "beat", "beat_std",
                                         "lag", "lag_std", "remainder_std", "remainder_rms",
                                         "explained")})

    def __eq__(self, other):
        if not isinstance(other, TimingEstimate):
            return NotImplemented
        return all(np.array_equal(np.asarray(getattr(self, f)), np.asarray(getattr(other, f)),
                                  equal_nan=True)
                   for f in ("period", "phase", "phase_std", "beat", "beat_std", "lag",
                             "lag_std", "remainder_std", "remainder_rms", "explained"))


def tone_periodogram(time, tau, weight, beats, *, period):
    """Weighted periodogram of ``exp(2πi τ/P)`` at the frequencies ``beats``.

    Parameters
    ----------
    time : ndarray, shape (n,) — s
    tau : ndarray, shape (n,) — delays, s
    weight : ndarray, shape (n,) — ≥ 0
    beats : ndarray, shape (m,) — Hz
    period : float, keyword-only — s

    Returns
    -------
    ndarray, shape (m,), complex — ``Σ w exp(2πi(τ/P − ν t)) / Σ w``: its
    modulus is 1 for a perfect sawtooth at ``ν``, its angle ``2π φ``.
    """
    z = weight * np.exp(2j * np.pi * tau / period)
    out = np.empty(len(beats), complex)
    for a in range(0, len(beats), 256):
        out[a:a + 256] = np.exp(-2j * np.pi * np.outer(beats[a:a + 256], time)) @ z
    return out / max(weight.sum(), 1e-300)


def _fit_tone(time, tau, weight, *, period, lo, hi, step, shifted=None):
    """Beat (Hz) and phase (cycles) of the peak of :func:`tone_periodogram`
    on the grid ``np.arange(lo, hi + step / 2, step)``, refined on 201
    points between the peak's neighbours (in blocks, :func:`_grid_sums`, or
    :func:`_shifted_grid_sums` with its ``shifted`` tables when given);
    the phase at the refined peak."""
    nus = np.arange(lo, hi + step / 2, step)
    p = np.abs(tone_periodogram(time, tau, weight, nus, period=period))
    j = int(np.argmax(p))
    a, b = nus[max(j - 1, 0)], nus[min(j + 1, len(nus) - 1)]
    fine = np.linspace(a, b, 201)
    z = weight * np.exp(2j * np.pi * tau / period)
    if shifted is None:
        pf = _grid_sums(time, z, a, (b - a) / 200, 201)
    else:
        # the bracket spans 0, 1 or 2 grid steps: one table per span
        pf = _shifted_grid_sums(time, z, a, round((b - a) / step) * step / 200, 201, shifted)
    k = int(np.argmax(np.abs(pf)))
    ph = tone_periodogram(time, tau, weight, fine[k:k + 1], period=period)[0]
    return fine[k], (np.angle(ph) / (2 * np.pi)) % 1.0


def _grid_tables(time, lo, step, m):
    """The exponentials of :func:`_grid_sums` on the grid ``lo + j step``,
    j < m, at the times ``time`` (n,): ``(exp(−2πi (lo + bB step) t)``
    (nb, n), ``exp(−2πi q step t)`` (n, B)), B = ⌈√m⌉; the same for every
    series on that grid and times."""
    B = int(np.ceil(np.sqrt(m)))
    nb = -(-m // B)
    return (np.exp(-2j * np.pi * np.outer(lo + np.arange(nb) * B * step, time)),
            np.exp(-2j * np.pi * np.outer(time, np.arange(B) * step)))


def _grid_sums(time, z, lo, step, m, tables=None):
    """``Σ_i z_i exp(−2πi ν_j t_i)`` (complex, shape (m,)) on the grid
    ``ν_j = lo + j step``, j < m, in blocks: with ``j = bB + q``,
    ``exp(−2πi ν_j t)`` is the product of ``exp(−2πi (lo + bB step) t)`` and
    ``exp(−2πi q step t)``, so the m frequencies cost about ``2√m``
    exponentials a sample and one complex matrix product instead of m
    exponentials a sample. ``tables``: :func:`_grid_tables` of that grid
    and times, when several series share them."""
    left_e, right = _grid_tables(time, lo, step, m) if tables is None else tables
    return ((z[None, :] * left_e) @ right).ravel()[:m]


def _shifted_grid_sums(time, z, lo, step, m, tables):
    """:func:`_grid_sums` on the grid ``lo + j step``, j < m, from the
    tables of the grid ``j step`` (kept in the dict ``tables`` per
    ``(step, m)``, the same ``time`` at every call): ``Σ_i z_i exp(−2πi ν_j
    t_i)`` is the sum of ``z_i exp(−2πi lo t_i)`` on that grid, so each
    further grid costs one exponential a sample."""
    key = (float(step), int(m))
    if key not in tables:
        tables[key] = _grid_tables(time, 0.0, step, m)
    return _grid_sums(time, z * np.exp(-2j * np.pi * lo * time), 0.0, step, m, tables[key])


@dataclass
class TimingData:
    """The samples a timing fit works on: ``time`` (n,) s; raw readings
    ``accel`` (n, K, 3) m/s² and ``gyro`` (n, G, 3) rad/s with masks
    ``accel_valid``, ``gyro_valid`` (n, K), (n, G); the calibration's
    ``Ta``, ``ba``, ``Tg``, ``bg`` (gains, biases), positions ``r`` (K, 3) m
    and noise ``sa`` (K,) m/s², ``sg`` (G,) rad/s."""

    time: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    accel_valid: np.ndarray
    gyro_valid: np.ndarray
    Ta: np.ndarray
    ba: np.ndarray
    Tg: np.ndarray
    bg: np.ndarray
    r: np.ndarray
    sa: np.ndarray
    sg: np.ndarray


def _timed_args(pb):
    """The keyword arguments of :mod:`imuarray.fusion.timed_motion`'s
    functions for the samples ``pb``."""
    return dict(ops=timed_operators(pb.r, pb.Ta, pb.sa, pb.Tg, pb.sg),
                accel_valid=pb.accel_valid, gyro_valid=pb.gyro_valid, accel_bias=pb.ba,
                gyro_bias=pb.bg, accel_std=pb.sa, gyro_std=pb.sg)


def _residuals(pb, z, tau, lag, *, jac):
    """Whitened residuals (n, 6K) of the timed model at the per-sample
    unknowns z = [s, ω, ω̇, ṡ, ω̇_g] (n, 15) and delays τ' (n, K); with
    ``jac``, d(model)/dτ' (n, 6K) (per chip: its own 6 rows) and d(model)/dc
    (n, 6K) (:func:`imuarray.fusion.timed_motion.timed_residuals`); the
    second value is None."""
    res, Dt, Dc = timed_residuals(pb.accel, pb.gyro, z=z, delay=tau, lag=lag, jac=jac,
                                  **_timed_args(pb))
    return res, None, Dt, Dc


def timed_motion(pb, z, eps, sawtooth, lag, remainder_std, *, period, iterations=4):
    """Per-sample unknowns of the timed model by block coordinate descent
    (:func:`imuarray.fusion.timed_motion.timed_motion` on the samples ``pb``).

    Returns (z (n, 15), eps (n, K), cost): the cost (whitened residuals and
    the remainder prior) never rises from the start."""
    out = _timed_motion(pb.accel, pb.gyro, z=z, eps=eps, sawtooth=sawtooth, lag=lag,
                        remainder_std=remainder_std, period=period, iterations=iterations,
                        gauss_newton_steps=GAUSS_NEWTON_STEPS, **_timed_args(pb))
    return out.z, out.eps, out.cost


def _remainder(eps, period):
    """ε without its wrap branch (a whole number of periods)."""
    return remainder(eps, period)


def _tone_peak(time, tau, weight, *, period, lo, hi, step, tables=None, shifted=None):
    """The beat of the grid ``np.arange(lo, hi + step / 2, step)`` (Hz) where
    :func:`tone_periodogram` peaks, and its neighbours on the grid (the
    bracket that :func:`_fit_tone` refines).

    The same sums as :func:`tone_periodogram` on that grid, in blocks
    (:func:`_grid_sums`; ``tables``: its exponentials, :func:`_grid_tables`;
    ``shifted``: the tables of :func:`_shifted_grid_sums`, for grids that
    differ in ``lo`` only).
    """
    nus = np.arange(lo, hi + step / 2, step)
    m = nus.size
    z = weight * np.exp(2j * np.pi * tau / period)
    if shifted is not None and tables is None:
        p = np.abs(_shifted_grid_sums(time, z, lo, step, m, shifted))
    else:
        p = np.abs(_grid_sums(time, z, lo, step, m, tables))
    j = int(np.argmax(p))
    return nus[max(j - 1, 0)], nus[min(j + 1, m - 1)]


def timing_corrections(pb, z, tau, lag):
    """The timing terms of the readings: accelerometer (n, K, 3) and
    gyroscope (n, G, 3) readings minus these are the readings at the
    sample's instant (first order)."""
    s, w, dw, sd, dwg = z[:, 0:3], z[:, 3:6], z[:, 6:9], z[:, 9:12], z[:, 12:15]
    da = accel_timed(s, w, dw, sd, pb.r, tau) - accel_physical(s, w, dw, pb.r)
    dg = gyro_timed(w, dwg, tau, lag) - w[:, None, :]
    return (np.einsum("kij,nkj->nki", pb.Ta, da), np.einsum("kij,nkj->nki", pb.Tg, dg))


#: How much a chip's beat moves between runs beyond what one run can show,
#: Hz: on the MIMU4444 (MPU-9150 chips) each chip's beat changes from run to
#: run by about a part per million of its 1 kHz clock, more than the drift of
#: its phase within a run accounts for; this is the value that brings the
#: five shared runs' beats to a χ² of its degrees of freedom (1.05–1.24 mHz
#: leaving out any one run), given each run's own σ. Pass 0 for a board whose
#: chips share one clock, or a record whose beats are steady (simulated).
BEAT_INSTABILITY = 1.1e-3


def estimate_timing(pb, motion, *, period, remainder_std, initial=None, lag0=1.5e-3,
                    dw_min=DW_MIN, beat_range=(-3.0, 3.0), segment_seconds=10.0,
                    rounds=3, beat_instability=BEAT_INSTABILITY, motion_rounds=None,
                    sigma=True):
    """Read-out timing of every chip from the moving samples ``pb`` given a
    calibration (its intrinsics and positions are in ``pb``) and the ML
    motion at it.

    Parameters
    ----------
    pb : TimingData
    motion : tuple (s, w, dw) of ndarrays (n, 3) — the ML motion without timing
    period : float — s
    remainder_std : float — prior σ of the per-sample remainder, s
    initial : TimingEstimate, optional — start (skips the periodogram search)
    lag0 : float — starting ``c`` when ``initial`` is None, s
    beat_instability : float — σ of a chip's beat between runs beyond what
        one run shows, Hz; added to every beat's σ (:data:`BEAT_INSTABILITY`)
    motion_rounds : int, optional — rounds of each per-sample timed solve
        (:data:`ESTIMATE_ROUNDS` when None)
    sigma : bool — compute the σ of the phases, beats and lag; without it
        they are NaN (an estimate that only starts the next one)

    Returns
    -------
    timing : TimingEstimate
    z : ndarray, shape (n, 15) — per-sample [s, ω, ω̇, ṡ, ω̇_g]
    tau : ndarray, shape (n, K) — fitted read-out age (sawtooth + remainder), s
    """
    s, w, dw = motion
    t = pb.time
    nr = ESTIMATE_ROUNDS if motion_rounds is None else int(motion_rounds)
    n, K = pb.accel_valid.shape
    G = pb.gyro_valid.shape[1]
    if G != K:
        raise ValueError(f"read-out timing needs one gyroscope per accelerometer (a chip "
                         f"each); the log has {K} accelerometer and {G} gyroscope triads")
    tau_hat, wt, e, a = gyro_delays(pb.gyro, w, dw, pb.Tg, pb.bg, pb.gyro_valid, dw_min=dw_min)
    gw = pb.gyro_valid / pb.sg[None] ** 2
    shifted = {}  # the refinements' exponentials, per grid step (_shifted_grid_sums)
    if initial is None:
        # only the delays relative to the chips' mean are known from the
        # residual (a common delay is a shift of the sample's instant, which
        # the ML motion absorbs and a motion at the frame instant does not):
        # remove the mean, then add back the model's
        cw = gw * wt
        tau_hat = tau_hat - ((tau_hat * cw).sum(1) / np.maximum(cw.sum(1), 1e-300))[:, None]
        phase, beat = np.zeros(K), np.zeros(K)
        mean_model = np.zeros(n)
        # the sums over the samples that measure some chip's age (the others
        # weigh 0 in every chip's); one grid for every chip and round: its
        # exponentials once
        sel = np.flatnonzero(wt.any(axis=1))
        ts, wts = t[sel], wt[sel]
        tables = _grid_tables(ts, beat_range[0], 2e-3,
                              np.arange(beat_range[0], beat_range[1] + 1e-3, 2e-3).size)
        shifted_sel = {}  # the refinements' tables at these samples' times
        for _ in range(rounds):
            for k in range(K):
                # the grid's peak found fast, then refined as on the whole grid
                x = tau_hat[sel, k] + mean_model[sel]
                lo_k, hi_k = _tone_peak(ts, x, wts[:, k], period=period, lo=beat_range[0],
                                        hi=beat_range[1], step=2e-3, tables=tables)
                beat[k], phase[k] = _fit_tone(ts, x, wts[:, k], period=period, lo=lo_k,
                                              hi=hi_k, step=2e-3, shifted=shifted_sel)
            saw = readout_delay(t, phase, beat, period=period)
            mean_model = (saw * cw).sum(1) / np.maximum(cw.sum(1), 1e-300)
        lag = float(lag0)
    else:
        phase, beat, lag = initial.phase.copy(), initial.beat.copy(), float(initial.lag)
    saw = readout_delay(t, phase, beat, period=period)
    explained = (explained_share(e, a, saw, pb.Tg, pb.sg, pb.gyro_valid)
                 - explained_share(e, a, np.roll(saw, 40, axis=0), pb.Tg, pb.sg, pb.gyro_valid))
    z = np.concatenate([s, w, dw, np.zeros_like(s), dw], axis=1)
    z = np.where(np.isfinite(z), z, 0.0)
    eps = np.zeros((n, K))
    z, eps, J = timed_motion(pb, z, eps, saw, lag, remainder_std, period=period, iterations=nr)
    # c: a parabola through the concentrated cost at c − h, c, c + h
    h = 0.05e-3
    Js = [timed_motion(pb, z, eps, saw, c, remainder_std, period=period, iterations=2)[2]
          for c in (lag - h, lag, lag + h)]
    curv = (Js[2] + Js[0] - 2 * Js[1]) / h ** 2
    if curv > 0:
        lag = float(np.clip(lag - (Js[2] - Js[0]) / (2 * h) / curv, lag - 0.3e-3, lag + 0.3e-3))
    # the tones again, to the sawtooth plus remainder
    at_fit = _residuals(pb, z, saw + eps, lag, jac=True)
    Dt = at_fit[2]
    info = (Dt.reshape(n, 2, K, 3) ** 2).sum(axis=(1, 3))
    total = saw + eps
    new_phase, new_beat = phase.copy(), beat.copy()
    for k in range(K):
        lo_k, hi_k = _tone_peak(t, total[:, k], info[:, k], period=period,
                                lo=beat[k] - 0.01, hi=beat[k] + 0.01, step=1e-4,
                                shifted=shifted)
        new_beat[k], new_phase[k] = _fit_tone(t, total[:, k], info[:, k], period=period,
                                              lo=lo_k, hi=hi_k, step=1e-4, shifted=shifted)
    saw2 = readout_delay(t, new_phase, new_beat, period=period)
    z2, eps2, J2 = timed_motion(pb, z, eps, saw2, lag, remainder_std, period=period,
                                iterations=nr)
    if J2 < J:
        phase, beat, saw, z, eps, J = new_phase, new_beat, saw2, z2, eps2, J2
        at_fit = None
    if sigma:
        # at the refitted tones the residuals again, else those above
        r, _, Dt, Dc = _residuals(pb, z, saw + eps, lag, jac=True) if at_fit is None else at_fit
        phase_std, beat_std, lag_std = timing_sigma(
            t, saw + eps, r, Dt, Dc, phase, beat, curv, period=period,
            segment_seconds=segment_seconds, beat_instability=beat_instability)
    else:
        phase_std, beat_std, lag_std = np.full(K, np.nan), np.full(K, np.nan), float("nan")
    timing = TimingEstimate(period=period, phase=phase, phase_std=phase_std, beat=beat,
                           beat_std=beat_std, lag=lag, lag_std=lag_std,
                           remainder_std=remainder_std,
                           remainder_rms=float(np.sqrt(np.mean(_remainder(eps, period) ** 2))), explained=explained)
    log.info("read-out timing: c = %.3f ± %.3f ms, beats %s Hz, remainder RMS %.3f ms",
             lag * 1e3, lag_std * 1e3, np.round(beat, 3).tolist(), timing.remainder_rms * 1e3)
    return timing, z, saw + eps


# ---------------------------------------------------------------------------
# calibrate with read-out timing: correct the readings, calibrate again
# ---------------------------------------------------------------------------

#: Correct-and-recalibrate passes of :func:`calibrate_with_timing` (its
#: ``iterations`` when not given): on the five MIMU4444 runs a third pass
#: moves the positions by 4.3 µm RMS (their σ about 29 µm) and leaves the
#: run-to-run scatter as it is (31.3 µm RMS); one pass alone leaves them
#: 17 µm away and scatters more (34.0 µm); benchmarks/RESULTS_timing.md.
TIMING_PASSES = 2

#: Rounds of the per-sample timed solve's block coordinate descent
#: (:func:`imuarray.fusion.timed_motion.timed_motion`) in :func:`estimate_timing`
#: (its ``motion_rounds`` when not given); the lag's parabola takes 2 rounds
#: from that solve's result.
ESTIMATE_ROUNDS = 4

#: Gauss–Newton steps in ``z`` per round of every per-sample timed solve, as
#: :func:`imuarray.fusion.timed_motion.timed_motion`'s default (the streaming
#: filter's correction and ``estimate_motion(delay=...)`` equal this solve's);
#: one step a round would leave the five MIMU4444 runs' positions 1.3 µm RMS
#: from two at about 8 % less time (benchmarks/RESULTS_timing.md, "Fewer passes").
GAUSS_NEWTON_STEPS = 2

#: The same in :func:`timed_readings` (its ``motion_rounds`` when not given).
READINGS_ROUNDS = 3

#: The σ factor of the timing's unknowns (:func:`~imuarray.calibration.timed_crb.timing_sigma_factor`)
#: is taken over about this many moving samples (every ``round(n / 2000)``-th):
#: on exp_1 every 4th changes it by at most 0.7 % against every sample, at
#: 0.10 s instead of 0.38 s of CPU.
SIGMA_FACTOR_SAMPLES = 2000

#: What ``calibrate(timing=...)`` accepts.
TIMING_MODES = ("auto", "on", "off")

#: ``timing="auto"`` looks for read-out timing only when the gyroscope
#: residual RMS of the calibration without it is at least this many times
#: the gyroscope noise (median over the triads; 40–50 on the MIMU4444 runs,
#: about 1 on readings that are simultaneous).
MISFIT_MIN = 2.0

#: ``timing="auto"`` keeps the timing when the sawtooth explains at least this
#: share of the gyroscope residual variance beyond the null test.
EXPLAINED_MIN = 0.2


#: Samples whose gyroscope residuals measure the read-out age that the
#: timing needs (:func:`fast_threshold`); the null test of
#: :data:`EXPLAINED_MIN` then decides whether the sawtooth is there. 100
#: lets the 2 s records of ``benchmarks/bench_timing_efficiency.py`` (200
#: samples) find it.
FAST_MIN = 100

#: A gyroscope reading measures its age with σ ``σ_g / |T ω̇|``; motion too
#: slow for :data:`FAST_MIN` samples above ``DW_MIN`` takes the samples
#: where that σ is at most ``period / AGE_SNR`` instead.
AGE_SNR = 20.0


def noise_threshold(gyro_std, period):
    """rad/s²: the |ω̇| at which a gyroscope reading measures its read-out
    age to ``period / AGE_SNR`` (the noisiest gyroscope's)."""
    return AGE_SNR * float(np.max(gyro_std)) / float(period)


def fast_threshold(dw, gyro_std, period):
    """The |ω̇| (rad/s²) above which the moving samples ``dw`` (n, 3) are
    taken to measure every chip's read-out age: ``DW_MIN`` (200 rad/s², the
    online filter's too, :mod:`imuarray.fusion._readout_tracker`) where
    :data:`FAST_MIN` samples exceed it (as on the MIMU4444 runs), else the
    gyroscopes' noise threshold (:func:`noise_threshold`, lower for quiet
    gyroscopes) where that many exceed that; None when neither holds (the
    timing is not identifiable)."""
    mag = np.linalg.norm(np.asarray(dw, float), axis=1)
    if (mag > DW_MIN).sum() >= FAST_MIN:
        return DW_MIN
    low = noise_threshold(gyro_std, period)
    if low < DW_MIN and (mag > low).sum() >= FAST_MIN:
        return low
    return None


def check_timing(timing):
    """``timing`` as one of :data:`TIMING_MODES` (True → "on", False/None → "off")."""
    if timing is True:
        return "on"
    if timing is False or timing is None:
        return "off"
    if timing not in TIMING_MODES:
        raise ValueError(f"timing must be one of {TIMING_MODES} (or True/False); got {timing!r}")
    return timing


def moving_timing_data(log_, cal, pose):
    """The moving samples of ``log_`` (``pose < 0``) that the calibration
    ``cal`` uses, as :class:`TimingData`, and their ML motion ``(s, w, dw)``
    without timing; also their indices in the log."""
    from imuarray.fusion.motion import estimate_motion

    av, gv = np.asarray(log_.accel_valid, bool), np.asarray(log_.gyro_valid, bool)
    ref = cal.reference
    idx = np.flatnonzero((pose < 0) & gv.any(axis=1) & (av.sum(axis=1) >= 3) & av[:, ref])
    K, G = log_.n_accel, log_.n_gyro
    eye = np.broadcast_to(np.eye(3), (K, 3, 3))
    Ta = eye if cal.accel_gain is None else cal.accel_gain
    ba = np.zeros((K, 3)) if cal.accel_bias is None else cal.accel_bias
    Tg = np.broadcast_to(np.eye(3), (G, 3, 3)) if cal.gyro_gain is None else cal.gyro_gain
    bg = np.zeros((G, 3)) if cal.gyro_bias is None else cal.gyro_bias
    ya = np.where(av[idx][..., None], np.asarray(log_.accel)[idx], 0.0)
    yg = np.where(gv[idx][..., None], np.asarray(log_.gyro)[idx], 0.0)
    pb = TimingData(np.asarray(log_.time)[idx], ya, yg, av[idx], gv[idx], np.asarray(Ta),
                  np.asarray(ba), np.asarray(Tg), np.asarray(bg), cal.positions,
                  cal.accel_std, cal.gyro_std)
    m = estimate_motion(ya, yg, cal.positions, accel_std=cal.accel_std, gyro_std=cal.gyro_std,
                        accel_valid=av[idx], gyro_valid=gv[idx], reference=ref,
                        accel_gain=Ta, accel_bias=ba, gyro_gain=Tg, gyro_bias=bg)
    return idx, pb, (m.s, m.w, m.dw)


def determined_timing_data(log_, cal):
    """Every sample of ``log_`` whose motion the calibration ``cal``
    determines, taken as moving, as :func:`moving_timing_data` gives them:
    ``(idx, pb, (s, w, dw))`` with only the samples whose ML motion without
    timing is finite."""
    idx, pb, motion = moving_timing_data(log_, cal, np.full(log_.n_samples, -1))
    ok = np.all(np.isfinite(np.concatenate(motion, axis=1)), axis=1)
    pb = TimingData(*(getattr(pb, f)[ok] for f in ("time", "accel", "gyro", "accel_valid",
                                                 "gyro_valid")),
                    pb.Ta, pb.ba, pb.Tg, pb.bg, pb.r, pb.sa, pb.sg)
    return idx[ok], pb, tuple(m[ok] for m in motion)


def calibrate_with_timing(log_, first, recalibrate, *, mode, trim, period=1e-3,
                          remainder_std=0.06e-3, iterations=None, axis_offsets=None,
                          axis_offset_std=None, weights=False):
    """The calibration ``first`` (without timing) refined with per-chip
    read-out timing: estimate the timing from the moving samples, subtract
    the timing terms from the readings (first order), calibrate again;
    ``iterations`` times (:data:`TIMING_PASSES` when None). ``recalibrate(log, trim, start=, final=)`` is the
    calibration without timing of a log, started from the calibration
    ``start`` (each pass from the one before), with its reported σ only
    where ``final``.

    A log whose reading instants differ from its frame times
    (``log_.reading_time``) takes its ages from them instead, in either mode
    (:func:`imuarray.calibration.reading_times.calibrate_with_reading_times`).

    With ``mode="auto"`` the result is ``first`` itself, unchanged, when
    the timing is not identifiable: the log has not one gyroscope per
    accelerometer, the gyroscopes fit the simultaneous model (residual RMS
    below :data:`MISFIT_MIN` × their noise), too few moving samples whose
    gyroscopes measure their age (:func:`fast_threshold`), or the
    sawtooth explains less than :data:`EXPLAINED_MIN` of the gyroscope
    residual variance beyond a null test (readings taken at one instant).

    ``axis_offsets`` (K, 3, 3) m: per-axis sensing points
    (:mod:`imuarray.calibration.axis_points`), whose terms every pass removes
    from the readings with the timing's, at the same motion; the timing is
    fitted to readings without them. With their σ ``axis_offset_std`` (K,
    3, 3) m, what that σ moves the positions by is reported apart from σ
    (:func:`~imuarray.calibration.axis_points.with_offset_uncertainty`).
    ``weights``: the last pass weights every moving sample by its misfit
    (:func:`~imuarray.calibration.axis_points.misfit_weights`, of the last
    pass's corrected readings at the timed motion; ``recalibrate`` then
    takes ``sample_weights=``); not with ``trim``.
    """
    from dataclasses import replace

    from imuarray.calibration.timed_crb import timing_sigma_factor, with_timing_sigma
    from imuarray.datasets import segment_static

    iterations = TIMING_PASSES if iterations is None else int(iterations)
    # the log's own reading instants, where it has them, give the ages
    # (imuarray.calibration.reading_times): nothing to estimate but c
    from imuarray.calibration import reading_times
    ages = reading_times.known_ages(log_)
    if ages is not None:
        cal = reading_times.calibrate_with_reading_times(log_, first, recalibrate, ages,
                                                         trim=trim, period=period,
                                                         iterations=iterations,
                                                         axis_offsets=axis_offsets)
        return cal
    K, G = log_.n_accel, log_.n_gyro
    if K != G:
        if mode == "on":
            raise ValueError(f"read-out timing needs one gyroscope per accelerometer (a chip "
                             f"each); the log has {K} and {G}: pass timing='off'")
        return first
    misfit = float(np.median(first.residual_rms_gyro / first.gyro_std))
    if mode == "auto" and misfit < MISFIT_MIN:
        return first  # the gyroscopes fit simultaneous readings: nothing to explain
    pose = log_.pose if log_.pose is not None else segment_static(log_).pose
    pose = np.asarray(pose)
    idx, pb, motion = moving_timing_data(log_, first, pose)
    dw_min = fast_threshold(motion[2], first.gyro_std, period)
    if dw_min is None:
        if mode == "on":
            n_fast = int((np.linalg.norm(motion[2], axis=1) > noise_threshold(
                first.gyro_std, period)).sum())
            raise ValueError(f"read-out timing needs fast motion: {n_fast} moving samples "
                             f"above {noise_threshold(first.gyro_std, period):.0f} rad/s² "
                             f"({FAST_MIN} needed); pass timing='off'")
        return first
    logged = log_ if log_.pose is not None else log_.with_pose(pose)
    cal, tm = first, None
    for it in range(iterations):
        if it:
            idx, pb, motion = moving_timing_data(logged, cal, pose)
        if axis_offsets is not None:
            # the timing is fitted to readings without the offsets' terms
            # (at the motion without timing; the timed motion refines it)
            pb = without_offsets(pb, motion, axis_offsets)
        # the σ only of the estimate that is reported: the others start the next
        tm, z, tau = estimate_timing(pb, motion, period=period, remainder_std=remainder_std,
                                     initial=tm, sigma=it == iterations - 1, dw_min=dw_min)
        if it == 0 and mode == "auto" and not tm.explained >= EXPLAINED_MIN:
            log.info("read-out timing not identifiable (explains %.2f of the gyroscope "
                     "residual variance beyond the null test, %.2f needed): left out",
                     tm.explained, EXPLAINED_MIN)
            return first
        da, dg = timing_corrections(pb, z, tau, tm.lag)
        if axis_offsets is not None:
            da = da + axis_offset_terms(pb.Ta, z[:, 3:6], z[:, 6:9], axis_offsets)
        accel = np.array(log_.accel, dtype=float)
        gyro = np.array(log_.gyro, dtype=float)
        accel[idx] -= np.where(pb.accel_valid[..., None], da, 0.0)
        gyro[idx] -= np.where(pb.gyro_valid[..., None], dg, 0.0)
        corrected = _replace_readings(logged, accel, gyro)
        last = it == iterations - 1
        wa = None
        if last and weights and trim is None:
            # the corrected readings of the moving samples at the timed motion
            # (the ML motion of the corrected log to first order)
            pbc = replace(pb, accel=np.where(pb.accel_valid[..., None], accel[idx], 0.0),
                          gyro=np.where(pb.gyro_valid[..., None], gyro[idx], 0.0))
            wa, wg, winfo = misfit_weights(idx, pbc, (z[:, 0:3], z[:, 3:6], z[:, 6:9]),
                                           log_.n_samples)
            cal = recalibrate(corrected, None, start=cal, final=True, sample_weights=(wa, wg))
            cal = replace(cal, metadata={**cal.metadata, "misfit_weights": winfo})
        else:
            cal = recalibrate(corrected, trim if last else None, start=cal, final=last)
    # Eq. 1's σ on the corrected readings, widened by what the timing's
    # unknowns take away (calibration.timed_crb.timing_sigma_factor): for
    # the weighted last pass the ratio of the bounds with its weights; for
    # an unweighted one the ratio of sandwiches under the misfit that the
    # weights would have modelled (its fast samples, where the timing costs
    # the most, misfit the most)
    factor_kw = dict(accel_weight=None if wa is None else wa[idx],
                     gyro_weight=None if wa is None else wg[idx])
    if wa is None:
        pbc = replace(pb, accel=np.where(pb.accel_valid[..., None], accel[idx], 0.0),
                      gyro=np.where(pb.gyro_valid[..., None], gyro[idx], 0.0))
        ma, mg, _ = misfit_weights(idx, pbc, (z[:, 0:3], z[:, 3:6], z[:, 6:9]), log_.n_samples)
        factor_kw = dict(accel_var=1.0 / ma[idx], gyro_var=1.0 / mg[idx])
    cal = with_timing_sigma(cal, timing_sigma_factor(
        pb.time, z, cal.positions, tm, accel_std=cal.accel_std, gyro_std=cal.gyro_std,
        accel_valid=pb.accel_valid, gyro_valid=pb.gyro_valid, reference=cal.reference,
        stride=max(1, round(pb.time.size / SIGMA_FACTOR_SAMPLES)), **factor_kw))
    if axis_offsets is not None and axis_offset_std is not None:
        G = offset_position_sensitivity(z[:, 3:6], z[:, 6:9], cal.positions, pb.accel_valid,
                                        cal.accel_std, reference=cal.reference,
                                        weights=None if wa is None else wa[idx], ages=tau)
        cal = with_offset_uncertainty(cal, G, axis_offset_std)
    meta = dict(cal.metadata)
    meta["timing"] = {"iterations": iterations, "period_s": period,
                      "remainder_prior_s": remainder_std,
                      "correction": "first order; readings corrected and calibrated again"}
    return replace(cal, timing=tm, metadata=meta)


def without_offsets(pb, motion, offsets):
    """``pb`` with the terms of the per-axis sensing points ``offsets`` at
    ``motion`` removed from its accelerometer readings (where finite)."""
    from dataclasses import replace

    return replace(pb, accel=pb.accel - masked_offset_terms(pb, motion[1], motion[2], offsets))


def _replace_readings(log_, accel, gyro):
    from imuarray.datasets import ArrayLog

    return ArrayLog(log_.time, accel, gyro, board=log_.board, accel_valid=log_.accel_valid,
                    gyro_valid=log_.gyro_valid, pose=log_.pose, truth=log_.truth,
                    metadata=log_.metadata, accel_axis_valid=log_.accel_axis_valid,
                    gyro_axis_valid=log_.gyro_axis_valid, reading_time=log_.reading_time)


def timed_readings(log_, cal, *, motion_rounds=None):
    """The raw readings of ``log_`` brought to each sample's instant with
    the read-out timing of ``cal`` (first order): the per-sample motion
    with ``ṡ`` and ``ω̇_g`` estimated given ``cal`` and its sawtooth, and its
    timing terms subtracted. Samples that do not determine the motion are
    returned as they are.

    The phases of ``cal.timing`` belong to the recording (and the time axis)
    it was estimated on; on another recording of the same board the beats
    still hold but the phases must be estimated again.

    ``motion_rounds``: rounds of the per-sample timed solve
    (:data:`READINGS_ROUNDS` when None).

    Returns
    -------
    accel : ndarray, shape (n, K, 3) — m/s²
    gyro : ndarray, shape (n, G, 3) — rad/s
    """
    tm = cal.timing
    accel = np.array(log_.accel, dtype=float)
    gyro = np.array(log_.gyro, dtype=float)
    if tm is None:
        return accel, gyro
    if tm.n_chips != log_.n_accel or log_.n_gyro != log_.n_accel:
        raise ValueError(f"the calibration's timing has {tm.n_chips} chips but the log has "
                         f"{log_.n_accel} accelerometers and {log_.n_gyro} gyroscopes; apply it "
                         f"to a log of the board it was estimated on")
    return readings_at_ages(log_, cal, lambda idx, pb: tm.delay(pb.time),
                            remainder_std=tm.remainder_std, motion_rounds=motion_rounds)


def readings_at_ages(log_, cal, ages_of, *, remainder_std, motion_rounds=None):
    """The raw readings of ``log_`` with the first-order timing terms of
    ``cal.timing``'s lag subtracted at the ages ``ages_of(idx, pb)`` (n, K)
    s of the samples whose motion ``cal`` determines
    (:func:`determined_timing_data`); the others as they are. With
    ``remainder_std`` each age gets a fitted remainder, with None it is used
    as given. Where ``cal`` has per-axis sensing points (``axis_offsets``)
    their terms go too, at the same motion. Returns ``(accel, gyro)``,
    copies."""
    tm = cal.timing
    accel = np.array(log_.accel, dtype=float)
    gyro = np.array(log_.gyro, dtype=float)
    idx, pb, (s, w, dw) = determined_timing_data(log_, cal)
    offsets = getattr(cal, "axis_offsets", None)
    if offsets is not None:
        pb = without_offsets(pb, (s, w, dw), offsets)
    tau = ages_of(idx, pb)
    z = np.concatenate([s, w, dw, np.zeros_like(s), dw], axis=1)
    z, eps, _ = timed_motion(pb, z, np.zeros_like(tau), tau, tm.lag, remainder_std,
                             period=tm.period,
                             iterations=READINGS_ROUNDS if motion_rounds is None
                             else int(motion_rounds))
    da, dg = timing_corrections(pb, z, tau + eps, tm.lag)
    if offsets is not None:
        da = da + axis_offset_terms(pb.Ta, z[:, 3:6], z[:, 6:9], offsets)
    accel[idx] -= np.where(pb.accel_valid[..., None], da, 0.0)
    gyro[idx] -= np.where(pb.gyro_valid[..., None], dg, 0.0)
    return accel, gyro
