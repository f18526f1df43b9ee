"""The fused stream: the array as one IMU, against its Cramér–Rao bound."""

import numpy as np
import pytest

from imuarray.calibration import Calibration, Excitation, fuse
from imuarray.datasets import mimu4444, simulate
from imuarray.fusion.fused import fuse_motion, move_to_point
from imuarray.fusion.model import accel_physical, remove_intrinsics
from imuarray.fusion.motion import motion_information


def true_calibration(log, *, model="full"):
    """A Calibration holding the simulation's truth (positions relative to
    triad 0, intrinsics, noise levels): what a perfect calibration returns."""
    tr = log.truth
    K = log.n_accel
    cov = np.zeros((K, 3, 3))
    full = model == "full"
    return Calibration(
        model=model, method="truth", reference=0, positions=tr.positions - tr.positions[0],
        position_cov=cov, accel_std=tr.accel_std, gyro_std=tr.gyro_std, sigma="none",
        iterations=0, converged=True, cost_history=(0.0,),
        residual_rms_accel=tr.accel_std, residual_rms_gyro=tr.gyro_std,
        excitation=Excitation(np.zeros((K, 3)), [], 1e-4, True),
        accel_gain=tr.accel_gain if full else None, accel_bias=tr.accel_bias if full else None,
        gyro_gain=tr.gyro_gain if full else None, gyro_bias=tr.gyro_bias if full else None,
        board_name=log.board.name)


@pytest.fixture(scope="module")
def sim32():
    """32 IMUs, 60 s of hand-held motion at 200 Hz (rates ~500 °/s RMS)."""
    return simulate(mimu4444(), duration=60.0, rate=200.0, seed=11, n_poses=0)


@pytest.fixture(scope="module")
def fused32(sim32):
    return fuse(sim32, true_calibration(sim32))


@pytest.fixture(scope="module")
def crb32(sim32):
    tr = sim32.truth
    F = motion_information(tr.w, tr.positions, accel_std=tr.accel_std, gyro_std=tr.gyro_std,
                           accel_valid=sim32.accel_valid, gyro_valid=sim32.gyro_valid,
                           accel_gain=tr.accel_gain, gyro_gain=tr.gyro_gain)
    return np.linalg.inv(F)


def _rmse_over_crb(err, crb_block):
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))
                         / np.mean(np.trace(crb_block, axis1=1, axis2=2))))


def test_fused_omega_reaches_its_crb_on_32_imus(sim32, fused32, crb32):
    tr = sim32.truth
    assert fused32.valid.all() and fused32.n_samples == 12000
    ratio = _rmse_over_crb(fused32.omega - tr.w, crb32[:, 3:6, 3:6])
    assert abs(ratio - 1) < 0.05, ratio
    # the other outputs too: ω̇ and the specific force at the reference
    assert abs(_rmse_over_crb(fused32.domega - tr.dw, crb32[:, 6:9, 6:9]) - 1) < 0.05
    assert abs(_rmse_over_crb(fused32.specific_force - tr.s, crb32[:, 0:3, 0:3]) - 1) < 0.05


def test_reported_covariance_is_the_crb(fused32, crb32):
    """The covariance written out is the bound (evaluated at the estimate)."""
    rep = np.trace(fused32.omega_cov, axis1=1, axis2=2)
    np.testing.assert_allclose(rep, np.trace(crb32[:, 3:6, 3:6], axis1=1, axis2=2), rtol=0.02)


def test_fused_omega_beats_the_best_gyroscope_by_the_predicted_factor(sim32, fused32, crb32):
    tr = sim32.truth
    u = remove_intrinsics(np.where(sim32.gyro_valid[..., None], sim32.gyro, 0.0),
                          tr.gyro_gain, tr.gyro_bias)
    err = u - tr.w[:, None]
    mse_single = np.array([np.mean(np.sum(err[sim32.gyro_valid[:, g], g] ** 2, axis=-1))
                           for g in range(sim32.n_gyro)])
    mse_fused = np.mean(np.sum((fused32.omega - tr.w) ** 2, axis=1))
    measured = np.sqrt(mse_single.min() / mse_fused)
    Ti = np.linalg.inv(tr.gyro_gain)
    single_crb = tr.gyro_std ** 2 * np.einsum("gij,gij->g", Ti, Ti)  # trace of σ² T⁻¹T⁻ᵀ
    predicted = np.sqrt(single_crb.min() / np.mean(np.trace(crb32[:, 3:6, 3:6], axis1=1,
                                                            axis2=2)))
    assert predicted > 5.0  # 32 gyroscopes and the accelerometers: more than √25
    assert abs(measured / predicted - 1) < 0.05, (measured, predicted)


def test_specific_force_at_a_point(sim32):
    """At another point, f = s + ω×(ω×d) + ω̇×d, with its CRB moved there."""
    log = sim32.slice_samples(0, 3000)
    tr = log.truth
    point = np.array([0.03, -0.02, 0.01])
    out = fuse(log, true_calibration(log), point=point)
    d = point - log.board.positions[0]
    assert np.allclose(out.point, d)
    truth_f = accel_physical(tr.s, tr.w, tr.dw, d[None])[:, 0]
    F = motion_information(tr.w, tr.positions, accel_std=tr.accel_std, gyro_std=tr.gyro_std,
                           accel_gain=tr.accel_gain, gyro_gain=tr.gyro_gain,
                           accel_valid=log.accel_valid, gyro_valid=log.gyro_valid)
    _, crb_p = move_to_point(tr.s, tr.w, tr.dw, np.linalg.inv(F), d)
    assert abs(_rmse_over_crb(out.specific_force - truth_f, crb_p[:, 0:3, 0:3]) - 1) < 0.08
    # far from the reference the ω errors dominate: the bound there is larger
    at_ref = np.linalg.inv(F)[:, :3, :3]
    assert np.mean(np.trace(crb_p[:, :3, :3], axis1=1, axis2=2)) > 1.5 * np.mean(
        np.trace(at_ref, axis1=1, axis2=2))


def test_move_to_point_jacobian_against_finite_differences():
    rng = np.random.default_rng(7)
    s, w, dw = rng.normal(size=(1, 3)), 5 * rng.normal(size=(1, 3)), 50 * rng.normal(size=(1, 3))
    d = np.array([0.02, -0.01, 0.03])
    L = rng.normal(size=(9, 9))
    cov = (L @ L.T)[None] * 1e-4
    x0 = np.concatenate([s, w, dw], axis=1)[0]

    def f_of(x):
        return move_to_point(x[None, 0:3], x[None, 3:6], x[None, 6:9], cov, d)[0][0]

    h = 1e-6
    J = np.stack([(f_of(x0 + h * e) - f_of(x0 - h * e)) / (2 * h) for e in np.eye(9)], axis=1)
    A = np.eye(9)
    A[:3] = J
    _, cov_f = move_to_point(s, w, dw, cov, d)
    np.testing.assert_allclose(cov_f[0], A @ cov[0] @ A.T, rtol=1e-6, atol=1e-12)


def test_ml_and_ekf_on_a_calibrated_board():
    log = simulate(mimu4444(corners=True), duration=20.0, rate=100.0, seed=5, n_poses=0)
    tr = log.truth
    cal = true_calibration(log)
    moving = np.arange(log.n_samples) > 50  # after the filter's start-up
    ml = fuse(log, cal, method="ml")
    ekf = fuse(log, cal, method="ekf")
    for out in (ml, ekf):
        e = (out.omega - tr.w)[moving]
        nees = np.einsum("ni,ni->n", e, np.linalg.solve(out.omega_cov[moving],
                                                        e[..., None])[..., 0]).mean() / 3
        assert 0.8 < nees < 1.25, nees
    assert np.array_equal(ekf.time, log.time) and np.array_equal(ml.time, log.time)


def test_fuse_refuses_what_it_cannot_use():
    log = simulate(mimu4444(corners=True), duration=0.5, rate=100.0, seed=1, n_poses=0)
    cal = true_calibration(log)
    with pytest.raises(ValueError, match="method must be one of"):
        fuse(log, cal, method="kalman")
    with pytest.raises(ValueError, match="point must be three finite coordinates"):
        fuse(log, cal, point=[0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="calibration has 8 accelerometer triads but the log "
                                         "has 4"):
        fuse(log.select_imus([0, 1, 2, 3]), cal)
    with pytest.raises(ValueError, match="point must be three finite"):
        fuse_motion(log.accel, log.gyro, log.board.positions, accel_std=0.1, gyro_std=0.01,
                    point=[1.0, 2.0])
