"""The helpers every estimator shares (fusion/_batched.py, fusion/_checks.py,
fusion/_threads.py): batched 3 × 3 algebra against numpy's LAPACK, and one
behaviour of the argument checks at every public entry point."""

import numpy as np
import pytest

from imuarray.calibration.crb import position_information
from imuarray.fusion import ArrayEKF, estimate_motion, motion_information
from imuarray.fusion._batched import inv3, mask_patterns, quadratic3, solve3
from imuarray.fusion._checks import noise_std
from imuarray.fusion._threads import one_blas_thread

R4 = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])


def _spd(rng, n):
    M = rng.standard_normal((n, 3, 3))
    return M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(3)


def test_batched_3x3_equals_lapack():
    rng = np.random.default_rng(3)
    A = _spd(rng, 50)
    b = rng.standard_normal((50, 3))
    ref = np.linalg.solve(A, b[..., None])[..., 0]
    np.testing.assert_allclose(solve3(A, b), ref, rtol=1e-10, atol=1e-12)
    G = rng.standard_normal((50, 3, 3))  # general, not symmetric
    np.testing.assert_allclose(inv3(G), np.linalg.inv(G), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(quadratic3(A, b), np.einsum("ni,ni->n", b, ref), rtol=1e-10)


def test_mask_patterns_equal_numpy_unique():
    rng = np.random.default_rng(4)
    for K in (5, 70):  # one 64-bit word and several
        mask = rng.random((400, K)) < 0.9
        mask[::7] = mask[3]
        patterns, inverse = mask_patterns(mask)
        np.testing.assert_array_equal(patterns[inverse], mask)
        assert len(patterns) == len(np.unique(mask, axis=0))
    patterns, inverse = mask_patterns(np.ones((6, 4), bool))
    assert patterns.shape == (1, 4) and not inverse.any()


def _entry_points(bad):
    """Every public estimator that takes a noise σ, called with ``bad``."""
    n = 3
    w, dw = np.ones((n, 3)), np.ones((n, 3))
    accel, gyro = np.zeros((n, 4, 3)), np.zeros((n, 2, 3))
    yield lambda: estimate_motion(accel, gyro, R4, accel_std=bad, gyro_std=0.01)
    yield lambda: motion_information(w, R4, accel_std=bad, gyro_std=0.01)
    yield lambda: ArrayEKF(R4, accel_std=bad, gyro_std=0.01)
    yield lambda: position_information(w, dw, R4, accel_std=bad, gyro_std=0.01, n_gyro=2)


@pytest.mark.parametrize("bad", [np.inf, [0.01, 0.01, np.inf, 0.01], 0.0, -0.01, np.nan])
def test_every_estimator_refuses_a_sigma_that_is_not_positive_and_finite(bad):
    for call in _entry_points(bad):
        with pytest.raises(ValueError,
                           match=r"accel_std must be a positive scalar .*every σ finite and > 0"):
            call()


def test_noise_std_shapes():
    assert noise_std(0.5, 3, "s").shape == (3,)
    np.testing.assert_array_equal(noise_std([1.0, 2.0], 2, "s", per_axis=True),
                                  [[1.0] * 3, [2.0] * 3])
    with pytest.raises(ValueError,
                       match=r"gyro_std must be a positive scalar or have shape \(2,\)"):
        noise_std([1.0, 2.0, 3.0], 2, "gyro_std")


def test_one_blas_thread_is_reentrant_and_restores():
    from threadpoolctl import threadpool_info

    def blas():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas()
    with one_blas_thread():
        with one_blas_thread():
            assert set(blas()) <= {1}
        assert set(blas()) <= {1}  # the outer user still holds the limit
    assert blas() == before


@pytest.mark.parametrize("bad", [np.inf, -1e-9, np.nan])
def test_nonnegative_refuses_inf_negative_and_nan_by_index(bad):
    from imuarray.fusion._checks import nonnegative

    a = np.ones((2, 3))
    a[1, 2] = bad
    with pytest.raises(ValueError, match=r"std must be finite and >= 0; std\[1, 2\] = "):
        nonnegative(a, "std")
    assert np.array_equal(nonnegative(np.zeros(3), "std"), np.zeros(3))
