"""The cluster-robust ("sandwich") covariance of the sensor parameters, with
the small-sample correction for few score blocks.

At the optimum the reduced score of block b (a time segment of dynamic
samples, or a static pose) is, to first order, ``ĝ_b = g_b − S_b C g`` with
``S_b`` the block's own reduced information, ``S = Σ_b S_b`` and ``C = S⁻¹``
(under the gauge). The plain sandwich ``C (Σ_b ĝ_b ĝ_bᵀ) C`` therefore
expects ``C (S − Σ_b S_b C S_b) C`` on data that fit the model: it is low by
the blocks' leverages ``H_b = S_b C``, and with few blocks compared with the
parameters (a short record, or the 20 poses of the full model) by far
(error/σ RMS 1.3 on an 8-IMU board with 2 s of motion).

Each block's score is scaled by ``(I − H_b)⁻¹`` (CR3): the correction
of the linearised delete-one-block jackknife, ``C ĝ*_b = (S − S_b)⁻¹ ĝ_b``
the change of θ when block b is left out, so that the covariance is
``Σ_b (S − S_b)⁻¹ ĝ_b ĝ_bᵀ (S − S_b)⁻¹``. It is computed in the symmetric
form ``M_b = Lᵀ S_b L`` with ``C = L Lᵀ``: ``(I − M_b) y_b = Lᵀ ĝ_b`` solved by
conjugate gradients for all blocks at once, ``S_b`` applied without being
formed (:class:`BlockInformations`), then ``Σ = L (Σ_b y_b y_bᵀ) Lᵀ``.

The ``(I − H_b)^(−1/2)`` scaling (CR2, the bias-reduced linearisation of
R. M. Bell and D. F. McCaffrey, "Bias reduction in standard errors for
linear regression with multi-stage samples", Survey Methodology 28(2),
2002) is unbiased when the model is linear and holds; it was measured
against CR3 on the efficiency simulations (``benchmarks/README.md``): on
an 8-IMU board with 2 s of motion, full model, error/σ RMS 1.33 plain, 1.22
CR2, 1.10 CR3 (50 runs), the white-noise σ itself 1.11 there (the
estimator's error exceeds its linearised covariance in that short
record); positions model 1.09, 1.04, 0.99. CR3 is the one used. Both tend
to the plain sandwich as the blocks multiply (``M_b → 0``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BlockInformations", "block_informations", "cluster_covariance",
           "sandwich_covariance", "MAX_DOUBLES"]

#: The leverage correction is computed when its operator, ``9 × n_dynamic ×
#: P`` doubles (P sensor parameters), fits in this many (8 bytes each: 256
#: MB): the full model of an 8-IMU board (P = 216) up to about 17,000 moving
#: samples, of a 32-IMU board (P = 864) up to about 4,300; the positions
#: model of 32 IMUs (P = 96) up to about 39,000.
MAX_DOUBLES = 2 ** 25


def block_informations(data, st, layout, seg_id, n_seg, *, full, chunk=512):
    """Each score block's reduced information ``S_b``, shape
    (n_seg + n_poses, P, P): time segment ``seg_id`` (n,) of the dynamic
    samples (0..n_seg−1), then one block per static pose (full model).

    Computed with the generic :class:`._schur.Accumulator` on
    :func:`.problem.dynamic_blocks` and :func:`.problem.pose_blocks`, the
    same algebra as the structured passes (their sum is ``S``)."""
    from imuarray.calibration._schur import Accumulator
    from imuarray.calibration.problem import dynamic_blocks, pose_blocks

    P = layout.size
    n_poses = data.n_poses if (full and st.g is not None) else 0
    out = np.zeros((n_seg + n_poses, P, P))
    order = np.argsort(seg_id, kind="stable")
    bounds = np.searchsorted(seg_id[order], np.arange(n_seg + 1))
    for b in range(n_seg):
        rows = order[bounds[b]:bounds[b + 1]]
        for a in range(0, rows.size, chunk):
            r = rows[a:a + chunk]
            acc = Accumulator(layout)
            acc.add(dynamic_blocks(st.prm, st.x[r], data, r, full=full))
            out[b] += acc.S
    if n_poses:
        blk = pose_blocks(st.prm, st.g, data)
        for p in range(n_poses):
            one = type(blk)(*(None if a is None else a[p:p + 1] for a in
                              (blk.ea, blk.Aa, blk.Ba, blk.eg, blk.Ag, blk.Bg)))
            acc = Accumulator(layout)
            acc.add(one)
            out[n_seg + p] = acc.S
    out = 0.5 * (out + np.swapaxes(out, 1, 2))
    return out


class BlockInformations:
    """Each score block's reduced information ``S_b`` as an operator,
    never formed: ``S_b x = Σ_{i∈b} (B_iᵀB_i x − W_iᵀ U_i⁻¹ W_i x)`` over the
    block's nuisance blocks i (samples or a pose), with ``W_i = A_iᵀB_i``
    (9 × P per sample) and ``B_iᵀB_i`` block-diagonal per triad. Memory:
    ``9 P`` doubles per dynamic sample. Blocks: time segment ``seg_id`` (n,)
    of the dynamic samples (0..n_seg−1), then one per static pose (full
    model)."""

    def __init__(self, data, st, layout, seg_id, n_seg, *, full, chunk=2048):
        from imuarray.calibration._schur import Accumulator
        from imuarray.calibration.problem import dynamic_blocks, pose_blocks

        self.layout = L = layout
        n_poses = data.n_poses if (full and st.g is not None) else 0
        self.n_blocks = n_seg + n_poses
        self.Va = np.zeros((self.n_blocks, L.K, L.pa, L.pa))
        self.Vg = np.zeros((self.n_blocks, L.G, L.pg, L.pg)) if L.pg else None
        acc = Accumulator(layout)
        parts = {}  # block → list of (W (c, m, P), U⁻¹ (c, m, m))

        def take(blk, block):
            U, W = acc.nuisance_blocks(blk)
            Ui = np.linalg.inv(U)
            starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
            for a, e in zip(starts, np.r_[starts[1:], len(block)]):
                b = int(block[a])
                parts.setdefault(b, []).append((W[a:e], Ui[a:e]))
                self.Va[b] += np.einsum("ckip,ckiq->kpq", blk.Ba[a:e], blk.Ba[a:e])
                if L.pg:
                    self.Vg[b] += np.einsum("cgip,cgiq->gpq", blk.Bg[a:e], blk.Bg[a:e])

        order = np.argsort(seg_id, kind="stable")  # blocks as runs of samples
        for a in range(0, data.n, chunk):
            rows = order[a:a + chunk]
            take(dynamic_blocks(st.prm, st.x[rows], data, rows, full=full), seg_id[rows])
        if n_poses:
            take(pose_blocks(st.prm, st.g, data), n_seg + np.arange(n_poses))
        # per block: W stacked (rows × P) for one BLAS product each, U⁻¹ (c, m, m)
        self.blocks = []
        for b, lst in sorted(parts.items()):
            W = np.concatenate([w for w, _ in lst])
            self.blocks.append((b, W.reshape(-1, L.size), np.concatenate([u for _, u in lst])))

    def matvec(self, X):
        """``S_b x_b`` for every block b at once: X (n_blocks, P) → (n_blocks, P)."""
        L = self.layout
        ka = L.K * L.pa
        out = np.zeros_like(X)
        out[:, :ka] = np.einsum("bkpq,bkq->bkp", self.Va,
                                X[:, :ka].reshape(-1, L.K, L.pa)).reshape(len(X), -1)
        if L.pg:
            out[:, ka:] = np.einsum("bgpq,bgq->bgp", self.Vg,
                                    X[:, ka:].reshape(-1, L.G, L.pg)).reshape(len(X), -1)
        for b, W, Ui in self.blocks:
            m = Ui.shape[-1]
            t = (W @ X[b]).reshape(-1, m)
            u = np.einsum("nmk,nk->nm", Ui, t).reshape(-1)
            out[b] -= u @ W
        return out


def cluster_covariance(cov_white, scores, block_S=None, *, power=1.0, rtol=1e-10):
    """Sandwich covariance over score blocks, leverage-corrected.

    Parameters
    ----------
    cov_white : ndarray, shape (P, P)
        ``C``, the inverse reduced information under the gauge (zero on the
        fixed entries), in the units of θ squared.
    scores : ndarray, shape (B, P)
        Reduced score of every block at the optimum (whitened units).
    block_S : ndarray, shape (B, P, P), or BlockInformations, optional
        Each block's reduced information (:func:`block_informations`, or
        the operator :class:`BlockInformations`; CR3 only).
        Without it: the plain sandwich ``C (Σ ĝ ĝᵀ) C``.
    power : float
        ``1``: CR3, the linearised delete-one-block jackknife (the default
        of :func:`imuarray.calibration.calibrate`); ``0.5``: CR2
        (Bell–McCaffrey); ``0``: no correction.
    rtol : float
        Directions of ``C`` below ``rtol`` × its largest eigenvalue are
        treated as the gauge's null space.

    Returns
    -------
    cov : ndarray, shape (P, P)
    max_leverage : float
        The largest eigenvalue of any ``M_b`` (NaN without ``block_S``); at
        1 a block alone determines a direction (its score is zero there),
        and the factor is capped at ``1e9 ** power``.
    """
    if block_S is None or power == 0:
        meat = scores.T @ scores
        return cov_white @ meat @ cov_white, float("nan")
    lam, V = np.linalg.eigh(0.5 * (cov_white + cov_white.T))
    keep = lam > rtol * lam.max()
    L = V[:, keep] * np.sqrt(lam[keep])  # C = L Lᵀ
    z = scores @ L  # (B, r): z_b = Lᵀ ĝ_b
    if power == 1.0:
        zc, worst = _jackknife_solve(L, block_S, z)
    elif not isinstance(block_S, np.ndarray):
        raise ValueError("power other than 1 needs the per-block informations as an array")
    else:
        zc = np.empty_like(z)
        worst = 0.0
        for b in range(len(z)):
            mu, Q = np.linalg.eigh(L.T @ block_S[b] @ L)
            mu = np.clip(mu, 0.0, None)
            worst = max(worst, float(mu.max()))
            f = (1.0 - np.minimum(mu, 1.0 - 1e-9)) ** (-power)
            zc[b] = Q @ (f * (Q.T @ z[b]))
    return L @ (zc.T @ zc) @ L.T, worst


def _jackknife_solve(L, block_S, z, *, tol=1e-9, max_iter=1000):
    """``(I − M_b)⁻¹ z_b`` for every block at once by conjugate gradients,
    ``M_b = Lᵀ S_b L`` applied as three matrix–vector products (never
    formed: r³ work per block for the product against r² per iteration).
    ``I − M_b`` has its eigenvalues in (0, 1]; a direction a block alone
    determines (μ = 1) carries no score and is damped by 1e-9. Returns the
    solutions (B, r) and a lower bound on the largest leverage (from the
    Rayleigh quotients of the iterates)."""
    if isinstance(block_S, np.ndarray):
        def S_x(X):
            return np.einsum("bij,bj->bi", block_S, X)
    else:
        S_x = block_S.matvec

    def apply(Pd):
        return (1.0 + 1e-9) * Pd - S_x(Pd @ L.T) @ L

    Y = np.zeros_like(z)
    R = z.copy()
    Pd = R.copy()
    rs = np.einsum("bi,bi->b", R, R)
    stop = (tol ** 2) * np.maximum(rs, 1e-300)
    worst = 0.0
    for _ in range(max_iter):
        active = rs > stop
        if not active.any():
            break
        AP = apply(Pd)
        pAp = np.einsum("bi,bi->b", Pd, AP)
        pp = np.einsum("bi,bi->b", Pd, Pd)
        with np.errstate(invalid="ignore", divide="ignore"):
            worst = max(worst, float(np.nanmax(np.where(active, 1.0 - pAp / pp, 0.0))))
            alpha = np.where(active, rs / pAp, 0.0)
        Y += alpha[:, None] * Pd
        R -= alpha[:, None] * AP
        rs_new = np.einsum("bi,bi->b", R, R)
        with np.errstate(invalid="ignore", divide="ignore"):
            beta = np.where(active, rs_new / rs, 0.0)
        Pd = R + beta[:, None] * Pd
        rs = rs_new
    return Y, worst


def sandwich_covariance(data, st, layout, acc, cov_white, seg_id, n_seg, *, full,
                        correct=None):
    """The covariance :func:`imuarray.calibration.calibrate` reports with
    ``covariance="sandwich"``, and how it was obtained.

    Rule: the blocks' scores are leverage-corrected (CR3, see the module
    docstring) when the operator of the per-block informations fits in
    memory, ``9 × n_dynamic × P ≤`` :data:`MAX_DOUBLES` (P sensor
    parameters); otherwise the plain sandwich is reported and says so.
    ``correct``: force (True) or skip (False) the correction.

    Returns
    -------
    cov : ndarray, shape (P, P)
    note : str
        How it was obtained, for ``Calibration.sigma``.
    plain : ndarray, shape (P, P)
        The plain (uncorrected) sandwich.
    """
    plain, _ = cluster_covariance(cov_white, acc.scores)
    size = 9 * data.n * layout.size
    if correct is None:
        correct = size <= MAX_DOUBLES
    if not correct:
        return plain, (f"not leverage-corrected: its operator, 9 × {data.n} samples × "
                       f"{layout.size} parameters = {size:.3g} doubles, exceeds the budget of "
                       f"{MAX_DOUBLES:.3g} (the plain sum is biased low when the blocks are "
                       "few against the parameters)"), plain
    blocks = BlockInformations(data, st, layout, seg_id, n_seg, full=full)
    cov, lev = cluster_covariance(cov_white, acc.scores, blocks, power=1.0)
    return cov, (f"each block's score leverage-corrected (CR3, the linearised "
                 f"delete-one-block jackknife; largest leverage ≥ {lev:.2f})"), plain
