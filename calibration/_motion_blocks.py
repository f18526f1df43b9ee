"""The per-sample 9 × 9 information of the motion ``[s, ω, ω̇]`` and its
solve, shared by both structured accumulators.

The accelerometers' information of a sample is a quadratic form in
ω̃ = [1, ω], fixed per mask pattern (which triads are valid); its s/ω̇
block does not depend on the motion, so it is inverted once per pattern and
each sample needs only a 3 × 3 Schur complement on ω.
"""

from __future__ import annotations

import numpy as np

from imuarray.fusion.motion import _inv3

__all__ = ["SD", "pattern_information", "sd_inverse", "solve_motion_blocks"]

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
    Si = _inv3(U[:, 3:6, 3:6] - Et @ G)  # ω's Schur complement, inverted
    CR = Ci @ R[:, SD]
    Yw = Si @ (R[:, 3:6] - Et @ CR)
    Y = np.empty_like(R)
    Y[:, 3:6] = Yw
    Y[:, SD] = CR - G @ Yw
    return Y
