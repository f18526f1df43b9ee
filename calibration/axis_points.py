"""Per-axis sensing points in the calibration: the accelerometer size effect
as board data, and per-sample misfit weights.

A MEMS chip's three accelerometer axes are separate proof masses, so axis
``a`` of triad ``k`` senses the specific force at ``r_k + δ_ka``, not at one
point ``r_k`` (:func:`imuarray.fusion.model.axis_offset_accel`; P. G. Savage,
"Strapdown Analytics", Strapdown Associates, 2000). On the MIMU4444 the
bottom-side chips' x and y axes sense 0.5–0.7 mm further along their own
axis than the top-side chips' (``benchmarks/RESULTS_size_effect.md``).

One recording determines the offsets poorly (their z axes scatter by up to
0.3 mm from run to run) and fitting them costs many times a calibration, so
the calibration takes them as a property of the board
(``Board.axis_offsets``), measured once over several recordings with
:func:`estimate_axis_offsets` and :func:`board_axis_offsets`, and removes
what they add from the readings at every pass's motion (first order, as
the read-out timing's terms).

The misfit weights (:func:`misfit_weights`) weight every moving sample by
the inverse of its mean squared whitened residual, averaged over samples of
like motion (10 × 10 quantile bins of ``|ω|`` and ``|ω̇|``): the real board's
model misfit grows 100-fold from slow to fast motion, and the white-noise
weights let the fastest samples, whose misfit is largest, dominate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imuarray.fusion.model import (accel_physical, accel_timed, axis_offset_accel,
                                   centripetal_matrix, gyro_timed)

__all__ = ["AXIS_OFFSET_MODES", "AxisOffsetFit", "WEIGHT_BINS", "WEIGHT_MODES",
           "axis_offset_terms", "board_axis_offsets", "masked_offset_terms", "check_weights", "estimate_axis_offsets",
           "misfit_weights", "offset_position_sensitivity", "readings_without_offsets",
           "report_axis_offsets", "resolve_axis_offsets", "with_axis_offsets",
           "with_offset_uncertainty"]

#: What ``calibrate(axis_offsets=...)`` takes besides an array.
AXIS_OFFSET_MODES = ("board", "off")

#: Quantile bins per motion magnitude (``|ω|``, ``|ω̇|``) of
#: :func:`misfit_weights`.
WEIGHT_BINS = 10

_CHUNK = 4096
#: Samples per chunk of :func:`offset_position_sensitivity`: its per-sample
#: products (the largest (c, 3K, 3K), 4.7 MB for 8 triads) stay small enough
#: to be served again from memory the process holds instead of fresh pages
#: (at 4096 samples a default real calibration took 14 thousand page faults
#: there, none at 1024)
_SENSITIVITY_CHUNK = 1024


def resolve_axis_offsets(log_, axis_offsets):
    """The offsets ``(K, 3, 3)`` m (or None) that ``calibrate`` uses, and
    their σ (or None): ``"board"`` the board's (``log_.board.axis_offsets``,
    None when it has none), ``"off"`` or None none, else an array of that
    shape (no σ). All-zero offsets are None: the calibration is then the
    one without them, bit for bit."""
    if axis_offsets is None or (isinstance(axis_offsets, str) and axis_offsets == "off"):
        return None, None
    if isinstance(axis_offsets, str):
        if axis_offsets != "board":
            raise ValueError(f"axis_offsets must be one of {AXIS_OFFSET_MODES} or an array "
                             f"(K, 3, 3) in m; got {axis_offsets!r}")
        board = getattr(log_, "board", None)
        d = getattr(board, "axis_offsets", None)
        if d is None or not np.any(d):
            return None, None
        return np.asarray(d, float), getattr(board, "axis_offset_std", None)
    d = np.asarray(axis_offsets, dtype=float)
    K = log_.n_accel
    if d.shape != (K, 3, 3) or not np.all(np.isfinite(d)):
        raise ValueError(f"axis_offsets must be finite, shape ({K}, 3, 3) in m "
                         f"[triad, board axis, xyz]; got shape {d.shape}")
    if np.abs(d).max() > 1e-2:
        raise ValueError(f"axis_offsets up to {np.abs(d).max():.3g} m: more than 1 cm; "
                         f"they are in metres")
    return (None, None) if not d.any() else (d, None)


def axis_offset_terms(Ta, w, dw, offsets):
    """What the offsets add to the accelerometer readings at the motion
    ``(w, dw)`` (n, 3): ``T_k (axis_offset_accel)``, (n, K, 3) m/s²."""
    return np.einsum("kij,nkj->nki", Ta, axis_offset_accel(w, dw, offsets))


def masked_offset_terms(pb, w, dw, offsets):
    """:func:`axis_offset_terms` for the samples ``pb``
    (:class:`~imuarray.calibration.timing.TimingData`) at their motion
    ``(w, dw)``, zero on invalid readings and on samples whose motion is not
    finite: what to subtract from their accelerometer readings."""
    ok = np.all(np.isfinite(np.concatenate([w, dw], axis=1)), axis=1)
    da = axis_offset_terms(pb.Ta, np.where(ok[:, None], w, 0.0), np.where(ok[:, None], dw, 0.0),
                           offsets)
    return np.where(pb.accel_valid[..., None] & ok[:, None, None], da, 0.0)


def _bins(x, y, v, nb):
    qa = np.quantile(x, np.linspace(0, 1, nb + 1)[1:-1])
    qb = np.quantile(y, np.linspace(0, 1, nb + 1)[1:-1])
    cell = np.searchsorted(qa, x) * nb + np.searchsorted(qb, y)
    sums = np.bincount(cell, v, nb * nb)
    cnt = np.bincount(cell, None, nb * nb)
    return (sums / np.maximum(cnt, 1))[cell]


def misfit_weights(idx, pb, motion, n, *, bins=WEIGHT_BINS):
    """Per-sample weights of the accelerometer and the gyroscope readings.

    Parameters
    ----------
    idx : ndarray of int, shape (m,)
        The moving samples (indices into the log's ``n`` samples).
    pb : imuarray.calibration.timing.TimingData
        Their readings (corrected for what the model does not hold) and the
        calibration's parameters.
    motion : tuple of ndarray, shape (m, 3) each
        Their ML motion ``(s, w, dw)``.
    n : int
        Samples in the log.
    bins : int

    Returns
    -------
    wa, wg : ndarray, shape (n,)
        ``1 / f``: ``f`` the mean of the per-sample mean squared whitened
        residual (accelerometer or gyroscope readings) over the samples of
        its ``bins × bins`` quantile cell of ``|ω|`` and ``|ω̇|``, floored at
        1 (the white noise); 1 on the samples not in ``idx``.
    info : dict
        ``accel_weight_range``, ``gyro_weight_range`` and the mean misfit
        ``accel_misfit``, ``gyro_misfit`` (in units of the white variance).
    """
    s, w, dw = motion
    ok = np.all(np.isfinite(np.concatenate([s, w, dw], axis=1)), axis=1)
    idx, s, w, dw = idx[ok], s[ok], w[ok], dw[ok]
    av, gv = pb.accel_valid[ok], pb.gyro_valid[ok]
    ea = pb.accel[ok] - (np.einsum("kij,nkj->nki", pb.Ta, accel_physical(s, w, dw, pb.r))
                         + pb.ba[None])
    eg = pb.gyro[ok] - (np.einsum("kij,nj->nki", pb.Tg, w) + pb.bg[None])
    ra = (np.where(av, ((ea / pb.sa[None, :, None]) ** 2).mean(-1), 0.0).sum(1)
          / np.maximum(av.sum(1), 1))
    rg = (np.where(gv, ((eg / pb.sg[None, :, None]) ** 2).mean(-1), 0.0).sum(1)
          / np.maximum(gv.sum(1), 1))
    wn, dwn = np.linalg.norm(w, axis=1), np.linalg.norm(dw, axis=1)
    wa, wg = np.ones(n), np.ones(n)
    if idx.size >= bins * bins:
        wa[idx] = 1.0 / np.maximum(_bins(wn, dwn, ra, bins), 1.0)
        wg[idx] = 1.0 / np.maximum(_bins(wn, dwn, rg, bins), 1.0)
    info = {"accel_weight_range": [float(wa.min()), float(wa.max())],
            "gyro_weight_range": [float(wg.min()), float(wg.max())],
            "accel_misfit": float(ra.mean()) if ra.size else float("nan"),
            "gyro_misfit": float(rg.mean()) if rg.size else float("nan")}
    return wa, wg, info


@dataclass(frozen=True)
class AxisOffsetFit:
    """The per-axis sensing-point offsets one recording shows after a
    calibration (:func:`estimate_axis_offsets`).

    Attributes
    ----------
    offsets : ndarray, shape (K, 3, 3)
        ``δ_ka``, m, board frame, ``[triad, board axis, xyz]``; the
        reference triad's are zero.
    std : ndarray, shape (K, 3, 3)
        Their Gauss–Newton σ with the noise scaled by the misfit left after
        the fit (a white-noise σ: the misfit is correlated, so over
        recordings :func:`board_axis_offsets` takes their scatter instead).
    removed_share : float
        Share of the accelerometer part of the whitened cost they remove.
    n_samples : int
    """

    offsets: np.ndarray
    std: np.ndarray
    removed_share: float
    n_samples: int


def _whitened(pb, z, tau, lag, sl):
    """Whitened residuals (m, 6K) of the timed model at the samples ``sl``:
    accelerometer rows (triad-major, 3 a triad), then gyroscope rows."""
    s, w, dw, sd, dwg = (z[sl, j:j + 3] for j in range(0, 15, 3))
    ya = np.einsum("kij,nkj->nki", pb.Ta, accel_timed(s, w, dw, sd, pb.r, tau[sl])) + pb.ba
    yg = np.einsum("kij,nkj->nki", pb.Tg, gyro_timed(w, dwg, tau[sl], lag)) + pb.bg
    ea = (pb.accel[sl] - ya) / pb.sa[None, :, None] * pb.accel_valid[sl, :, None]
    eg = (pb.gyro[sl] - yg) / pb.sg[None, :, None] * pb.gyro_valid[sl, :, None]
    m = ea.shape[0]
    return np.concatenate([ea.reshape(m, -1), eg.reshape(m, -1)], axis=1)


def estimate_axis_offsets(log_, cal, *, offsets=None):
    """The per-axis sensing-point offsets that a recording shows after its
    calibration with read-out timing.

    One Gauss–Newton step of the whitened accelerometer and gyroscope
    residuals of the timed model in the offsets ``δ`` (one 3-vector per
    triad and board axis), every sample's timed motion
    ``[s, ω, ω̇, ṡ, ω̇_g]`` eliminated (its Schur complement); the age
    remainders, gains, biases and timing held at the calibration's values.
    A common offset of one axis over all triads is that axis's per-sample
    specific force, so the reference triad's offsets are fixed at zero. With
    ``offsets`` (the ones the calibration used, ``cal.axis_offsets``) the
    readings are taken with them removed and the step is their increment;
    the result is the total.

    It costs several calibrations (26–61 s a 10-minute real MIMU4444 run
    on the 2-core development machine).

    Parameters
    ----------
    log_ : imuarray.datasets.ArrayLog
    cal : Calibration
        Of ``log_``, with ``timing`` (``calibrate(log_, model="full")``).
    offsets : ndarray, shape (K, 3, 3), optional

    Returns
    -------
    AxisOffsetFit

    Raises
    ------
    ValueError
        Without read-out timing in ``cal``.
    """
    from imuarray.calibration.timing import (READINGS_ROUNDS, TimingData,
                                             determined_timing_data, timed_motion)

    tm = cal.timing
    if tm is None:
        raise ValueError("the calibration has no read-out timing; calibrate with timing='auto' "
                         "on a board whose chips read at their own instants")
    idx, pb, (s, w, dw) = determined_timing_data(log_, cal)
    K = pb.r.shape[0]
    base = np.zeros((K, 3, 3)) if offsets is None else np.asarray(offsets, float)
    if offsets is not None:
        accel = pb.accel - masked_offset_terms(pb, w, dw, base)
        pb = TimingData(pb.time, accel, pb.gyro, pb.accel_valid, pb.gyro_valid, pb.Ta, pb.ba,
                        pb.Tg, pb.bg, pb.r, pb.sa, pb.sg)
    tau = tm.delay(pb.time)
    z0 = np.concatenate([s, w, dw, np.zeros_like(s), dw], axis=1)
    z, eps, _ = timed_motion(pb, z0, np.zeros_like(tau), tau, tm.lag, tm.remainder_std,
                             period=tm.period, iterations=READINGS_ROUNDS)
    ages = tau + eps
    n = z.shape[0]
    ref = cal.reference
    free = [k for k in range(K) if k != ref]
    p = 9 * (K - 1)
    N = np.zeros((p, p))
    g = np.zeros(p)
    cost = accel_cost = 0.0
    n_readings = 0
    steps = 1e-6 * np.maximum(1.0, np.abs(z).max(axis=0))  # finite-difference steps
    zp = z.copy()
    for a0 in range(0, n, _CHUNK):
        sl = slice(a0, min(a0 + _CHUNK, n))
        e = _whitened(pb, z, ages, tm.lag, sl)
        m = e.shape[0]
        A = np.empty((m, 6 * K, 15))
        for j in range(15):
            zp[sl, j] += steps[j]
            A[:, :, j] = (e - _whitened(pb, zp, ages, tm.lag, sl)) / steps[j]
            zp[sl, j] = z[sl, j]
        # d model / d δ_ka: axis a of triad k moves by e_aᵀ C δ (C = [ω̇]× + [ω]×²), through T_k
        C = centripetal_matrix(z[sl, 3:6], z[sl, 6:9])
        B = np.zeros((m, 6 * K, K, 3, 3))
        for k in range(K):
            wk = pb.accel_valid[sl, k, None] / pb.sa[k]
            for a in range(3):
                for i in range(3):
                    B[:, 3 * k + i, k, a, :] = pb.Ta[k][i, a] * C[:, a, :] * wk
        B = B[:, :, free].reshape(m, 6 * K, p)
        AtA = np.einsum("nri,nrj->nij", A, A) + 1e-12 * np.eye(15)
        AtB = np.einsum("nri,nrj->nij", A, B)
        Ate = np.einsum("nri,nr->ni", A, e)
        X = np.linalg.solve(AtA, np.concatenate([AtB, Ate[..., None]], axis=2))
        N += np.einsum("nri,nrj->ij", B, B) - np.einsum("nki,nkj->ij", AtB, X[..., :-1])
        g += np.einsum("nri,nr->i", B, e) - np.einsum("nki,nk->i", AtB, X[..., -1])
        cost += float((e ** 2).sum())
        accel_cost += float((e[:, :3 * K] ** 2).sum())
        n_readings += int(3 * (pb.accel_valid[sl].sum() + pb.gyro_valid[sl].sum()))
    d = np.linalg.solve(N, g)
    removed = float(g @ d)
    scale = (cost - removed) / max(n_readings - 15 * n - p, 1)
    sig = np.sqrt(np.diag(np.linalg.inv(N)) * scale)
    delta, sigma = base.copy(), np.zeros((K, 3, 3))
    delta[free] += d.reshape(K - 1, 3, 3)
    sigma[free] = sig.reshape(K - 1, 3, 3)
    return AxisOffsetFit(delta, sigma, removed / accel_cost if accel_cost else 0.0, int(n))


def board_axis_offsets(fits):
    """The board's offsets from several recordings' fits: their mean, and
    as σ the std of that mean (their run-to-run std over √runs; the fits'
    own σ ignore the misfit's correlation and are smaller).

    Parameters
    ----------
    fits : sequence of AxisOffsetFit or ndarray (K, 3, 3)
        At least 2, of one board, with the same reference triad.

    Returns
    -------
    offsets, std : ndarray, shape (K, 3, 3) — m
    """
    D = np.stack([f.offsets if isinstance(f, AxisOffsetFit) else np.asarray(f, float)
                  for f in fits])
    if D.shape[0] < 2 or D.shape[2:] != (3, 3):
        raise ValueError(f"board_axis_offsets needs at least 2 fits of shape (K, 3, 3); got "
                         f"{D.shape}")
    return D.mean(axis=0), D.std(axis=0, ddof=1) / np.sqrt(D.shape[0])


#: What ``calibrate(weights=...)`` takes.
WEIGHT_MODES = ("auto", "off")


def check_weights(weights, *, model, method, trim):
    """Whether the misfit weights are used: ``"auto"`` in the full model's
    Gauss–Newton solve without ``trim``, on the last pass of a calibration
    with read-out timing (where the timing is identifiable the misfit is
    large); ``"off"`` never."""
    if weights not in WEIGHT_MODES:
        raise ValueError(f"weights must be one of {WEIGHT_MODES}; got {weights!r}")
    return weights == "auto" and model == "full" and method == "gauss-newton" and trim is None


def report_axis_offsets(cal, offsets, std):
    """``cal`` with the offsets it used (None: unchanged)."""
    from dataclasses import replace

    if offsets is None:
        return cal
    meta = {**cal.metadata, "axis_offsets": "removed from the readings at every pass's motion"}
    return replace(cal, axis_offsets=np.array(offsets), metadata=meta,
                   axis_offset_std=None if std is None else np.array(std))


def readings_without_offsets(log_, cal):
    """The accelerometer readings (n, K, 3) of ``log_`` without what the
    per-axis sensing points of ``cal`` (``cal.axis_offsets``) add, at the ML
    motion of every sample that ``cal`` determines; the others as they are.
    A copy."""
    from imuarray.calibration.timing import determined_timing_data

    accel = np.array(log_.accel, dtype=float)
    if cal.axis_offsets is None:
        return accel
    idx, pb, (s, w, dw) = determined_timing_data(log_, cal)
    accel[idx] -= masked_offset_terms(pb, w, dw, cal.axis_offsets)
    return accel


def with_axis_offsets(log_, first, recalibrate, offsets, std, *, trim):
    """The calibration ``first`` (without read-out timing) of ``log_`` solved
    again with the terms of the per-axis sensing points ``offsets`` removed
    from the readings at ``first``'s ML motion; ``recalibrate`` as in
    :func:`imuarray.calibration.timing.calibrate_with_timing`."""
    from imuarray.calibration.timing import moving_timing_data
    from imuarray.datasets import segment_static

    pose = np.asarray(log_.pose if log_.pose is not None else segment_static(log_).pose)
    logged = log_ if log_.pose is not None else log_.with_pose(pose)
    idx, pb, (s, w, dw) = moving_timing_data(logged, first, pose)
    ok = np.all(np.isfinite(np.concatenate([w, dw], axis=1)), axis=1)
    accel = np.array(log_.accel, dtype=float)
    accel[idx] -= masked_offset_terms(pb, w, dw, offsets)
    corrected = logged.with_readings(accel=accel)
    cal = recalibrate(corrected, trim, start=first, final=True)
    if std is not None:
        G = offset_position_sensitivity(w[ok], dw[ok], cal.positions, pb.accel_valid[ok],
                                        cal.accel_std, reference=cal.reference)
        cal = with_offset_uncertainty(cal, G, std)
    return report_axis_offsets(cal, offsets, std)


def with_offset_uncertainty(cal, G, std):
    """``cal`` with what the offsets' σ ``std`` (K, 3, 3) m moves its
    positions by, ``G Σ_δ Gᵀ`` (:func:`offset_position_sensitivity`; the
    offsets' errors independent), in ``metadata``:
    ``"axis_offset_position_std_m"`` (K, 3) its σ per coordinate.

    The offsets are one board's data, their error common to every recording
    calibrated with them: a systematic error that this recording's σ
    (``position_cov``, which it leaves as it is) and the run-to-run scatter
    cannot show. On the five real MIMU4444 runs, each calibrated with the
    other four runs' offsets, the scatter is what the two predict together
    (``benchmarks/RESULTS_axis_offsets.md``)."""
    from dataclasses import replace

    K = cal.positions.shape[0]
    full = (G * np.asarray(std, float).reshape(1, -1) ** 2) @ G.T
    blocks = full.reshape(K, 3, K, 3)[np.arange(K), :, np.arange(K), :]  # (K, 3, 3)
    meta = {**cal.metadata,
            "axis_offset_position_std_m": np.sqrt(np.diagonal(blocks, axis1=1, axis2=2)).tolist()}
    return replace(cal, metadata=meta)


def offset_position_sensitivity(w, dw, r, accel_valid, accel_std, *, reference, weights=None,
                                ages=None):
    """How the positions move with the per-axis offsets: ``G`` with
    ``Δr = G Δδ`` at first order.

    The positions' normal equations of Eq. 1 with every sample's specific
    force ``s`` and angular acceleration ``ω̇`` (and with ``ages`` its rate
    ``ṡ``, read by triad k at age ``τ_k(i)``) eliminated (their Schur
    complement), ``ω`` taken as known (the gyroscopes') and the intrinsics
    held: ``H = Σ_i Dᵢᵀ Pᵢ Dᵢ`` and ``C = Σ_i Dᵢᵀ Pᵢ Eᵢ`` with ``D = ∂y/∂r``,
    ``E = ∂y/∂δ``, ``Pᵢ`` the weighted projection off the per-sample
    unknowns; ``G = −H⁻¹ C``. With the offsets' covariance ``Σ_δ`` the
    positions gain ``G Σ_δ Gᵀ``.

    Parameters
    ----------
    w, dw : ndarray, shape (n, 3)
        The motion of the moving samples (rad/s, rad/s²).
    r : ndarray, shape (K, 3) — m
    accel_valid : ndarray of bool, shape (n, K)
    accel_std : ndarray, shape (K,) — m/s²
    reference : int
    weights : ndarray, shape (n,), optional
        Per-sample weights of the accelerometer readings.
    ages : ndarray, shape (n, K), optional
        Each triad's read-out age, s (the read-out timing's).

    Returns
    -------
    ndarray, shape (3K, 9K)
        Rows ``3k + c`` (the reference triad's zero), columns
        ``9k + 3a + c'`` (triad, board axis, xyz).
    """
    from imuarray.fusion.model import centripetal_matrix

    n, K = accel_valid.shape
    free = np.array([k for k in range(K) if k != reference])
    H = np.zeros((3 * K, 3 * K))
    C = np.zeros((3 * K, 9 * K))
    eye = np.eye(3)
    skew = np.zeros((K, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    skew -= np.swapaxes(skew, 1, 2)  # [r_k]×
    X0 = np.concatenate([np.broadcast_to(eye, (K, 3, 3)), -skew], axis=2)  # (K, 3, 6)
    q = 6 if ages is None else 9
    for a0 in range(0, n, _SENSITIVITY_CHUNK):
        sl = slice(a0, min(a0 + _SENSITIVITY_CHUNK, n))
        m = sl.stop - sl.start
        A = centripetal_matrix(w[sl], dw[sl])  # (m, 3, 3) = ∂y_k/∂r_k
        wt = accel_valid[sl].astype(float) / accel_std[None, :] ** 2  # (m, K)
        if weights is not None:
            wt = wt * weights[sl, None]
        # per-sample unknowns' design of triad k's rows: (m, K, 3, q)
        X = np.empty((m, K, 3, q))
        X[..., :6] = X0
        if ages is not None:
            X[..., 6:] = ages[sl, :, None, None] * eye
        WX = (wt[:, :, None, None] * X).reshape(m, 3 * K, q)
        WXt = np.ascontiguousarray(np.swapaxes(WX, 1, 2))  # (m, q, 3K)
        M = WXt @ X.reshape(m, 3 * K, q) + 1e-12 * np.eye(q)
        # XᵀWD: per triad X_kᵀ W_k A (q × 3), as (m, q, 3K)
        B = np.swapaxes(np.swapaxes(WX.reshape(m, K, 3, q), 2, 3) @ A[:, None], 1, 2)
        B = B.reshape(m, q, 3 * K)
        P = np.linalg.inv(M) @ B  # (m, q, 3K)
        H -= B.reshape(m * q, 3 * K).T @ P.reshape(m * q, 3 * K)
        # Xᵀ W E has column (k, a, c) = w_k X_k[a]ᵀ A[a, c]: Pᵀ XᵀWE through
        # Q = Pᵀ (Xᵀ W) (m, 3K, 3K), its column (k, a) times A[a, c]: per
        # axis a one product over the samples (3K·K × m by m × 3)
        Q = np.ascontiguousarray(np.swapaxes(P, 1, 2)) @ WXt  # (m, 3K, 3K)
        Q = Q.reshape(m, 3 * K, K, 3)
        QA = np.empty((3 * K, K, 3, 3))
        for a in range(3):
            QA[:, :, a] = (np.ascontiguousarray(Q[..., a]).reshape(m, -1).T
                           @ A[:, a]).reshape(3 * K, K, 3)
        C -= QA.reshape(3 * K, 9 * K)
        AtA = np.einsum("nk,nrc,nrd->kcd", wt, A, A)  # Dᵀ W D per triad
        for k in range(K):
            H[3 * k:3 * k + 3, 3 * k:3 * k + 3] += AtA[k]
        aa = np.einsum("nk,nac,nad->kacd", wt, A, A)  # Dᵀ W E per triad and axis
        for k in range(K):
            for a in range(3):
                C[3 * k:3 * k + 3, 9 * k + 3 * a:9 * k + 3 * a + 3] += aa[k, a]
    rows = (3 * free[:, None] + np.arange(3)).ravel()
    H, C = H[np.ix_(rows, rows)], C[rows]
    G = np.zeros((3 * K, 9 * K))
    rows = (3 * free[:, None] + np.arange(3)).ravel()
    G[rows] = -np.linalg.solve(H, C)
    return G
