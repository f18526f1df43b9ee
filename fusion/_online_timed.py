"""Read-out timing in the online self-calibrating filter
(:mod:`imuarray.fusion.online`): every chip's reading is taken at its own
instant, and the filter corrects the readings to the sample's instant
before they update the parameters. Internal API of :mod:`imuarray.fusion`.

Per moving sample, once every chip's sawtooth is locked
(:mod:`imuarray.fusion._readout_tracker`), :func:`timed_fit` fits the
first-order timed model (:func:`~imuarray.fusion.model.accel_timed`,
:func:`~imuarray.fusion.model.gyro_timed`) at the current parameters: the
per-sample unknowns ``[s, ω, ω̇, ṡ, ω̇_g]`` and a remainder ``ε_k`` of every
chip's age with a Gaussian prior (block coordinate descent: Gauss–Newton in
the motion, ``ε`` in closed form, each chip's wrap branch the cheapest). Its
timing terms are subtracted from the readings, and the corrected readings
enter the filter's update as readings at the sample's instant: the
streaming form of what the batch calibrator does with the timing
(``calibrate(log, model="full")``: correct the readings at first order,
calibrate again). The fit's ``6 + K`` timing unknowns ``ζ = [ṡ, ω̇_g, ε]``
are not taken as known there: the update eliminates them with the motion
(:class:`TimingNuisance`, the readings' Jacobian in ``ζ`` and the
remainders' prior), so the corrected readings carry the information on the
parameters that the readings have with ``ζ`` unknown. Taken as known, they
overstate it: on the simulator's hand-held regime the position NEES was
then 40–70 for 21 degrees of freedom at most checkpoints after the lock
(``docs/online_filter.md``). The same fit gives

* each chip's measured age ``τ_k + ε̂_k`` (``ε̂`` without its prior) for the
  phase tracker;
* the lag ``c`` of the accelerometers behind the gyroscopes: the sample's
  information and score on ``c`` with its other unknowns eliminated (Schur
  complement), summed like the parameters' (divided by the same misfit
  scale).

:class:`OnlineTiming` (a base class of the filter) holds the timing state
and the acquisition: the moving samples and static poses are buffered,
the filter running without timing meanwhile; once enough fast samples are
in, every chip's sawtooth is acquired from them at the current parameters;
if the timing is there, the filter goes back to where the buffer began and
takes the buffered samples again with the timing, the sample that
completed the acquisition last. Readings taken at one instant (the
gyroscopes fit the simultaneous model) leave the timing off and the filter's
state exactly as without it.

This module imports numpy.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass

import numpy as np

from imuarray.fusion._online_parts import motion_start
from imuarray.fusion._readout_tracker import (
    DW_MIN,
    EXPLAINED_MIN,
    MISFIT_MIN,
    ReadoutTracker,
    acquire_tones,
    explained_share,
    gyro_delays,
    sawtooth,
)
from imuarray.fusion.model import (accel_timed_jacobian, axis_offset_accel,
                                   axis_offset_linearization)

__all__ = ["TIMING", "OnlineTiming", "TimingNuisance", "timed_fit", "common_level", "fast_span"]

log = logging.getLogger("imuarray.fusion.online")

#: The choices of ``timing``: estimated where the readings show it, always, never.
TIMING = ("auto", "on", "off")
#: fast samples (|ω̇| > DW_MIN) in the buffer before the acquisition
ACQUIRE_FAST = 400
#: s: the middle 80 % of the buffer's fast samples (their times' 10th to
#: 90th percentile) span at least this long before the acquisition (the
#: beats come from the span: over the 7 s that 400 fast samples of the
#: simulator's shocks fill, chips' beats came out up to 8 mHz off, ages off
#: by tens of µs over the buffer; percentiles, so that a few fast samples
#: in the static poses' transitions long before do not count as a span)
ACQUIRE_MIN_SPAN = 16.0
#: moving samples buffered at most: acquisition then with what there is
ACQUIRE_MAX = 4000
#: fast samples needed at all
ACQUIRE_MIN_FAST = 200
#: Hz: beats searched about a calibration's (the host clock shifts them in common)
INIT_BAND = 0.3
#: passes over the buffer at the lock (readings corrected at the parameters of the pass before)
REPLAY_PASSES = 2


def _rows(ya, yg, wa, wg, Ta, ba, Tg, bg, r, z, tau, lag, offsets=None):
    """Whitened residuals (6K,) of one sample under the timed model,
    d(model)/dz (6K, 15), d(model)/dτ' (6K,), d(model)/dc (6K,), and the
    timing terms of the model's accelerometer and gyroscope values (K, 3).

    The model's values come from the Jacobians of
    :func:`~imuarray.fusion.model.accel_timed`: it is ``s + J_r r − τ ṡ``
    exactly (``J_ω(ω, r) ω̇`` is linear in ``r``), its timing term
    ``τ · d a/dτ``. With ``offsets`` (K, 3, 3) each axis is at its own point:
    the term and its Jacobian in ``[s, ω, ω̇]`` are added
    (:func:`~imuarray.fusion.model.axis_offset_linearization`; their timing
    terms, of order ``τ δ``, are left out)."""
    K = r.shape[0]
    s, w, dw, sd, dwg = z[None, 0:3], z[None, 3:6], z[None, 6:9], z[None, 9:12], z[None, 12:15]
    Jm, Jt, Jr = accel_timed_jacobian(w, dw, sd, r, tau[None])
    Jm, Jt, Jr = Jm[0], Jt[0], Jr[0]
    ua = s + np.einsum("kij,kj->ki", Jr, r) - tau[:, None] * sd
    if offsets is not None:
        u_off, J_off = axis_offset_linearization(w[0], dw[0], offsets)
        ua = ua + u_off
        Jm = Jm.copy()
        Jm[:, :, 0:9] += J_off
    ta = tau[:, None] * Jt  # accel_timed − accel_physical
    tg = (lag - tau)[:, None] * dwg  # gyro_timed − ω
    ra = (ya - np.einsum("kij,kj->ki", Ta, ua) - ba) * wa[:, None]
    rg = (yg - np.einsum("kij,kj->ki", Tg, w + tg) - bg) * wg[:, None]
    A = np.zeros((2 * K, 3, 15))
    A[:K, :, 0:12] = (Ta @ Jm) * wa[:, None, None]
    A[K:, :, 3:6] = Tg * wg[:, None, None]
    A[K:, :, 12:15] = Tg * ((lag - tau) * wg)[:, None, None]
    Dg = np.einsum("kij,j->ki", Tg, dwg[0]) * wg[:, None]
    Dt = np.concatenate([np.einsum("kij,kj->ki", Ta, Jt) * wa[:, None], -Dg])
    Dc = np.concatenate([np.zeros((K, 3)), Dg])
    return (np.concatenate([ra.ravel(), rg.ravel()]), A.reshape(6 * K, 15), Dt.ravel(), Dc.ravel(), ta, tg)


def timed_fit(ya, yg, wa, wg, Ta, ba, Tg, bg, r, m, saw, lag, *, period, remainder_std,
              iterations=2, nuisance=False, axis_offsets=None):
    """One sample's motion under the first-order timed model, its timing
    terms and what it says about the ages and the lag.

    Parameters
    ----------
    ya, yg : ndarray, shape (K, 3) — raw readings, m/s², rad/s (one chip each)
    wa, wg : ndarray, shape (K,) — 1/σ of every triad (0: left out)
    Ta, ba, Tg, bg : ndarray — intrinsics, shapes (K, 3, 3), (K, 3)
    r : ndarray, shape (K, 3) — positions, m, relative to the reference
    m : ndarray, shape (9,) — start ``[s, ω, ω̇]`` (the fit without timing)
    saw : ndarray, shape (K,) — modelled ages, s
    lag : float — c, s
    period, remainder_std : float — P and the prior σ of ``ε``, s
    iterations : int — rounds of (two Gauss–Newton steps, ε in closed form)
    nuisance : bool — also return the :class:`TimingNuisance` of the fit
    axis_offsets : ndarray, shape (K, 3, 3), optional — each accelerometer
        axis's sensing point relative to its triad's, m

    Returns
    -------
    da, dg : ndarray, shape (K, 3) — timing terms of the readings (readings
        minus these are the readings at the sample's instant), m/s², rad/s
    z : ndarray, shape (15,) — ``[s, ω, ω̇, ṡ, ω̇_g]``
    tau_meas : ndarray, shape (K,) — each chip's measured age (``ε`` without
        its prior), s
    info_tau : ndarray, shape (K,) — its information, 1/s² (whitened)
    h_c, s_c : float — the sample's information on ``c`` and score
        (other unknowns eliminated), whitened units
    nuis : TimingNuisance — only with ``nuisance=True``: the readings'
        Jacobian in the fit's timing unknowns ``[ṡ, ω̇_g, ε]`` and the
        remainders' prior, for the update to eliminate them with the motion
    """
    K = r.shape[0]
    z = np.concatenate([m, np.zeros(3), m[6:9]])
    eps = np.zeros(K)
    chip = np.repeat(np.tile(np.arange(K), 2), 3)
    iv = 1.0 / remainder_std ** 2
    for _ in range(iterations):
        for _ in range(2):
            res, A, _, _, _, _ = _rows(ya, yg, wa, wg, Ta, ba, Tg, bg, r, z, saw + eps, lag,
                                       axis_offsets)
            H = A.T @ A
            H[np.diag_indices(15)] += 1e-12 * np.diag(H) + 1e-300
            z = z + np.linalg.solve(H, A.T @ res)
        res, _, Dt, _, _, _ = _rows(ya, yg, wa, wg, Ta, ba, Tg, bg, r, z, saw + eps, lag,
                                    axis_offsets)
        r0 = res + Dt * eps[chip]  # residual at ε = 0
        sdr = np.bincount(chip, Dt * r0, K)
        sdd = np.bincount(chip, Dt * Dt, K)
        den = sdd + iv
        best, eps_new = None, None
        for b in (0.0, period, -period):  # near a wrap the age may be on either side
            num = sdr - b * sdd
            cost = -2 * b * sdr + b * b * sdd - num ** 2 / den
            if b > 0:
                cost = np.where(saw < 0.25 * period, cost, np.inf)
            elif b < 0:
                cost = np.where(saw > 0.75 * period, cost, np.inf)
            e_b = b + num / den
            if best is None:
                best, eps_new = cost, e_b
            else:
                take = cost < best
                best, eps_new = np.where(take, cost, best), np.where(take, e_b, eps_new)
        eps = eps_new
    res, A, Dt, Dc, ta, tg = _rows(ya, yg, wa, wg, Ta, ba, Tg, bg, r, z, saw + eps, lag,
                                   axis_offsets)
    # the measured age: ε from the data alone
    r0 = res + Dt * eps[chip]
    sdr = np.bincount(chip, Dt * r0, K)
    sdd = np.bincount(chip, Dt * Dt, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        tau_meas = saw + np.where(sdd > 0, sdr / sdd, 0.0)
    # c with z and ε eliminated
    X = np.zeros((6 * K + K, 15 + K))
    X[:6 * K, :15] = A
    X[np.arange(6 * K), 15 + chip] = Dt
    X[6 * K + np.arange(K), 15 + np.arange(K)] = np.sqrt(iv)
    rem = eps - period * np.round(eps / period)
    ra = np.concatenate([res, -rem * np.sqrt(iv)])
    Dca = np.concatenate([Dc, np.zeros(K)])
    N = X.T @ X
    N[np.diag_indices(15 + K)] += 1e-12 * np.diag(N) + 1e-300
    b = X.T @ Dca
    sol = np.linalg.solve(N, np.stack([b, X.T @ ra], axis=1))
    h_c = float(Dca @ Dca - b @ sol[:, 0])
    s_c = float(Dca @ ra - b @ sol[:, 1])
    da = np.einsum("kij,kj->ki", Ta, ta)
    dg = np.einsum("kij,kj->ki", Tg, tg)
    if not nuisance:
        return da, dg, z, tau_meas, sdd, h_c, s_c
    # the whitened Jacobian unwhitened (rows of triads left out stay zero)
    w_row = np.repeat(np.concatenate([wa, wg]), 3)
    inv_w = np.divide(1.0, w_row, out=np.zeros_like(w_row), where=w_row > 0)
    X = np.zeros((6 * K, 6 + K))
    X[:, :6] = A[:, 9:15] * inv_w[:, None]
    X[np.arange(6 * K), 6 + chip] = Dt * inv_w
    X = X.reshape(2, K, 3, 6 + K)
    info = np.r_[np.zeros(6), np.full(K, iv)]
    return da, dg, z, tau_meas, sdd, h_c, s_c, TimingNuisance(X[0], X[1], info,
                                                              np.r_[np.zeros(6), -rem])


@dataclass(frozen=True)
class TimingNuisance:
    """What one sample's timed fit leaves for the filter's update to
    eliminate with the motion: the readings' Jacobian in the fit's timing
    unknowns ``ζ = [ṡ, ω̇_g, ε]`` (``6 + K`` of them) at the fit, and the
    Gaussian prior of the age remainders ``ε``. The corrected readings are
    the readings minus the timing terms at the fitted ``ζ``; their
    information on the parameters is that of the readings with ``ζ``
    unknown, not known.

    Attributes
    ----------
    accel, gyro : ndarray, shape (K, 3, 6 + K) — d(reading)/dζ, m/s² and
        rad/s per unit of ``ṡ`` (m/s³), ``ω̇_g`` (rad/s²) and ``ε`` (s)
    prior_info : ndarray, shape (6 + K,) — 1/s² for ``ε``, zero for the rest
    prior_residual : ndarray, shape (6 + K,) — prior mean minus the fitted
        value (``−ε̂`` for the remainders, wrap branch removed), zero for the rest
    """

    accel: np.ndarray
    gyro: np.ndarray
    prior_info: np.ndarray
    prior_residual: np.ndarray


def timing_dof(av, gv):
    """Unknowns the timed fit of one sample adds to its motion's nine, which
    the corrected readings' residual no longer has: ``ṡ``, ``ω̇_g`` and the
    age remainder of every chip with a valid triad. Without them the misfit
    scale, and so every σ, comes out low by the ratio of the two counts
    (25 / 39 for 8 chips); on the simulator's hand-held regime the position
    NEES was then 1.5–2 times its degrees of freedom.

    Parameters
    ----------
    av, gv : ndarray of bool, shape (K,) — valid accelerometer and gyroscope triads
    """
    return 6 + int(np.sum(np.asarray(av) | np.asarray(gv)))


def fast_span(times):
    """s: the 10th to 90th percentile of the fast samples' ``times`` (s), the
    span the acquisition's beats come from."""
    lo, hi = np.percentile(np.asarray(times, float), [10.0, 90.0])
    return float(hi - lo)


def common_level(tau_meas, saw, weight):
    """Measured ages with their mean over the chips replaced by the
    sawtooth's (no wrap branches): the fit's common ω and ``ṡ`` absorb
    the mean, and the branch chosen near a wrap would hide the common phase;
    with the model's mean in its place the common phase is seen as the
    batch calibrator sees it (``τ̂ + τ̄_model``).

    Parameters
    ----------
    tau_meas, saw : ndarray, shape (..., K) — s
    weight : ndarray, shape (..., K) — ≥ 0 (the motion fit's: valid / σ_g²)

    Returns
    -------
    ndarray, shape (..., K) — s
    """
    w = np.asarray(weight, float)
    sw = np.maximum(w.sum(-1, keepdims=True), 1e-300)
    return tau_meas - (w * tau_meas).sum(-1, keepdims=True) / sw + (w * saw).sum(-1, keepdims=True) / sw


class OnlineTiming:
    """The read-out timing half of the online filter (see the module)."""

    def _timing_setup(self, timing, *, beat, lag, lag_std, period, beat_range,
                      remainder_std):
        if timing not in TIMING:
            raise ValueError(f"timing must be one of {TIMING}; got {timing!r}")
        for name, v in (("timing_period", period), ("timing_lag_std", lag_std),
                        ("timing_remainder_std", remainder_std)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds; got {v!r}")
        K, G = self.n_accel, self.n_gyro
        if beat is not None:
            beat = np.array(beat, float)
            if beat.shape != (K,) or not np.all(np.isfinite(beat)):
                raise ValueError(f"timing_beat must be {K} finite beat frequencies (Hz), one "
                                 f"per chip; got shape {beat.shape}")
        if timing == "on" and K != G:
            raise ValueError(f"read-out timing needs one gyroscope per accelerometer (a chip "
                             f"each); the filter has {K} and {G}: pass timing='off'")
        self.timing = timing if K == G else "off"
        self._t_state = (("warmup" if self._cells is not None else "off") if self.timing == "off"
                         else "acquire")
        self._t_beat0 = beat
        self._t_misfit = 0.0  # the gyroscopes' misfit at the acquisition, × their noise
        self._t_period = float(period)
        self._t_band = tuple(float(b) for b in beat_range)
        self._t_eps_std = float(remainder_std)
        self._t_lag0 = 0.0 if lag is None else float(lag)
        self._t_lag_std = float(lag_std)
        self.lag = self._t_lag0
        self._t_h = 0.0  # Σ information on c (white scale)
        self._t_eta = 0.0  # Σ (h c_lin + score)
        self._t_buf = []
        self._t_snap = None
        self._t_fast_times = []  # s, the buffer's fast samples
        self._tracker = None
        self.timing_explained = float("nan")

    # ------------------------------------------------------------ state --
    @property
    def timing_locked(self):
        """True when the readings are corrected for every chip's read-out age."""
        return self._t_state == "on"

    @property
    def readout_phase(self):
        """Every chip's sawtooth phase at the last sample, cycles (None before the lock)."""
        return None if self._tracker is None else self._tracker.phase.copy()

    @property
    def readout_beat(self):
        """Every chip's beat frequency ν_k, Hz (None before the lock)."""
        return None if self._tracker is None else self._tracker.beat.copy()

    @property
    def readout_beat_std(self):
        """σ of the beats, Hz (the tracker's; None before the lock)."""
        return None if self._tracker is None else np.sqrt(self._tracker.P[:, 1, 1])

    def _lag_now(self):
        k = self.white_misfit  # the lag's information is white-weighted
        lam = 1.0 / self._t_lag_std ** 2 + self._t_h / k
        return (self._t_lag0 / self._t_lag_std ** 2 + self._t_eta / k) / lam

    # ---------------------------------------------------- the dispatch --
    def _timing_update(self, ya, yg, t, av, gv):
        if self._t_state == "off":
            return self._update(ya, yg, t, av, gv)
        if self._t_state == "on":
            ya_c, yg_c, extra, nuis = self._correct(ya, yg, t, av, gv)
            return self._update(ya_c, yg_c, t, av, gv, extra, nuis)
        # "acquire" (the sawtooth) or "warmup" (the misfit weights): buffered
        if not self._t_buf:
            self._t_snap = self._state_copy()
        self._t_buf.append(("move", ya, yg, t, av, gv))
        res = self._update(ya, yg, t, av, gv)
        if res.used and np.linalg.norm(res.motion[6:9]) > DW_MIN:
            self._t_fast_times.append(t)
        n_move = sum(1 for e in self._t_buf if e[0] == "move")
        fast = self._t_fast_times
        if (len(fast) >= ACQUIRE_FAST and fast_span(fast) >= ACQUIRE_MIN_SPAN
                or n_move >= ACQUIRE_MAX):
            return self._end_buffer() or res
        return res

    def _end_buffer(self):
        """The buffer is full (or the recording ended): the timing acquired
        and the buffer taken again with it, or (no timing) again with the
        misfit weights it taught (:meth:`_replay_plain`), or let go."""
        if self._t_state == "acquire" and self._acquire():
            return self._replay()
        if (self._cells is not None and self._weights_auto
                and self._t_misfit >= MISFIT_MIN):
            # the gyroscopes misfit simultaneous readings and no sawtooth
            # explains it: a misfit of terms not modelled, not a variance to
            # weight by; the buffer's unweighted first pass stands
            log.info("misfit weights left out with the read-out timing (gyroscope misfit "
                     "%.2f × noise)", self._t_misfit)
            self._cells = None
        if self._cells is not None:
            return self._replay_plain()
        self._t_buf, self._t_snap = [], None
        self._t_state = "off"
        return None

    def settle_timing(self):
        """Decide on the read-out timing with the samples buffered so far (the
        end of a recording shorter than the acquisition needs): with at
        least 200 fast samples and a sawtooth there, the buffer is taken
        again with the timing. :meth:`run` calls this at the end.

        Returns
        -------
        OnlineUpdate or None — of the last buffered sample when replayed
        """
        if self._t_state not in ("acquire", "warmup") or not self._t_buf:
            return None
        return self._end_buffer()

    def _timing_pose(self, args):
        """A static pose arrives: buffered while acquiring (after the first moving sample)."""
        if self._t_state in ("acquire", "warmup") and self._t_buf and self._t_snap is not None:
            self._t_buf.append(("pose",) + tuple(args))

    def _state_copy(self):
        skip = {"_t_buf", "_t_snap"}
        return {k: copy.deepcopy(v) for k, v in self.__dict__.items() if k not in skip}

    # --------------------------------------------------- acquisition --
    def _acquire(self):
        """Every chip's sawtooth from the buffer at the current parameters;
        True if the timing is on."""
        from imuarray.fusion.motion import estimate_motion

        moves = [e for e in self._t_buf if e[0] == "move"]
        t = np.array([e[3] for e in moves])
        ya = np.array([e[1] for e in moves])
        yg = np.array([e[2] for e in moves])
        av = np.array([e[4] for e in moves]) & np.isfinite(ya).all(-1)
        gv = np.array([e[5] for e in moves]) & np.isfinite(yg).all(-1)
        ok = gv.any(1) & av[:, self.reference] & (av.sum(1) >= 3)
        t, ya, yg, av, gv = t[ok], ya[ok], yg[ok], av[ok], gv[ok]
        va, vg = self._noise()
        r, Ta, ba, Tg, bg = self._params()
        ya0, yg0 = np.where(av[..., None], ya, 0.0), np.where(gv[..., None], yg, 0.0)
        kw = dict(accel_std=np.sqrt(va), gyro_std=np.sqrt(vg), accel_valid=av, gyro_valid=gv,
                  reference=self.reference, accel_gain=Ta, accel_bias=ba, gyro_gain=Tg,
                  gyro_bias=bg)
        mo = estimate_motion(ya0, yg0, r, **kw)
        if self.axis_offsets is not None:
            # each axis at its own point: the readings corrected at that
            # motion, and the motion again
            du = axis_offset_accel(mo.w, mo.dw, self.axis_offsets)
            du = np.where(np.isfinite(du), du, 0.0)
            ya1 = np.where(av[..., None], ya0 - np.einsum("kij,nkj->nki", Ta, du), 0.0)
            mo = estimate_motion(ya1, yg0, r, **kw)
        fin = np.all(np.isfinite(np.c_[mo.s, mo.w, mo.dw]), axis=1)
        t, ya0, yg0, av, gv = t[fin], ya0[fin], yg0[fin], av[fin], gv[fin]
        s, w, dw = mo.s[fin], mo.w[fin], mo.dw[fin]
        tau, wt, e, a = gyro_delays(yg0, w, dw, Tg, bg, gv)
        sg = np.sqrt(vg)
        rms = np.sqrt((e ** 2).sum((0, 2)) / np.maximum(3 * gv.sum(0), 1))
        misfit = float(np.median(rms / sg))
        self._t_misfit = misfit
        n_fast = int((np.linalg.norm(dw, axis=1) > DW_MIN).sum())
        if self.timing == "auto" and (misfit < MISFIT_MIN or n_fast < ACQUIRE_MIN_FAST):
            log.info("read-out timing left out: gyroscope misfit %.2f × noise, %d fast samples",
                     misfit, n_fast)
            self._t_state = "off"
            return False
        P = self._t_period
        K = self.n_accel
        if self._t_beat0 is None:
            bands = np.tile(self._t_band, (K, 1))
        else:
            bands = np.c_[self._t_beat0 - INIT_BAND, self._t_beat0 + INIT_BAND]
        gw = gv / vg[None]
        phase, beat = acquire_tones(t, tau, wt, gw, period=P, bands=bands)
        saw = sawtooth(t, phase, beat, P)
        self.timing_explained = (explained_share(e, a, saw, Tg, sg, gv)
                                 - explained_share(e, a, np.roll(saw, 40, axis=0), Tg, sg, gv))
        if self.timing == "auto" and not self.timing_explained >= EXPLAINED_MIN:
            log.info("read-out timing left out: the sawtooth explains %.2f of the gyroscope "
                     "residual variance beyond the null test (%.2f needed)",
                     self.timing_explained, EXPLAINED_MIN)
            self._t_state = "off"
            return False
        # c and the tones again from the timed fit of the fast samples (the
        # sawtooth plus each chip's measured remainder), two passes
        fast = np.flatnonzero(np.linalg.norm(dw, axis=1) > DW_MIN)
        c = self._t_lag0
        wa_, wg_ = 1.0 / np.sqrt(va), 1.0 / sg
        for it in range(2):
            H = S = 0.0
            tm = np.zeros((fast.size, K))
            info = np.zeros((fast.size, K))
            for j, i in enumerate(fast):
                m = np.r_[s[i], w[i], dw[i]]
                out = timed_fit(ya0[i], yg0[i], wa_ * av[i], wg_ * gv[i], Ta, ba, Tg, bg, r, m,
                                saw[i], c, period=P, remainder_std=self._t_eps_std,
                                axis_offsets=self.axis_offsets)
                if np.isfinite(out[5]) and np.isfinite(out[6]):
                    H += out[5]
                    S += out[6]
                tm[j], info[j] = out[3], np.where(gv[i] & np.isfinite(out[3]), out[4], 0.0)
            if H > 0:
                c += float(np.clip(S / H, -2 * P, 2 * P))
            tm = np.where(info > 0, tm, 0.0)
            tm = common_level(tm, saw[fast], (info > 0) / vg[None])
            bands = np.c_[beat - 0.03, beat + 0.03]
            phase, beat = acquire_tones(t[fast], tm, info, np.ones_like(info), period=P,
                                        bands=bands, rounds=1, step=1e-4)
            saw = sawtooth(t, phase, beat, P)
        # the tracker's start at the buffer's end: least squares of the
        # demodulated phase on [1, t − t_end], its noise the robust scatter
        tf = t[fast]
        d = ((tm - saw[fast]) / P + 0.5) % 1.0 - 0.5
        t_end = float(t[-1])
        cov = np.zeros((K, 2, 2))
        noise = np.zeros(K)
        for k in range(K):
            sel = info[:, k] > 0
            noise[k] = 1.4826 * np.median(np.abs(d[sel, k])) if sel.sum() > 10 else 0.3
            X = np.c_[np.ones(sel.sum()), tf[sel] - t_end]
            cov[k] = 4.0 * noise[k] ** 2 * np.linalg.inv(X.T @ X + 1e-9 * np.eye(2))
        log.info("read-out timing locked after %d moving samples (%d fast, their middle 80 %% "
                 "over %.1f s): beats %s Hz, c = %.3f ms, explained %.2f", t.size, fast.size,
                 fast_span(tf),
                 np.round(beat, 3).tolist(), 1e3 * c, self.timing_explained)
        self._t_acq = dict(phase=phase, beat=beat, noise=noise, lag=c, cov=cov, t_end=t_end)
        return True

    def _buffer_corrections(self, phase, beat, lag):
        """Timing terms of every buffered moving sample at the current
        parameters: list of (da, dg) or None, and the Σ of c's information
        and score."""
        va, vg = self._noise()
        r, Ta, ba, Tg, bg = self._params()
        out, H, S = [], 0.0, 0.0
        for ev in self._t_buf:
            if ev[0] != "move":
                out.append(None)
                continue
            _, ya, yg, t, av, gv = ev
            av = av & np.isfinite(ya).all(1)
            gv = gv & np.isfinite(yg).all(1)
            if not (gv.any() and av[self.reference] and av.sum() >= 3):
                out.append(None)
                continue
            m = motion_start(ya, yg, av, gv, r, Ta, ba, Tg, bg, self.axis_offsets)
            saw = sawtooth(np.array([t]), phase, beat, self._t_period)[0]
            ya0, yg0 = np.where(av[:, None], ya, 0.0), np.where(gv[:, None], yg, 0.0)
            da, dg, _, _, _, h, sc, nuis = timed_fit(
                ya0, yg0, av / np.sqrt(va), gv / np.sqrt(vg), Ta, ba, Tg, bg, r, m, saw, lag,
                period=self._t_period, remainder_std=self._t_eps_std, nuisance=True,
                axis_offsets=self.axis_offsets)
            if not np.all(np.isfinite(np.r_[da.ravel(), dg.ravel(), h, sc])):
                out.append(None)
                continue
            out.append((np.where(av[:, None], da, 0.0), np.where(gv[:, None], dg, 0.0), nuis))
            H += h
            S += sc
        return out, H, S

    def _replay(self):
        """Back to the buffer's start; the buffered samples again, their
        readings corrected at the parameters the filter had reached (first
        at the acquisition's, then at those of the pass before: the batch
        calibrator's iteration)."""
        buf, acq = self._t_buf, self._t_acq
        snap = self._t_snap
        explained = self.timing_explained
        res = None
        for _ in range(REPLAY_PASSES):
            corr, H, S = self._buffer_corrections(acq["phase"], acq["beat"], acq["lag"])
            cells = None if self._cells is None else self._cells.frozen_copy()
            self.__dict__.update(copy.deepcopy(snap))
            self._cells = cells
            self._t_buf, self._t_snap = [], None
            self.timing_explained = explained
            self._t_state = "replay"
            self._t_lag0 = acq["lag"]
            for ev, cr in zip(buf, corr):
                if ev[0] == "pose":
                    self.update_static(*ev[1:5], accel_scatter=ev[5], gyro_scatter=ev[6])
                else:
                    _, ya, yg, t, av, gv = ev
                    extra, nuis = 0, None
                    if cr is not None:
                        ya, yg, extra, nuis = ya - cr[0], yg - cr[1], timing_dof(av, gv), cr[2]
                    res = self._update(ya, yg, t, av, gv, extra, nuis)
            self._t_h, self._t_eta = H, H * acq["lag"] + S
            self._t_buf = buf
        if self._cells is not None:
            self._cells.thaw()
        self._t_buf = []
        self._t_state = "on"
        self.lag = self._lag_now()
        t_end = acq["t_end"]
        self._tracker = ReadoutTracker((acq["phase"] + acq["beat"] * t_end) % 1.0, acq["beat"],
                                       t_end, period=self._t_period, noise=acq["noise"])
        self._tracker.P = acq["cov"]
        return res

    # ----------------------------------------------------- correction --
    def _correct(self, ya, yg, t, av, gv):
        """The readings brought to the sample's instant; the tracker and c advanced."""
        av = av & np.isfinite(ya).all(1)
        gv = gv & np.isfinite(yg).all(1)
        if not (gv.any() and av[self.reference] and av.sum() >= 3):
            return ya, yg, 0, None
        va, vg = self._noise()
        r, Ta, ba, Tg, bg = self._params()
        m = motion_start(ya, yg, av, gv, r, Ta, ba, Tg, bg, self.axis_offsets)
        saw = self._tracker.predict(t)
        c = self._lag_now()
        ya0, yg0 = np.where(av[:, None], ya, 0.0), np.where(gv[:, None], yg, 0.0)
        da, dg, z, tau_meas, info, h_c, s_c, nuis = timed_fit(
            ya0, yg0, av / np.sqrt(va), gv / np.sqrt(vg), Ta, ba, Tg, bg, r, m, saw, c,
            period=self._t_period, remainder_std=self._t_eps_std, nuisance=True,
            axis_offsets=self.axis_offsets)
        if not (np.isfinite(da).all() and np.isfinite(dg).all()):
            return ya, yg, 0, None
        if np.linalg.norm(z[6:9]) > DW_MIN:
            ok = gv & (info > 0)
            self._tracker.update(common_level(tau_meas, saw, ok / vg), ok)
        self._t_h += h_c
        self._t_eta += h_c * c + s_c
        self.lag = self._lag_now()
        return (np.where(av[:, None], ya - da, ya), np.where(gv[:, None], yg - dg, yg),
                timing_dof(av, gv), nuis)
