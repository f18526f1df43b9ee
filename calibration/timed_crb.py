"""The Cramér–Rao bound of the accelerometer positions when every chip reads
its sensors at its own instant (read-out timing), with the timing unknown.

The model is the shared model's first-order timed reading
(:func:`imuarray.fusion.model.accel_timed`, :func:`~imuarray.fusion.model.gyro_timed`),
the one the timed calibration fits (:mod:`imuarray.calibration.timing`):

* per sample the motion ``[s, ω, ω̇, ṡ, ω̇_g]`` (15 nuisance parameters);
* per chip the position ``r_k`` and the sawtooth of its read-out age,
  ``τ_k(i) = P·frac(φ_k + ν_k t_i) + ε_k(i)``: phase ``φ_k`` and beat
  ``ν_k`` unknown, the remainder ``ε_k(i)`` white with a known prior σ
  (marginalised: it adds ``σ_ε² d dᵀ`` to the chip's reading covariance,
  ``d`` the reading's derivative in ``τ_k``);
* one accelerometer–gyroscope lag ``c``.

The Fisher information of the chips' parameters (positions, phases,
beats, lag) with the motion eliminated sample by sample (Schur
complement), inverted: its position block is the bound. With the timing
known (``known=("phase", "beat", "lag")``) it can only be smaller; with
readings that are simultaneous (``period``, ``remainder_std`` and ``lag``
zero, the lag known) it is :func:`imuarray.calibration.crb.position_crb`
(the sawtooth's columns then carry no information and are left out, as is
a timing parameter that the elimination of the motion leaves with less
than ``1e-7`` of its own information). The model needs the chips' ages to
differ: were they all equal and the lag not zero, the gyroscopes' own
``ω̇_g`` would take up their whole reading.

A common shift of every chip's age is taken up, at first order, by the
sample's instant: the phases' and beats' common parts are determined only
through the small terms that break that symmetry. The inverse is taken
over the directions the information determines (eigenvalues above
``1e-12`` of the largest), as a pseudo-inverse, which leaves the position
block as it is when those directions carry no position.
"""

from __future__ import annotations

import numpy as np

from imuarray.fusion._checks import noise_std
from imuarray.fusion.model import (accel_timed_jacobian, gyro_timed_jacobian,
                                   readout_delay)

__all__ = ["timed_position_crb", "timed_information", "simulated_timed_crb", "timing_sigma_factor",
           "with_timing_sigma"]

_CHUNK = 512  # samples per block of the accumulation (its temporaries stay in cache)


def _axis_mask(valid, n, K, name):
    if valid is None:
        return np.ones((n, K, 3), bool)
    v = np.asarray(valid, bool)
    if v.shape == (n, K):
        return np.repeat(v[..., None], 3, axis=-1)
    if v.shape != (n, K, 3):
        raise ValueError(f"{name} must have shape ({n}, {K}) or ({n}, {K}, 3); got {v.shape}")
    return v


def timed_information(time, w, dw, positions, *, phase, beat, lag, period, remainder_std,
                      accel_std, gyro_std, sdot=None, dw_gyro=None, reference=0,
                      accel_valid=None, gyro_valid=None, accel_weight=None, gyro_weight=None,
                      delay=None, _raw=False, _weights=None):
    """Fisher information of ``[r (3K), φ (K), ν (K), c]`` with every
    sample's motion eliminated (see the module docstring).

    Parameters
    ----------
    time : array_like, shape (n,) — sample times, s
    w, dw : array_like, shape (n, 3) — ω (rad/s) and ω̇ (rad/s²) at each sample
    positions : array_like, shape (K, 3) — m (the reference's is the origin)
    phase, beat : array_like, shape (K,) — the chips' sawtooth in the
        calibration's convention (the *age* of a reading,
        :func:`imuarray.fusion.model.readout_delay`), cycles and Hz
    lag : float — ``c``, s
    period : float — P, s
    remainder_std : float — prior σ of the per-sample remainder ``ε``, s
    accel_std : float or (K,) — m/s²; gyro_std : float or (K,) — rad/s
    sdot : array_like, shape (n, 3), optional — ṡ, m/s³ (default zero)
    dw_gyro : array_like, shape (n, 3), optional — ω̇ at the gyroscopes'
        instant (default ``dw``)
    reference : int
    accel_valid, gyro_valid : optional masks, (n, K) per triad or (n, K, 3)
        per axis: the readings that count
    accel_weight, gyro_weight : optional (n,) — per-sample weights of the
        readings' inverse variance (as ``calibrate``'s misfit weights)
    delay : optional (n, K) — the ages themselves, s (a recording that
        stamps every reading): used instead of the sawtooth, whose phase
        and beat columns then carry nothing

    Returns
    -------
    ndarray, shape (5K + 1, 5K + 1) — the reference's position rows and
    columns zero; units 1/m², 1/cycle², 1/Hz², 1/s² and their products
    """
    t = np.asarray(time, float)
    w = np.atleast_2d(np.asarray(w, float))
    dw = np.atleast_2d(np.asarray(dw, float))
    r = np.asarray(positions, float)
    r = r - r[reference]
    n, K = w.shape[0], r.shape[0]
    if t.shape != (n,) or dw.shape != (n, 3) or w.shape != (n, 3):
        raise ValueError(f"time (n,), w and dw (n, 3) must agree; got {t.shape}, {w.shape}, "
                         f"{dw.shape}")
    sdot = np.zeros((n, 3)) if sdot is None else np.asarray(sdot, float)
    dwg = dw if dw_gyro is None else np.asarray(dw_gyro, float)
    if sdot.shape != (n, 3) or dwg.shape != (n, 3):
        raise ValueError(f"sdot and dw_gyro must have shape ({n}, 3)")
    if delay is not None:
        delay = np.asarray(delay, float)
        if delay.shape != (n, K):
            raise ValueError(f"delay must have shape ({n}, {K}); got {delay.shape}")
        phase, beat, period_cols = np.zeros(K), np.zeros(K), 0.0
    else:
        period_cols = float(period)
    phase, beat = np.asarray(phase, float), np.asarray(beat, float)
    if phase.shape != (K,) or beat.shape != (K,):
        raise ValueError(f"phase and beat need one value per chip ({K})")
    if not (period >= 0 and remainder_std >= 0):
        raise ValueError("period and remainder_std must be non-negative")
    sa, sg = noise_std(accel_std, K, "accel_std"), noise_std(gyro_std, K, "gyro_std")
    av, gv = _axis_mask(accel_valid, n, K, "accel_valid"), _axis_mask(gyro_valid, n, K,
                                                                       "gyro_valid")
    av, gv = av.astype(float), gv.astype(float)
    if _weights is not None:  # the readings' weights (n, K, 3), masks included
        av, gv = _weights
    for mask, wt, name in ((av, accel_weight, "accel_weight"), (gv, gyro_weight, "gyro_weight")):
        if wt is not None:
            wt = np.asarray(wt, float)
            if wt.shape != (n,) or not np.all(np.isfinite(wt) & (wt >= 0)):
                raise ValueError(f"{name} must be {n} finite non-negative weights")
            mask *= wt[:, None, None]
    S, raw = _information(t, w, dw, sdot, dwg, r, phase, beat, float(lag), float(period),
                          float(remainder_std), sa, sg, av, gv, reference, delay, period_cols)
    return (S, raw) if _raw else S


def _information(t, w, dw, sdot, dwg, r, phase, beat, lag, period, eps_std, sa, sg, av, gv,
                 reference, delay=None, period_cols=None):
    """The reduced information and the diagonal of the one before the
    motion's elimination (what each parameter's readings alone would say)."""
    n, K = w.shape[0], r.shape[0]
    tc = t - t.mean()  # the beat's column about the middle: conditioning only
    F = np.zeros((6 * K, 6 * K))  # per chip [r (3), φ, ν, c]
    raw = np.zeros(6 * K)
    for a in range(0, n, _CHUNK):
        b = min(n, a + _CHUNK)
        Fc, rc = _chunk_information(tc[a:b], t[a:b], w[a:b], dw[a:b], sdot[a:b], dwg[a:b], r,
                                    phase, beat, lag, period, eps_std, sa, sg, av[a:b],
                                    gv[a:b], None if delay is None else delay[a:b],
                                    period if period_cols is None else period_cols)
        F += Fc
        raw += rc
    # chip blocks → [r (3K), φ (K), ν (K), c]
    k = np.arange(K)
    idx = np.stack([3 * k, 3 * k + 1, 3 * k + 2, 3 * K + k, 4 * K + k,
                    np.full(K, 5 * K)], axis=1).ravel()
    out = np.zeros((5 * K + 1, 5 * K + 1))
    np.add.at(out, (idx[:, None], idx[None, :]), F)
    raw_out = np.zeros(5 * K + 1)
    np.add.at(raw_out, idx, raw)
    ref = slice(3 * reference, 3 * reference + 3)
    out[ref] = 0.0
    out[:, ref] = 0.0
    raw_out[ref] = 0.0
    return out, raw_out


def _times_inverse(B, A):
    """``B A⁻¹`` for every sample, ``A`` (n, m, m) symmetric: by LU (scaled
    to a unit diagonal) where every ``A`` is regular, else by the
    pseudo-inverse (a motion unknown without information, as ``ṡ`` with
    simultaneous readings, is then left out)."""
    d = np.sqrt(np.maximum(np.diagonal(A, axis1=1, axis2=2), 1e-300))
    As = A / d[:, :, None] / d[:, None, :]  # unit diagonal: the condition of the unknowns' scales
    if np.all(np.diagonal(A, axis1=1, axis2=2) > 0):
        try:
            X = np.linalg.solve(As, np.swapaxes(B / d[:, None, :], 1, 2))
            if np.all(np.isfinite(X)):
                return np.swapaxes(X, 1, 2) / d[:, None, :]
        except np.linalg.LinAlgError:
            pass
    return B @ np.linalg.pinv(A, rcond=1e-12, hermitian=True)


def _chunk_information(tc, t, w, dw, sdot, dwg, r, phase, beat, lag, period, eps_std, sa, sg,
                       av, gv, delay=None, period_cols=None):
    n, K = w.shape[0], r.shape[0]
    tau = readout_delay(t, phase, beat, period=period) if delay is None else delay  # (n, K)
    period = period if period_cols is None else period_cols  # the φ, ν columns' scale
    Ja, Jda, Jr = accel_timed_jacobian(w, dw, sdot, r, tau)
    Jg, Jdg, Jc = gyro_timed_jacobian(dwg, tau, lag)
    # per chip and sample: 6 readings × [15 motion | r (3), φ, ν, c]
    J = np.zeros((n, K, 6, 21))
    J[:, :, 0:3, 0:12] = Ja
    J[:, :, 3:6, 3:6] = Jg[..., 0:3]
    J[:, :, 3:6, 12:15] = Jg[..., 3:6]
    J[:, :, 0:3, 15:18] = Jr
    d = np.concatenate([Jda, Jdg], axis=2)  # (n, K, 6): d reading / d τ_k
    J[..., 18] = period * d
    J[..., 19] = period * tc[:, None, None] * d
    J[:, :, 3:6, 20] = Jc
    # the readings' information, the remainder marginalised (Woodbury)
    Dinv = np.concatenate([av / sa[None, :, None] ** 2, gv / sg[None, :, None] ** 2], axis=2)
    L = Dinv[..., None] * J  # D⁻¹ J
    M = np.swapaxes(J, -1, -2) @ L
    if eps_std > 0:
        u = (d[..., None, :] @ L)[..., 0, :]  # dᵀ D⁻¹ J
        den = 1.0 / eps_std ** 2 + (d * d * Dinv).sum(-1)
        M -= u[..., :, None] * (u / den[..., None])[..., None, :]
    A = M[:, :, :15, :15].sum(axis=1)  # (n, 15, 15)
    B = M[:, :, 15:, :15].reshape(n, 6 * K, 15)
    C = M[:, :, 15:, 15:]
    Y = _times_inverse(B, A)  # B A⁻¹, (n, 6K, 15)
    F = -np.tensordot(Y, B, axes=([0, 2], [0, 2]))  # Σ_n Y_n B_nᵀ
    Csum = C.sum(axis=0)  # (K, 6, 6)
    for k in range(K):
        F[6 * k:6 * k + 6, 6 * k:6 * k + 6] += Csum[k]
    return F, np.diagonal(Csum, axis1=1, axis2=2).ravel()


_KNOWN = ("phase", "beat", "lag")


def timed_position_crb(time, w, dw, positions, *, phase, beat, lag, period, remainder_std,
                       accel_std, gyro_std, sdot=None, dw_gyro=None, reference=0, full=False,
                       accel_valid=None, gyro_valid=None, accel_weight=None, gyro_weight=None,
                       known=(), delay=None, _weights=None):
    """Cramér–Rao bound of the positions with the read-out timing unknown.

    Arguments as :func:`timed_information`; ``full``: False for the (K, 3,
    3) diagonal blocks, True for the (3K, 3K) matrix, as
    :func:`imuarray.calibration.crb.position_crb`; ``known``: any of
    ``"phase"``, ``"beat"``, ``"lag"``, taken as known instead (the
    remainder stays unknown with its prior).

    Returns
    -------
    ndarray, shape (K, 3, 3) or (3K, 3K) — m²; the reference's block zero

    Raises
    ------
    numpy.linalg.LinAlgError
        When the motion leaves a position direction undetermined.

    Examples
    --------
    >>> import numpy as np
    >>> from imuarray.calibration import position_crb
    >>> rng = np.random.default_rng(0)
    >>> r = 0.01 * np.vstack([np.zeros(3), np.eye(3)])
    >>> t = np.arange(300) / 62.5
    >>> w, dw = 10 * rng.normal(size=(300, 3)), 300 * rng.normal(size=(300, 3))
    >>> kw = dict(accel_std=0.04, gyro_std=0.0035)
    >>> timed = timed_position_crb(t, w, dw, r, phase=rng.uniform(size=4),
    ...                            beat=rng.uniform(-2, 1, 4), lag=1.5e-3, period=1e-3,
    ...                            remainder_std=0.06e-3, **kw)
    >>> plain = position_crb(w, dw, r, n_gyro=4, **kw)
    >>> bool(np.all(np.trace(timed, axis1=1, axis2=2) >= np.trace(plain, axis1=1, axis2=2)))
    True
    """
    known = (known,) if isinstance(known, str) else tuple(known)
    bad = [k for k in known if k not in _KNOWN]
    if bad:
        raise ValueError(f"known must name some of {_KNOWN}; got {bad}")
    K = np.asarray(positions).shape[0]
    if delay is not None:
        known = known + ("phase", "beat")
        phase = np.zeros(K) if phase is None else phase
        beat = np.zeros(K) if beat is None else beat
    S, raw = timed_information(time, w, dw, positions, phase=phase, beat=beat, lag=lag,
                               period=period, remainder_std=remainder_std,
                               accel_std=accel_std, gyro_std=gyro_std, sdot=sdot,
                               dw_gyro=dw_gyro, reference=reference, accel_valid=accel_valid,
                               gyro_valid=gyro_valid, accel_weight=accel_weight,
                               gyro_weight=gyro_weight, delay=delay, _raw=True,
                               _weights=_weights)
    C = _position_covariance(S, raw, K, reference, known)
    if full:
        return C
    return np.stack([C[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k in range(K)])


def _position_covariance(S, raw, K, reference, known, meat=None):
    """The (3K, 3K) position block of ``S⁺`` (or of ``S⁺ meat S⁺``) over the
    columns the information determines (see the module docstring)."""
    keep = np.ones(5 * K + 1, bool)
    keep[3 * reference:3 * reference + 3] = False
    # the timing's columns that the motion's elimination leaves without
    # information (simultaneous readings) left out
    diag = np.diagonal(S)
    keep[3 * K:] &= diag[3 * K:] > 1e-7 * raw[3 * K:]
    for name, cols in (("phase", slice(3 * K, 4 * K)), ("beat", slice(4 * K, 5 * K)),
                       ("lag", slice(5 * K, 5 * K + 1))):
        if name in known:
            keep[cols] = False
    f = np.flatnonzero(keep)
    Sf = S[np.ix_(f, f)]
    # scaled to unit diagonal: the blocks' units differ by many decades
    sc = 1.0 / np.sqrt(np.diagonal(Sf))
    vals, vecs = np.linalg.eigh(sc[:, None] * Sf * sc[None, :])
    good = vals > 1e-12 * vals[-1]
    pos = f < 3 * K
    if (~good).any():
        # a direction the information leaves undetermined must carry no position
        leak = np.abs(vecs[pos][:, ~good]).max()
        if leak > 1e-3:
            raise np.linalg.LinAlgError("the motion leaves a position direction undetermined "
                                        "(see imuarray.calibration.excitation_report)")
    if meat is None:
        Vp = vecs[pos][:, good] * sc[pos][:, None]
        Cp = (Vp / vals[good]) @ Vp.T
    else:
        V = vecs[:, good] * sc[:, None]
        Pinv = (V / vals[good]) @ V.T  # S⁺ over the kept columns
        Cp = (Pinv @ meat[np.ix_(f, f)] @ Pinv)[np.ix_(pos, pos)]
    C = np.zeros((3 * K, 3 * K))
    idx = f[pos]
    C[np.ix_(idx, idx)] = Cp
    return C


def simulated_timed_crb(log_, *, known=(), full=False):
    """:func:`timed_position_crb` at the truth of a simulated log with
    read-out timing (``simulate(..., timing=ReadoutTiming(...))``), over
    its moving samples (all of them without static poses) and the readings
    the calibration fits (an accelerometer triad with an axis at the rail
    left out whole, a gyroscope axis at the rail alone): the true ω, ω̇, the rate ``ṡ`` of the
    specific force (central differences of the simulated trajectory), ``ω̇``
    also at the gyroscopes' instant, the true phases and beats in the
    calibration's convention (the age of a reading: both negated), lag and
    remainder σ.

    Returns
    -------
    ndarray, shape (K, 3, 3) or (3K, 3K) — m²
    """
    tr = getattr(log_, "truth", None)
    timing = (log_.metadata.get("simulate", {}).get("timing")
              if isinstance(getattr(log_, "metadata", None), dict) else None)
    if tr is None or timing is None or getattr(tr, "motion", None) is None:
        raise ValueError("simulated_timed_crb needs a log simulated with read-out timing "
                         "(simulate(..., timing=ReadoutTiming(...)))")
    t = np.asarray(log_.time, float)
    moving = np.ones(t.size, bool) if log_.pose is None else np.asarray(log_.pose) < 0
    motion = tr.motion
    h = 1e-4
    lo, hi = motion.first * motion.step, motion.end
    t_plus, t_minus = np.minimum(t + h, hi), np.maximum(t - h, lo)
    sdot = ((motion.evaluate(t_plus)[0] - motion.evaluate(t_minus)[0])
            / (t_plus - t_minus)[:, None])
    av = np.asarray(log_.accel_valid, bool)
    gv = np.asarray(log_.gyro_axis_valid, bool)
    m = moving
    return timed_position_crb(
        t[m], np.asarray(tr.w)[m], np.asarray(tr.dw)[m], tr.positions,
        phase=-np.asarray(tr.readout_phase), beat=-np.asarray(tr.beat_frequency),
        lag=float(tr.accel_delay), period=float(tr.readout_period),
        remainder_std=float(timing["jitter"]), accel_std=tr.accel_std, gyro_std=tr.gyro_std,
        sdot=sdot[m], accel_valid=av[m], gyro_valid=gv[m], known=known, full=full)


def _plain_position_information(w, dw, r, sa, sg, av, gv, reference):
    """Eq. 1's position information (3K, 3K) with every sample's ``[s, ω,
    ω̇]`` eliminated, per-reading weights ``av``, ``gv`` (n, K, 3) (mask
    times weight): :func:`imuarray.calibration.crb.position_information`
    for any weights, in the layout of :func:`timed_information`'s chip
    blocks."""
    from imuarray.fusion.model import accel_jacobian_motion, centripetal_matrix

    n, K = w.shape[0], r.shape[0]
    F = np.zeros((3 * K, 3 * K))
    for a in range(0, n, _CHUNK):
        b = min(n, a + _CHUNK)
        m = b - a
        J = np.zeros((m, K, 6, 12))
        J[:, :, 0:3, 0:9] = accel_jacobian_motion(w[a:b], r)
        J[:, :, 3:6, 3:6] = np.eye(3)
        J[:, :, 0:3, 9:12] = centripetal_matrix(w[a:b], dw[a:b])[:, None]
        Dinv = np.concatenate([av[a:b] / sa[None, :, None] ** 2,
                               gv[a:b] / sg[None, :, None] ** 2], axis=2)
        M = np.swapaxes(J, -1, -2) @ (Dinv[..., None] * J)
        A = M[:, :, :9, :9].sum(axis=1)
        B = M[:, :, 9:, :9].reshape(m, 3 * K, 9)
        Y = _times_inverse(B, A)
        F -= np.tensordot(Y, B, axes=([0, 2], [0, 2]))
        Cs = M[:, :, 9:, 9:].sum(axis=0)
        for k in range(K):
            F[3 * k:3 * k + 3, 3 * k:3 * k + 3] += Cs[k]
    ref = slice(3 * reference, 3 * reference + 3)
    F[ref] = 0.0
    F[:, ref] = 0.0
    return F


def timing_sigma_factor(time, motion, positions, timing, *, accel_std, gyro_std, accel_valid,
                        gyro_valid, reference=0, accel_weight=None, gyro_weight=None,
                        stride=1, delay=None, remainder_std=None, accel_var=None,
                        gyro_var=None):
    """How much larger the positions' σ is when the read-out timing is
    estimated than when the readings are taken as simultaneous: per
    coordinate ``√(timed / Eq. 1's)`` of the positions' variance, (K, 3), 1
    at the reference.

    Both at the fitted timed motion ``motion`` (n, 15) ``[s, ω, ω̇, ṡ,
    ω̇_g]`` of the moving samples at ``time`` (n,), the fitted timing
    (:class:`~imuarray.calibration.timing.TimingEstimate`), the readings'
    masks (n, K) and the per-sample weights ``w`` (n,) the estimator used
    (None: 1), over every ``stride``-th sample (the ratio of two
    informations that grow alike with the samples). With the readings'
    per-sample variance factors ``v`` (``accel_var``, ``gyro_var`` (n,):
    their misfit over the white noise) the variances are the sandwich
    ``A⁻¹ B A⁻¹`` of an estimator weighted by ``w`` (``A`` the information
    with weights ``w``, ``B`` with ``w² v``); without them, the bounds
    ``A⁻¹`` (``w`` then taken as the readings' inverse variance).
    ``delay`` (n, K): known ages instead of the sawtooth (a recording that
    stamps every reading; ``remainder_std`` then 0, or as given: otherwise
    the timing's). The timed calibration corrects the readings with the
    fitted terms and solves Eq. 1 on them; its σ is that of Eq. 1, which
    holds neither the per-sample ``ṡ`` and ``ω̇_g`` nor the timing: this
    factor is what they take away (``benchmarks/RESULTS_timing_efficiency.md``).
    """
    z = np.asarray(motion, float)[::stride]
    t = np.asarray(time, float)[::stride]
    r = np.asarray(positions, float)
    r = r - r[reference]
    K = r.shape[0]
    sub = (lambda x: None if x is None else np.asarray(x)[::stride])
    av0 = _axis_mask(sub(accel_valid), t.size, K, "accel_valid").astype(float)
    gv0 = _axis_mask(sub(gyro_valid), t.size, K, "gyro_valid").astype(float)
    ones = np.ones(t.size)
    wa = ones if accel_weight is None else np.asarray(sub(accel_weight), float)
    wg = ones if gyro_weight is None else np.asarray(sub(gyro_weight), float)
    sa, sg = noise_std(accel_std, K, "accel_std"), noise_std(gyro_std, K, "gyro_std")
    if remainder_std is None:
        remainder_std = 0.0 if delay is not None else timing.remainder_std
    sandwich = accel_var is not None or gyro_var is not None
    sets = [(wa, wg)]
    if sandwich:
        va = ones if accel_var is None else np.asarray(sub(accel_var), float)
        vg = ones if gyro_var is None else np.asarray(sub(gyro_var), float)
        sets.append((wa ** 2 * va, wg ** 2 * vg))
    timed, plain, raw = [], [], None
    for ua, ug in sets:
        av, gv = av0 * ua[:, None, None], gv0 * ug[:, None, None]
        S, raw_ = timed_information(
            t, z[:, 3:6], z[:, 6:9], r, phase=np.zeros(K) if delay is not None else timing.phase,
            beat=np.zeros(K) if delay is not None else timing.beat, lag=timing.lag,
            period=timing.period, remainder_std=remainder_std, accel_std=sa, gyro_std=sg,
            sdot=z[:, 9:12], dw_gyro=z[:, 12:15], reference=reference, delay=sub(delay),
            _raw=True, _weights=(av, gv))
        raw = raw_ if raw is None else raw
        timed.append(S)
        plain.append(_plain_position_information(z[:, 3:6], z[:, 6:9], r, sa, sg, av, gv,
                                                 reference))
    known = ("phase", "beat") if delay is not None else ()
    Ct = _position_covariance(timed[0], raw, K, reference, known,
                              meat=timed[1] if sandwich else None)
    free = np.ones(3 * K, bool)
    free[3 * reference:3 * reference + 3] = False
    Ainv = np.linalg.inv(plain[0][np.ix_(free, free)])
    Cp = np.zeros((3 * K, 3 * K))
    Cp[np.ix_(free, free)] = Ainv @ plain[1][np.ix_(free, free)] @ Ainv if sandwich else Ainv
    a = np.diagonal(Ct).reshape(K, 3)
    b = np.diagonal(Cp).reshape(K, 3)
    f = np.ones_like(a)
    ok = b > 0
    f[ok] = np.sqrt(np.maximum(a[ok] / b[ok], 1.0))
    f[reference] = 1.0
    return f


def with_timing_sigma(cal, factor):
    """``cal`` with its positions' covariance widened by ``factor`` (K, 3)
    per coordinate (:func:`timing_sigma_factor`): ``D C_k D``, ``D =
    diag(factor_k)``; the factor in ``metadata["timing_position_std_factor"]``
    and named in ``cal.sigma``."""
    from dataclasses import replace

    f = np.asarray(factor, float)
    cov = np.asarray(cal.position_cov) * f[:, :, None] * f[:, None, :]
    meta = {**cal.metadata, "timing_position_std_factor": f.tolist()}
    sigma = (f"{cal.sigma}; widened by what estimating the read-out timing costs "
             f"(timed / Eq. 1 variance, median ×{np.median(f[f != 1.0]) if (f != 1.0).any() else 1.0:.2f})")
    return replace(cal, position_cov=cov, metadata=meta, sigma=sigma)
