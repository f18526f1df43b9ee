"""The read-out timing model with terms beyond the first order, and the
variants of :func:`imuarray.calibration.calibrate` that use it, for
``benchmarks/study_timing_terms.py`` (see its docstring for what each
variant is and how to run the study).

The library's timed model (``imuarray.fusion.timed_motion``) expands each
chip's reading about the sample's instant to first order in its read-out age
``τ_k``. :class:`TimedTerms` is that model with optional extra terms and a
dense per-sample Jacobian; :func:`variant` puts it (or a rule that drops
readings) into one ``calibrate`` call by replacing functions of
:mod:`imuarray.calibration.timing` for the duration of a ``with`` block, so
the study does not depend on how the library's solver is organised inside.
:func:`check` compares the Jacobians with central differences and the
first-order part with the library's timed residuals.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from imuarray.fusion.model import accel_physical, accel_timed, accel_timed_jacobian, gyro_timed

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
