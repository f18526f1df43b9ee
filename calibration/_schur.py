"""Generic Schur-complement accumulation of the reduced normal equations:
the nuisance blocks (one per sample or pose) eliminated chunk by chunk from
whitened residuals and Jacobians (:class:`.problem.Blocks`). The structured
accumulators (:mod:`._structured_positions`, :mod:`._structured_full`) give
the same result faster and hand it back as an :class:`Accumulator` too; this
one is their test oracle and accumulates the static poses.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Accumulator"]


class Accumulator:
    """Reduced normal equations of the sensor parameters, accumulated over
    chunks of nuisance blocks: ``S = Σ (BᵀB − BᵀA (AᵀA)⁻¹ AᵀB)`` and
    ``rhs = Σ (Bᵀe − BᵀA (AᵀA)⁻¹ Aᵀe)``. The full Jacobian is never formed:
    per chunk, ``W = AᵀB`` (c, m, P) comes from per-triad products, and the
    Schur term is one GEMM over the stacked chunk."""

    def __init__(self, layout, *, n_score_blocks=0):
        self.layout = layout
        P = layout.size
        self.S = np.zeros((P, P))
        self.rhs = np.zeros(P)
        self.cost = 0.0
        self.scores = np.zeros((n_score_blocks, P)) if n_score_blocks else None
        self.triad_cost = None  # (K,), (G,) cost per triad, where known
        self.kept = None  # what a back-substitution at this point may reuse

    @classmethod
    def finished(cls, layout, S, rhs, cost_a, cost_g, scores, kept):
        """A completed accumulation from a structured pass: ``S`` is made
        exactly symmetric, the cost is the sum of the per-triad costs."""
        acc = cls.__new__(cls)
        acc.layout, acc.S, acc.rhs, acc.scores = layout, 0.5 * (S + S.T), rhs, scores
        acc.cost = float(cost_a.sum() + cost_g.sum())
        acc.triad_cost = (cost_a, cost_g)
        acc.kept = kept
        return acc

    def _W(self, blk):
        L = self.layout
        c, K = blk.Aa.shape[:2]
        m = blk.Aa.shape[-1]
        AaT = np.swapaxes(blk.Aa, -1, -2)  # (c, K, m, 3)
        Wa = (AaT @ blk.Ba).transpose(0, 2, 1, 3).reshape(c, m, K * L.pa)
        ga = (blk.Ba * blk.ea[..., None]).sum(axis=2).reshape(c, K * L.pa)
        if L.pg:
            G = blk.Ag.shape[1]
            AgT = np.swapaxes(blk.Ag, -1, -2)
            Wg = (AgT @ blk.Bg).transpose(0, 2, 1, 3).reshape(c, m, G * L.pg)
            gg = (blk.Bg * blk.eg[..., None]).sum(axis=2).reshape(c, G * L.pg)
            return np.concatenate([Wa, Wg], axis=2), np.concatenate([ga, gg], axis=1)
        return Wa, ga

    def _U(self, blk):
        c = blk.Aa.shape[0]
        m = blk.Aa.shape[-1]
        A = np.concatenate([blk.Aa.reshape(c, -1, m), blk.Ag.reshape(c, -1, m)], axis=1)
        e = np.concatenate([blk.ea.reshape(c, -1), blk.eg.reshape(c, -1)], axis=1)
        AT = np.swapaxes(A, -1, -2)
        return AT @ A, (AT @ e[..., None])[..., 0]

    def nuisance_blocks(self, blk):
        """Per block of a chunk: the nuisance information ``U = AᵀA``
        (c, m, m) and the coupling ``W = AᵀB`` (c, m, P)."""
        return self._U(blk)[0], self._W(blk)[0]

    def add(self, blk, score_block=None):
        """Add a chunk; ``score_block`` (c,) int assigns each block's reduced
        score to a time segment (for the sandwich covariance)."""
        L = self.layout
        U, gx = self._U(blk)
        W, gth = self._W(blk)
        c, m, P = W.shape
        Y = np.linalg.solve(U, np.concatenate([W, gx[..., None]], axis=2))  # U⁻¹[W | gx]
        Wf = W.reshape(c * m, P)
        # contiguous, or numpy's matmul falls back from BLAS to a slow loop
        Yf = np.ascontiguousarray(Y[..., :P]).reshape(c * m, P)
        self.S -= Wf.T @ Yf
        red = gth - (W.transpose(0, 2, 1) @ Y[..., P:])[..., 0]  # per-block reduced score
        self.rhs += red.sum(axis=0)
        # block-diagonal BᵀB, per triad
        K = blk.Ba.shape[1]
        Ba = blk.Ba.reshape(c, K, 3, L.pa)
        Va = np.einsum("ckip,ckiq->kpq", Ba, Ba)
        for k in range(K):
            sl = slice(k * L.pa, (k + 1) * L.pa)
            self.S[sl, sl] += Va[k]
        if L.pg:
            G = blk.Bg.shape[1]
            Vg = np.einsum("cgip,cgiq->gpq", blk.Bg, blk.Bg)
            base = K * L.pa
            for j in range(G):
                sl = slice(base + j * L.pg, base + (j + 1) * L.pg)
                self.S[sl, sl] += Vg[j]
        self.cost += blk.cost()
        if self.scores is not None and score_block is not None:
            np.add.at(self.scores, score_block, red)
        return U, W, gx

    def finish(self):
        self.S = 0.5 * (self.S + self.S.T)
        return self
