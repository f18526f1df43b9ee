"""σ of the read-out timing's tones (each chip's sawtooth phase and beat),
from the ages a timing fit leaves (:func:`imuarray.calibration.timing.estimate_timing`).

The residual phase of a chip about its fitted line is not white: on the
MIMU4444 it drifts by ±50 µs within a run, each chip on its own, about as a
random walk (its semivariogram grows about linearly with the lag). The σ
here follows the weighted least-squares line through that residual, binned
in time, with a nugget per bin and a random walk fitted to the bins'
semivariogram at short lags (benchmarks/RESULTS_timing.md has the figures).
"""

from __future__ import annotations

import numpy as np

__all__ = ["DRIFT_BIN", "DRIFT_LAGS", "MAX_BINS", "drift_bins", "drift_fit", "demodulated",
           "tone_sigma", "tones_sigma", "timing_sigma"]


#: Length of the time bins of the tones' drift model, s: the phase of a chip
#: is taken as constant within one, and bins are merged (lengths doubled)
#: until there are at most :data:`MAX_BINS`.
DRIFT_BIN = 1.0
MAX_BINS = 400

#: The drift model is fitted to pairs of bins at most a ``1/DRIFT_LAGS`` of the span apart.
DRIFT_LAGS = 6


def drift_bins(time):
    """Bin label (n,) of every sample for :func:`tone_sigma`."""
    length = DRIFT_BIN
    while True:
        lab = np.floor((time - time[0]) / length).astype(np.int64)
        if len(np.unique(lab)) <= MAX_BINS:
            return lab
        length *= 2


def drift_fit(tb, rb, vb, M):
    """Nugget ``v0`` (cycles²) and random-walk rate ``q`` (cycles²/s) of the
    bin means ``rb`` (B,) cycles, at times ``tb`` (B,) s with within-bin
    variances ``vb`` (B,) cycles², of a line's residual, by the method of
    moments: the semivariogram of every pair of bins at most a
    ``1/DRIFT_LAGS`` of the span apart against its exact expectation under
    ``v0 I + q min(t_a, t_b) + diag(vb)`` after the line's removal (``M``,
    (B, B)), non-negative least squares over the pairs."""
    from scipy.optimize import nnls

    a, b = np.triu_indices(len(tb), 1)
    # short lags only: at lags near the span a walk that went one way looks
    # like a beat, and the fit would call the record quiet exactly when the
    # slope is off most
    near = np.abs(tb[b] - tb[a]) <= max((tb.max() - tb.min()) / DRIFT_LAGS, 2.5 * DRIFT_BIN)
    a, b = a[near], b[near]

    def semi(S):
        return 0.5 * (S[a, a] + S[b, b] - 2.0 * S[a, b])

    g = 0.5 * (rb[a] - rb[b]) ** 2 - semi((M * vb) @ M.T)
    t0 = tb - tb.min()  # the line removes a constant: any origin
    A = np.stack([semi(M @ M.T), semi(M @ np.minimum.outer(t0, t0) @ M.T)], axis=1)
    scale = np.maximum(np.abs(A).max(axis=0), 1e-300)
    coef, _ = nnls(A / scale, g)
    return coef / scale


def demodulated(time, tau, phase, beat, *, period):
    """Residual phase (cycles, in [−½, ½)) of the ages ``tau`` about the
    sawtooth ``phase + beat·t``; shapes broadcast."""
    return (tau / period - phase - beat * time + 0.5) % 1.0 - 0.5


def tone_sigma(time, tau, weight, phase, beat, *, period, bins, common=None):
    """σ of (phase, beat) of one chip: the weighted LS line of the demodulated
    phase on [1, t − t̄], with a residual that is white within each time bin
    (``bins``, (n,) labels; its variance from the bin's own scatter), plus a
    nugget per bin and a random walk of the phase across bins (the slow
    drift of a chip's clock), fitted to the residual's semivariogram
    (:func:`drift_fit`). The beat's σ is that of the line's slope; the
    phase's is that of the line at ``t = 0`` against the chip's phase there.
    With ``common`` (n,) cycles, that residual of the other chips is taken
    off first: the σ relative to them."""
    sel = weight > 0
    t, w, lab = time[sel], weight[sel], bins[sel]
    d = demodulated(t, tau[sel], phase, beat, period=period)
    if common is not None:
        d = d - common[sel]
    tm = np.average(t, weights=w)
    X = np.stack([np.ones_like(t), t - tm], axis=1)
    H = (X * w[:, None]).T @ X
    r = d - X @ np.linalg.solve(H, (X * w[:, None]).T @ d)
    _, inv = np.unique(lab, return_inverse=True)
    inv = inv.reshape(-1)
    Wb = np.bincount(inv, w)
    tb = np.bincount(inv, w * t) / Wb
    rb = np.bincount(inv, w * r) / Wb
    nb = np.bincount(inv)
    vb = np.bincount(inv, (w * (r - rb[inv])) ** 2) / Wb ** 2 * nb / np.maximum(nb - 1, 1)
    Xb = np.stack([np.ones_like(tb), tb - tm], axis=1)
    Gb = Xb * Wb[:, None]  # Σ over a bin of w X
    Hi = np.linalg.inv(H)
    M = np.eye(len(tb)) - Xb @ Hi @ Gb.T  # bin means of the residual from those of d
    v0, q = drift_fit(tb, rb, vb, M) if len(tb) > 3 else (0.0, 0.0)
    # the random walk anchored at t = 0: its value there is the chip's phase
    S = q * np.minimum.outer(tb, tb)
    S[np.diag_indices_from(S)] += v0 + vb
    L = Hi @ Gb.T
    cov = L @ S @ L.T
    # phase at t = 0 from the one at t̄: φ0 = φ(t̄) − ν t̄
    Jt = np.array([[1.0, -tm], [0.0, 1.0]])
    cov = Jt @ cov @ Jt.T
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))


def tones_sigma(time, tau, info, phase, beat, *, period):
    """σ (K, 2) of every chip's phase (cycles, absolute) and beat (Hz,
    relative to the other chips' mean) from the ages ``tau`` (n, K) and their
    information ``info`` (n, K) (:func:`tone_sigma`)."""
    bins = drift_bins(time)
    dm = np.where(info > 0, demodulated(time[:, None], tau, phase, beat, period=period), 0.0)
    iw = np.where(info > 0, info, 0.0)
    others = (((dm * iw).sum(1)[:, None] - dm * iw)
              / np.maximum(iw.sum(1)[:, None] - iw, 1e-300))
    return np.array([[tone_sigma(time, tau[:, k], info[:, k], phase[k], beat[k], period=period,
                                  bins=bins, common=c)[j]
                      for j, c in ((0, None), (1, others[:, k]))] for k in range(tau.shape[1])])


def _segment_sums(seg, x):
    ids, inv = np.unique(seg, return_inverse=True)
    out = np.zeros((len(ids),) + x.shape[1:])
    np.add.at(out, inv.reshape(-1), x)
    return out


def timing_sigma(time, tau, r, Dt, Dc, phase, beat, curv, *, period, segment_seconds,
                 beat_instability):
    """σ of a timing fit's phases, beats and lag
    (:func:`imuarray.calibration.timing.estimate_timing`) at its per-sample
    solution.

    Parameters
    ----------
    time : ndarray, shape (n,) — s
    tau : ndarray, shape (n, K) — fitted ages (sawtooth + remainder), s
    r : ndarray, shape (n, 6K) — whitened residuals there
    Dt, Dc : ndarray, shape (n, 6K) — d(model)/dτ (each chip its own 6 rows)
        and d(model)/dc, whitened
    phase, beat : ndarray, shape (K,) — cycles, Hz
    curv : float — curvature of the concentrated cost in the lag, s⁻²
    period, segment_seconds, beat_instability : float — s, s, Hz

    Returns
    -------
    phase_std : ndarray, shape (K,) — cycles; holds the lag's σ as a common
        part (a phase shift common to all chips trades with c)
    beat_std : ndarray, shape (K,) — Hz, relative to the other chips, with
        ``beat_instability`` added
    lag_std : float — s: the sandwich of the concentrated cost over time
        segments of ``segment_seconds`` (at least 20 of them)
    """
    n, K = tau.shape
    span = float(time[-1] - time[0]) if n else 0.0
    seg = np.floor((time - time[0]) / min(segment_seconds, max(span / 20, DRIFT_BIN))).astype(int)
    info = (Dt.reshape(n, 2, K, 3) ** 2).sum(axis=(1, 3))
    sig = tones_sigma(time, tau, info, phase, beat, period=period)
    score = -2.0 * (r * Dc).sum(1)  # dJ_i/dc at the per-sample optimum
    sc = _segment_sums(seg, score[:, None])[:, 0]
    sc = sc - sc.mean()  # about the estimating equation's root
    lag_std = float(np.sqrt((sc ** 2).sum()) / curv) if curv > 0 else float("nan")
    phase_std = np.sqrt(sig[:, 0] ** 2 + (lag_std / period) ** 2)
    beat_std = np.hypot(sig[:, 1], beat_instability)
    return phase_std, beat_std, lag_std
