"""The timed solve's allowance (fusion.timed_motion, ``tol``): the compiled
loop ends a converged descent early and stays within a small fraction of
each unknown's σ of the solve that takes every step;
the structured 15 × 15 solve it uses (fusion._timed_steps.factor_timed)
equals a dense solve."""

import numpy as np
import pytest

from conftest import mimu4444_positions
from imuarray.fusion import _timed_steps as steps
from imuarray.fusion import timed_motion as tm
from test_timed_kernels import EPS_STD, _problem  # K = 7 chips, masks, wrap branches


def _sigma(ya, yg, out, args):
    """σ of every unknown given the fitted ages, (n, 15)."""
    keys = ("ops", "accel_valid", "gyro_valid", "accel_bias", "gyro_bias", "accel_std",
            "gyro_std")
    H = tm.timed_information(ya, yg, z=out.z, delay=args["sawtooth"] + out.eps, lag=args["lag"],
                             **{k: args[k] for k in keys})
    H += np.eye(15)[None] * (1e-12 * np.diagonal(H, axis1=1, axis2=2)[:, None, :] + 1e-300)
    return np.sqrt(np.diagonal(np.linalg.inv(H), axis1=1, axis2=2))


@pytest.mark.parametrize("remainder_std", [None, EPS_STD])
def test_the_allowance_stays_within_a_small_fraction_of_sigma(remainder_std):
    ya, yg, args = _problem(61)
    full = tm.timed_motion(ya, yg, remainder_std=remainder_std, **args)
    fast = tm.timed_motion(ya, yg, remainder_std=remainder_std, tol=tm.MOTION_TOL, **args)
    sig = _sigma(ya, yg, full, args)
    d = np.abs(fast.z - full.z) / sig
    # observed 2.2e-7 σ with the ages as given (1.1e-6 to 1.8e-6 on seeds 62
    # to 64); with the remainder no block's step falls below tol here (0)
    assert d.max() < 1e-5, d.max(axis=0)
    assert np.abs(fast.eps - full.eps).max() < 1e-5 * EPS_STD
    assert fast.cost == pytest.approx(full.cost, rel=1e-9)
    if remainder_std is None:
        np.testing.assert_array_equal(fast.eps, args["eps"])


def test_a_step_below_the_allowance_ends_the_descent_with_the_ages_as_given():
    # an allowance no step can exceed: every block stops after its first
    # step, which is the schedule of one round of one step
    ya, yg, args = _problem(62)
    once = tm.timed_motion(ya, yg, remainder_std=None, iterations=1, gauss_newton_steps=1,
                           **args)
    stop = tm.timed_motion(ya, yg, remainder_std=None, iterations=4, gauss_newton_steps=2,
                           tol=1e300, **args)
    np.testing.assert_array_equal(stop.z, once.z)
    assert stop.cost == once.cost
    # with the remainder it ends a round's steps only: one step a round
    one_step = tm.timed_motion(ya, yg, remainder_std=EPS_STD, iterations=3,
                               gauss_newton_steps=1, **args)
    stop = tm.timed_motion(ya, yg, remainder_std=EPS_STD, iterations=3, gauss_newton_steps=2,
                           tol=1e300, **args)
    np.testing.assert_array_equal(stop.z, one_step.z)
    np.testing.assert_array_equal(stop.eps, one_step.eps)


def test_estimate_motion_passes_the_allowance():
    from unittest import mock

    from imuarray.fusion.motion import estimate_motion

    ya, yg, args = _problem(64)
    r = mimu4444_positions()[:ya.shape[1]]
    with mock.patch.object(tm, "timed_motion", wraps=tm.timed_motion) as spy:
        estimate_motion(ya, yg, r - r[0], accel_std=args["accel_std"], gyro_std=args["gyro_std"],
                        delay=args["sawtooth"], lag=args["lag"], remainder_std=EPS_STD)
    assert spy.call_count == 1 and spy.call_args.kwargs["tol"] == tm.MOTION_TOL
    with pytest.raises(ValueError, match="tol must be a non-negative number"):
        tm.timed_motion(ya, yg, remainder_std=EPS_STD, tol=-1.0, **args)


def _structured(rng, B):
    """Lanes of symmetric positive definite 15 × 15 matrices with the timed
    solve's zero blocks (ω̇_g meets only ω)."""
    mask = np.ones((15, 15))
    mask[0:3, 12:] = mask[6:12, 12:] = 0
    mask[12:, 0:3] = mask[12:, 6:12] = 0
    H = np.empty((15, 15, B))
    for b in range(B):
        X = rng.normal(size=(15, 40)) * rng.uniform(0.1, 10, (15, 1))
        A = (X @ X.T) * mask
        A += (1e-3 - min(np.linalg.eigvalsh(A).min(), 0)) * np.eye(15)
        H[:, :, b] = A
    return H


def test_structured_solve_equals_a_dense_solve():
    rng = np.random.default_rng(65)
    B = steps.LANES
    H = _structured(rng, B)
    H[:, :, 2] *= -1  # indefinite: LU
    g = rng.normal(size=(15, B))
    dz, size = np.empty((15, B)), np.empty(B)
    Hf, ok = np.empty((15, 15, B)), np.empty(B, np.bool_)
    Hw = np.triu(H.transpose(2, 0, 1)).transpose(1, 2, 0).copy()  # the upper triangle
    steps.factor_timed(Hw, Hf, ok)
    steps.substitute_timed(Hw, Hf, ok, g, dz, size)
    assert not ok[2] and ok[np.arange(B) != 2].all()
    for b in range(B):
        Hr = H[:, :, b] + np.diag(1e-12 * np.diag(H[:, :, b]) + 1e-300)
        ref = np.linalg.solve(Hr, g[:, b])
        np.testing.assert_allclose(dz[:, b], ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
        if b != 2:
            assert size[b] == pytest.approx(ref @ Hr @ ref, rel=1e-10)
    assert size[2] == np.inf
