"""The per-sample 9 × 9 information of the motion ``[s, ω, ω̇]`` and its
solve, shared by both structured accumulators.

The accelerometers' information of a sample is a quadratic form in
ω̃ = [1, ω], fixed per mask pattern (which triads are valid); its s/ω̇
block does not depend on the motion, so it is inverted once per pattern and
each sample needs only a 3 × 3 Schur complement on ω.
"""

from __future__ import annotations

import logging

import numpy as np

from imuarray.fusion._batched import inv3

log = logging.getLogger(__name__)

__all__ = ["SD", "RCOND_MIN", "cost_rows", "motion_from_partial_gyros", "pattern_information",
           "sd_inverse", "solve_motion_blocks", "well_conditioned"]

#: Motion entries whose Jacobian columns do not depend on the motion
#: (s: I; ω̇: −[r_k]x): their block of U is the same for every sample of a
#: mask pattern.
SD = np.array([0, 1, 2, 6, 7, 8])


def pattern_information(wt, Umap, pattern):
    """Per-sample accelerometer information of the motion, (c, 81): the
    quadratic form ``Umap`` (n_p, 16, 81) in ω̃ = [1, ω] (``wt`` (c, 4)) of
    each sample's mask ``pattern`` (c,)."""
    WW = (wt[:, :, None] * wt[:, None, :]).reshape(len(wt), 16)
    if len(Umap) == 1:
        return WW @ Umap[0]
    U = np.empty((len(wt), 81))
    for p in np.unique(pattern):
        sel = pattern == p
        U[sel] = WW[sel] @ Umap[p]
    return U


def sd_inverse(Umap):
    """Inverse of the s/ω̇ block of U for every mask pattern, (n_p, 6, 6):
    the ω̃₀² term of the quadratic form ``Umap`` (n_p, 16, 81) (the only one
    in that block)."""
    C = Umap[:, 0].reshape(-1, 9, 9)[:, SD][:, :, SD]
    return np.linalg.inv(C)


def solve_motion_blocks(U, R, Ci):
    """``U⁻¹ R`` for per-sample informations ``U`` (c, 9, 9) and
    right-hand sides ``R`` (c, 9, q), given the inverse ``Ci`` (6, 6) or
    (c, 6, 6) of U's s/ω̇ block: a 3 × 3 Schur complement on ω per sample,
    inverted by the adjugate."""
    E = U[:, SD, 3:6]  # (c, 6, 3): s/ω̇ against ω
    Et = np.swapaxes(E, 1, 2)
    G = Ci @ E
    Si = inv3(U[:, 3:6, 3:6] - Et @ G)  # ω's Schur complement, inverted
    CR = Ci @ R[:, SD]
    Yw = Si @ (R[:, 3:6] - Et @ CR)
    Y = np.empty_like(R)
    Y[:, 3:6] = Yw
    Y[:, SD] = CR - G @ Yw
    return Y


# --------------------------------------------------------------------------
# Samples whose every gyroscope triad is partly masked (one axis at the
# rail on all chips of a board): no fully valid triad, so the triad-level
# motion estimator leaves them out, but the valid gyroscope axes and the
# accelerometers (centripetal term quadratic in ω) determine the motion.
# --------------------------------------------------------------------------

#: Reciprocal condition number, after scaling to unit diagonal, below which
#: a sample's 9 × 9 motion information leaves its motion undetermined.
RCOND_MIN = 1e-9


def _information(blk):
    c = blk.Aa.shape[0]
    A = np.concatenate([blk.Aa.reshape(c, -1, 9), blk.Ag.reshape(c, -1, 9)], axis=1)
    e = np.concatenate([blk.ea.reshape(c, -1), blk.eg.reshape(c, -1)], axis=1)
    At = np.swapaxes(A, 1, 2)
    return At @ A, (At @ e[..., None])[..., 0], (e * e).sum(axis=1)


def well_conditioned(U):
    """Whether each per-sample information ``U`` (c, 9, 9) determines the
    motion: positive definite with a reciprocal condition number above
    :data:`RCOND_MIN` once scaled to unit diagonal (units differ per entry)."""
    d = np.sqrt(np.abs(np.diagonal(U, axis1=1, axis2=2)))
    ok = np.all(d > 0, axis=1) & np.all(np.isfinite(U), axis=(1, 2))
    Ds = np.where(ok[:, None], 1.0 / np.where(d > 0, d, 1.0), 0.0)
    C = U * Ds[:, :, None] * Ds[:, None, :]
    C = np.where(ok[:, None, None], C, np.eye(9))
    ev = np.linalg.eigvalsh(C)
    return ok & (ev[:, 0] > RCOND_MIN * ev[:, -1])


def motion_from_partial_gyros(data, prm, rows, *, max_iter=30, tol=1e-10, bound_sigmas=3.0,
                              bound_share=0.2):
    """ML motion ``[s, ω, ω̇]`` of the samples ``rows`` (int array) from
    every valid axis (:func:`.problem.dynamic_blocks` with the per-axis
    masks of ``data``), and whether it is determined.

    The start: ω by least squares over every finite gyroscope reading,
    masked ones included, so that an axis at the rail on every gyroscope
    starts at the rail value with the reading's sign (the accelerometers fix
    |ω| there, the sign of each component only up to a global flip); then
    ``s, ω̇`` given ω (linear), then Gauss–Newton on all nine, a sample's
    step halved until its cost does not rise.

    Returns ``(x, determined)``, (m, 9) and (m,) bool. A sample is
    determined when its information is well conditioned
    (:func:`well_conditioned`), Gauss–Newton converged, and every masked,
    finite gyroscope reading of it is consistent with a reading at the rail:
    the fitted reading lies beyond it (same sign, magnitude at least its
    magnitude less ``bound_sigmas`` σ and ``bound_share`` of it: the
    parameters may be a first estimate, a few per cent off in scale), as the
    true value of a clipped reading does. That rejects a fit on the mirrored
    branch and a masked reading well above the motion (no rail value).
    """
    from imuarray.calibration.problem import dynamic_blocks

    rows = np.asarray(rows)
    m = rows.size
    yg = data.gyro[rows]
    gv = data.gyro_axes(rows)
    finite = np.isfinite(yg)
    # ω from every gyroscope whose three readings are finite, masked or not
    wj = np.all(finite, axis=2) / data.gyro_std[None, :] ** 2  # (m, G)
    TtT = (np.swapaxes(prm.Tg, 1, 2) @ prm.Tg).reshape(-1, 9)
    Lam = (wj @ TtT).reshape(m, 3, 3)
    Lam += 1e-12 * np.trace(Lam, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 1e-300 * np.eye(3)
    y0 = np.where(finite, yg - prm.bg[None], 0.0) * wj[..., None]
    h = np.einsum("gij,mgi->mj", prm.Tg, y0)
    x = np.zeros((m, 9))
    x[:, 3:6] = np.linalg.solve(Lam, h[..., None])[..., 0]
    # s, ω̇ given ω: linear
    U, g = _information(dynamic_blocks(prm, x, data, rows, full=False))[:2]
    x[:, SD] += np.linalg.solve(U[:, SD][:, :, SD], g[:, SD][..., None])[..., 0]
    cost = cost_rows(prm, x, data, rows)
    active = np.ones(m, bool)  # still iterating
    converged = np.zeros(m, bool)
    for _ in range(max_iter):
        act = np.flatnonzero(active)
        if act.size == 0:
            break
        U, g = _information(dynamic_blocks(prm, x[act], data, rows[act], full=False))[:2]
        good = well_conditioned(U)
        active[act[~good]] = False  # undetermined: stays unconverged
        act, U, g = act[good], U[good], g[good]
        step = np.linalg.solve(U, g[..., None])[..., 0]
        t = np.ones(act.size)
        xa = x[act]
        for _ in range(30):  # halve each sample's step until its cost does not rise
            xn = xa + t[:, None] * step
            cn = cost_rows(prm, xn, data, rows[act])
            worse = ~(cn <= cost[act])
            if not worse.any():
                break
            t = np.where(worse, 0.5 * t, t)
        ok = ~worse
        x[act[ok]] = xn[ok]
        cost[act[ok]] = cn[ok]
        small = np.linalg.norm(t[:, None] * step, axis=1) <= tol * (1 + np.linalg.norm(xa, axis=1))
        done = small | worse  # no step lowers its cost: at its minimum
        converged[act[done]] = True
        active[act[done]] = False
    U = _information(dynamic_blocks(prm, x, data, rows, full=False))[0]
    det = well_conditioned(U) & converged
    # masked, finite gyroscope readings: a clipped reading bounds the true one
    pred = np.einsum("gij,mj->mgi", prm.Tg, x[:, 3:6]) + prm.bg[None]
    margin = bound_sigmas * data.gyro_std[None, :, None] + bound_share * np.abs(yg)
    beyond = np.sign(yg) * (pred - yg) >= -margin
    bounded = np.all(gv | ~finite | beyond, axis=(1, 2))
    log.debug("motion from partial gyroscopes: %d samples, %d ill-conditioned or unconverged, "
              "%d short of a clipped reading", m, int((~det).sum()), int((det & ~bounded).sum()))
    return x, det & bounded


def cost_rows(prm, x, data, rows):
    """Whitened cost per sample of ``rows`` at motion ``x`` (m, 9)."""
    from imuarray.calibration.problem import dynamic_residuals

    ea, eg, _ = dynamic_residuals(prm, x, data, rows)
    return (ea ** 2).sum(axis=(1, 2)) + (eg ** 2).sum(axis=(1, 2))
