"""Per-chip read-out timing tracked online, for the self-calibrating filter
(:mod:`imuarray.fusion.online`): acquisition of every chip's sawtooth from a
buffer of moving samples, then a small Kalman filter per chip on the
demodulated phase. Internal API of :mod:`imuarray.fusion`; plain arrays only.

The age of chip k's reading at time t is ``τ_k(t) = P·frac(φ_k + ν_k t)``
(:func:`~imuarray.fusion.model.readout_delay`). A measurement of it, ``τ̂``,
comes from the gyroscope residual of the sample's motion fit,
``τ̂ = −(T ω̇)·e / |T ω̇|²`` where ``|ω̇|`` is large. The demodulated phase
``exp(2πi τ̂/P)`` of a chip is a pure tone at its beat ``ν_k``:

* **acquisition** (:func:`acquire_tones`): the peak of the weighted
  periodogram of that phase over the beats allowed (±3 Hz from the nominal
  layout; a narrow band around a calibration's beats with ``--init``: the
  beats are a property of the chip, the phases belong to the recording).
  The motion fit's common ω absorbs the mean of ``τ`` over the chips, so the
  model's mean is added back to the measurements and the tones fitted again
  (three rounds). Whether the sawtooth is there at all is decided as the
  batch calibrator decides it: the gyroscopes misfit the simultaneous model
  (residual RMS at least twice their noise) and the sawtooth explains at
  least 20 % of the gyroscope residual variance beyond a null test (the
  sawtooth taken 40 samples away);
* **tracking** (:class:`ReadoutTracker`): per chip a two-state Kalman
  filter ``[φ, ν]`` (cycles, Hz) with a random-walk beat, updated with the
  wrapped innovation of every measurement above ``dw_min``; the measurement
  noise of each chip is the robust scatter of its measurements about the
  acquired tone.

This module imports numpy only.
"""

from __future__ import annotations

import numpy as np

from imuarray.fusion.model import readout_delay

__all__ = ["DW_MIN", "MISFIT_MIN", "EXPLAINED_MIN", "gyro_delays", "acquire_tones",
           "explained_share", "ReadoutTracker"]

#: rad/s²: samples below this |ω̇| say little about the read-out age
DW_MIN = 200.0
#: the gyroscope residual RMS over its noise below which readings are
#: taken as simultaneous (about 1 when they are; 40–50 on the MIMU4444)
MISFIT_MIN = 2.0
#: share of the gyroscope residual variance the sawtooth must explain beyond
#: the null test for the timing to be switched on
EXPLAINED_MIN = 0.2


def gyro_delays(gyro, w, dw, gyro_gain, gyro_bias, gyro_valid, *, dw_min=DW_MIN):
    """Read-out age of every gyroscope reading from its residual, ``e ≈ −τ T ω̇``.

    Parameters
    ----------
    gyro : ndarray, shape (n, G, 3) — raw readings, rad/s
    w, dw : ndarray, shape (n, 3) — fitted ω (rad/s) and ω̇ (rad/s²)
    gyro_gain, gyro_bias : ndarray, shapes (G, 3, 3), (G, 3)
    gyro_valid : ndarray of bool, shape (n, G)
    dw_min : float — rad/s²

    Returns
    -------
    tau : ndarray, shape (n, G) — s (0 where not measured)
    weight : ndarray, shape (n, G) — 1 where measured, else 0
    e : ndarray, shape (n, G, 3) — the residual, rad/s
    a : ndarray, shape (n, G, 3) — ``T ω̇``, rad/s²
    """
    pred = np.einsum("gij,nj->ngi", gyro_gain, w) + gyro_bias[None]
    e = np.where(gyro_valid[..., None], gyro - pred, 0.0)
    a = np.einsum("gij,nj->ngi", gyro_gain, dw)
    aa = (a * a).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = -(a * e).sum(-1) / aa
    ok = gyro_valid & np.isfinite(tau) & (np.linalg.norm(dw, axis=1)[:, None] > dw_min)
    return np.where(ok, tau, 0.0), ok.astype(float), e, a


_BLOCK = 256  # beats per product in the periodogram


def _periodogram(time, tau, weight, beats, period):
    """``Σ w exp(2πi (τ/P − ν t)) / Σ w`` at every beat ``ν`` (evenly
    spaced): one table ``exp(−2πi j Δν t)`` for ``j < 256`` serves every
    block of 256 beats, each block's start a factor on the samples, so the
    exponentials cost 256 + (number of blocks) rows instead of one row per beat."""
    beats = np.asarray(beats, float)
    z = weight * np.exp(2j * np.pi * tau / period)
    out = np.empty(beats.size, complex)
    step = (beats[-1] - beats[0]) / max(beats.size - 1, 1)
    table = np.exp(-2j * np.pi * np.outer(step * np.arange(min(_BLOCK, beats.size)), time))
    for a in range(0, beats.size, _BLOCK):
        m = min(_BLOCK, beats.size - a)
        out[a:a + m] = table[:m] @ (z * np.exp(-2j * np.pi * (beats[0] + a * step) * time))
    return out / max(weight.sum(), 1e-300)


def _tone(time, tau, weight, lo, hi, step, period):
    nus = np.arange(lo, hi + step / 2, step)
    p = np.abs(_periodogram(time, tau, weight, nus, period))
    j = int(np.argmax(p))
    fine = np.linspace(nus[max(j - 1, 0)], nus[min(j + 1, len(nus) - 1)], 101)
    pf = _periodogram(time, tau, weight, fine, period)
    k = int(np.argmax(np.abs(pf)))
    return fine[k], (np.angle(pf[k]) / (2 * np.pi)) % 1.0


def sawtooth(time, phase, beat, period):
    """``P·frac(φ + ν t)``: shape (n, K) for ``time`` (n,), s
    (:func:`imuarray.fusion.model.readout_delay`)."""
    return readout_delay(np.asarray(time, float), phase, beat, period=period)


def acquire_tones(time, tau, weight, gyro_var, *, period, bands, rounds=3, step=2e-3):
    """Phase and beat of every chip's sawtooth from measured ages.

    Parameters
    ----------
    time : ndarray, shape (n,) — s
    tau : ndarray, shape (n, K) — measured ages relative to the chips' mean, s
    weight : ndarray, shape (n, K) — ≥ 0 (0: not measured)
    gyro_var : ndarray, shape (n, K) — weights of the motion fit's common ω
        (valid / σ_g²): the mean model added back is weighted so
    period : float — P, s
    bands : ndarray, shape (K, 2) — beats searched per chip, Hz
    rounds : int — fits with the model's mean added back

    Returns
    -------
    phase : ndarray, shape (K,) — cycles in [0, 1)
    beat : ndarray, shape (K,) — Hz
    """
    n, K = tau.shape
    phase, beat = np.zeros(K), np.zeros(K)
    mean_model = np.zeros(n)
    for _ in range(rounds):
        for k in range(K):
            lo, hi = bands[k]
            st = min(step, (hi - lo) / 20)
            beat[k], phase[k] = _tone(time, tau[:, k] + mean_model, weight[:, k], lo, hi, st,
                                      period)
        saw = sawtooth(time, phase, beat, period)
        mean_model = (saw * gyro_var).sum(1) / np.maximum(gyro_var.sum(1), 1e-300)
    return phase, beat


def explained_share(e, a, tau, gyro_gain, gyro_std, gyro_valid):
    """Share of the gyroscope residual variance that ``e ≈ T δω − τ T ω̇_g``
    (δω, ω̇_g free per sample) explains beyond a common ω offset.

    Parameters
    ----------
    e, a : ndarray, shape (n, G, 3) — residual and ``T ω̇`` (:func:`gyro_delays`)
    tau : ndarray, shape (n, G) — modelled ages, s
    gyro_gain : ndarray, shape (G, 3, 3)
    gyro_std : ndarray, shape (G,) — rad/s
    gyro_valid : ndarray of bool, shape (n, G)

    Returns
    -------
    float
    """
    n, G, _ = e.shape
    wg = (gyro_valid / gyro_std[None])[..., None, None]
    X = np.zeros((n, G, 3, 6))
    X[..., 0:3] = gyro_gain
    X[..., 3:6] = -tau[..., None, None] * gyro_gain
    X = (X * wg).reshape(n, 3 * G, 6)
    y = (e * wg[..., 0]).reshape(n, 3 * G)
    Xt = np.swapaxes(X, 1, 2)
    b = np.linalg.solve(Xt @ X + 1e-12 * np.eye(6), Xt @ y[..., None])[..., 0]
    r = y - (X @ b[..., None])[..., 0]
    X0 = X[..., 0:3]
    X0t = np.swapaxes(X0, 1, 2)
    b0 = np.linalg.solve(X0t @ X0 + 1e-12 * np.eye(3), X0t @ y[..., None])[..., 0]
    r0 = y - (X0 @ b0[..., None])[..., 0]
    return 1.0 - float((r ** 2).sum() / max((r0 ** 2).sum(), 1e-300))


class ReadoutTracker:
    """Kalman filter per chip on the demodulated read-out phase.

    Parameters
    ----------
    phase, beat : ndarray, shape (K,) — start, cycles at ``time`` and Hz
    time : float — s, the time of ``phase``
    period : float — P, s
    noise : ndarray, shape (K,) — σ of one age measurement, cycles
    phase_std, beat_std : float — σ of the start (cycles, Hz)
    beat_walk : float — Hz/√s, random walk of the beat
    phase_walk : float — cycles/√s, random walk of the phase

    Every innovation enters with its full weight: the common phase of the
    chips is seen only through the innovations of the chips whose modelled
    wrap falls on the wrong side of a sample (steps of ``P/K``), which a
    robust weight or a noise level adapted to the innovations would take
    for outliers (measured on a real run: the common phase then drifts
    away at the acquisition's common beat error, 0.015 Hz, and the lock is
    lost within 200 s).
    """

    def __init__(self, phase, beat, time, *, period, noise, phase_std=0.05, beat_std=0.01,
                 beat_walk=2e-4, phase_walk=2e-3):
        K = len(phase)
        self.period = float(period)
        self.phase = np.array(phase, float) % 1.0
        self.beat = np.array(beat, float)
        self.t = float(time)
        self.P = np.zeros((K, 2, 2))
        self.P[:, 0, 0] = phase_std ** 2
        self.P[:, 1, 1] = beat_std ** 2
        self.noise_var = np.maximum(np.asarray(noise, float) ** 2, 1e-8)
        self.qn, self.qp = beat_walk ** 2, phase_walk ** 2
        self.n_updates = np.zeros(K, int)

    def predict(self, time):
        """Advance to ``time`` (s) and return every chip's age there, shape (K,), s."""
        dt = float(time) - self.t
        if dt != 0.0:
            self.phase = (self.phase + self.beat * dt) % 1.0
            P = self.P
            p00 = P[:, 0, 0] + 2 * dt * P[:, 0, 1] + dt * dt * P[:, 1, 1]
            p01 = P[:, 0, 1] + dt * P[:, 1, 1]
            P[:, 0, 0] = p00 + self.qp * abs(dt)
            P[:, 0, 1] = P[:, 1, 0] = p01
            P[:, 1, 1] += self.qn * abs(dt)
            self.t = float(time)
        return self.period * self.phase

    def update(self, tau, ok):
        """One measurement per chip at the current time.

        Parameters
        ----------
        tau : ndarray, shape (K,) — measured ages, s (any branch: wrapped)
        ok : ndarray of bool, shape (K,) — chips measured

        Returns
        -------
        ndarray, shape (K,) — the wrapped innovations, cycles
        """
        y = np.asarray(tau, float) / self.period
        d = (y - self.phase + 0.5) % 1.0 - 0.5
        S = self.P[:, 0, 0] + self.noise_var
        gain = self.P[:, :, 0] / S[:, None]  # (K, 2)
        gain[~ok] = 0.0
        self.phase = (self.phase + gain[:, 0] * d) % 1.0
        self.beat = self.beat + gain[:, 1] * d
        P = self.P - gain[:, :, None] * self.P[:, None, 0, :]
        self.P = 0.5 * (P + np.swapaxes(P, 1, 2))
        self.n_updates += ok
        return d
