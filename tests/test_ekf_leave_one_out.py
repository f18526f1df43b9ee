"""The second stage of the streaming filter's gate: the leave-one-out
statistic of every kept accelerometer triad
(:func:`imuarray.fusion._ekf_update.leave_one_out`), against the same
quantity ``εᵀ (R − H P⁺ Hᵀ)⁻¹ ε`` in exact rational arithmetic.
"""

from fractions import Fraction

import numpy as np

from imuarray.fusion._ekf_update import leave_one_out
from imuarray.fusion.model import accel_linearization


def _exact_solve(A, B):
    """``A⁻¹ B`` in exact rationals (Gaussian elimination, partial pivoting)."""
    n = len(A)
    M = [[Fraction(x) for x in row] + [Fraction(x) for x in brow] for row, brow in zip(A, B)]
    for i in range(n):
        p = max(range(i, n), key=lambda r: abs(M[r][i]))
        M[i], M[p] = M[p], M[i]
        for r in range(i + 1, n):
            f = M[r][i] / M[i][i]
            if f:
                M[r] = [a - f * b for a, b in zip(M[r], M[i])]
    X = [None] * n
    for i in reversed(range(n)):
        X[i] = [(M[i][n + c] - sum(M[i][j] * X[j][c] for j in range(i + 1, n))) / M[i][i]
                for c in range(len(B[0]))]
    return X


def test_leave_one_out_is_the_exact_statistic_where_the_triads_decide_their_posterior():
    """Two kept triads of three (the reference and one more), a vague prior
    of the motion (σ 30 m/s², 1000 rad/s²) and 50 µm of the positions: each
    triad's reading decides its posterior (``R − H P⁺ Hᵀ`` down to 2e-6 of
    ``R``). The statistic of each lies within 1e-9 of the exact one (measured
    1.1e-10 and 5.5e-11; ``R − H P⁺ Hᵀ`` formed by subtraction from
    ``P⁺ = Λ⁺⁻¹`` gives 1.9e-8 on the second), is positive, and is zero
    for the triad not kept."""
    rng = np.random.default_rng(11)
    r = np.array([[0.0, 0, 0], [0.03, 0.002, 0.0], [0.001, 0.03, -0.001]])
    K, n = 3, 15
    _, J, C = accel_linearization([1.0, 2, 9.8], [20.0, -10, 5], [2000.0, -1500, 800], r)
    own = -np.ones((K, 3), np.int64)
    own[1], own[2] = [9, 10, 11], [12, 13, 14]
    kind = np.zeros(1, np.int64)
    var = np.full((K, 3), 0.04 ** 2)
    H = np.zeros((K, 3, n))
    H[:, :, :9] = J
    H[1][:, own[1]] = C
    H[2][:, own[2]] = C
    keep = np.array([True, False, True])
    lam = np.diag([30.0 ** -2] * 3 + [0.003 ** -2] * 3 + [1000.0 ** -2] * 3 + [50e-6 ** -2] * 6)
    for k in np.flatnonzero(keep):
        lam += H[k].T @ (H[k] / var[k][:, None])
    nu = np.where(keep[:, None], 3e-3 * rng.standard_normal((K, 3)), 0.0)
    dx = 1e-4 * rng.standard_normal(n)
    dr = np.zeros((K, 3))
    dr[1:] = dx[9:].reshape(2, 3)
    got = leave_one_out(lam, dx[:9], dr, None, J, C, keep, nu, var, own, kind)
    assert got[1] == 0.0
    for k in np.flatnonzero(keep):
        eps = nu[k] - H[k] @ dx
        X = _exact_solve(lam.tolist(), H[k].T.tolist())
        D = [[(Fraction(var[k][a]) if a == b else Fraction(0))
              - sum(Fraction(H[k][a][i]) * X[i][b] for i in range(n)) for b in range(3)]
             for a in range(3)]
        assert float(np.linalg.eigvalsh(np.array(D, float)).min()) < 1e-5 * var[k, 0]
        z = _exact_solve(D, [[Fraction(v)] for v in eps])
        exact = float(sum(Fraction(eps[a]) * z[a][0] for a in range(3)))
        assert got[k] > 0
        np.testing.assert_allclose(got[k], exact, rtol=1e-9, atol=0)
