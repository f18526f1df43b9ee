"""Read-out timing in the streaming filter (:class:`imuarray.fusion.ekf.ArrayEKF`):
every sample's readings are brought to the frame's instant, at first order,
before they update the filter. Internal API of :mod:`imuarray.fusion`.

The correction of one sample is the batch's (``Calibration.apply``): the
sample's motion without timing (:func:`~imuarray.fusion.motion.estimate_motion`),
then the first-order timed model (:func:`~imuarray.fusion.model.accel_timed`,
:func:`~imuarray.fusion.model.gyro_timed`) with its per-sample unknowns
``[s, ω, ω̇, ṡ, ω̇_g]`` and remainder ``ε_k`` of every chip's age
(:func:`~imuarray.fusion.timed_motion.timed_motion`, :data:`ROUNDS`
rounds), and its timing terms subtracted from the readings. It uses the
calibration's positions and intrinsics, not the filter's running state, so
it is a function of the recording alone: a whole log is corrected in one
vectorised pass before the filter loop, and one sample at a time gives the
same numbers.

Where the ages come from (:data:`MODES`):

* ``"recording"``: the calibration's sawtooth ``τ_k(t) = P·frac(φ_k + ν_k t)``
  on the log's own time axis: the recording the calibration was estimated
  on. The corrected readings are those of the batch's ``timed_readings``;
* ``"track"``: the beats ``ν_k`` and the lag ``c`` are the calibration's
  (properties of the board), the phases are acquired from the log's first
  fast samples (the first :data:`ACQUIRE_FAST` above |ω̇| = 200 rad/s²
  within :data:`ACQUIRE_SPAN` seconds, the only ones that show the age; the
  beats searched ±0.3 Hz about the calibration's, the host clock shifts
  them in common) by :func:`~imuarray.fusion._readout_tracker.acquire_tones`
  and refined from the timed fit of the fast samples, as the online
  self-calibrating filter does (:mod:`imuarray.fusion._online_timed`). The
  samples up to the window's end are corrected with the acquired sawtooth
  (those before the window with it extrapolated back: on the MIMU4444 runs
  they are the static poses, whose corrections are small), every later one
  with the phase tracker's prediction
  (:class:`~imuarray.fusion._readout_tracker.ReadoutTracker`, updated with
  each fast sample's measured ages, in blocks of :data:`TRACK_BLOCK`
  samples). The tracker sees the chips' common phase only through the
  wraps: on four simulated 30 s hand-held records its ages ended up to
  0.18 cycle off in common, the chips within 0.07 of their common offset;
* ``"auto"``: ``"track"``'s acquisition, then the calibration's sawtooth
  kept (``"recording"``) if every chip's acquired phase lies within
  :data:`SAME_PHASE` cycles of it over the window, the acquired one tracked
  otherwise.

:meth:`ReadoutCorrection.correct_log` sees a whole log, so its acquisition
looks ahead over the window; :meth:`ReadoutCorrection.correct_sample` (the
filter's ``update(..., time=)``) cannot: it passes the samples of the
window as they are and corrects from the acquisition on. The whole log in
one pass costs 72–85 µs a sample on the real runs (2 cores, loaded), one
sample at a time 2.2–2.6 ms (``benchmarks/RESULTS_ekf_timing.md``).

This module imports numpy.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from imuarray.fusion._online_timed import ACQUIRE_FAST, ACQUIRE_MIN_FAST, INIT_BAND, common_level
from imuarray.fusion._readout_tracker import DW_MIN, ReadoutTracker, acquire_tones, gyro_delays
from imuarray.fusion.model import accel_physical, accel_timed, gyro_timed, readout_delay
from imuarray.fusion.timed_motion import timed_motion, timed_operators, timed_residuals

__all__ = ["MODES", "ROUNDS", "SAME_PHASE", "ACQUIRE_SPAN", "TRACK_BLOCK", "ReadoutArray",
           "ReadoutCorrection", "check_mode", "timed_terms"]

log = logging.getLogger("imuarray.fusion.ekf")

#: What ``ArrayEKF(timing=...)`` accepts (True is "auto", False and None "off").
MODES = ("auto", "recording", "track", "off")
#: Rounds of the per-sample timed solve (the batch ``timed_readings``' default).
ROUNDS = 3
#: cycles: largest distance of an acquired phase from the calibration's for
#: ``"auto"`` to take the log as the calibration's recording. An acquisition
#: on that recording lies within 0.02–0.10 cycle of it (simulated hand-held
#: records of 10–20 s); the phases of another recording are independent,
#: and all 8 chips of a MIMU4444 fall within 0.2 cycle by chance with a
#: probability of 0.4⁸ ≈ 7e-4 (their sawtooth is then that close anyway).
SAME_PHASE = 0.2
#: s: the acquisition window's fast samples lie within this span (on the
#: MIMU4444 runs the static poses' transitions hold a few fast samples over
#: minutes, across which the phases drift; the hand-held part gives 400 in 7 s)
ACQUIRE_SPAN = 30.0
#: samples whose ages the tracker predicts before it takes their measurements
TRACK_BLOCK = 32


def check_mode(timing):
    """``timing`` as one of :data:`MODES`."""
    if timing is True:
        return "auto"
    if timing is False or timing is None:
        return "off"
    if timing not in MODES:
        raise ValueError(f"timing must be one of {MODES} (or True/False); got {timing!r}")
    return timing


@dataclass(frozen=True)
class ReadoutArray:
    """What the correction needs of the array, one chip per triad.

    Attributes
    ----------
    r : ndarray, shape (K, 3) — accelerometer positions, m, relative to the reference
    Ta, Tg : ndarray, shape (K, 3, 3) — gains (identity where unknown)
    ba, bg : ndarray, shape (K, 3) — biases, m/s², rad/s
    sa, sg : ndarray, shape (K,) — white-noise σ per axis, m/s², rad/s
    reference : int
    """

    r: np.ndarray
    Ta: np.ndarray
    ba: np.ndarray
    Tg: np.ndarray
    bg: np.ndarray
    sa: np.ndarray
    sg: np.ndarray
    reference: int


def moving_rows(av, gv, reference):
    """Samples whose motion the readings determine: a valid gyroscope, three
    valid accelerometers among them the reference's (n,) → indices."""
    return np.flatnonzero(gv.any(axis=1) & (av.sum(axis=1) >= 3) & av[:, reference])


def plain_motion(arr, accel, gyro, av, gv):
    """The readings masked to zero and their motion without timing.

    Returns
    -------
    ya, yg : ndarray, shape (n, K, 3)
    s, w, dw : ndarray, shape (n, 3) — NaN where not determined
    """
    from imuarray.fusion.motion import estimate_motion  # lazy: the filter's import stays light

    ya = np.where(av[..., None], accel, 0.0)
    yg = np.where(gv[..., None], gyro, 0.0)
    m = estimate_motion(ya, yg, arr.r, accel_std=arr.sa, gyro_std=arr.sg, accel_valid=av,
                        gyro_valid=gv, reference=arr.reference, accel_gain=arr.Ta,
                        accel_bias=arr.ba, gyro_gain=arr.Tg, gyro_bias=arr.bg)
    return ya, yg, m.s, m.w, m.dw


def timed_terms(arr, ya, yg, av, gv, s, w, dw, saw, *, lag, remainder_std, period,
                rounds=ROUNDS, ages=False, ops=None):
    """The timing terms of the readings of n samples: the readings minus
    these are the readings at each sample's instant (first order).

    Parameters
    ----------
    arr : ReadoutArray
    ya, yg : ndarray, shape (n, K, 3) — raw readings, masked to 0, m/s², rad/s
    av, gv : ndarray of bool, shape (n, K)
    s, w, dw : ndarray, shape (n, 3) — the motion without timing (finite)
    saw : ndarray, shape (n, K) — modelled ages, s
    lag, remainder_std, period : float — c, the prior σ of ε, P; s
    rounds : int — rounds of the timed solve
    ages : bool — also the measured ages
    ops : TimedOperators, optional — of ``arr`` (made here when None)

    Returns
    -------
    da, dg : ndarray, shape (n, K, 3) — m/s², rad/s (0 where masked)
    z : ndarray, shape (n, 15) — ``[s, ω, ω̇, ṡ, ω̇_g]``
    tau_meas, info : ndarray, shape (n, K) or None — with ``ages``: each
        chip's age from the data alone (``ε`` without its prior), s, and its
        whitened information, 1/s²
    """
    if ops is None:
        ops = timed_operators(arr.r, arr.Ta, arr.sa, arr.Tg, arr.sg)
    args = dict(ops=ops, accel_valid=av, gyro_valid=gv, accel_bias=arr.ba, gyro_bias=arr.bg,
                accel_std=arr.sa, gyro_std=arr.sg)
    z0 = np.concatenate([s, w, dw, np.zeros_like(s), dw], axis=1)
    out = timed_motion(ya, yg, z=z0, eps=np.zeros_like(saw), sawtooth=saw, lag=lag,
                       remainder_std=remainder_std, period=period, iterations=rounds, **args)
    z, tau = out.z, saw + out.eps
    s, w, dw, sd, dwg = z[:, 0:3], z[:, 3:6], z[:, 6:9], z[:, 9:12], z[:, 12:15]
    da = accel_timed(s, w, dw, sd, arr.r, tau) - accel_physical(s, w, dw, arr.r)
    dg = gyro_timed(w, dwg, tau, lag) - w[:, None, :]
    da = np.where(av[..., None], np.einsum("kij,nkj->nki", arr.Ta, da), 0.0)
    dg = np.where(gv[..., None], np.einsum("kij,nkj->nki", arr.Tg, dg), 0.0)
    tau_meas = info = None
    if ages:
        res, Dt, _ = timed_residuals(ya, yg, z=z, delay=tau, lag=lag, jac=True, **args)
        r0 = res + Dt * (out.eps @ ops.onehot.T)  # residual at ε = 0
        sdr, info = (Dt * r0) @ ops.onehot, (Dt * Dt) @ ops.onehot
        with np.errstate(invalid="ignore", divide="ignore"):
            tau_meas = saw + np.where(info > 0, sdr / info, 0.0)
        info = np.where(gv & np.isfinite(tau_meas), info, 0.0)
    return da, dg, z, tau_meas, info


class ReadoutCorrection:
    """Every sample's readings at the frame's instant, for one filter (see the module).

    Parameters
    ----------
    arr : ReadoutArray
    timing : object — with ``period`` (s), ``phase`` (K,) cycles, ``beat``
        (K,) Hz, ``lag`` (s) and ``remainder_std`` (s): a calibration's
        read-out timing (``Calibration.timing``)
    mode : {"auto", "recording", "track"}
    """

    def __init__(self, arr, timing, mode):
        if mode not in MODES[:3]:
            raise ValueError(f"mode must be one of {MODES[:3]}; got {mode!r}")
        self.arr = arr
        self.mode = mode
        self.period = float(timing.period)
        self.lag = float(timing.lag)
        self.remainder_std = float(timing.remainder_std)
        self.calibration_phase = np.array(timing.phase, float)
        self.calibration_beat = np.array(timing.beat, float)
        #: "recording" (the calibration's sawtooth), "acquired" (acquired,
        #: then tracked), "acquire" (not yet), "none" (too little fast motion)
        self.source = "recording" if mode == "recording" else "acquire"
        self.phase, self.beat = self.calibration_phase.copy(), self.calibration_beat.copy()
        #: cycles: largest distance of an acquired phase from the calibration's
        self.phase_distance = float("nan")
        self.tracker = None
        self._fixed_until = np.inf if mode == "recording" else -np.inf
        self._buf = []  # correct_sample's acquisition window (its fast samples)
        self.n_corrected = 0
        self._ops = timed_operators(arr.r, arr.Ta, arr.sa, arr.Tg, arr.sg)

    # ------------------------------------------------------------ ages --
    def _fixed_saw(self, t):
        return readout_delay(t, self.phase, self.beat, period=self.period)

    def _acquire(self, t, ya, yg, av, gv, s, w, dw):
        """Phases (and beats, ±INIT_BAND about the calibration's) from the
        window's fast samples; decides the source."""
        arr, P = self.arr, self.period
        vg = arr.sg ** 2
        fast = np.flatnonzero(np.linalg.norm(dw, axis=1) > DW_MIN)
        t, ya, yg, av, gv, s, w, dw = (x[fast] for x in (t, ya, yg, av, gv, s, w, dw))
        fast = np.arange(fast.size)
        if fast.size < ACQUIRE_MIN_FAST:
            log.info("read-out timing left out: %d fast samples to acquire the phases "
                     "(%d needed)", fast.size, ACQUIRE_MIN_FAST)
            self.source = "none"
            return
        tau, wt, _, _ = gyro_delays(yg, w, dw, arr.Tg, arr.bg, gv)
        bands = np.c_[self.calibration_beat - INIT_BAND, self.calibration_beat + INIT_BAND]
        phase, beat = acquire_tones(t, tau, wt, gv / vg[None], period=P, bands=bands)
        tf = t[fast]
        for _ in range(2):
            saw = readout_delay(tf, phase, beat, period=P)
            _, _, _, tm, info = timed_terms(arr, ya[fast], yg[fast], av[fast], gv[fast], s[fast],
                                            w[fast], dw[fast], saw, lag=self.lag,
                                            remainder_std=self.remainder_std, period=P,
                                            ages=True, ops=self._ops)
            tm = common_level(np.where(info > 0, tm, 0.0), saw, (info > 0) / vg[None])
            phase, beat = acquire_tones(tf, tm, info, np.ones_like(info), period=P,
                                        bands=np.c_[beat - 0.03, beat + 0.03], rounds=1,
                                        step=1e-4)
        mid = 0.5 * (tf[0] + tf[-1])
        d = (phase - self.calibration_phase + (beat - self.calibration_beat) * mid + 0.5) % 1.0
        self.phase_distance = float(np.max(np.abs(d - 0.5)))
        t_end = float(t[-1])
        if self.mode == "auto" and self.phase_distance < SAME_PHASE:
            self.source = "recording"
            self.phase, self.beat = self.calibration_phase.copy(), self.calibration_beat.copy()
            self._fixed_until = np.inf
        else:
            self.source = "acquired"
            self.phase, self.beat = phase, beat
            self._fixed_until = t_end
            # the tracker's start at the window's end, as the online filter's
            saw = readout_delay(tf, phase, beat, period=P)
            dd = ((tm - saw) / P + 0.5) % 1.0 - 0.5
            K = phase.size
            noise, cov = np.zeros(K), np.zeros((K, 2, 2))
            for k in range(K):
                sel = info[:, k] > 0
                noise[k] = 1.4826 * np.median(np.abs(dd[sel, k])) if sel.sum() > 10 else 0.3
                X = np.c_[np.ones(sel.sum()), tf[sel] - t_end]
                cov[k] = 4.0 * noise[k] ** 2 * np.linalg.inv(X.T @ X + 1e-9 * np.eye(2))
            self.tracker = ReadoutTracker((phase + beat * t_end) % 1.0, beat, t_end, period=P,
                                          noise=noise)
            self.tracker.P = cov
        log.info("read-out timing: phases %s (largest distance to the calibration's "
                 "%.3f cycles)", "of the calibration" if self.source == "recording"
                 else "acquired", self.phase_distance)

    @staticmethod
    def _window(t, dw):
        """Start and end (of the determined samples) of the acquisition
        window: the first :data:`ACQUIRE_FAST` fast samples within
        :data:`ACQUIRE_SPAN` seconds, or the whole log."""
        fast = np.flatnonzero(np.linalg.norm(dw, axis=1) > DW_MIN)
        n = ACQUIRE_FAST
        if fast.size >= n:
            tf = t[fast]
            first = np.flatnonzero(tf[n - 1:] - tf[:tf.size - n + 1] <= ACQUIRE_SPAN)
            if first.size:
                return int(fast[first[0]]), int(fast[first[0] + n - 1]) + 1
        return 0, t.size

    # ------------------------------------------------------- correction --
    def _correct_rows(self, t, ya, yg, av, gv, s, w, dw):
        """Timing terms (n, K, 3) of determined samples, the sawtooth fixed
        up to ``_fixed_until``, the tracker's after."""
        n, K = av.shape
        da, dg = np.zeros((n, K, 3)), np.zeros((n, K, 3))
        if self.source == "none" or n == 0:
            return da, dg
        P = self.period
        kw = dict(lag=self.lag, remainder_std=self.remainder_std, period=P, ops=self._ops)
        fixed = np.flatnonzero(t <= self._fixed_until)
        if fixed.size:
            f = fixed
            da[f], dg[f], _, _, _ = timed_terms(self.arr, ya[f], yg[f], av[f], gv[f], s[f], w[f],
                                                dw[f], self._fixed_saw(t[f]), **kw)
        vg = self.arr.sg ** 2
        rest = np.flatnonzero(t > self._fixed_until)
        for a in range(0, rest.size, TRACK_BLOCK):
            b = rest[a:a + TRACK_BLOCK]
            tr = self.tracker
            saw = P * ((tr.phase[None] + tr.beat[None] * (t[b, None] - tr.t)) % 1.0)
            da[b], dg[b], z, tm, info = timed_terms(self.arr, ya[b], yg[b], av[b], gv[b], s[b],
                                                    w[b], dw[b], saw, ages=True, **kw)
            for j, i in enumerate(b):
                tr.predict(t[i])
                if np.linalg.norm(z[j, 6:9]) > DW_MIN:
                    ok = info[j] > 0
                    tr.update(common_level(tm[j], saw[j], ok / vg), ok)
            self.phase, self.beat = (tr.phase - tr.beat * tr.t) % 1.0, tr.beat.copy()
        return da, dg

    def correct_log(self, time, accel, gyro, accel_valid, gyro_valid):
        """A whole log's readings at the frame instants.

        Parameters
        ----------
        time : ndarray, shape (n,) — s, increasing
        accel, gyro : ndarray, shape (n, K, 3) — raw readings, m/s², rad/s
        accel_valid, gyro_valid : ndarray of bool, shape (n, K)

        Returns
        -------
        accel, gyro : ndarray, shape (n, K, 3) — new arrays; the samples that
            do not determine the motion as they are
        """
        accel = np.array(accel, dtype=float)
        gyro = np.array(gyro, dtype=float)
        av = np.asarray(accel_valid, bool) & np.isfinite(accel).all(-1)
        gv = np.asarray(gyro_valid, bool) & np.isfinite(gyro).all(-1)
        idx = moving_rows(av, gv, self.arr.reference)
        ya, yg, s, w, dw = plain_motion(self.arr, accel[idx], gyro[idx], av[idx], gv[idx])
        ok = np.flatnonzero(np.all(np.isfinite(np.concatenate([s, w, dw], axis=1)), axis=1))
        idx, ya, yg, s, w, dw = idx[ok], ya[ok], yg[ok], s[ok], w[ok], dw[ok]
        t, av_, gv_ = np.asarray(time, float)[idx], av[idx], gv[idx]
        if self.source == "acquire":
            a, e = self._window(t, dw)
            self._acquire(t[a:e], ya[a:e], yg[a:e], av_[a:e], gv_[a:e], s[a:e], w[a:e], dw[a:e])
        da, dg = self._correct_rows(t, ya, yg, av_, gv_, s, w, dw)
        accel[idx] -= da
        gyro[idx] -= dg
        self.n_corrected += 0 if self.source == "none" else idx.size
        return accel, gyro

    def correct_sample(self, time, accel, gyro, accel_valid, gyro_valid):
        """One sample's readings (K, 3) at the frame's instant (new arrays):
        as :meth:`correct_log` on a log of that sample, except that the
        samples of the acquisition window pass as they are."""
        accel = np.array(accel, dtype=float)
        gyro = np.array(gyro, dtype=float)
        av = np.asarray(accel_valid, bool) & np.isfinite(accel).all(-1)
        gv = np.asarray(gyro_valid, bool) & np.isfinite(gyro).all(-1)
        if self.source == "none" or moving_rows(av[None], gv[None], self.arr.reference).size == 0:
            return accel, gyro
        ya, yg, s, w, dw = plain_motion(self.arr, accel[None], gyro[None], av[None], gv[None])
        if not np.all(np.isfinite(np.r_[s[0], w[0], dw[0]])):
            return accel, gyro
        t = np.array([float(time)])
        if self.source == "acquire":
            if np.linalg.norm(dw[0]) > DW_MIN:  # only the fast samples show the age
                self._buf.append((t[0], ya[0], yg[0], av, gv, s[0], w[0], dw[0]))
                while t[0] - self._buf[0][0] > ACQUIRE_SPAN:
                    self._buf.pop(0)
            if len(self._buf) >= ACQUIRE_FAST:
                cols = [np.array(c) for c in zip(*self._buf)]
                self._buf = []
                self._acquire(*cols)
            return accel, gyro
        da, dg = self._correct_rows(t, ya, yg, av[None], gv[None], s, w, dw)
        self.n_corrected += 1
        return accel - da[0], gyro - dg[0]


def _per_chip(std, K):
    """A σ given as a scalar, (K,) or (K, 3) as one value per chip (K,)."""
    a = np.asarray(std, float)
    if a.ndim == 2:
        return np.sqrt(np.mean(a ** 2, axis=1))
    return np.broadcast_to(a, (K,)).copy() if a.ndim == 0 else a


def readout_correction(timing, mode, *, positions, reference, intrinsics, accel_std, gyro_std):
    """The filter's :class:`ReadoutCorrection`, or None without timing.

    Parameters
    ----------
    timing : object or None — a calibration's read-out timing (see
        :class:`ReadoutCorrection`)
    mode : one of :data:`MODES` or True/False
    positions : ndarray, shape (K, 3) — m (made relative to the reference)
    reference : int
    intrinsics : tuple — accel gain (K, 3, 3), accel bias (K, 3), gyro gain,
        gyro bias, each None where unknown
    accel_std, gyro_std : float or ndarray, shape (K,) or (K, 3) — m/s², rad/s
    """
    mode = check_mode(mode)
    if mode == "off":
        return None
    if timing is None:
        if mode == "auto":
            return None
        raise ValueError(f"timing={mode!r} needs a calibration with read-out timing "
                         f"(calibrate(..., timing='on')); this one carries none: pass "
                         f"timing=False")
    r = np.asarray(positions, float)
    K = r.shape[0]
    phase = np.asarray(timing.phase)
    ag, ab, gg, gb = intrinsics
    G = K if gg is None else np.asarray(gg).shape[0]
    if gb is not None:
        G = np.asarray(gb).shape[0]
    sg = np.asarray(gyro_std, float)
    if sg.ndim:
        G = sg.shape[0]
    if phase.shape != (K,) or G != K:
        raise ValueError(f"the read-out timing has {phase.shape[0] if phase.ndim else 0} chips "
                         f"for {K} accelerometer and {G} gyroscope triads: it needs one chip "
                         f"per triad of the board it was estimated on; pass timing=False")
    eye = np.broadcast_to(np.eye(3), (K, 3, 3))
    arr = ReadoutArray(r=r - r[reference], Ta=eye if ag is None else np.asarray(ag, float),
                       ba=np.zeros((K, 3)) if ab is None else np.asarray(ab, float),
                       Tg=eye if gg is None else np.asarray(gg, float),
                       bg=np.zeros((K, 3)) if gb is None else np.asarray(gb, float),
                       sa=_per_chip(accel_std, K), sg=_per_chip(gyro_std, K),
                       reference=int(reference))
    return ReadoutCorrection(arr, timing, mode)
