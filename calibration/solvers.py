"""Solvers of the joint calibration problem (:mod:`.problem`): the closed-
form initial estimate, the joint Gauss–Newton / Levenberg–Marquardt solver
with the motion eliminated by the Schur complement, and the alternating
scheme (ML motion given the parameters, least squares parameters given
the motion, in turn)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from imuarray.fusion.model import centripetal_matrix, remove_intrinsics
from imuarray.fusion.motion import estimate_motion
from imuarray.calibration._chunks import default_workers, map_chunks
from imuarray.calibration._schur import Accumulator
from imuarray.calibration._structured_full import StructuredFull
from imuarray.calibration._structured_positions import StructuredPositions
from imuarray.calibration.problem import (
    Params,
    dynamic_residuals,
    intrinsics_or_none,
    move_gravity,
    pose_blocks,
    pose_residuals,
    solve_reduced,
    tangent_basis,
)

log = logging.getLogger(__name__)


@dataclass
class State:
    """Everything the solvers iterate on: parameters, the motion of every
    dynamic sample ``x`` (n, 9) = [s, ω, ω̇], gravity of every pose ``g``
    (P, 3) or None, and the cost (sum of squared whitened residuals)."""

    prm: Params
    x: np.ndarray
    g: np.ndarray | None
    cost: float = np.inf


@dataclass
class SolveReport:
    """How a solve went; ``accumulation``: the reduced normal equations at
    the returned state (Gauss–Newton only), reusable for its covariance."""

    iterations: int = 0
    converged: bool = False
    cost_history: list = field(default_factory=list)
    reason: str = ""
    accumulation: object = None
    damping: float = 1e-6
    stopped_at_tol: bool = False


def total_cost(data, st, *, chunk=20000):
    """Sum of squared whitened residuals (with the within-pose constant)."""
    cost = 0.0
    for a in range(0, data.n, chunk):
        rows = slice(a, min(a + chunk, data.n))
        ea, eg, _ = dynamic_residuals(st.prm, st.x[rows], data, rows)
        cost += float(np.sum(ea ** 2) + np.sum(eg ** 2))
    if data.n_poses and st.g is not None:
        ea, eg = pose_residuals(st.prm, st.g, data)
        cost += float(np.sum(ea ** 2) + np.sum(eg ** 2)) + data.pose_const
    return cost


def _structured(data, layout):
    """The structured accumulator of the model (exact for both), built once
    per data (it holds the mask patterns)."""
    cached = getattr(data, "_structured", None)
    if cached is None or cached.layout is not layout:
        cached = (StructuredFull if layout.full else StructuredPositions)(data, layout)
        data._structured = cached
    return cached


def forget_structured(data):
    """Drop the structured accumulator cached on ``data``: the next pass
    builds it again (needed after its masks or noise levels change)."""
    data._structured = None


def accumulate(data, st, layout, *, full, score_segment=None, n_segments=0,
               workers=None, keep=False):
    """Pass over all blocks: the reduced normal equations at ``st``.

    ``score_segment`` (n,) int assigns each dynamic sample to a time segment
    whose reduced scores are summed (sandwich covariance); poses get a
    segment each after the last. Both models' structured accumulations are
    exact (the generic :class:`._schur.Accumulator` is the tests'
    reference).
    ``workers``: threads for the pass (default
    :func:`._chunks.default_workers`); the result does not depend on it.
    ``keep``: the per-sample solves stay on the result for a
    back-substitution from ``st`` (:func:`_trial`).
    """
    acc = _structured(data, layout).accumulate(st.prm, st.x, score_segment=score_segment,
                                               n_segments=n_segments, workers=workers, keep=keep)
    if not full:
        return acc
    if score_segment is not None:  # poses get a segment each after the last
        acc.scores = np.concatenate([acc.scores, np.zeros((data.n_poses, layout.size))])
    if data.n_poses and st.g is not None:
        n_blocks = (n_segments + data.n_poses) if score_segment is not None else 0
        pacc = Accumulator(layout, n_score_blocks=n_blocks)
        blk = pose_blocks(st.prm, st.g, data)
        pacc.add(blk, None if score_segment is None else n_segments + np.arange(data.n_poses))
        acc.S = acc.S + pacc.S
        acc.rhs = acc.rhs + pacc.rhs
        acc.cost += pacc.cost + data.pose_const
        if acc.scores is not None:
            acc.scores = acc.scores + pacc.scores
    acc.S = 0.5 * (acc.S + acc.S.T)
    return acc


def _trial(data, st, layout, delta, *, full, acc=None, with_cost=True):
    """Back-substitute the motion for a parameter step and return the new
    state with its cost (one pass, chunk by chunk). ``acc``: the
    accumulation at ``st`` (its per-sample solves are reused); without
    ``with_cost`` the dynamic samples' cost is left NaN (the caller gets it
    from the accumulation at the new state)."""
    prm_new = layout.unpack(layout.pack(st.prm) + delta, st.prm)
    x_new, cost = _structured(data, layout).step(
        st.prm, st.x, delta, prm_new, kept=getattr(acc, "kept", None), with_cost=with_cost)
    if not full:
        return State(prm_new, x_new, None, cost)
    acc = Accumulator(layout)
    g_new = st.g
    if data.n_poses and st.g is not None:
        blk = pose_blocks(st.prm, st.g, data)
        U, gx = acc._U(blk)
        W, _ = acc._W(blk)
        dg = np.linalg.solve(U, (gx - W @ delta)[..., None])[..., 0]
        g_new = move_gravity(st.g, tangent_basis(st.g), dg, data.gravity)
        ea, eg = pose_residuals(prm_new, g_new, data)
        cost += float(np.sum(ea ** 2) + np.sum(eg ** 2)) + data.pose_const
    return State(prm_new, x_new, g_new, cost)


def gauss_newton(data, st, layout, *, full, max_iter=20, tol=1e-10, callback=None,
                 score_segment=None, n_segments=0, workers=None, resume=None):
    """Joint Levenberg–Marquardt over the sensor parameters and every
    sample's motion, the motion eliminated by the Schur complement.

    The damping acts on the reduced system (a trust region on the sensor
    parameters); the motion is back-substituted exactly. Stops when the
    relative cost decrease falls below ``tol``. Returns (state, report);
    ``report.accumulation`` holds the reduced normal equations at the
    returned state, with the reduced scores per ``score_segment`` (see
    :func:`accumulate`) when given.

    Passes over the data: the cost of a point comes out of the accumulation
    there, and the first trial step from a point is costed by accumulating
    at the trial point (an accepted step needs that accumulation next);
    only after a rejection are further trials from the same point costed
    alone. ``workers``: threads for the passes.

    ``resume``: the report of an earlier call that stopped at ``st`` at a
    looser ``tol`` (``stopped_at_tol``): the solve goes on from that call's
    accumulation and damping, through the iterates the earlier call would
    have taken with this ``tol``; the report counts the new iterations only
    (pass ``max_iter`` less the earlier ones for the same limit).
    """
    rep = SolveReport()

    def accumulate_at(state):
        return accumulate(data, state, layout, full=full, keep=True,
                          score_segment=score_segment, n_segments=n_segments, workers=workers)

    if resume is None:
        acc = accumulate_at(st)
        st = replace(st, cost=acc.cost)
        lam = 1e-6
    else:
        acc, lam = resume.accumulation, resume.damping
    rep.cost_history.append(st.cost)
    for it in range(1, max_iter + 1):
        accepted, first, trial_acc = False, True, None
        while lam < 1e10:
            delta = solve_reduced(acc.S, acc.rhs, layout, lam)
            if delta is None:
                lam *= 10
                continue
            if first:
                first = False
                trial = _trial(data, st, layout, delta, full=full, acc=acc, with_cost=False)
                try:
                    trial_acc = accumulate_at(trial)
                    trial.cost = trial_acc.cost
                except np.linalg.LinAlgError:  # a wild step: a singular motion block
                    trial_acc, trial.cost = None, np.inf
            else:
                trial = _trial(data, st, layout, delta, full=full, acc=acc)
                trial_acc = None
            if np.isfinite(trial.cost) and trial.cost <= st.cost:
                accepted = True
                lam = max(lam / 10, 1e-12)
                break
            lam *= 10
        rep.iterations = it
        if not accepted:
            rep.converged = True
            rep.reason = "no step lowers the cost: at a minimum"
            break
        rel = (st.cost - trial.cost) / max(st.cost, 1e-300)
        st = trial
        acc = trial_acc if trial_acc is not None else accumulate_at(st)
        rep.cost_history.append(st.cost)
        if callback is not None:
            callback(it, st.cost)
        log.debug("gauss-newton iteration %d: cost %.9g (relative decrease %.3g)", it, st.cost, rel)
        if rel < tol:
            rep.converged = rep.stopped_at_tol = True
            rep.reason = f"relative cost decrease {rel:.2g} < tol {tol:g}"
            break
    else:
        rep.reason = f"max_iter={max_iter} reached"
    rep.accumulation = acc
    rep.damping = lam
    return st, rep


def motion_given_params(data, prm, w_init=None, *, workers=None):
    """Step (1) of the alternating scheme: the ML motion of every dynamic
    sample given the parameters (intrinsics in the likelihood).

    The samples are independent: ``workers`` threads (default
    :func:`._chunks.default_workers`) take pieces of whole multiples of
    the estimator's own pieces, so the result is the same for any count."""
    from imuarray.fusion._batched import CHUNK
    from imuarray.fusion.motion import Motion

    def piece(rows):
        return estimate_motion(data.accel[rows], data.gyro[rows], prm.r, accel_std=data.accel_std,
                               gyro_std=data.gyro_std, accel_valid=data.accel_valid[rows],
                               gyro_valid=data.gyro_valid[rows], accel_gain=prm.Ta,
                               accel_bias=prm.ba, gyro_gain=prm.Tg, gyro_bias=prm.bg,
                               w_init=None if w_init is None else w_init[rows])

    workers = default_workers() if workers is None else int(workers)
    size = CHUNK * max(1, -(-data.n // (CHUNK * 2 * workers)))  # ~2 pieces a worker
    parts = [m for _, m in map_chunks(piece, data.n, size, workers)]
    mot = Motion.concatenate(parts)  # the covariances stay unread
    return mot, np.concatenate([mot.s, mot.w, mot.dw], axis=1)


def positions_given_motion(data, prm, x, reference):
    """Step (2), positions model: every triad's position by linear least
    squares given the motion: ``T_k⁻¹(y_k − b_k) − s = Ā r_k``; the
    reference stays at the origin."""
    A = centripetal_matrix(x[:, 3:6], x[:, 6:9])  # (n, 3, 3)
    K = prm.r.shape[0]
    r = prm.r.copy()
    TT = np.einsum("kji,kjl->kil", prm.Ta, prm.Ta)
    for k in range(K):
        if k == reference:
            continue
        v = data.accel_valid[:, k]
        Av = A[v]
        d = data.accel[v, k] - prm.ba[k] - x[v, 0:3] @ prm.Ta[k].T
        # min Σ |T_k Ā r − d|²: normal equations Σ ĀᵀTᵀT Ā r = Σ ĀᵀTᵀ d
        N = np.einsum("nji,jl,nlm->im", Av, TT[k], Av)
        rhs = np.einsum("nji,lj,nl->i", Av, prm.Ta[k], d)
        r[k] = np.linalg.solve(N, rhs)
    return replace(prm, r=r)


def alternating(data, st, layout, *, reference, max_iter=500, tol=1e-10, callback=None,
                workers=None):
    """The alternating scheme for the positions model: (1) ML motion per sample
    given the positions, (2) least-squares positions given the motion,
    repeated until the relative cost change is below ``tol``. Each step
    minimises the cost over its block exactly (step (1) starts from the
    previous ω and never raises its cost), so the cost never rises.
    ``workers``: threads for the motion estimates."""
    def sweep(cur):
        prm = positions_given_motion(data, cur.prm, cur.x, reference)
        _, x = motion_given_params(data, prm, cur.x[:, 3:6], workers=workers)
        return State(prm, x, None)

    return _alternate(data, State(st.prm, st.x, None), sweep, max_iter=max_iter, tol=tol,
                      callback=callback, workers=workers)


def _alternate(data, st, sweep, *, max_iter, tol, callback, workers=None):
    """Run ``sweep`` (one pass of block minimisations, state → state) from
    the ML motion given ``st.prm`` until the relative cost change is below
    ``tol``; returns (state, report)."""
    rep = SolveReport()
    _, x = motion_given_params(data, st.prm, st.x[:, 3:6] if st.x is not None else None,
                               workers=workers)
    cur = State(st.prm, x, st.g)
    cur.cost = total_cost(data, cur)
    rep.cost_history.append(cur.cost)
    for it in range(1, max_iter + 1):
        new = sweep(cur)
        new.cost = total_cost(data, new)
        rel = (cur.cost - new.cost) / max(cur.cost, 1e-300)
        cur = new
        rep.cost_history.append(cur.cost)
        rep.iterations = it
        if callback is not None:
            callback(it, cur.cost)
        if abs(rel) < tol:
            rep.converged = True
            rep.reason = f"relative cost change {rel:.2g} < tol {tol:g}"
            break
    else:
        rep.reason = f"max_iter={max_iter} reached"
    return cur, rep


def gyro_motion(gyro, time, gyro_valid):
    """ω as the gyroscopes' mean and ω̇ as its central-difference derivative
    smoothed over three samples; ``good`` (n,) marks the samples whose
    neighbours had a valid gyroscope and no time gap. Shapes (n, 3), (n, 3),
    (n,)."""
    n = gyro.shape[0]
    gv = gyro_valid.astype(float)
    cnt = gv.sum(axis=1)
    ok = cnt > 0
    w = np.einsum("ng,ngi->ni", gv, np.where(gyro_valid[..., None], gyro, 0.0)) / np.maximum(cnt, 1)[:, None]
    if not ok.any():
        return w, np.zeros_like(w), ok
    if not ok.all():  # fill gaps by interpolation so the derivative is defined
        idx = np.flatnonzero(ok)
        for i in range(3):
            w[:, i] = np.interp(time, time[idx], w[idx, i])
    dw = np.gradient(w, time, axis=0) if n > 1 else np.zeros_like(w)
    if n >= 3:
        kernel = np.ones(3) / 3
        dw = np.stack([np.convolve(dw[:, i], kernel, mode="same") for i in range(3)], axis=1)
    good = ok.copy()
    good[1:] &= ok[:-1]
    good[:-1] &= ok[1:]
    if n > 2:
        big = np.diff(time) > 1.5 * np.median(np.diff(time))
        good[1:] &= ~big
        good[:-1] &= ~big
    good[[0, -1]] = False
    return w, dw, good


def closed_form_positions(accel, gyro, time, accel_valid, gyro_valid, *, reference,
                          gyro_weight=None):
    """Initial positions with no guess: differencing every accelerometer
    against the reference removes s, ``y_k − y_ref = (Ω² + [ω̇]x) r_k``; with
    ω the gyroscopes' mean and ω̇ its central-difference derivative
    (smoothed over three samples), the positions follow by linear least
    squares. Samples next to a masked gyroscope or a time gap are skipped.

    Parameters
    ----------
    accel : (n, K, 3) m/s² (intrinsics removed); gyro : (n, G, 3) rad/s;
    time : (n,) s; accel_valid : (n, K); gyro_valid : (n, G)

    Returns
    -------
    ndarray, shape (K, 3) — m, the reference at the origin
    """
    n, K = accel.shape[:2]
    w, dw, good = gyro_motion(gyro, time, gyro_valid)
    A = centripetal_matrix(w, dw)
    r = np.zeros((K, 3))
    use = good[:, None] & accel_valid & accel_valid[:, [reference]]  # (n, K)
    use[:, reference] = False
    # triads with the same samples share N = Σ ĀᵀĀ: one N and one product
    # for all of their right-hand sides
    _, first, group = np.unique(np.packbits(use, axis=0).T, axis=0, return_index=True,
                                return_inverse=True)
    for gi, k0 in enumerate(first):
        v = use[:, k0]
        ks = np.flatnonzero(group.reshape(-1) == gi)
        if v.sum() < 3:
            continue
        Av = A[v]
        d = accel[v][:, ks] if ks.size < K else accel[v]
        d = d - accel[v, reference][:, None]  # (m, len(ks), 3)
        N = np.einsum("nji,njl->il", Av, Av)
        rhs = np.tensordot(d, Av, axes=([0, 2], [0, 1]))  # (len(ks), 3): Σ Āᵀ d
        try:
            r[ks] = np.linalg.solve(N, rhs.T).T
        except np.linalg.LinAlgError:
            r[ks] = np.linalg.lstsq(N, rhs.T, rcond=None)[0].T
    return r


def intrinsics_from_poses(data, *, reference):
    """Initial accelerometer gains and biases from the static poses:
    gravity of each pose from the mean over triads, then ``ȳ_pk = T_k g_p +
    b_k`` by linear least squares per triad; gyroscope biases as the static
    means, gains identity. The frame's rotation is then put in the gauge
    (reference gain upper triangular). Returns (Params with r = 0, g)."""
    P, K = data.pose_accel.shape[:2]
    G = data.pose_gyro.shape[1]
    if P < 4:
        raise ValueError(f"the full model needs at least 4 static poses; the log has {P}")
    wk = data.pose_accel_n > 0
    mean = np.einsum("pk,pki->pi", wk, data.pose_accel) / np.maximum(wk.sum(1), 1)[:, None]
    g = data.gravity * mean / np.linalg.norm(mean, axis=1, keepdims=True)
    Ta = np.tile(np.eye(3), (K, 1, 1))
    ba = np.zeros((K, 3))
    X = np.concatenate([g, np.ones((P, 1))], axis=1)  # (P, 4)
    for k in range(K):
        v = wk[:, k]
        if v.sum() < 4:
            continue
        coef, *_ = np.linalg.lstsq(X[v], data.pose_accel[v, k], rcond=None)  # (4, 3)
        Ta[k] = coef[:3].T
        ba[k] = coef[3]
    gw = data.pose_gyro_n
    bg = np.einsum("pg,pgi->gi", gw, data.pose_gyro) / np.maximum(gw.sum(0), 1)[:, None]
    prm = Params(np.zeros((K, 3)), Ta, ba, np.tile(np.eye(3), (G, 1, 1)), bg)
    prm, g, _ = rotate_gauge(prm, g, None, reference)
    # the rotation moved the gyroscope gains off the scale gauge: put them back
    alpha = np.mean(np.diagonal(prm.Tg, axis1=1, axis2=2))
    prm = replace(prm, Tg=prm.Tg / alpha)
    return prm, g


def rotate_gauge(prm, g, x, reference):
    """Rotate the frame so that the reference accelerometer's gain is upper
    triangular (T_ref = R_up Q → every gain T Qᵀ, positions, gravity and
    motion Q·). Leaves every reading unchanged."""
    import scipy.linalg

    Rup, Q = scipy.linalg.rq(prm.Ta[reference])
    D = np.diag(np.sign(np.diag(Rup)))
    if np.linalg.det(D) > 0:  # flip signs only when it keeps Q a rotation
        Rup, Q = Rup @ D, D @ Q
    if np.linalg.det(Q) < 0:
        return prm, g, x  # a reflection is not a gauge: leave the frame as it is
    Ta = prm.Ta @ Q.T
    Ta[reference][np.tril_indices(3, -1)] = 0.0
    new = Params(prm.r @ Q.T, Ta, prm.ba, prm.Tg @ Q.T, prm.bg)
    g2 = None if g is None else g @ Q.T
    x2 = None
    if x is not None:
        x2 = np.concatenate([x[:, 0:3] @ Q.T, x[:, 3:6] @ Q.T, x[:, 6:9] @ Q.T], axis=1)
    return new, g2, x2


def corrected(data, prm):
    """Dynamic readings with the intrinsics removed (for the closed form)."""
    def one(y, valid, T, b):
        if not valid.all():
            y = np.where(valid[..., None], y, 0.0)
        return remove_intrinsics(y, *intrinsics_or_none(T, b))

    return (one(data.accel, data.accel_valid, prm.Ta, prm.ba),
            one(data.gyro, data.gyro_valid, prm.Tg, prm.bg))


def truth_in_gauge(positions, accel_gain, accel_bias, gyro_gain, gyro_bias, *, reference=0):
    """True sensor parameters expressed in the calibration's gauge, so that
    estimates can be compared with them: positions relative to the
    reference, the frame rotated until the reference accelerometer's gain is
    upper triangular, and the gyroscope gains scaled to a mean diagonal of
    one (positions by the inverse square of that scale). Returns Params."""
    r = np.asarray(positions, float)
    prm = Params(r - r[reference], np.array(accel_gain, float), np.array(accel_bias, float),
                 np.array(gyro_gain, float), np.array(gyro_bias, float))
    prm, _, _ = rotate_gauge(prm, None, None, reference)
    alpha = np.mean(np.diagonal(prm.Tg, axis1=1, axis2=2))
    return Params(prm.r / alpha ** 2, prm.Ta, prm.ba, prm.Tg / alpha, prm.bg)


def _weighted_lstsq(X, Y, w):
    """min Σ_i w_i |Y_i − X_i β|²: β of shape (p, q) by the normal
    equations (X (m, p), Y (m, q), w (m,))."""
    Xw = X * w[:, None]
    return np.linalg.solve(Xw.T @ X, Xw.T @ Y)


def _gains_given_motion(data, prm, x, g, reference):
    """Accelerometer gains and biases of every triad by linear least
    squares given the motion (u = s + Ā r_k) and the poses' gravity; the
    reference gain keeps its gauge (upper triangular)."""
    from imuarray.fusion.model import accel_physical

    K = prm.r.shape[0]
    u = accel_physical(x[:, 0:3], x[:, 3:6], x[:, 6:9], prm.r)  # (n, K, 3)
    Ta, ba = prm.Ta.copy(), prm.ba.copy()
    for k in range(K):
        v = data.accel_valid[:, k]
        X = np.concatenate([u[v, k], g], axis=0)
        X = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)  # (m, 4): [u, 1]
        Y = np.concatenate([data.accel[v, k], data.pose_accel[:, k]], axis=0)
        w = np.concatenate([np.ones(v.sum()), data.pose_accel_n[:, k]])
        if k != reference:
            beta = _weighted_lstsq(X, Y, w)  # (4, 3)
            Ta[k], ba[k] = beta[:3].T, beta[3]
            continue
        for a in range(3):  # row a of T_ref uses u components a.. only
            cols = list(range(a, 3)) + [3]
            beta = _weighted_lstsq(X[:, cols], Y[:, [a]], w)[:, 0]
            Ta[k, a] = 0.0
            Ta[k, a, a:] = beta[:-1]
            ba[k, a] = beta[-1]
    return replace(prm, Ta=Ta, ba=ba)


def _gyros_given_motion(data, prm, x):
    """Gyroscope gains and biases by linear least squares: dynamic samples
    ``g = T ω + b`` and static poses ``ḡ = b`` (ω = 0)."""
    G = prm.Tg.shape[0]
    Tg, bg = prm.Tg.copy(), prm.bg.copy()
    for j in range(G):
        v = data.gyro_valid[:, j]
        X = np.concatenate([x[v, 3:6], np.zeros((data.n_poses, 3))], axis=0)
        X = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)
        Y = np.concatenate([data.gyro[v, j], data.pose_gyro[:, j]], axis=0)
        w = np.concatenate([np.ones(v.sum()), data.pose_gyro_n[:, j]])
        beta = _weighted_lstsq(X, Y, w)
        Tg[j], bg[j] = beta[:3].T, beta[3]
    return replace(prm, Tg=Tg, bg=bg)


def _gravity_given_params(data, prm, g, n_iter=10):
    """Each pose's gravity vector given the intrinsics: min Σ_k w_pk
    |T_k g + b_k − ȳ_pk|² on the sphere |g| = gravity, by Gauss–Newton in
    the tangent plane with step halving (the cost never rises)."""
    def cost(gg):
        ea, _ = pose_residuals(prm, gg, data)
        return (ea ** 2).sum(axis=(1, 2))

    wa = np.sqrt(data.pose_accel_n) / data.accel_std[None, :]
    c0 = cost(g)
    for _ in range(n_iter):
        E = tangent_basis(g)
        ea, _ = pose_residuals(prm, g, data)
        A = (prm.Ta[None] @ E[:, None]) * wa[..., None, None]  # (P, K, 3, 2)
        A = A.reshape(g.shape[0], -1, 2)
        rhs = np.einsum("pri,pr->pi", A, ea.reshape(g.shape[0], -1))
        d = np.linalg.solve(np.swapaxes(A, 1, 2) @ A, rhs[..., None])[..., 0]
        t = np.ones(g.shape[0])
        for _ in range(30):
            gn = move_gravity(g, E, t[:, None] * d, data.gravity)
            cn = cost(gn)
            worse = cn > c0
            if not worse.any():
                break
            t = np.where(worse, 0.5 * t, t)
        gn = np.where((cn > c0)[:, None], g, gn)
        c0 = np.minimum(cn, c0)
        g = gn
    return g


def _scale_gauge(prm, x):
    """Put the gyroscope gains back on the scale gauge (mean diagonal one):
    ``T_j/α``, ``ω·α``, ``ω̇·α²``, ``r/α²`` leave every reading unchanged."""
    alpha = np.mean(np.diagonal(prm.Tg, axis1=1, axis2=2))
    prm = Params(prm.r / alpha ** 2, prm.Ta, prm.ba, prm.Tg / alpha, prm.bg)
    x = np.concatenate([x[:, 0:3], x[:, 3:6] * alpha, x[:, 6:9] * alpha ** 2], axis=1)
    return prm, x


def alternating_full(data, st, layout, *, reference, max_iter=500, tol=1e-10, callback=None,
                     workers=None):
    """The alternating scheme for the full model. Each iteration minimises the
    cost exactly over one block at a time, so the cost never rises:
    (1) the ML motion of every sample given the sensor parameters;
    (2) every pose's gravity direction given the intrinsics;
    (3) every accelerometer's gain and bias given the motion (linear), then
    (4) its position given the motion and the gain (linear);
    (5) every gyroscope's gain and bias given ω (linear);
    then the scale gauge is restored by a transformation that leaves the
    cost unchanged. ``workers``: threads for the motion estimates."""
    def sweep(cur):
        g = _gravity_given_params(data, cur.prm, cur.g)
        prm = _gains_given_motion(data, cur.prm, cur.x, g, reference)
        prm = positions_given_motion(data, prm, cur.x, reference)
        prm = _gyros_given_motion(data, prm, cur.x)
        prm, xs = _scale_gauge(prm, cur.x)
        _, x = motion_given_params(data, prm, xs[:, 3:6], workers=workers)
        return State(prm, x, g)

    return _alternate(data, st, sweep, max_iter=max_iter, tol=tol, callback=callback,
                      workers=workers)
