"""The shared measurement model (Eq. 1): hand-computed cases and every
Jacobian block against central finite differences."""

import subprocess
import sys

import numpy as np
import pytest

from imuarray.fusion.model import (
    ArrayModel, accel_jacobian_motion, accel_jacobian_position, accel_linearization,
    accel_physical, gain_inverse,
    apply_intrinsics, centripetal_basis, quadratic_monomials, remove_intrinsics,
    skew)


def numeric_jacobian(f, x, h=1e-6):
    x = np.asarray(x, float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_pure_rotation_about_one_axis():
    # 10 rad/s about z, triads 1 cm along x and y: centripetal −ω² r.
    r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.02, 0], [0, 0, 0.03]])
    a = accel_physical(np.zeros((1, 3)), [[0, 0, 10.0]], np.zeros((1, 3)), r)[0]
    np.testing.assert_allclose(a, [[0, 0, 0], [-1.0, 0, 0], [0, -2.0, 0], [0, 0, 0]],
                               atol=1e-15)


def test_pure_angular_acceleration():
    # ω̇ = 100 rad/s² about z: tangential ω̇ × r.
    r = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]])
    a = accel_physical(np.zeros((1, 3)), np.zeros((1, 3)), [[0, 0, 100.0]], r)[0]
    np.testing.assert_allclose(a, [[0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0]], atol=1e-15)


def test_pure_translation_is_the_same_everywhere(positions32):
    s = np.array([[1.0, -2.0, 9.81]])
    a = accel_physical(s, np.zeros((1, 3)), np.zeros((1, 3)), positions32)[0]
    np.testing.assert_array_equal(a, np.broadcast_to(s, a.shape))


def test_motion_jacobian_matches_finite_differences(positions8):
    rng = np.random.default_rng(11)
    r = positions8 - positions8[0]
    for _ in range(5):
        x = np.concatenate([rng.normal(size=3) * 5, rng.normal(size=3) * 20,
                            rng.normal(size=3) * 100])
        f = lambda x: accel_physical(x[None, 0:3], x[None, 3:6], x[None, 6:9], r)[0]
        J = accel_jacobian_motion(x[None, 3:6], r)[0]
        np.testing.assert_allclose(J, numeric_jacobian(f, x), rtol=1e-7, atol=1e-7)


def test_position_jacobian_matches_finite_differences(positions8):
    rng = np.random.default_rng(12)
    s, w, dw = rng.normal(size=(3, 1, 3)) * [[5.0], [20.0], [100.0]]
    A = accel_jacobian_position(w, dw)[0]
    for k in range(positions8.shape[0]):
        def f(rk, k=k):
            r = positions8.copy()
            r[k] = rk
            return accel_physical(s, w, dw, r)[0, k]
        np.testing.assert_allclose(A, numeric_jacobian(f, positions8[k]), rtol=1e-6, atol=1e-6)


def test_model_jacobians_with_gains_match_finite_differences(positions8):
    rng = np.random.default_rng(13)
    K = positions8.shape[0]
    T = np.eye(3) + 0.01 * rng.normal(size=(K, 3, 3))
    m = ArrayModel(positions8, accel_gain=T, accel_bias=0.1 * rng.normal(size=(K, 3)))
    x = rng.normal(size=9) * np.repeat([5.0, 20.0, 100.0], 3)
    f = lambda x: m.accel(x[None, 0:3], x[None, 3:6], x[None, 6:9])[0]
    np.testing.assert_allclose(m.jacobian_motion(x[None, 3:6])[0], numeric_jacobian(f, x),
                               rtol=1e-7, atol=1e-7)
    Jr = m.jacobian_position(x[None, 3:6], x[None, 6:9])[0]
    for k in (1, K - 1):
        def g(rk, k=k):
            r = m.positions.copy()
            r[k] = rk
            return ArrayModel(r, accel_gain=T, accel_bias=m.accel_bias).accel(
                x[None, 0:3], x[None, 3:6], x[None, 6:9])[0, k]
        np.testing.assert_allclose(Jr[k], numeric_jacobian(g, m.positions[k]), rtol=1e-6, atol=1e-6)


def test_centripetal_basis_reproduces_eq1(positions32):
    rng = np.random.default_rng(14)
    w = rng.normal(size=(20, 3)) * 30
    q, dq = quadratic_monomials(w)
    M = centripetal_basis(positions32)
    zero = np.zeros_like(w)
    np.testing.assert_allclose(np.einsum("kim,nm->nki", M, q),
                               accel_physical(zero, w, zero, positions32), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dq[0], numeric_jacobian(lambda v: quadratic_monomials(v)[0], w[0]),
                               rtol=1e-7, atol=1e-6)


@pytest.mark.parametrize("K", [1, 8, 32])
def test_single_sample_linearization_equals_the_batched_model(K):
    # the EKF's one-sample path must be Eq. 1 and its Jacobians exactly as
    # the batched functions (themselves checked against finite differences)
    rng = np.random.default_rng(40 + K)
    for _ in range(5):
        r = 0.02 * rng.standard_normal((K, 3))
        s, w, dw = rng.normal(0, 5, 3), rng.normal(0, 3, 3), rng.normal(0, 40, 3)
        a, J, C = accel_linearization(s, w, dw, r)
        np.testing.assert_allclose(a, accel_physical(s[None], w[None], dw[None], r)[0],
                                   rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(J, accel_jacobian_motion(w[None], r)[0], rtol=1e-14,
                                   atol=1e-15)
        np.testing.assert_allclose(C, accel_jacobian_position(w[None], dw[None])[0],
                                   rtol=1e-14, atol=1e-14)


def test_intrinsics_round_trip():
    rng = np.random.default_rng(15)
    T = np.eye(3) + 0.05 * rng.normal(size=(4, 3, 3))
    b = rng.normal(size=(4, 3))
    u = rng.normal(size=(7, 4, 3))
    y = apply_intrinsics(u, T, b)
    np.testing.assert_allclose(y[3, 2], T[2] @ u[3, 2] + b[2])
    np.testing.assert_allclose(remove_intrinsics(y, T, b), u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(remove_intrinsics(y, bias=b, gain_inv=gain_inverse(T)), u,
                               rtol=1e-12, atol=1e-12)
    # a long record takes numpy's contraction path: the same numbers
    u_long = rng.normal(size=(400, 4, 3))
    y_long = apply_intrinsics(u_long, T, b)
    np.testing.assert_allclose(remove_intrinsics(y_long, T, b), u_long, rtol=1e-12, atol=1e-12)


def test_skew_is_the_cross_product():
    rng = np.random.default_rng(16)
    a, b = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b))


def test_model_is_relative_to_the_reference():
    r = np.array([[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    m = ArrayModel(r, reference=1)
    np.testing.assert_array_equal(m.positions[1], 0.0)
    np.testing.assert_allclose(m.positions[0], [0.01, -0.01, 0])


@pytest.mark.parametrize("positions, reference, match", [
    (np.zeros((3, 2)), 0, r"shape \(K, 3\)"),
    (np.zeros(3), 0, r"shape \(K, 3\)"),
    (np.array([[0, 0, np.nan], [0, 0, 0]]), 0, "NaN or inf"),
    (np.zeros((3, 3)), 3, r"reference=3 is not a triad index in 0\.\.2"),
])
def test_model_rejects_bad_positions(positions, reference, match):
    with pytest.raises(ValueError, match=match):
        ArrayModel(positions, reference=reference)


def test_importing_fusion_stays_light():
    code = ("import sys, imuarray.fusion; "
            "bad = [m for m in ('matplotlib', 'control', 'imuarray.datasets', "
            "'imuarray.calibration') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
