"""The full model's reduced normal equations of the dynamic samples,
accumulated with the structure of its Jacobians (exact: the same S, rhs,
cost and reduced scores as the generic :class:`._schur.Accumulator` on
:func:`.problem.dynamic_blocks`), with per-sample weights too: a sample's
accelerometer weight λ_i scales every accelerometer term of its information
and its gradient, its gyroscope weight μ_i the gyroscope terms, so
Ĵ' becomes diag(λ_i I₁₂, μ_i I₃) Ĵ' in W_i and the s/ω̇ block of U_i scales
by λ_i.
"""

from __future__ import annotations

import numpy as np

from imuarray.calibration._chunks import CHUNK, map_chunks, sum_chunks
from imuarray.calibration._motion_blocks import pattern_information, sd_inverse, solve_motion_blocks
from imuarray.calibration._schur import Accumulator
from imuarray.calibration.problem import dynamic_residuals
from imuarray.fusion.model import accel_jacobian_position

__all__ = ["StructuredFull"]

# --------------------------------------------------------------------------
# The full model, structured and exact: W_i = Z_i Π with Z_i = Ĵ'_iᵀ ⊗ v_iᵀ
#
# Per sample everything is linear in one 16-vector v = [s, Ā e_1, Ā e_2,
# Ā e_3, ω, 1]: triad k's reading Jacobian for its 15 parameters is
# B_ik = Σ_l v_l G_k[l] (G_k fixed by T_k, r_k), the gyroscopes' too. The
# motion Jacobians are A_ik = T_k Σ_α ρ_kα J_α(ω) (rows of the four J_α
# stacked as Ĵ, 12 × 9) and, for a gyroscope, T_j P_ω (P_ω picks ω). With
# Ĵ' = [Ĵ; P_ω] (15 × 9), every coupling block is A_ikᵀ B_ik = Ĵ'ᵀ (I ⊗ vᵀ) Π_k,
# so the Schur term Σ_i W_iᵀ U_i⁻¹ W_i is Πᵀ (Σ_i R_i ⊗ v_i v_iᵀ) Π with
# R_i = Ĵ' U_i⁻¹ Ĵ'ᵀ (15 × 15): a 120 × 136 accumulation of unique products
# per sample instead of 9 × P² (P = 864 on a 32-IMU board). U_i = Ĵᵀ Mom Ĵ
# + P_ωᵀ (Σ_j T_jᵀT_j) P_ω is, as for the positions model, a quadratic form
# in [1, ω] with Mom = Σ_k w_k ρ_kρ_kᵀ ⊗ T_kᵀT_k per mask pattern. Nothing
# is neglected: the gains enter Π, Mom and the gradients exactly.
# --------------------------------------------------------------------------

_NV, _NR = 16, 15  # v = [s, Ā e_1, Ā e_2, Ā e_3, ω, 1]; Ĵ' rows: 12 of Ĵ, 3 of P_ω
_IU_R = np.triu_indices(_NR)
_IU_V = np.triu_indices(_NV)


_IU = {_NR: _IU_R, _NV: _IU_V}


def _unpack_sym(flat, n):
    """Symmetric (n, n) matrices from their upper triangles (..., n(n+1)/2)."""
    iu = _IU[n] if n in _IU else np.triu_indices(n)
    out = np.zeros(flat.shape[:-1] + (n, n))
    out[..., iu[0], iu[1]] = flat
    out[..., iu[1], iu[0]] = flat
    return out


def _segment_sums(segment, v, ea, eg, y, cid, n_combos):
    """Per segment of a chunk: Σ vᵀ ea, Σ vᵀ eg (as (m, 16·3K), (m, 16·3G))
    and Σ y ⊗ v per mask combination (m, n_combos, 15·16); small products
    per run of equal segments (time segments are runs)."""
    starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
    ids = segment[starts]
    if np.unique(ids).size != ids.size:  # not runs: make them
        order = np.argsort(segment, kind="stable")
        return _segment_sums(segment[order], v[order], ea[order], eg[order], y[order],
                             cid[order], n_combos)
    ends = np.r_[starts[1:], len(segment)]
    m = len(starts)
    sa = np.empty((m, v.shape[1], ea.shape[1]))
    sg = np.empty((m, v.shape[1], eg.shape[1]))
    sh = np.zeros((m, n_combos, y.shape[1], v.shape[1]))
    for i, (a, b) in enumerate(zip(starts, ends)):
        vt = v[a:b].T
        sa[i] = vt @ ea[a:b]
        sg[i] = vt @ eg[a:b]
        if n_combos == 1:
            sh[i, 0] = y[a:b].T @ v[a:b]
    if n_combos > 1:
        yv = (y[:, :, None] * v[:, None, :]).reshape(len(y), -1)
        for p in np.unique(cid):
            sh[:, p] = np.add.reduceat(np.where((cid == p)[:, None], yv, 0.0), starts,
                                       axis=0).reshape(m, *sh.shape[2:])
    return ids, sa.reshape(m, -1), sg.reshape(m, -1), sh.reshape(m, n_combos, -1)

def _patterns(triad_valid, axis_valid):
    """Mask patterns of the samples: ``(patterns, pattern_of, patterns3)``,
    per triad (patterns (p, T)) without axis masks, per axis (patterns
    (p, 3T)) with them; ``patterns3`` (p, T, 3) bool either way."""
    from imuarray.fusion._batched import mask_patterns

    if axis_valid is None:
        pat, of = mask_patterns(triad_valid)
        return pat, of, np.repeat(pat[..., None], 3, axis=2)
    n, T, _ = axis_valid.shape
    pat, of = mask_patterns(axis_valid.reshape(n, 3 * T))
    return pat, of, pat.reshape(-1, T, 3)


class StructuredFull:
    """Reduced normal equations of the full model's dynamic samples, exact
    (the same S, rhs, cost and reduced scores as :class:`._schur.Accumulator` on
    :func:`.problem.dynamic_blocks`, tested), accumulated with the W = Z Π structure
    above. Poses are added exactly by the caller (:class:`Accumulator` on
    :func:`pose_blocks`). Interface as :class:`StructuredPositions`."""

    def __init__(self, data, layout):
        from imuarray.fusion.motion_information import jacobian_basis

        self.data, self.layout = data, layout
        # mask patterns per triad, or per axis where the data have axis masks:
        # ``*patterns3`` (n_p, K, 3) says which axes of each triad a pattern fits
        self.patterns, self.pattern_of, self.patterns3 = _patterns(data.accel_valid,
                                                                   data.accel_axis_valid)
        self.gpatterns, self.gpattern_of, self.gpatterns3 = _patterns(data.gyro_valid,
                                                                      data.gyro_axis_valid)
        self._axis_a = data.accel_axis_valid is not None
        self._axis_g = data.gyro_axis_valid is not None
        combo = self.pattern_of * len(self.gpatterns) + self.gpattern_of
        self.combos, self.combo_of = np.unique(combo, return_inverse=True)
        self.combo_of = self.combo_of.reshape(-1)
        self.wk2 = 1.0 / data.accel_std ** 2
        self.gw2 = 1.0 / data.gyro_std ** 2
        self._accel_all_valid = bool(data.accel_valid.all())
        self._gyro_all_valid = bool(data.gyro_valid.all())
        self._weighted = data.accel_weight is not None or data.gyro_weight is not None
        J = jacobian_basis(np.concatenate([np.zeros((1, 3)), np.eye(3)])).reshape(4, 12, 9)
        self._L = np.concatenate([J[:1], J[1:] - J[:1]])  # Ĵ(ω) = Σ_t ω̃_t L_t, ω̃ = [1, ω]
        self._Lflat = self._L.reshape(4, 108)
        # gyroscope reading Jacobian in v: G_g[l, i, p] (T row-major, then bias)
        Gg = np.zeros((_NV, 3, 12))
        for i in range(3):
            for b in range(3):
                Gg[12 + b, i, 3 * i + b] = 1.0
            Gg[15, i, 9 + i] = 1.0
        self._Gg = Gg

    # ---- per-parameter constants ------------------------------------------
    def _Ga(self, prm):
        """Accelerometer reading Jacobians in v: G_k[l, i, p], (K, 16, 3, 15)
        for p = [r (3), T row-major (9), b (3)]."""
        K = self.layout.K
        rho = np.concatenate([np.ones((K, 1)), prm.r], axis=1)
        G = np.zeros((K, _NV, 3, 15))
        for d in range(3):  # position: T_k Ā e_d = T_k v[3(d+1):3(d+2)]
            G[:, 3 * (d + 1):3 * (d + 2), :, d] = np.swapaxes(prm.Ta, 1, 2)
        for i in range(3):  # gain row i: u_k = Σ_β ρ_kβ v[3β:3β+3]
            for beta in range(4):
                for b in range(3):
                    G[:, 3 * beta + b, i, 3 + 3 * i + b] = rho[:, beta]
            G[:, 15, i, 12 + i] = 1.0
        return G

    def _prep(self, prm):
        """Everything of a pass that depends on the parameters only; the
        last one kept for the next call at the same ``prm`` (a solver
        iteration's back-substitution from the point it accumulated at)."""
        kept = getattr(self, "_kept_prep", None)
        if kept is not None and kept[0] is prm:
            return kept[1]
        pre = self._prep_new(prm)
        self._kept_prep = (prm, pre)
        return pre

    def _prep_new(self, prm):
        L = self.layout
        K, G = L.K, L.G
        rho = np.concatenate([np.ones((K, 1)), prm.r], axis=1)
        Na = np.swapaxes(prm.Ta, 1, 2) @ prm.Ta  # T_kᵀT_k
        Ng = np.swapaxes(prm.Tg, 1, 2) @ prm.Tg
        if self._axis_a:  # Σ_k ρ_kρ_kᵀ ⊗ T_kᵀ D_k T_k, D_k the valid axes' weights
            NaD = np.einsum("pki,kia,kib->pkab", self.patterns3 * self.wk2[None, :, None],
                            prm.Ta, prm.Ta)
            Mom = np.einsum("ka,kb,pkij->paibj", rho, rho, NaD).reshape(-1, 12, 12)
        else:
            aw = self.patterns * self.wk2  # (n_p, K)
            Mom = np.einsum("pk,ka,kb,kij->paibj", aw, rho, rho, Na).reshape(-1, 12, 12)
        Umap = np.einsum("ixm,pxy,jyn->pijmn", self._L, Mom, self._L).reshape(-1, 16, 81)
        Cinv = sd_inverse(Umap)
        Ga = self._Ga(prm)
        # Π per combination of accel and gyro pattern: (n_c, 240, P)
        # (4, 3, 16, K, 15): ρ_kα (T_kᵀ G_k[l])[a, p]
        n_g = len(self.gpatterns)
        # the operators of the last parameters are not used again once new
        # ones are made: their buffer is reused (its blocks off the
        # accelerometer and gyroscope diagonals stay zero), which spares the
        # kernel a fresh zeroed allocation of n_c × 240 × P doubles (28 MB on
        # a MIMU4444 run: 67 combinations) at every new point of a solve
        Pis = getattr(self, "_pis_buffer", None)
        if Pis is None:
            Pis = self._pis_buffer = np.zeros((len(self.combos), _NR * _NV, L.size))
        if not self._axis_a:
            Pa = np.einsum("kz,kia,klip->zalkp", rho, prm.Ta, Ga).reshape(12 * _NV, K, 15)
        if not self._axis_g:
            Pg = np.einsum("jim,lip->mljp", prm.Tg, self._Gg).reshape(3 * _NV, G, 12)
        for c, combo in enumerate(self.combos):
            pa, pg = combo // n_g, combo % n_g
            if self._axis_a:  # the valid axes' weights inside the sum over axes
                wa3 = self.patterns3[pa] * self.wk2[:, None]
                Pis[c, :12 * _NV, :15 * K] = np.einsum("kz,kia,ki,klip->zalkp", rho, prm.Ta, wa3,
                                                       Ga).reshape(12 * _NV, -1)
            else:
                wa = self.patterns[pa] * self.wk2
                Pis[c, :12 * _NV, :15 * K] = (Pa * wa[None, :, None]).reshape(12 * _NV, -1)
            if self._axis_g:
                wg3 = self.gpatterns3[pg] * self.gw2[:, None]
                Pis[c, 12 * _NV:, 15 * K:] = np.einsum("jim,ji,lip->mljp", prm.Tg, wg3,
                                                       self._Gg).reshape(3 * _NV, -1)
            else:
                wg = self.gpatterns[pg] * self.gw2
                Pis[c, 12 * _NV:, 15 * K:] = (Pg * wg[None, :, None]).reshape(3 * _NV, -1)
        # Φ[(k, i), (β, b)] = ρ_kβ T_k[i, b]: readings T_k u_k = (Φ v[:12])_k, and
        # Φᵀ gathers Σ_k ρ_kα T_kᵀ e_k; the gyroscopes' T_j stacked likewise
        Phi = np.einsum("kz,kib->kizb", rho, prm.Ta).reshape(3 * K, 12)
        # per gyroscope axis: T_j[i]ᵀ T_j[i] (its term of T_jᵀ D_j T_j)
        Ng3 = np.einsum("jia,jib->jiab", prm.Tg, prm.Tg).reshape(3 * G, 9)
        return dict(rho=rho, Ng=Ng.reshape(G, 9), Ng3=Ng3, Umap=Umap, Cinv=Cinv, Ga=Ga, Pis=Pis,
                    Phi=Phi, Phig=prm.Tg.reshape(3 * G, 3), ba=prm.ba.reshape(-1),
                    bg=prm.bg.reshape(-1))

    # ---- per chunk -----------------------------------------------------------
    def _sample_weights(self, rows, c):
        """Per-sample weights of the chunk ``rows``: accelerometer λ (c,) and
        gyroscope μ (c,), or None without weights."""
        if not self._weighted:
            return None, None
        d = self.data
        lam = np.ones(c) if d.accel_weight is None else np.asarray(d.accel_weight[rows], float)
        mu = np.ones(c) if d.gyro_weight is None else np.asarray(d.gyro_weight[rows], float)
        return lam, mu

    def _Ci(self, pre, rows, lam):
        """The inverses of the s/ω̇ blocks of the chunk's U: per pattern, over
        the accelerometer weight λ where there is one."""
        Cinv = pre["Cinv"]
        Ci = Cinv[0] if len(Cinv) == 1 else Cinv[self.pattern_of[rows]]
        return Ci if lam is None else Ci / lam[:, None, None]

    def _chunk(self, prm, x, rows, pre):
        """Per-sample pieces of a chunk: U (c, 9, 9), gx (c, 9), Ĵ'ᵀ (c, 9, 15)
        (weighted: diag(λ, μ) Ĵ' transposed), v (c, 16), the weighted
        residuals (c, K, 3) and (c, G, 3), and the cost per accelerometer (K,)
        and gyroscope triad (G,)."""
        d = self.data
        K = self.layout.K
        s, w, dw = x[:, 0:3], x[:, 3:6], x[:, 6:9]
        c = x.shape[0]
        Abar = accel_jacobian_position(w, dw)  # (c, 3, 3)
        AbT = np.swapaxes(Abar, 1, 2)  # rows: Ā e_d
        v = np.concatenate([s, AbT.reshape(c, 9), w, np.ones((c, 1))], axis=1)
        ya, yg = d.accel[rows], d.gyro[rows]
        if self._accel_all_valid:
            aw3 = np.repeat(self.wk2[:, None], 3, axis=1)  # (K, 3)
        elif self._axis_a:
            av = d.accel_axis_valid[rows]
            ya = np.where(av, ya, 0.0)
            aw3 = av * self.wk2[None, :, None]
        else:
            av = d.accel_valid[rows]
            ya = np.where(av[..., None], ya, 0.0)
            aw3 = np.repeat((av * self.wk2)[..., None], 3, axis=2)
        gv = d.gyro_axes(rows)
        gw = gv * self.gw2[None, :, None]  # (c, G, 3)
        lam, mu = self._sample_weights(rows, c)
        if lam is not None:
            aw3 = aw3 * lam[:, None, None]
            gw = gw * mu[:, None, None]
        if not self._gyro_all_valid:
            yg = np.where(gv, yg, 0.0)
        # readings T_k (s + Ā r_k) + b_k of all triads as one product with v
        Phi, Phig = pre["Phi"], pre["Phig"]
        E = ya - (v[:, :12] @ Phi.T + pre["ba"]).reshape(c, K, 3)
        awE = E * aw3
        Eg = yg - (w @ Phig.T + pre["bg"]).reshape(c, -1, 3)
        gwE = Eg * gw
        ones = np.ones(c)
        cost = ((ones @ (awE * E).reshape(c, -1)).reshape(K, 3).sum(axis=1),
                (ones @ (gwE * Eg).reshape(c, -1)).reshape(-1, 3).sum(axis=1))
        wt = np.concatenate([np.ones((c, 1)), w], axis=1)
        Jh = (wt @ self._Lflat).reshape(c, 12, 9)  # Ĵ
        # gradient of the motion: Ĵᵀ Σ_k ρ_k ⊗ T_kᵀ(w e_k) + Σ_j T_jᵀ(w e_j)
        Qe = (awE.reshape(c, -1) @ Phi).reshape(c, 1, 12)  # Σ_k ρ_kα T_kᵀ(w e_k)
        gx = (Qe @ Jh)[:, 0]
        gx[:, 3:6] += gwE.reshape(c, -1) @ Phig
        # information: quadratic form in ω̃ per pattern, the gyroscopes' T_jᵀT_j on ω
        U = pattern_information(wt, pre["Umap"], self.pattern_of[rows]).reshape(c, 9, 9)
        if lam is not None:
            U = U * lam[:, None, None]
        if self._axis_g:
            U[:, 3:6, 3:6] += (gw.reshape(c, -1) @ pre["Ng3"]).reshape(c, 3, 3)
        else:
            U[:, 3:6, 3:6] += (gw[..., 0] @ pre["Ng"]).reshape(c, 3, 3)
        JpT = np.zeros((c, 9, _NR))
        JpT[:, :, :12] = np.swapaxes(Jh, 1, 2)
        JpT[:, 3:6, 12:15] = np.eye(3)
        if lam is not None:
            JpT[:, :, :12] *= lam[:, None, None]
            JpT[:, :, 12:] *= mu[:, None, None]
        return U, gx, JpT, v, awE, gwE, cost

    def _pass(self, prm, x, rows, pre, keep, segment):
        K, G = self.layout.K, self.layout.G
        U, gx, JpT, v, awE, gwE, cost = self._chunk(prm, x[rows], rows, pre)
        c = U.shape[0]
        lam, mu = self._sample_weights(rows, c)
        Ci = self._Ci(pre, rows, lam)
        Y = solve_motion_blocks(U, np.concatenate([JpT, gx[..., None]], axis=2), Ci)  # (c, 9, 16)
        Jp = np.swapaxes(JpT, 1, 2)
        R = Jp @ Y[..., :_NR]  # Ĵ' U⁻¹ Ĵ'ᵀ (c, 15, 15)
        y = (Jp @ Y[..., _NR:])[..., 0]  # Ĵ' U⁻¹ gx (c, 15)
        Rf = R[:, _IU_R[0], _IU_R[1]]  # (c, 120)
        vv = v[:, _IU_V[0]] * v[:, _IU_V[1]]  # (c, 136)
        cid = self.combo_of[rows]
        ids = np.unique(cid) if len(self.combos) > 1 else (0,)
        X, h, Q, Qg = {}, {}, {}, {}
        for p in ids:
            sel = np.flatnonzero(cid == p) if len(self.combos) > 1 else slice(None)
            X[p] = Rf[sel].T @ vv[sel]
            h[p] = (y[sel].T @ v[sel]).reshape(-1)  # Σ Z_iᵀU_i⁻¹gx_i = Σ y_i ⊗ v_i
            if lam is None:
                Q[p] = vv[sel].sum(axis=0)
            else:  # BᵀB of the accelerometers with λ, of the gyroscopes with μ
                Q[p] = lam[sel] @ vv[sel]
                Qg[p] = mu[sel] @ vv[sel]
        # gradient of the parameters: Σ_i v_i ⊗ (w e_i) per triad
        Ea = v.T @ awE.reshape(c, -1)  # (16, 3K)
        Eg = v.T @ gwE.reshape(c, -1)  # (16, 3G)
        red = None
        if segment is not None:
            # per segment: Σ v ⊗ (w e) per triad, less Πᵀ Σ (U⁻¹-reduced y ⊗ v)
            segs, sa, sg, sh = _segment_sums(segment, v, awE.reshape(c, -1), gwE.reshape(c, -1),
                                             y, cid, len(self.combos))
            ga = np.einsum("slki,klip->skp", sa.reshape(-1, _NV, K, 3), pre["Ga"])
            gg = np.einsum("slji,lip->sjp", sg.reshape(-1, _NV, G, 3), self._Gg)
            red = np.concatenate([ga.reshape(len(segs), -1), gg.reshape(len(segs), -1)], axis=1)
            for p in ids:
                red -= sh[:, p] @ pre["Pis"][p]
            red = (segs, red)
        out = dict(X=X, h=h, Q=Q, Ea=Ea, Eg=Eg, cost=cost, red=red, Y=Y if keep else None)
        if lam is not None:
            out["Qg"] = Qg
        return out

    def accumulate(self, prm, x, *, score_segment=None, n_segments=0, chunk=None,
                   workers=None, keep=False):
        """The reduced normal equations at ``(prm, x)`` (an :class:`Accumulator`
        with S, rhs, cost, the reduced scores per segment if asked, and
        ``triad_cost``); ``workers``, ``keep``: as
        :meth:`StructuredPositions.accumulate`. Reduced scores of samples
        are summed per segment; their segments need not be sorted."""
        L, d = self.layout, self.data
        K, G, P = L.K, L.G, L.size
        chunk = CHUNK if chunk is None else chunk
        pre = self._prep(prm)
        n_g = len(self.gpatterns)
        scores = np.zeros((n_segments, P)) if score_segment is not None else None

        def one(rows):
            seg = None if score_segment is None else score_segment[rows]
            return self._pass(prm, x, rows, pre, keep, seg)

        tot, Ys = sum_chunks(map_chunks(one, d.n, chunk, workers), scores)
        X, h, Q, (cost_a, cost_g) = tot["X"], tot["h"], tot["Q"], tot["cost"]
        Ga = pre["Ga"]
        # BᵀB per triad: Σ_i w v_l v_m G[l]ᵀ G[m]
        # (per axis where the data have axis masks: Σ_i w_ki G[l, i]ᵀ G[m, i])
        Qa = np.zeros((K, 3, _NV, _NV) if self._axis_a else (K, _NV, _NV))
        Qg = np.zeros((G, 3, _NV, _NV) if self._axis_g else (G, _NV, _NV))
        for c, Qc in Q.items():
            combo, Qf = self.combos[c], _unpack_sym(Qc, _NV)
            Qgf = Qf if not self._weighted else _unpack_sym(tot["Qg"][c], _NV)
            if self._axis_a:
                Qa += (self.patterns3[combo // n_g] * self.wk2[:, None])[..., None, None] * Qf
            else:
                Qa += (self.patterns[combo // n_g] * self.wk2)[:, None, None] * Qf
            if self._axis_g:
                Qg += (self.gpatterns3[combo % n_g] * self.gw2[:, None])[..., None, None] * Qgf
            else:
                Qg += (self.gpatterns[combo % n_g] * self.gw2)[:, None, None] * Qgf
        if self._axis_a:
            Va = np.einsum("kilm,klip,kmiq->kpq", Qa, Ga, Ga)
        else:
            Va = np.einsum("klm,klip,kmiq->kpq", Qa, Ga, Ga)
        if self._axis_g:
            Vg = np.einsum("jilm,lip,miq->jpq", Qg, self._Gg, self._Gg)
        else:
            Vg = np.einsum("jlm,lip,miq->jpq", Qg, self._Gg, self._Gg)
        S = np.zeros((P, P))
        for k in range(K):
            S[15 * k:15 * k + 15, 15 * k:15 * k + 15] = Va[k]
        for j in range(G):
            o = 15 * K + 12 * j
            S[o:o + 12, o:o + 12] = Vg[j]
        ga = np.einsum("lki,klip->kp", tot["Ea"].reshape(_NV, K, 3), Ga)
        gg = np.einsum("lji,lip->jp", tot["Eg"].reshape(_NV, G, 3), self._Gg)
        rhs = np.concatenate([ga.reshape(-1), gg.reshape(-1)])
        for c in X:
            # M = Σ R ⊗ v vᵀ from the unique products: (l, m, a, b) → ((a, l), (b, m))
            Xf = _unpack_sym(np.moveaxis(_unpack_sym(X[c], _NV), 0, -1), _NR)
            M = Xf.transpose(2, 0, 3, 1).reshape(_NR * _NV, _NR * _NV)
            Pi = pre["Pis"][c]
            S -= Pi.T @ M @ Pi
            rhs -= Pi.T @ h[c]
        return Accumulator.finished(L, S, rhs, cost_a, cost_g, scores,
                                    (prm, x, chunk, Ys) if keep else None)

    def step(self, prm, x, delta, prm_new, *, kept=None, chunk=None, with_cost=True):
        """Back-substitute the motion for the parameter step ``delta``:
        (x_new, cost at (prm_new, x_new)), the cost NaN without
        ``with_cost``; ``kept``: as :meth:`StructuredPositions.step`."""
        d = self.data
        chunk = CHUNK if chunk is None else chunk
        x_new = np.empty_like(x)
        cost = 0.0 if with_cost else np.nan
        Ys = None
        if kept is not None and kept[0] is prm and kept[1] is x and kept[3]:
            chunk, Ys = kept[2], kept[3]
        pre = self._prep(prm)
        D = (pre["Pis"] @ delta).reshape(-1, _NR, _NV)  # (n_c, 15, 16)
        for i, a in enumerate(range(0, d.n, chunk)):
            rows = slice(a, min(a + chunk, d.n))
            if Ys is not None:
                Y = Ys[i]
                v = self._v(x[rows])
            else:
                U, gx, JpT, v, *_ = self._chunk(prm, x[rows], rows, pre)
                Ci = self._Ci(pre, rows, self._sample_weights(rows, U.shape[0])[0])
                Y = solve_motion_blocks(U, np.concatenate([JpT, gx[..., None]], axis=2), Ci)
            Dv = (D[self.combo_of[rows]] @ v[..., None])  # (c, 15, 1): Π δ applied to v
            dx = Y[..., _NR] - (Y[..., :_NR] @ Dv)[..., 0]  # δx = U⁻¹(gx − W δ)
            x_new[rows] = x[rows] + dx
            if with_cost:
                ea, eg, _ = dynamic_residuals(prm_new, x_new[rows], d, rows)
                cost += float(np.sum(ea ** 2) + np.sum(eg ** 2))
        return x_new, cost

    @staticmethod
    def _v(x):
        c = x.shape[0]
        AbT = np.swapaxes(accel_jacobian_position(x[:, 3:6], x[:, 6:9]), 1, 2)
        return np.concatenate([x[:, 0:3], AbT.reshape(c, 9), x[:, 3:6], np.ones((c, 1))], axis=1)
