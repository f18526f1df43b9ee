"""The positions model's reduced normal equations, accumulated with the
structure of its Jacobians (exact: the same S, rhs, cost and reduced scores
as the generic :class:`._schur.Accumulator` on :func:`.problem.dynamic_blocks`).
"""

from __future__ import annotations

import numpy as np

from imuarray.calibration._chunks import CHUNK, map_chunks, sum_chunks, sum_segments
from imuarray.calibration._motion_blocks import pattern_information, sd_inverse, solve_motion_blocks
from imuarray.calibration._schur import Accumulator
from imuarray.fusion.model import accel_jacobian_position, accel_physical

__all__ = ["StructuredPositions"]

# --------------------------------------------------------------------------
# The positions model, structured: W_i = Z_i Π_i
#
# With identity intrinsics, triad k's motion Jacobian is affine in its
# position, J_ik = Σ_α ρ_kα J_α(ω_i) with ρ_k = [1, r_k], and its position
# Jacobian is Ā_i = [ω_i]x² + [ω̇_i]x for every triad. So the coupling block
# W_i = A_iᵀ B_i = Z_i Π_i, with Z_i = [J_αᵀ Ā_i]_α (9 × 12) per sample and
# Π_i = (ρᵀ diag(v_i/σ²)) ⊗ I₃ (12 × 3K) fixed for every sample that has the
# same valid triads. The Schur term Σ_i W_iᵀ U_i⁻¹ W_i is then
# Σ_p Π_pᵀ (Σ_{i∈p} Z_iᵀ U_i⁻¹ Z_i) Π_p: a 12 × 12 accumulation per sample
# instead of a 3K × 3K one — 64 times less work on a 32-IMU board.
# --------------------------------------------------------------------------


class StructuredPositions:
    """Reduced normal equations of the positions model, accumulated with
    the W = Z Π structure; the same S, rhs, cost and reduced scores as
    :class:`Accumulator` on :func:`dynamic_blocks` (tested).

    Each sample's 9 × 9 information U is solved through its s/ω̇ block,
    which is the same for every sample of a mask pattern (the Jacobian
    columns of s and ω̇, ``I`` and ``−[r_k]x``, do not depend on the
    motion): one 6 × 6 inverse per pattern, then a 3 × 3 Schur complement
    on ω per sample, inverted in closed form (its gyroscope term keeps it
    well conditioned). That is 8 times cheaper than LAPACK's batched 9 × 9
    solve, whose cost per matrix is mostly call overhead.
    """

    def __init__(self, data, layout):
        from imuarray.fusion._batched import mask_patterns

        self.data, self.layout = data, layout
        if data.accel_axis_valid is not None and not np.array_equal(
                data.accel_axis_valid, np.broadcast_to(data.accel_valid[..., None],
                                                       data.accel_axis_valid.shape)):
            raise ValueError("the positions model takes accelerometer masks per triad: give "
                             "accel_axis_valid=None (a partly valid triad is then left out "
                             "whole) or use the full model")
        if getattr(data, "accel_weight", None) is not None \
                or getattr(data, "gyro_weight", None) is not None:
            raise ValueError("per-sample weights are implemented for the full model only: "
                             "give accel_weight=gyro_weight=None or use model='full'")
        self.patterns, self.pattern_of = mask_patterns(data.accel_valid)
        self.wk2 = 1.0 / data.accel_std ** 2
        self.gw2 = 1.0 / data.gyro_std ** 2
        # masked readings may hold anything (NaN): zero them per chunk,
        # unless every reading is valid
        self._accel_all_valid = bool(data.accel_valid.all())
        self._gyro_all_valid = bool(data.gyro_valid.all())
        # The four Jacobian bases J_α of jacobian_basis are affine in ω:
        # Ĵ(ω) = Σ_i ω̃_i L_i with ω̃ = [1, ω] (from the model at four probe
        # rates). So U = Ĵᵀ Mom Ĵ is a quadratic form in ω̃ and
        # Z = [J_αᵀ Ā]_α bilinear in ω̃ and Ā: per sample, one row of one
        # GEMM each, with the constant maps below.
        from imuarray.fusion.motion_information import jacobian_basis

        J = jacobian_basis(np.concatenate([np.zeros((1, 3)), np.eye(3)])).reshape(4, 12, 9)
        self._L = np.concatenate([J[:1], J[1:] - J[:1]])  # (4, 12, 9)
        self._Lcat = self._L.transpose(1, 0, 2).reshape(12, 36)  # Qe → Σ ω̃_i L_iᵀ Qe
        # Ĵ with its entries ordered (m, α, a): Z = Ĵ' Ā, one 36 × 3 by 3 × 3
        # product per sample
        self._Lz = self._L.reshape(4, 4, 3, 9).transpose(0, 3, 1, 2).reshape(4, 108)

    def _rho(self, prm):
        return np.concatenate([np.ones((self.layout.K, 1)), prm.r], axis=1)  # (K, 4)

    def _Pi(self, prm, p):
        R = (self._rho(prm) * (self.patterns[p] * self.wk2)[:, None]).T  # (4, K)
        return np.kron(R, np.eye(3))  # (12, 3K)

    def _U_map(self, prm):
        """U = Ĵᵀ Mom Ĵ as a map of ω̃ ⊗ ω̃ per mask pattern, (n_p, 16, 81)
        (the gyroscopes' term added per sample)."""
        rho = self._rho(prm)
        per_triad = np.einsum("ka,kb,ij->kaibj", rho, rho, np.eye(3)).reshape(len(rho), 144)
        Mom = ((self.patterns * self.wk2) @ per_triad).reshape(-1, 12, 12)
        return np.einsum("ixm,pxy,jyn->pijmn", self._L, Mom, self._L).reshape(-1, 16, 81)

    def _chunk(self, prm, x, rows, Umap):
        """Per-sample pieces of a chunk: U (c,9,9), gx (c,9), Z (c,9,12),
        Ā (c,3,3), the position gradient per sample (c, K, 3), the accel
        weights per axis (c, K, 3) or (K, 3), and the cost per accelerometer
        (K,) and gyroscope triad (G,). ``Umap``: :meth:`_U_map`."""
        d = self.data
        K = self.layout.K
        w, dw = x[:, 3:6], x[:, 6:9]
        c = x.shape[0]
        Abar = accel_jacobian_position(w, dw)  # (c, 3, 3)
        ya, yg = d.accel[rows], d.gyro[rows]
        # weights per axis; masked readings (which may hold anything) zeroed
        if self._accel_all_valid:
            aw3 = np.repeat(self.wk2[:, None], 3, axis=1)  # (K, 3) for every sample
        else:
            v = d.accel_valid[rows]
            ya = np.where(v[..., None], ya, 0.0)
            aw3 = np.repeat((v * self.wk2)[..., None], 3, axis=2)  # (c, K, 3)
        gv = d.gyro_axes(rows)  # (c, G, 3)
        gw = gv * self.gw2[None, :, None]  # gyroscope weights per axis
        if not self._gyro_all_valid:
            yg = np.where(gv, yg, 0.0)
        rho = self._rho(prm)
        # Eq. 1, u_k = s + Ā r_k (accel_physical), as one product with ρ_k = [1, r_k]
        u = rho[None] @ np.concatenate([x[:, None, 0:3], np.swapaxes(Abar, 1, 2)], axis=1)
        E = ya - u  # (c, K, 3)
        awE = E * aw3
        Eg = yg - w[:, None]  # (c, G, 3)
        gwE = Eg * gw
        ones = np.ones(c)
        cost = ((ones @ (awE * E).reshape(c, -1)).reshape(K, 3).sum(axis=1),
                (ones @ (gwE * Eg).reshape(c, -1)).reshape(-1, 3).sum(axis=1))
        wt = np.concatenate([np.ones((c, 1)), w], axis=1)  # ω̃ = [1, ω]
        U = pattern_information(wt, Umap, self.pattern_of[rows])
        U[:, [30, 40, 50]] += gw.sum(axis=1)  # gyroscopes: diag(Σ_j w_j) on ω
        U = U.reshape(c, 9, 9)
        Qe = rho.T[None] @ awE  # (c, 4, 3): Σ_k aw ρ_kα E_k
        gx = (wt[:, None, :] @ (Qe.reshape(c, 12) @ self._Lcat).reshape(c, 4, 9))[:, 0]  # Ĵᵀ Qe
        gx[:, 3:6] += np.ones(gwE.shape[1]) @ gwE
        # Z[:, m, (α, b)] = Σ_a J_α[a, m] Ā[a, b]
        Z = ((wt @ self._Lz).reshape(c, 36, 3) @ Abar).reshape(c, 9, 12)
        gth = awE @ Abar  # (c, K, 3): Āᵀ (aw E) per triad, as rows
        return U, gx, Z, Abar, gth, aw3, cost

    def _pass(self, prm, x, rows, Cinv, Umap, rho, keep, segment):
        """One chunk of :meth:`accumulate`: its partial sums (the reduced
        scores summed per ``segment`` of the chunk's samples, if given)."""
        U, gx, Z, Abar, gth, aw3, cost = self._chunk(prm, x[rows], rows, Umap)
        pat = self.pattern_of[rows]
        Ci = Cinv[0] if len(Cinv) == 1 else Cinv[pat]
        Y = solve_motion_blocks(U, np.concatenate([Z, gx[..., None]], axis=2), Ci)  # U⁻¹[Z | gx]
        YZ = np.ascontiguousarray(Y[..., :12])
        ZtYg = (np.swapaxes(Z, 1, 2) @ Y[..., 12:])[..., 0]  # (c, 12)
        M, h = {}, {}
        for p in (np.unique(pat) if len(Cinv) > 1 else (0,)):
            sel = np.flatnonzero(pat == p) if len(Cinv) > 1 else slice(None)
            Zs, Ys = Z[sel], YZ[sel]
            M[p] = Zs.reshape(-1, 12).T @ Ys.reshape(-1, 12)
            h[p] = ZtYg[sel].sum(axis=0)
        AtA = (np.swapaxes(Abar, 1, 2) @ Abar).reshape(-1, 9)
        aw = aw3[..., 0]  # (c, K) or (K,)
        V = aw.T @ AtA if aw.ndim == 2 else aw[:, None] * AtA.sum(axis=0)[None]
        red = None
        if segment is not None:
            red = (gth - aw3 * (rho[None] @ ZtYg.reshape(-1, 4, 3))).reshape(len(gth), -1)
            red = sum_segments(segment, red)
        return dict(M=M, h=h, V=V, g=gth.sum(axis=0), cost=cost, red=red,
                    Y=Y if keep else None)

    def accumulate(self, prm, x, *, score_segment=None, n_segments=0, chunk=CHUNK,
                   workers=None, keep=False):
        """The reduced normal equations at ``(prm, x)``, an
        :class:`Accumulator` with S, rhs, cost (and the reduced scores per
        segment), and ``triad_cost``: the cost per accelerometer (K,) and
        gyroscope triad (G,). ``workers`` threads take the chunks of
        ``chunk`` samples (default :func:`default_workers`); the partial
        sums are added in chunk order, so the result does not depend on the
        thread count. With ``keep``, U⁻¹[Z | gx] per sample (12 + 1
        numbers × 9 per sample) stays on the result (``kept``) for
        :meth:`step` at the same point, which then costs no second pass of
        Jacobians and solves."""
        L, d = self.layout, self.data
        K, P = L.K, L.size
        scores = np.zeros((n_segments, P)) if score_segment is not None else None
        rho = self._rho(prm)
        Umap = self._U_map(prm)
        Cinv = sd_inverse(Umap)

        def one(rows):
            seg = None if score_segment is None else score_segment[rows]
            return self._pass(prm, x, rows, Cinv, Umap, rho, keep, seg)

        tot, Ys = sum_chunks(map_chunks(one, d.n, chunk, workers), scores)
        M, h = tot["M"], tot["h"]
        V, g_theta, (cost_a, cost_g) = tot["V"], tot["g"], tot["cost"]
        S = np.zeros((P, P))
        for k in range(K):
            S[3 * k:3 * k + 3, 3 * k:3 * k + 3] = V[k].reshape(3, 3)
        rhs = g_theta.reshape(-1).copy()
        for p in M:
            Pi = self._Pi(prm, p)
            S -= Pi.T @ (0.5 * (M[p] + M[p].T)) @ Pi
            rhs -= Pi.T @ h[p]
        return Accumulator.finished(L, S, rhs, cost_a, cost_g, scores,
                                    (prm, x, chunk, Ys) if keep else None)

    def step(self, prm, x, delta, prm_new, *, kept=None, chunk=CHUNK, with_cost=True):
        """Back-substitute the motion for the position step ``delta`` and
        return (x_new, cost at (prm_new, x_new)); the cost is NaN without
        ``with_cost``. ``kept``: an accumulation's ``kept`` at ``(prm, x)``
        (its solves are reused)."""
        d = self.data
        x_new = np.empty_like(x)
        cost = 0.0 if with_cost else np.nan
        Pd = np.stack([self._Pi(prm, p) @ delta for p in range(len(self.patterns))])  # (n_p, 12)
        Ys = None
        if kept is not None and kept[0] is prm and kept[1] is x and kept[3]:
            chunk, Ys = kept[2], kept[3]
        Umap = self._U_map(prm) if Ys is None else None
        Cinv = sd_inverse(Umap) if Ys is None else None
        for i, a in enumerate(range(0, d.n, chunk)):
            rows = slice(a, min(a + chunk, d.n))
            PdI = Pd[self.pattern_of[rows]]  # (c, 12)
            if Ys is not None:  # δx = U⁻¹gx − U⁻¹Z (Π δθ)
                Y = Ys[i]
                dx = Y[..., 12] - (Y[..., :12] @ PdI[..., None])[..., 0]
            else:
                U, gx, Z, *_ = self._chunk(prm, x[rows], rows, Umap)
                rhs = gx - (Z @ PdI[..., None])[..., 0]
                Ci = Cinv[0] if len(Cinv) == 1 else Cinv[self.pattern_of[rows]]
                dx = solve_motion_blocks(U, rhs[..., None], Ci)[..., 0]
            x_new[rows] = x[rows] + dx
            if with_cost:
                cost += self._cost(prm_new, x_new[rows], rows)
        return x_new, cost

    def _cost(self, prm, x, rows):
        d = self.data
        v = d.accel_valid[rows]
        gv = d.gyro_axes(rows)
        u = accel_physical(x[:, 0:3], x[:, 3:6], x[:, 6:9], prm.r)
        E = np.where(v[..., None], d.accel[rows] - u, 0.0)
        Eg = np.where(gv, d.gyro[rows] - x[:, None, 3:6], 0.0)
        return float(((v * self.wk2)[..., None] * E * E).sum()
                     + ((gv * self.gw2[None, :, None]) * Eg * Eg).sum())
