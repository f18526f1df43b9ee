"""The two implementations of the timed motion solve: the compiled
per-sample loop (numba, fusion/_timed_kernels.py) held to the numpy solve
(fusion/timed_motion.py) on seeded problems with masks, wrap branches and
fixed ages, and the numpy path taken where numba cannot compile."""

import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import mimu4444_positions
from imuarray.fusion import _timed_kernels as kern
from imuarray.fusion import _timed_steps as steps
from imuarray.fusion import timed_motion as tm
from imuarray.fusion.model import accel_timed, gyro_timed, readout_delay

PERIOD = 1e-3
EPS_STD = 0.06e-3


def _problem(seed, n=400, K=7, keep=397):
    """Readings of K chips whose true read-out ages wrap at the register
    period (so that near a wrap the age lies on the other branch of the
    modelled sawtooth), with gains, biases, masks (one sample with every
    accelerometer masked) and a start near the truth; the first ``keep``
    of ``n`` samples, no multiple of the compiled loop's lanes, so that its
    last block is short."""
    rng = np.random.default_rng(seed)
    r = mimu4444_positions()[:K]
    r = r - r[0]
    Ta = np.eye(3) + rng.normal(0, 0.01, (K, 3, 3))
    Tg = np.eye(3) + rng.normal(0, 0.01, (K, 3, 3))
    ba, bg = rng.normal(0, 0.1, (K, 3)), rng.normal(0, 0.01, (K, 3))
    sa, sg = rng.uniform(0.03, 0.05, K), rng.uniform(0.003, 0.004, K)
    s, w = rng.normal(0, 10, (n, 3)), rng.normal(0, 15, (n, 3))
    dw, sd = rng.normal(0, 300, (n, 3)), rng.normal(0, 2000, (n, 3))
    dwg = dw + rng.normal(0, 100, (n, 3))
    tau = readout_delay(np.arange(n) / 62.5, rng.uniform(0, 1, K), rng.uniform(-2, 1, K),
                        period=PERIOD)
    age = np.mod(tau + rng.normal(0, EPS_STD, (n, K)), PERIOD)
    lag = 1.45e-3
    ya = (np.einsum("kij,nkj->nki", Ta, accel_timed(s, w, dw, sd, r, age)) + ba
          + rng.normal(0, 1, (n, K, 3)) * sa[:, None])
    yg = (np.einsum("kij,nkj->nki", Tg, gyro_timed(w, dwg, age, lag)) + bg
          + rng.normal(0, 1, (n, K, 3)) * sg[:, None])
    va, vg = rng.uniform(size=(n, K)) > 0.1, rng.uniform(size=(n, K)) > 0.1
    va[:, 0] = True
    va[5] = False
    z0 = np.concatenate([s, w, dw, 0 * sd, dw], axis=1) + rng.normal(0, 0.05, (n, 15)) * np.repeat(
        [1, 0.1, 10, 100, 10], 3)
    k = slice(0, keep)
    args = dict(ops=tm.timed_operators(r, Ta, sa, Tg, sg), accel_valid=va[k], gyro_valid=vg[k],
                accel_bias=ba, gyro_bias=bg, accel_std=sa, gyro_std=sg)
    return ya[k], yg[k], dict(z=z0[k], eps=np.zeros((keep, K)), sawtooth=tau[k], lag=lag,
                              period=PERIOD, **args)


def _both(seed, **kw):
    ya, yg, args = _problem(seed)
    args.update(kw)
    return (tm._descent_compiled(ya, yg, **args), tm._descent_numpy(ya, yg, **args), args)


def test_the_problems_end_in_a_short_block():
    assert _problem(41)[2]["z"].shape[0] % kern.LANES != 0


def _assert_same(a, b):
    scale = np.abs(b.z).max(axis=0)
    assert np.abs((a.z - b.z) / scale).max() < 1e-11
    assert np.abs(a.eps - b.eps).max() < 1e-15  # s: 2e-11 of the 6e-5 s prior
    assert a.cost == pytest.approx(b.cost, rel=1e-12)


@pytest.mark.parametrize("seed", [41, 42])
def test_compiled_equals_numpy_with_the_remainder_and_its_wrap_branches(seed):
    a, b, args = _both(seed, remainder_std=EPS_STD, iterations=3, gauss_newton_steps=2)
    _assert_same(a, b)
    # both wrap branches were taken (ε of about ±P), and ε moved off its start
    assert (a.eps > PERIOD / 2).any() and (a.eps < -PERIOD / 2).any()
    assert np.abs(tm.remainder(a.eps, PERIOD)).max() > EPS_STD


def test_compiled_equals_numpy_with_the_ages_as_given():
    a, b, args = _both(43, remainder_std=None, iterations=2, gauss_newton_steps=3)
    _assert_same(a, b)
    np.testing.assert_array_equal(a.eps, args["eps"])
    # the masked sample: accelerometers carry no information, the gyroscopes
    # still determine ω and ω̇_g
    assert np.all(np.isfinite(a.z[5]))


def test_compiled_cost_never_rises_and_reaches_the_numpy_cost():
    ya, yg, args = _problem(44)
    costs = [tm._descent_compiled(ya, yg, remainder_std=EPS_STD, iterations=i,
                                  gauss_newton_steps=2, **args).cost for i in (0, 1, 2, 3, 5)]
    assert np.all(np.diff(costs) <= 1e-12 * costs[0]), costs
    assert costs[-1] < 0.5 * costs[0]
    ref = tm._descent_numpy(ya, yg, remainder_std=EPS_STD, iterations=5, gauss_newton_steps=2,
                            **args).cost
    assert costs[-1] == pytest.approx(ref, rel=1e-12)


def test_timed_motion_takes_the_compiled_loop():
    ya, yg, args = _problem(45)
    out = tm.timed_motion(ya, yg, remainder_std=EPS_STD, iterations=2, **args)
    ref = tm._descent_numpy(ya, yg, remainder_std=EPS_STD, iterations=2, gauss_newton_steps=2,
                            **args)
    assert tm._compiled() is kern
    _assert_same(out, ref)


def test_threads_give_the_same_result():
    # the same blocks on either path; only the compiler's order of a sum may
    # differ, so the bound is a few hundred roundings
    ya, yg, args = _problem(47)
    one = tm.timed_motion(ya, yg, remainder_std=EPS_STD, iterations=2, **args)
    two = tm.timed_motion(ya, yg, remainder_std=EPS_STD, iterations=2, workers=2, **args)
    assert np.abs((two.z - one.z) / np.abs(one.z).max(axis=0)).max() < 1e-13
    assert np.abs(two.eps - one.eps).max() < 1e-16  # s
    assert two.cost == pytest.approx(one.cost, rel=1e-13)
    with pytest.raises(ValueError, match="workers must be a positive whole number"):
        tm.timed_motion(ya, yg, remainder_std=EPS_STD, iterations=2, workers=0, **args)


def test_solve_falls_back_to_lu_where_the_matrix_is_not_positive_definite():
    rng = np.random.default_rng(46)
    B = kern.LANES
    H = np.empty((15, 15, B))
    for b in range(B):
        X = rng.normal(size=(15, 15))
        # lane 1 symmetric indefinite (LU), the others positive definite (Cholesky)
        H[:, :, b] = X + X.T if b == 1 else X @ X.T + np.eye(15)
    g = rng.normal(size=(15, B))
    dz, Hf = np.empty((15, B)), np.empty((15, 15, B))
    # the loop reads the upper triangle and the diagonal
    steps.solve_lanes(np.triu(H.transpose(2, 0, 1)).transpose(1, 2, 0).copy(), g, dz, Hf)
    for b in range(B):
        Hr = H[:, :, b] + np.diag(1e-12 * np.diag(H[:, :, b]) + 1e-300)
        np.testing.assert_allclose(dz[:, b], np.linalg.solve(Hr, g[:, b]), rtol=1e-10)


def test_numpy_path_without_jit():
    code = ("from imuarray.fusion import timed_motion as tm; print(tm._compiled() is None)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    assert out == ["True"]
