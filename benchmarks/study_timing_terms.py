"""Beyond the first-order read-out timing model: extra terms, dropping
readings, and other rotation gauges, on the simulator and the real runs.

The library's timed model (``imuarray.fusion.timed_motion``) expands each
chip's reading about the sample's instant to first order in its read-out age
``τ_k``::

    accel_k = T_k (s + C r_k − τ_k (ṡ + J_ω(ω, r_k) ω̇)) + b_k
    gyro_k  = T_k (ω + (c − τ_k) ω̇_g) + b_k

(C r = ω×(ω×r) + ω̇×r; the notation of H. Carlsson, I. Skog, J. Jaldén,
"Self-Calibration of Inertial Sensor Arrays", IEEE Sensors Journal 21(6),
2021, for Eq. 1). This study measures what the following variants do to the
calibrated positions. The library is not changed: each variant is applied
for the duration of one ``calibrate`` call by replacing functions of
:mod:`imuarray.calibration.timing` (its ``timed_motion``, ``_residuals``,
``timing_corrections`` and ``_replace_readings``) with the study's own, in
a context manager, so the study does not depend on how
:mod:`imuarray.fusion.timed_motion` is organised inside.

Variants (``--variants``; ``+`` combines terms):

``default``
    the library as it is (``calibrate(log, model="full")``).
``dense``
    the library's first-order model, solved by this study's dense per-sample
    Gauss–Newton (a check of the study's solver: it should reproduce
    ``default``).
``jerk``
    adds the first-order term the library leaves out, ``−τ_k ω̈×r_k`` (the
    rate of ``ω̇×r_k``), with a free per-sample ω̈ (3 more unknowns).
``sdd``, ``gyro2``
    second-order terms ``½τ_k² s̈`` at the accelerometers and
    ``½(c − τ_k)² ω̈_g`` at the gyroscopes, each with its own free per-sample
    unknown (use as ``jerk+sdd``, ``jerk+gyro2``, ``jerk+sdd+gyro2``).
``drop=X``
    on the last correct-and-recalibrate pass, masks every accelerometer
    reading whose first-order timing correction exceeds X m/s² on any axis
    (``max_axis |T_k (timed − simultaneous model)|``), i.e. leaves out the
    readings where the expansion is least trustworthy.

``--gauge`` adds, for every variant, the positions re-expressed in other
rotation gauges after the fact (positions only; the calibration's own gauge
fixes the reference accelerometer's gain upper triangular): the mean
gyroscope frame and the mean accelerometer frame (the rotation that makes
the mean gain symmetric), the rotation that best aligns the layout to the
board's nominal layout (orthogonal Procrustes), and that rotation with a
scale. On the simulator the truth is expressed in the same gauge (built from
its own gains and layout) before the comparison.

Measured quantities: on ``sim``, the RMS over the 21 non-reference
coordinates of the position error against the truth in the calibration's
gauge (:func:`imuarray.calibration.solvers.truth_in_gauge`, relative to
triad 0) and the RMS of the reported σ over the same coordinates; on
``real``, the run-to-run std of each of the 21 coordinates over the five
runs (``../shared/data/mimu4444/exp_{1..5}`` or ``$IMUARRAY_MIMU4444``),
its median and RMS, σ / scatter, and the common shift of each variant
against the first one listed (RMS over coordinates of the mean difference).

Usage (from the repository root; heavy: run under nice with one BLAS
thread)::

    OPENBLAS_NUM_THREADS=1 nice -n 15 python benchmarks/study_timing_terms.py sim \\
        --seeds 1 2 3 --variants default jerk drop=0.5 drop=2 --json sim.json
    ... study_timing_terms.py sim --seeds 1 2 --no-shocks
    ... study_timing_terms.py sim --seeds 1 2 --shock-band 60 80
    ... study_timing_terms.py sim --seeds 1 --no-timing     # readings simultaneous
    ... study_timing_terms.py real --variants default jerk drop=2 --gauge --json real.json
    ... study_timing_terms.py check   # the study's Jacobians against finite
                                      # differences, and dense against the library

The real data are not in the repository; without them ``real`` prints why
and exits with status 0.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from imuarray.fusion.model import accel_physical, accel_timed, accel_timed_jacobian, gyro_timed

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IMUARRAY_MIMU4444", ROOT.parent / "shared" / "data" / "mimu4444"))

#: Columns of the per-sample unknowns: the library's 15, then the optional terms.
BASE = 15
EXTRA = {"jerk": 15, "sdd": 18, "gyro2": 21}
NZ_FULL = 24
CHUNK = 4096


# ---------------------------------------------------------------------------
# the timed model with optional terms (dense per-sample Jacobian)
# ---------------------------------------------------------------------------

def _skew(v):
    """[v]× of every row: (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def _jw(v, r):
    """``J_ω(v, r_k) = d(ω×(ω×r))/dω`` at ω = v: (n, K, 3, 3) for v (n, 3), r (K, 3)."""
    vr = v @ r.T
    return (np.einsum("ni,kj->nkij", v, r) + vr[..., None, None] * np.eye(3)
            - 2.0 * np.einsum("ki,nj->nkij", r, v))


class TimedTerms:
    """The library's first-order timed model plus the optional ``terms``
    (a subset of ``{"jerk", "sdd", "gyro2"}``), in the sensor frame before
    gains and biases.

    The per-sample unknowns are ``z`` (n, nz): ``[s, ω, ω̇, ṡ, ω̇_g]`` (m/s²,
    rad/s, rad/s², m/s³, rad/s²) followed by ω̈ (rad/s³), s̈ (m/s⁴) and ω̈_g
    (rad/s³) for the active terms in that order; ``nz`` is 15 + 3 per term.
    """

    def __init__(self, terms=()):
        unknown = set(terms) - set(EXTRA)
        if unknown:
            raise ValueError(f"unknown timing terms {sorted(unknown)}; choose from {sorted(EXTRA)}")
        self.terms = tuple(t for t in EXTRA if t in terms)
        cols = list(range(BASE))
        for t in self.terms:
            cols += list(range(EXTRA[t], EXTRA[t] + 3))
        self.cols = np.array(cols)
        self.nz = len(cols)

    def full(self, z):
        """``z`` (n, 15 or nz) as the full (n, 24) layout, inactive terms 0."""
        zz = np.zeros((z.shape[0], NZ_FULL))
        zz[:, self.cols[:z.shape[1]]] = z
        return zz

    def accel(self, z, r, tau):
        """Specific force read by every triad (n, K, 3), m/s²."""
        zz = self.full(z)
        s, w, dw, sd = zz[:, 0:3], zz[:, 3:6], zz[:, 6:9], zz[:, 9:12]
        u = accel_timed(s, w, dw, sd, r, tau)
        t = tau[..., None]
        u = u - t * np.cross(zz[:, None, 15:18], r[None])
        return u + 0.5 * t * t * zz[:, None, 18:21]

    def gyro(self, z, tau, lag):
        """Angular velocity read by every gyroscope (n, K, 3), rad/s."""
        zz = self.full(z)
        g = (lag - tau)[..., None]
        return gyro_timed(zz[:, 3:6], zz[:, 12:15], tau, lag) + 0.5 * g * g * zz[:, None, 21:24]

    def jacobians(self, z, r, tau, lag):
        """``d accel / dz`` and ``d gyro / dz`` (n, K, 3, nz) and the
        derivatives in the age ``d accel/dτ``, ``d gyro/dτ`` (n, K, 3)."""
        zz = self.full(z)
        n, K = tau.shape
        w, dw, sd = zz[:, 3:6], zz[:, 6:9], zz[:, 9:12]
        t = tau[..., None, None]
        Ja = np.zeros((n, K, 3, NZ_FULL))
        Jm, Jd, _ = accel_timed_jacobian(w, dw, sd, r, tau)
        Ja[..., 0:12] = Jm
        Ja[..., 15:18] = t * _skew(r)[None]  # −τ ω̈×r = τ [r]× ω̈
        Ja[..., 18:21] = 0.5 * t * t * np.eye(3)
        da = Jd - np.cross(zz[:, None, 15:18], r[None]) + tau[..., None] * zz[:, None, 18:21]
        g = (lag - tau)[..., None, None]
        Jg = np.zeros((n, K, 3, NZ_FULL))
        Jg[..., 3:6] = np.eye(3)
        Jg[..., 12:15] = g * np.eye(3)
        Jg[..., 21:24] = 0.5 * g * g * np.eye(3)
        dg = -(zz[:, None, 12:15] + (lag - tau)[..., None] * zz[:, None, 21:24])
        return Ja[..., self.cols], Jg[..., self.cols], da, dg


class _Whitened:
    """Whitened readings and model of the samples ``pb``
    (:class:`imuarray.calibration.timing.TimingData`): rows
    ``[accel chips × 3, gyro chips × 3]`` as the library orders them."""

    def __init__(self, model, pb, sl):
        self.m = model
        self.r, self.Ta, self.Tg = pb.r, pb.Ta, pb.Tg
        self.va = np.asarray(pb.accel_valid[sl], float)
        self.vg = np.asarray(pb.gyro_valid[sl], float)
        self.sa, self.sg = np.asarray(pb.sa, float), np.asarray(pb.sg, float)
        self.ya = np.where(self.va[..., None] > 0, pb.accel[sl] - pb.ba[None], 0.0)
        self.yg = np.where(self.vg[..., None] > 0, pb.gyro[sl] - pb.bg[None], 0.0)
        self.wa = self.va[..., None] / self.sa[None, :, None]  # (n, K, 1)
        self.wg = self.vg[..., None] / self.sg[None, :, None]

    def residuals(self, z, tau, lag, *, jac):
        """Whitened residuals (n, 6K), and with ``jac`` d(model)/dτ' and
        d(model)/dc (n, 6K) (whitened)."""
        n, K = tau.shape
        ua = np.einsum("kij,nkj->nki", self.Ta, self.m.accel(z, self.r, tau))
        ug = np.einsum("kij,nkj->nki", self.Tg, self.m.gyro(z, tau, lag))
        ra, rg = self.wa * (self.ya - ua), self.wg * (self.yg - ug)
        res = np.concatenate([ra.reshape(n, -1), rg.reshape(n, -1)], axis=1)
        if not jac:
            return res, None, None
        _, _, da, dg = self.m.jacobians(z, self.r, tau, lag)
        Da = self.wa * np.einsum("kij,nkj->nki", self.Ta, da)
        Dg = self.wg * np.einsum("kij,nkj->nki", self.Tg, dg)
        Dt = np.concatenate([Da.reshape(n, -1), Dg.reshape(n, -1)], axis=1)
        Dc = np.concatenate([np.zeros((n, 3 * K)), -Dg.reshape(n, -1)], axis=1)
        return res, Dt, Dc

    def jacobian(self, z, tau, lag):
        """Whitened d(model)/dz (n, 6K, nz)."""
        n, K = tau.shape
        Ja, Jg, _, _ = self.m.jacobians(z, self.r, tau, lag)
        Ja = self.wa[..., None] * np.einsum("kij,nkjz->nkiz", self.Ta, Ja)
        Jg = self.wg[..., None] * np.einsum("kij,nkjz->nkiz", self.Tg, Jg)
        return np.concatenate([Ja.reshape(n, 3 * K, -1), Jg.reshape(n, 3 * K, -1)], axis=1)


def _remainder(eps, period):
    return eps - period * np.round(eps / period)


def _branch_eps(srr, sdr, sdd, saw, remainder_std, period):
    """Per sample and chip, the cheapest of the wrap branches τ − P, τ, τ + P
    (the latter two only near a wrap) and its ε in closed form."""
    den = sdd + 1.0 / remainder_std ** 2
    best_cost, best_eps = None, None
    for b, ok in ((0.0, None), (period, saw < 0.25 * period), (-period, saw > 0.75 * period)):
        num = sdr - b * sdd
        cost = srr - 2 * b * sdr + b * b * sdd - num ** 2 / den
        if ok is not None:
            cost = np.where(ok, cost, np.inf)
        e = b + num / den
        if best_cost is None:
            best_cost, best_eps = cost, e
        else:
            take = cost < best_cost
            best_cost, best_eps = np.where(take, cost, best_cost), np.where(take, e, best_eps)
    return best_eps


def dense_timed_motion(model, pb, z, eps, sawtooth, lag, remainder_std, *, period,
                       iterations=4, steps=2):
    """Per-sample unknowns of the timed model ``model`` by block coordinate
    descent (Gauss–Newton in z with ε fixed, then ε in closed form), the
    same scheme as :func:`imuarray.calibration.timing.timed_motion`, with a
    dense per-sample Jacobian.

    Parameters
    ----------
    model : TimedTerms
    pb : imuarray.calibration.timing.TimingData — n samples, K chips
    z : ndarray, shape (n, 15) or (n, model.nz) — start (extra terms 0 if absent)
    eps : ndarray, shape (n, K) — start of the age remainder, s
    sawtooth : ndarray, shape (n, K) — modelled age, s
    lag : float — c, s
    remainder_std : float or None — prior σ of ε, s (None: ε held)
    period : float — s

    Returns
    -------
    z : ndarray, shape (n, model.nz)
    eps : ndarray, shape (n, K) — s
    cost : float — whitened residuals plus the remainder prior
    """
    n, K = eps.shape
    z = model.full(np.asarray(z, float))[:, model.cols]
    z, eps = z.copy(), np.asarray(eps, float).copy()
    chip = np.repeat(np.tile(np.arange(K), 2), 3)
    onehot = (chip[:, None] == np.arange(K)[None]).astype(float)
    cost = 0.0
    for a in range(0, max(n, 1), CHUNK):
        sl = slice(a, min(a + CHUNK, n))
        wh = _Whitened(model, pb, sl)
        zc, ec, sc = z[sl], eps[sl], sawtooth[sl]
        for _ in range(iterations):
            for _ in range(steps):
                tau = sc + ec
                res, _, _ = wh.residuals(zc, tau, lag, jac=False)
                J = wh.jacobian(zc, tau, lag)
                H = np.einsum("nri,nrj->nij", J, J)
                g = np.einsum("nri,nr->ni", J, res)
                H += np.eye(model.nz)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :]
                                               + 1e-300)
                zc = zc + np.linalg.solve(H, g[..., None])[..., 0]
            if remainder_std is None:
                continue
            res, Dt, _ = wh.residuals(zc, sc + ec, lag, jac=True)
            r0 = res + Dt * (ec @ onehot.T)
            ec = _branch_eps((r0 * r0) @ onehot, (Dt * r0) @ onehot, (Dt * Dt) @ onehot, sc,
                             remainder_std, period)
        res, _, _ = wh.residuals(zc, sc + ec, lag, jac=False)
        prior = 0.0 if remainder_std is None else float(
            ((_remainder(ec, period) / remainder_std) ** 2).sum())
        cost += float((res ** 2).sum()) + prior
        z[sl], eps[sl] = zc, ec
    return z, eps, cost


def dense_residuals(model, pb, z, tau, lag, *, jac):
    """What :mod:`imuarray.calibration.timing`'s ``_residuals`` returns, for
    ``model``: (res, None, d/dτ', d/dc), each (n, 6K)."""
    n = tau.shape[0]
    out = [_Whitened(model, pb, slice(a, min(a + CHUNK, n))).residuals(
        z[a:a + CHUNK], tau[a:a + CHUNK], lag, jac=jac) for a in range(0, max(n, 1), CHUNK)]
    res = np.concatenate([o[0] for o in out])
    if not jac:
        return res, None, None, None
    return res, None, np.concatenate([o[1] for o in out]), np.concatenate([o[2] for o in out])


def corrections(model, pb, z, tau, lag):
    """The timing terms of the readings under ``model`` (what
    ``timing_corrections`` returns): accelerometer and gyroscope (n, K, 3)."""
    zz = model.full(z)
    s, w, dw = zz[:, 0:3], zz[:, 3:6], zz[:, 6:9]
    da = model.accel(z, pb.r, tau) - accel_physical(s, w, dw, pb.r)
    dg = model.gyro(z, tau, lag) - w[:, None, :]
    return np.einsum("kij,nkj->nki", pb.Ta, da), np.einsum("kij,nkj->nki", pb.Tg, dg)


# ---------------------------------------------------------------------------
# variants as context managers around one calibrate call
# ---------------------------------------------------------------------------

def parse_variant(name):
    """``"jerk+drop=2"`` -> (terms tuple, dense bool, drop threshold or None)."""
    terms, dense, drop = [], False, None
    for part in name.split("+"):
        if part == "default":
            continue
        if part == "dense":
            dense = True
        elif part.startswith("drop="):
            drop = float(part[5:])
        elif part in EXTRA:
            terms.append(part)
        else:
            raise ValueError(f"unknown variant part {part!r} in {name!r}: use default, dense, "
                             f"jerk, sdd, gyro2, drop=X (m/s²), combined with '+'")
    return tuple(terms), dense or bool(terms), drop


@contextlib.contextmanager
def variant(name, stats):
    """Replace the seams of :mod:`imuarray.calibration.timing` for the
    variant ``name`` while the block runs; ``stats`` (a dict) receives the
    number of accelerometer readings dropped and of moving ones seen on the
    last pass."""
    from imuarray.calibration import timing
    from imuarray.datasets import ArrayLog

    terms, dense, drop = parse_variant(name)
    model = TimedTerms(terms)
    saved = {k: getattr(timing, k) for k in ("timed_motion", "_residuals",
                                              "timing_corrections", "_replace_readings")}
    state = {"passes": 0, "bad": None}

    def timed_motion(pb, z, eps, sawtooth, lag, remainder_std, *, period, iterations=4):
        return dense_timed_motion(model, pb, z, eps, sawtooth, lag, remainder_std,
                                  period=period, iterations=iterations)

    def residuals(pb, z, tau, lag, *, jac):
        return dense_residuals(model, pb, z, tau, lag, jac=jac)

    def timing_corrections(pb, z, tau, lag):
        da, dg = (corrections(model, pb, z, tau, lag) if dense
                  else saved["timing_corrections"](pb, z, tau, lag))
        if drop is not None:
            bad = (np.abs(da).max(axis=2) > drop) & np.asarray(pb.accel_valid, bool)
            state["bad"] = (np.asarray(pb.time), bad, int(np.asarray(pb.accel_valid).sum()))
        return da, dg

    def replace_readings(log_, accel, gyro):
        out = saved["_replace_readings"](log_, accel, gyro)
        state["passes"] += 1
        if drop is None or state["passes"] < timing.TIMING_PASSES or state["bad"] is None:
            return out
        t, bad, seen = state["bad"]
        rows = np.searchsorted(np.asarray(out.time), t)
        av = np.array(out.accel_valid, bool)
        av[rows] &= ~bad
        axis = None
        if out.accel_axis_valid is not None:
            axis = np.array(out.accel_axis_valid, bool)
            axis[rows] &= ~bad[..., None]
        stats["dropped"], stats["moving_readings"] = int(bad.sum()), seen
        return ArrayLog(out.time, out.accel, out.gyro, board=out.board, accel_valid=av,
                        gyro_valid=out.gyro_valid, pose=out.pose, truth=out.truth,
                        metadata=out.metadata, accel_axis_valid=axis,
                        gyro_axis_valid=out.gyro_axis_valid, reading_time=out.reading_time)

    try:
        if dense:
            timing.timed_motion, timing._residuals = timed_motion, residuals
        timing.timing_corrections = timing_corrections
        timing._replace_readings = replace_readings
        yield
    finally:
        for k, v in saved.items():
            setattr(timing, k, v)


def calibrate_variant(log_, name):
    """``calibrate(log_, model="full")`` under the variant ``name``: the
    calibration, wall time (s) and the drop statistics."""
    from imuarray.calibration import calibrate

    stats = {}
    t0 = time.perf_counter()
    with variant(name, stats):
        cal = calibrate(log_, model="full", progress=False)
    return cal, time.perf_counter() - t0, stats


# ---------------------------------------------------------------------------
# gauges (post hoc, positions only)
# ---------------------------------------------------------------------------

def _polar(M):
    U, _, Vt = np.linalg.svd(M)
    return U @ Vt


def _procrustes(A, B, scale):
    """A (K, 3) rotated (and scaled) onto B in least squares."""
    U, _, Vt = np.linalg.svd(B.T @ A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    out = A @ (U @ D @ Vt).T
    return out * (np.sum(B * out) / np.sum(out * out)) if scale else out


GAUGES = ("reference accelerometer", "mean gyroscope frame", "mean accelerometer frame",
          "layout rotation", "layout rotation + scale")


def in_gauges(r, Ta, Tg, nominal):
    """Positions (K, 3) relative to triad 0 in each of :data:`GAUGES`."""
    A = np.asarray(r) - r[0]
    B = np.asarray(nominal) - nominal[0]
    return {GAUGES[0]: A, GAUGES[1]: A @ _polar(np.mean(Tg, axis=0)).T,
            GAUGES[2]: A @ _polar(np.mean(Ta, axis=0)).T,
            GAUGES[3]: _procrustes(A, B, False), GAUGES[4]: _procrustes(A, B, True)}


# ---------------------------------------------------------------------------
# sim and real
# ---------------------------------------------------------------------------

def _rms_um(x):
    return float(np.sqrt(np.mean(np.square(x))) * 1e6)


def run_sim(a, out):
    from imuarray.calibration.solvers import truth_in_gauge
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    regime = Regime.preset("mimu4444-handheld")
    if a.no_shocks:
        regime = dataclasses.replace(regime, handheld=dataclasses.replace(regime.handheld,
                                                                          shock_rate=0.0))
    if a.shock_band:
        regime = dataclasses.replace(regime, handheld=dataclasses.replace(
            regime.handheld, shock_frequency=tuple(a.shock_band)))
    if a.no_timing:
        regime = dataclasses.replace(regime, timing=None)
    board = mimu4444(corners=True)
    out["regime"] = {"preset": "mimu4444-handheld", "no_shocks": a.no_shocks,
                     "shock_band_hz": a.shock_band, "no_timing": a.no_timing,
                     "duration_s": a.duration}
    rows = out.setdefault("rows", [])
    print(f"{'variant':18s} {'seed':>4s} {'error µm':>9s} {'σ µm':>7s} {'c ms':>6s} "
          f"{'accel res':>9s} {'dropped':>8s} {'time s':>7s}" + (
              "  " + " | ".join(GAUGES[1:]) if a.gauge else ""), flush=True)
    for seed in a.seeds:
        log_ = regime.simulate(board, duration=a.duration, seed=seed)
        tr = log_.truth
        g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
        truth_g = in_gauges(g.r, g.Ta, g.Tg, board.positions)
        for name in a.variants:
            cal, dt, st = calibrate_variant(log_, name)
            est_g = in_gauges(cal.positions, cal.accel_gain, cal.gyro_gain, board.positions)
            err = {k: _rms_um((est_g[k] - truth_g[k])[1:]) for k in GAUGES}
            row = {"variant": name, "seed": seed, "error_um": err[GAUGES[0]],
                   "sigma_um": _rms_um(cal.position_std[1:]),
                   "lag_ms": cal.timing.lag * 1e3 if cal.timing else None,
                   "accel_residual": float(np.mean(cal.residual_rms_accel)), "time_s": dt,
                   "dropped_share": (st["dropped"] / st["moving_readings"]) if st else None,
                   "gauge_error_um": err}
            rows.append(row)
            lag = f"{row['lag_ms']:6.3f}" if row["lag_ms"] is not None else "   off"
            drp = f"{100 * row['dropped_share']:7.1f}%" if st else "       -"
            print(f"{name:18s} {seed:4d} {row['error_um']:9.1f} {row['sigma_um']:7.1f} {lag} "
                  f"{row['accel_residual']:9.3f} {drp} {dt:7.1f}" + (
                      "  " + " | ".join(f"{err[k]:.1f}" for k in GAUGES[1:]) if a.gauge else ""),
                  flush=True)
    print("medians over seeds:")
    med = out.setdefault("medians", {})
    for name in a.variants:
        rs = [r for r in rows if r["variant"] == name]
        med[name] = {"error_um": float(np.median([r["error_um"] for r in rs])),
                     "sigma_um": float(np.median([r["sigma_um"] for r in rs])),
                     "gauge_error_um": {k: float(np.median([r["gauge_error_um"][k] for r in rs]))
                                        for k in GAUGES}}
        print(f"  {name:18s} error {med[name]['error_um']:7.1f} µm  σ {med[name]['sigma_um']:6.1f}"
              f" µm" + ("  gauges " + ", ".join(f"{k} {v:.1f}" for k, v in
                                                 med[name]["gauge_error_um"].items())
                        if a.gauge else ""), flush=True)


def scatter(P, S):
    """Run-to-run std of the 21 non-reference coordinates (P, S: (runs, K, 3), m)."""
    rel = (P[:, 1:] - P[:, :1]).reshape(len(P), -1)
    sd = rel.std(axis=0, ddof=1)
    sig = np.sqrt(np.mean(S[:, 1:].reshape(len(S), -1) ** 2, axis=0))
    ratio = sig / sd
    return {"median_um": float(np.median(sd) * 1e6), "rms_um": _rms_um(sd),
            "max_um": float(sd.max() * 1e6), "sigma_over_scatter_median": float(np.median(ratio)),
            "within_2x": int(np.sum((ratio > 0.5) & (ratio < 2)))}


def run_real(a, out):
    from imuarray.datasets import load_mimu4444

    files = [DATA / f"exp_{k}" / "data.bin" for k in a.runs]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        print(f"real: skipped, the MIMU4444 recordings are not here ({', '.join(missing)}); "
              f"set IMUARRAY_MIMU4444 to their directory")
        out["skipped"] = missing
        return
    per = {name: {"P": [], "S": [], "G": [], "rows": []} for name in a.variants}
    for run, f in zip(a.runs, files):
        log_ = load_mimu4444(f)
        for name in a.variants:
            cal, dt, st = calibrate_variant(log_, name)
            d = per[name]
            d["P"].append(cal.positions)
            d["S"].append(cal.position_std)
            d["G"].append(in_gauges(cal.positions, cal.accel_gain, cal.gyro_gain,
                                    log_.board.positions))
            row = {"run": run, "time_s": dt,
                   "lag_ms": cal.timing.lag * 1e3 if cal.timing else None,
                   "accel_residual": float(np.mean(cal.residual_rms_accel)),
                   "x_span_mm": float(np.ptp(cal.positions[:, 0]) * 1e3),
                   "dropped_share": (st["dropped"] / st["moving_readings"]) if st else None}
            d["rows"].append(row)
            print(f"{name:18s} exp_{run} {dt:6.1f} s  accel res {row['accel_residual']:.3f} m/s²"
                  f"  c {row['lag_ms'] if row['lag_ms'] is None else round(row['lag_ms'], 3)} ms"
                  f"  x-span {row['x_span_mm']:.3f} mm" + (
                      f"  dropped {100 * row['dropped_share']:.1f} %" if st else ""), flush=True)
    first = a.variants[0]
    res = out.setdefault("variants", {})
    for name in a.variants:
        d = per[name]
        P, S = np.array(d["P"]), np.array(d["S"])
        sc = scatter(P, S)
        P0 = np.array(per[first]["P"])
        sc["shift_vs_first_um"] = _rms_um(((P - P[:, :1]) - (P0 - P0[:, :1])).mean(axis=0)[1:])
        sc["gauges"] = {}
        for k in GAUGES:
            rel = np.array([g[k][1:] for g in d["G"]]).reshape(len(P), -1)
            sd = rel.std(axis=0, ddof=1)
            sc["gauges"][k] = {"median_um": float(np.median(sd) * 1e6), "rms_um": _rms_um(sd)}
        sc["rows"] = d["rows"]
        res[name] = sc
        print(f"{name:18s} scatter median {sc['median_um']:.1f} µm, RMS {sc['rms_um']:.1f} µm, "
              f"max {sc['max_um']:.1f}; σ/scatter median {sc['sigma_over_scatter_median']:.2f}, "
              f"{sc['within_2x']}/21 within 2×; shift against {first} "
              f"{sc['shift_vs_first_um']:.1f} µm RMS", flush=True)
        if a.gauge:
            for k, v in sc["gauges"].items():
                print(f"    gauge {k:28s} median {v['median_um']:5.1f}  RMS {v['rms_um']:5.1f} µm")


def check():
    """The study's Jacobians against central differences, and its dense
    first-order model against the library's (``_residuals`` of
    :mod:`imuarray.calibration.timing`), on random samples.

    Returns
    -------
    dict — ``jacobian_rel_error`` (worst over z, τ and c, relative to the
    largest entry) and ``first_order_vs_library_rel``
    """
    from imuarray.calibration import timing
    from imuarray.calibration.timing import TimingData

    rng = np.random.default_rng(7)
    n, K = 5, 8
    r = rng.normal(scale=0.02, size=(K, 3))
    r[0] = 0
    Ta = np.eye(3) + 0.02 * rng.normal(size=(K, 3, 3))
    Tg = np.eye(3) + 0.02 * rng.normal(size=(K, 3, 3))
    pb = TimingData(np.arange(n) * 0.016, rng.normal(size=(n, K, 3)) * 5,
                    rng.normal(size=(n, K, 3)), np.ones((n, K), bool), np.ones((n, K), bool),
                    Ta, 0.1 * rng.normal(size=(K, 3)), Tg, 0.01 * rng.normal(size=(K, 3)), r,
                    np.full(K, 0.05), np.full(K, 0.01))
    tau = rng.uniform(0, 1e-3, size=(n, K))
    lag = 1.5e-3
    worst = 0.0
    for terms in ((), ("jerk",), ("jerk", "sdd", "gyro2")):
        m = TimedTerms(terms)
        z = rng.normal(size=(n, m.nz)) * np.r_[[10] * 3, [20] * 3, [500] * 3, [1e3] * 3,
                                               [500] * 3, [1e4] * (m.nz - 15)]
        wh = _Whitened(m, pb, slice(0, n))
        J = wh.jacobian(z, tau, lag)
        _, Dt, Dc = wh.residuals(z, tau, lag, jac=True)
        for j in range(m.nz):
            h = 1e-6 * max(1.0, abs(z[:, j]).max())
            zp, zm = z.copy(), z.copy()
            zp[:, j] += h
            zm[:, j] -= h
            fd = -(wh.residuals(zp, tau, lag, jac=False)[0]
                   - wh.residuals(zm, tau, lag, jac=False)[0]) / (2 * h)
            worst = max(worst, float(np.abs(fd - J[:, :, j]).max() / np.abs(J).max()))
        h = 1e-8
        fdt = np.zeros_like(Dt)
        for k in range(K):
            tp, tm_ = tau.copy(), tau.copy()
            tp[:, k] += h
            tm_[:, k] -= h
            d = -(wh.residuals(z, tp, lag, jac=False)[0]
                  - wh.residuals(z, tm_, lag, jac=False)[0]) / (2 * h)
            rows = np.r_[3 * k:3 * k + 3, 3 * K + 3 * k:3 * K + 3 * k + 3]
            fdt[:, rows] = d[:, rows]
        fdc = -(wh.residuals(z, tau, lag + h, jac=False)[0]
                - wh.residuals(z, tau, lag - h, jac=False)[0]) / (2 * h)
        worst = max(worst, float(np.abs(fdt - Dt).max() / np.abs(Dt).max()),
                    float(np.abs(fdc - Dc).max() / np.abs(Dc).max()))
    z15 = z[:, :15]
    lib = timing._residuals(pb, z15, tau, lag, jac=True)
    own = dense_residuals(TimedTerms(), pb, z15, tau, lag, jac=True)
    agree = max(float(np.abs(lib[i] - own[i]).max() / np.abs(lib[i]).max()) for i in (0, 2, 3))
    return {"jacobian_rel_error": worst, "first_order_vs_library_rel": agree}


def run_check(out):
    out["check"] = c = check()
    print(f"check: Jacobians against central differences, worst relative error "
          f"{c['jacobian_rel_error']:.1e}; first-order model against the library's timed "
          f"residuals {c['first_order_vs_library_rel']:.1e}")
    if c["jacobian_rel_error"] > 1e-5 or c["first_order_vs_library_rel"] > 1e-9:
        raise SystemExit("check failed: the study's model no longer matches the library")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("where", choices=("sim", "real", "check"))
    ap.add_argument("--variants", nargs="+", default=["default", "jerk"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    ap.add_argument("--no-shocks", action="store_true", help="hand-held motion without shocks")
    ap.add_argument("--shock-band", type=float, nargs=2, metavar=("LO", "HI"),
                    help="shock ring frequencies, Hz")
    ap.add_argument("--no-timing", action="store_true", help="simulate simultaneous readings")
    ap.add_argument("--runs", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--gauge", action="store_true", help="also report other rotation gauges")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    for v in a.variants:
        parse_variant(v)
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = None
    out = {"argv": sys.argv[1:], "commit": commit, "load_start": os.getloadavg()[0],
           "utc_start": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
           "machine": f"{platform.node()} {os.cpu_count()} cores, {platform.python_version()}"}
    {"sim": run_sim, "real": run_real, "check": lambda a_, o: run_check(o)}[a.where](a, out)
    out["load_end"] = os.getloadavg()[0]
    out["utc_end"] = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    print(f"load {out['load_start']:.1f} -> {out['load_end']:.1f}; {out['utc_start']} -> "
          f"{out['utc_end']} UTC; commit {commit}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
