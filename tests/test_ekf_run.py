"""ArrayEKF.run() against the filter stepped by hand (initialize, then
predict and update sample by sample), and the covariance blocks the run and
the gate take from an update's Cholesky factor against the full covariance.

The run reads an ArrayLog through its arrays and any other source sample by
sample; both must be the hand-stepped filter, bit for bit in the states,
including the gate's decisions (a glitch the gate rejects, a masked triad,
a dropped sample).
"""

import copy

import numpy as np
import pytest

from imuarray.datasets import ArrayLog, Board
from imuarray.fusion.ekf import ArrayEKF

from test_ekf import ACCEL_STD, GYRO_STD, handheld_case, random_filter


def _case(seed):
    """100 samples of the 8-IMU board at 100 Hz with a glitch on accel 3 at
    sample 40, accel 5 masked at samples 60–64 (its readings 2 m/s² off),
    accel 6 masked and NaN at sample 70, and sample 80 dropped."""
    r, t, accel, gyro = handheld_case(seed, 101)
    keep = np.arange(t.size) != 80
    t, accel, gyro = t[keep], accel[keep].copy(), gyro[keep]
    accel[40, 3] += 5.0
    av = np.ones(accel.shape[:2], bool)
    av[60:65, 5] = False
    accel[60:65, 5] += 2.0  # finite but wrong: only the mask keeps it out
    av[70, 6] = False
    accel[70, 6] = np.nan
    gv = np.ones(gyro.shape[:2], bool)
    return r, t, accel, gyro, av, gv


def _by_hand(ekf, t, accel, gyro, av, gv, std_every):
    """The filter stepped by hand: the state after every update, the NIS,
    the dof, the gate counts, and the exact position σ at the states
    ``run`` keeps it at (from a copy, which leaves the filter alone)."""
    xs, nis, dof, sd = [], [], [], []
    gated_a, gated_g = np.zeros(accel.shape[1], int), np.zeros(gyro.shape[1], int)
    ekf.initialize(accel[0], gyro[0], accel_valid=av[0], gyro_valid=gv[0])
    for i in range(t.size):
        if i:
            ekf.predict(t[i] - t[i - 1])
        res = ekf.update(accel[i], gyro[i], accel_valid=av[i], gyro_valid=gv[i])
        xs.append(ekf.x)
        nis.append(res.nis)
        dof.append(res.dof)
        gated_a += res.accel_gated
        gated_g += res.gyro_gated
        if i % std_every == 0:
            cov = copy.deepcopy(ekf).position_cov
            sd.append(np.sqrt(np.diagonal(cov, axis1=1, axis2=2)))
        else:
            sd.append(sd[-1])
    return np.array(xs), np.array(nis), np.array(dof), gated_a, gated_g, np.array(sd)


@pytest.mark.parametrize("bias,source", [(False, "log"), (True, "log"), (False, "samples")])
def test_run_is_the_filter_stepped_by_hand(bias, source):
    r, t, accel, gyro, av, gv = _case(3)
    kw = dict(accel_std=ACCEL_STD, gyro_std=GYRO_STD, position_std=1e-3)
    if bias:
        kw["accel_bias_std"] = 0.05
    hand = ArrayEKF(r, **kw)
    xs, nis, dof, gated_a, gated_g, sd = _by_hand(hand, t, accel, gyro, av, gv, std_every=7)
    log = ArrayLog(t, accel, gyro, board=Board.from_positions(r), accel_valid=av,
                   gyro_valid=gv)
    ekf = ArrayEKF(r, **kw)
    res = ekf.run(log if source == "log" else list(log), std_every=7)
    sl = ekf.state_slices()
    pos = np.zeros((t.size, 8, 3))
    pos[:, 1:] = xs[:, sl["positions"]].reshape(t.size, 7, 3)
    # the gate acted: the glitch rejected, the masked triad out
    assert gated_a[3] >= 1 and np.all(dof[60:65] == dof[0] - 3) and dof[70] == dof[0] - 3
    np.testing.assert_array_equal(res.accel_gated, gated_a)
    np.testing.assert_array_equal(res.gyro_gated, gated_g)
    np.testing.assert_array_equal(res.positions, pos)
    np.testing.assert_array_equal(res.omega, xs[:, sl["w"]])
    np.testing.assert_array_equal(res.domega, xs[:, sl["dw"]])
    np.testing.assert_array_equal(res.specific_force, xs[:, sl["s"]])
    np.testing.assert_array_equal(res.nis, nis)
    np.testing.assert_array_equal(res.dof, dof)
    np.testing.assert_array_equal(ekf.x, hand.x)
    # σ from the update's factor, the full covariance by hand: rounding apart
    np.testing.assert_allclose(res.position_std, sd, rtol=1e-9, atol=0)
    assert np.all(res.position_std[:, 0] == 0)
    np.testing.assert_allclose(res.final_position_cov, hand.position_cov, rtol=1e-9,
                               atol=1e-12 * np.abs(hand.position_cov).max())


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
@pytest.mark.parametrize("seed,bias", [(0, False), (1, True)])
def test_blocks_from_the_factor_are_those_of_the_covariance(kernels, seed, bias):
    kw = dict(accel_bias_std=0.1) if bias else {}
    ekf, accel, gyro = random_filter(np.random.default_rng(seed), K=6, G=2, **kw)
    ekf.kernels = kernels
    ekf.update(accel, gyro)
    var = ekf.position_var  # from the update's factor
    blocks = ekf._blocks_from_factor(ekf._factor)
    P = ekf.P  # recovered from the information matrix
    exact = ekf._own_blocks(P)
    scale = np.sqrt(np.einsum("kii->ki", exact))
    scale[scale == 0] = 1.0
    np.testing.assert_allclose(blocks / scale[:, :, None] / scale[:, None, :],
                               exact / scale[:, :, None] / scale[:, None, :], atol=1e-10)
    np.testing.assert_allclose(var, np.diagonal(ekf.position_cov, axis1=1, axis2=2),
                               rtol=1e-10)
    assert blocks.shape == (6, 6 if bias else 3, 6 if bias else 3)
    ekf.predict(0.01)  # the factor is the update's: after a prediction, P again
    np.testing.assert_allclose(ekf.position_var,
                               np.diagonal(ekf.position_cov, axis1=1, axis2=2), rtol=1e-12)
