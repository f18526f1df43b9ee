"""The two implementations of the filter's per-step loops: the compiled
ones (numba, fusion/_ekf_kernels.py) held to their numpy reference
(fusion/_ekf_numpy.py), call by call and over whole runs, and the numpy path
taken where numba cannot compile."""

import os
import subprocess
import sys

import numpy as np
import pytest

from imuarray.fusion.ekf import ArrayEKF

from test_ekf import ACCEL_STD, GYRO_STD, handheld_case, random_filter, samples


def _pair(rng_seed, **kw):
    """The same random filter twice, one per implementation."""
    out = []
    for kernels in ("numba", "numpy"):
        ekf, accel, gyro = random_filter(np.random.default_rng(rng_seed), **kw)
        ekf.kernels = kernels
        out.append(ekf)
    return out, accel, gyro


def _same_covariance(Pa, Pb):
    """Equal to 1e-9 in units of σ_i σ_j (P is recovered from the information
    matrix, whose condition number amplifies the rounding of either path)."""
    sd = np.sqrt(np.diagonal(Pb))
    np.testing.assert_allclose((Pa - Pb) / np.outer(sd, sd), 0, atol=1e-9)


@pytest.mark.parametrize("seed,bias", [(0, False), (1, True), (2, True)])
def test_one_step_equals_the_numpy_reference(seed, bias):
    kw = dict(accel_bias_std=0.1) if bias else {}
    (a, b), accel, gyro = _pair(seed, **kw)
    accel_valid = np.ones(len(accel), bool)
    accel_valid[1] = False  # a masked triad takes the other branch of the loops
    accel = accel.copy()
    accel[2, 0] = np.nan  # and a non-finite one counts as masked
    ra = a.update(accel, gyro, accel_valid=accel_valid)
    rb = b.update(accel, gyro, accel_valid=accel_valid)
    sd = np.sqrt(np.diagonal(b.P))
    np.testing.assert_allclose((a.x - b.x) / sd, 0, atol=1e-9)
    _same_covariance(a.P, b.P)
    np.testing.assert_allclose(ra.accel_innovation_cov, rb.accel_innovation_cov, rtol=1e-10)
    np.testing.assert_allclose(ra.accel_nis, rb.accel_nis, rtol=1e-9)
    np.testing.assert_allclose(ra.gyro_nis, rb.gyro_nis, rtol=1e-9)
    assert ra.dof == rb.dof == 3 * (len(accel) - 2) + 3
    np.testing.assert_allclose(ra.nis, rb.nis, rtol=1e-9)
    for ekf in (a, b):
        ekf.predict(0.01)
    np.testing.assert_allclose((a.x - b.x) / sd, 0, atol=1e-9)
    _same_covariance(a.P, b.P)


def test_gated_run_equals_the_numpy_reference():
    r, t, accel, gyro = handheld_case(5, 300)
    accel = accel.copy()
    accel[100, 3] += 5.0  # a glitch the gate must reject in both
    runs = [ArrayEKF(r, accel_std=ACCEL_STD, gyro_std=GYRO_STD, kernels=k)
            .run(samples(t, accel, gyro)) for k in ("numba", "numpy")]
    a, b = runs
    assert a.accel_gated[3] >= 1 and np.array_equal(a.accel_gated, b.accel_gated)
    np.testing.assert_allclose(a.positions, b.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.position_std, b.position_std, rtol=1e-8)
    np.testing.assert_allclose(a.nis, b.nis, rtol=1e-7)
    np.testing.assert_allclose(a.omega, b.omega, rtol=0, atol=1e-9)


def test_numpy_path_without_jit():
    code = ("import numpy as np; from imuarray.fusion.ekf import ArrayEKF; "
            "r = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]]); "
            "e = ArrayEKF(r, accel_std=0.01, gyro_std=0.001); "
            "res = e.update(np.tile([0, 0, 9.81], (4, 1)), np.zeros((2, 3))); e.predict(0.01); "
            "print(e.kernels_in_use, res.dof)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    assert out == ["numpy", "15"]
    assert ArrayEKF([[0, 0, 0.0]], accel_std=1, gyro_std=1).kernels_in_use == "numba"


def test_unknown_kernels_say_what_to_pass():
    with pytest.raises(ValueError, match=r"kernels must be one of \('auto', 'numba', 'numpy'\)"):
        ArrayEKF([[0, 0, 0.0]], accel_std=1, gyro_std=1, kernels="cuda")
