"""The per-sample ML motion estimator against exact data, the full
(non-concentrated) least-squares problem, and the Cramér–Rao bound."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from conftest import random_motion
from imuarray.fusion.model import ArrayModel
from imuarray.fusion.motion import Motion, estimate_motion, motion_information

SA = 0.04  # m/s², accelerometer σ per axis (MPU-9150 class at ~60 Hz)
SG = np.deg2rad(0.2)  # rad/s, gyroscope σ per axis


def readings(rng, positions, s, w, dw, sa=SA, sg=SG):
    m = ArrayModel(positions)
    ya = m.accel(s, w, dw) + sa * rng.normal(size=(len(w), len(positions), 3))
    yg = m.gyro(w, len(positions)) + sg * rng.normal(size=(len(w), len(positions), 3))
    return ya, yg


def test_noiseless_data_is_recovered_exactly(positions32):
    rng = np.random.default_rng(1)
    s, w, dw = random_motion(rng, 500, rate=20.0)
    ya, yg = readings(rng, positions32, s, w, dw, sa=0.0, sg=0.0)
    est = estimate_motion(ya, yg, positions32, accel_std=SA, gyro_std=SG)
    assert est.converged.all() and est.determined.all()
    np.testing.assert_allclose(est.w, w, atol=1e-10)
    np.testing.assert_allclose(est.dw, dw, atol=1e-8)
    np.testing.assert_allclose(est.s, s, atol=1e-10)


def test_reference_moves_where_s_is_estimated(positions8):
    rng = np.random.default_rng(2)
    s, w, dw = random_motion(rng, 50, rate=10.0)
    m = ArrayModel(positions8, reference=3)  # triad 3 at the origin
    ya, yg = m.accel(s, w, dw), m.gyro(w, 8)
    est = estimate_motion(ya, yg, positions8, accel_std=SA, gyro_std=SG, reference=3)
    np.testing.assert_allclose(est.s, s, atol=1e-9)


def test_matches_the_full_least_squares_optimum(positions8):
    # The concentrated Gauss–Newton must land on the optimum of the joint
    # 9-parameter weighted least-squares problem (the ML estimate).
    rng = np.random.default_rng(3)
    s, w, dw = random_motion(rng, 6, rate=15.0)
    ya, yg = readings(rng, positions8, s, w, dw, sa=0.3, sg=0.05)
    est = estimate_motion(ya, yg, positions8, accel_std=0.3, gyro_std=0.05)
    m = ArrayModel(positions8)
    for i in range(6):
        def resid(x):
            a = m.accel(x[None, 0:3], x[None, 3:6], x[None, 6:9])[0]
            return np.concatenate([((ya[i] - a) / 0.3).ravel(), ((yg[i] - x[3:6]) / 0.05).ravel()])
        ref = least_squares(resid, np.concatenate([s[i], w[i], dw[i]]), xtol=1e-14, ftol=1e-14).x
        np.testing.assert_allclose(est.w[i], ref[3:6], atol=1e-8)
        np.testing.assert_allclose(est.s[i], ref[0:3], atol=1e-7)
        np.testing.assert_allclose(est.dw[i], ref[6:9], atol=1e-5)


def test_cov_is_the_inverse_information(positions8):
    rng = np.random.default_rng(4)
    s, w, dw = random_motion(rng, 20, rate=5.0)
    ya, yg = readings(rng, positions8, s, w, dw)
    est = estimate_motion(ya, yg, positions8, accel_std=SA, gyro_std=SG)
    F = motion_information(est.w, positions8, accel_std=SA, gyro_std=SG)
    np.testing.assert_allclose(est.cov @ F, np.broadcast_to(np.eye(9), F.shape), atol=1e-8)


def _rmse_and_crb(rng, positions, rate, n, sa, sg, true_positions=None):
    s, w, dw = random_motion(rng, n, rate)
    ya, yg = readings(rng, positions if true_positions is None else true_positions, s, w, dw, sa, sg)
    est = estimate_motion(ya, yg, positions, accel_std=sa, gyro_std=sg)
    F = motion_information(w, positions, accel_std=sa, gyro_std=sg)
    crb = np.linalg.solve(F, np.broadcast_to(np.eye(9), F.shape))[:, 3:6, 3:6]
    rmse = np.sqrt(np.mean(np.sum((est.w - w) ** 2, axis=1)))
    return rmse, np.sqrt(np.mean(np.trace(crb, axis1=1, axis2=2)))


def test_low_rate_error_meets_the_crb(positions32):
    # Gyroscopes dominate: the bound is the gyroscope mean's σ.
    rmse, crb = _rmse_and_crb(np.random.default_rng(5), positions32, 0.5, 4000, SA, SG)
    assert abs(rmse / crb - 1) < 0.10
    assert crb == pytest.approx(SG * np.sqrt(3 / 32), rel=0.01)


def test_high_rate_error_meets_the_crb_below_the_gyroscope_mean():
    # A wide array (±5 cm) spun at 2000 °/s: the accelerometers dominate, so
    # the error falls below the mean of the gyroscopes, σ_g·√(3/G).
    rng = np.random.default_rng(6)
    g = np.array([-0.05, 0.05])
    r = np.array(np.meshgrid(g, g, [-0.01, 0.01])).reshape(3, -1).T  # 8 triads
    sg = np.deg2rad(1.0)
    rmse, crb = _rmse_and_crb(rng, r, np.deg2rad(2000), 4000, SA, sg)
    assert abs(rmse / crb - 1) < 0.10
    assert rmse < sg * np.sqrt(3 / len(r))


def test_position_error_makes_the_error_grow_with_rate(positions32):
    # With positions 0.5 mm off, the centripetal term is
    # mis-modelled and the error grows with the angular rate instead.
    rng = np.random.default_rng(7)
    off = positions32 + 0.5e-3 * rng.normal(size=positions32.shape)
    errs = []
    for rate in np.deg2rad([100, 1000, 3000]):
        rmse_true, _ = _rmse_and_crb(np.random.default_rng(8), positions32, rate, 2000, SA, SG)
        rmse_off, _ = _rmse_and_crb(np.random.default_rng(8), positions32, rate, 2000, SA, SG,
                                    true_positions=off)
        errs.append((rmse_true, rmse_off))
    errs = np.array(errs)
    assert np.all(np.diff(errs[:, 1]) > 0)  # grows with rate
    assert errs[-1, 1] > 2 * errs[0, 1]
    assert np.all(np.diff(errs[:, 0]) <= 0)  # while with true positions it falls
    assert errs[-1, 1] > 2 * errs[-1, 0]


def test_masked_readings_are_left_out(positions8):
    rng = np.random.default_rng(9)
    s, w, dw = random_motion(rng, 40, rate=10.0)
    ya, yg = readings(rng, positions8, s, w, dw)
    av = np.ones((40, 8), bool)
    gv = np.ones((40, 8), bool)
    av[::3, 5] = False
    gv[::2, 1] = False
    ya_bad, yg_bad = ya.copy(), yg.copy()
    ya_bad[~av] = np.nan  # masked readings may be garbage; they must not leak
    yg_bad[~gv] = 1e6
    est = estimate_motion(ya_bad, yg_bad, positions8, accel_std=SA, gyro_std=SG,
                          accel_valid=av, gyro_valid=gv)
    assert est.determined.all()
    keep_a = [k for k in range(8) if k != 5]
    keep_g = [j for j in range(8) if j != 1]
    ref = estimate_motion(ya[::6][:, keep_a], yg[::6][:, keep_g], positions8[keep_a],
                          accel_std=SA, gyro_std=SG)
    np.testing.assert_allclose(est.w[::6], ref.w, atol=1e-12)
    np.testing.assert_allclose(est.dw[::6], ref.dw, atol=1e-8)


def test_undetermined_samples_are_nan_and_flagged(positions8):
    rng = np.random.default_rng(10)
    s, w, dw = random_motion(rng, 10, rate=10.0)
    ya, yg = readings(rng, positions8, s, w, dw)
    av = np.ones((10, 8), bool)
    gv = np.ones((10, 8), bool)
    gv[2] = False  # no gyroscope: ω's sign is lost
    av[4, 2:] = False  # two accelerometers left: ω̇ along their baseline is lost
    est = estimate_motion(ya, yg, positions8, accel_std=SA, gyro_std=SG,
                          accel_valid=av, gyro_valid=gv)
    assert not est.determined[2] and not est.determined[4]
    assert np.isnan(est.w[[2, 4]]).all() and np.isnan(est.cov[[2, 4]]).all()
    assert est.determined[[0, 1, 3, 5]].all() and np.isfinite(est.w[[0, 1, 3, 5]]).all()


def test_collinear_positions_cannot_determine_motion():
    rng = np.random.default_rng(11)
    r = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]])
    s, w, dw = random_motion(rng, 3, rate=10.0)
    ya, yg = readings(rng, r, s, w, dw)
    est = estimate_motion(ya, yg, r, accel_std=SA, gyro_std=SG)
    assert not est.determined.any() and np.isnan(est.s).all()


@pytest.mark.parametrize("kwargs, match", [
    (dict(accel=np.zeros((5, 7, 3))), r"accel must have shape \(n, 8, 3\)"),
    (dict(gyro=np.zeros((4, 8, 3))), r"gyro must have shape \(5, G, 3\)"),
    (dict(accel_std=np.ones(3)), r"accel_std must be a positive scalar or have shape \(8,\)"),
    (dict(gyro_std=-1.0), "gyro_std must be a positive scalar .*every σ finite and > 0"),
    (dict(accel_valid=np.ones((5, 3), bool)), r"accel_valid must have shape \(5, 8\)"),
])
def test_bad_input_is_named(positions8, kwargs, match):
    args = dict(accel=np.zeros((5, 8, 3)), gyro=np.zeros((5, 8, 3)), accel_std=SA, gyro_std=SG)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        estimate_motion(args.pop("accel"), args.pop("gyro"), positions8, **args)


def test_intrinsics_enter_the_likelihood_exactly(positions8):
    # With gains and biases, the estimate is the ML estimate of the raw
    # readings: the optimum of the full weighted least-squares problem.
    rng = np.random.default_rng(12)
    K = G = 8
    Ta = np.eye(3) + 0.05 * rng.normal(size=(K, 3, 3))
    Tg = np.eye(3) + 0.05 * rng.normal(size=(G, 3, 3))
    ba, bg = 0.2 * rng.normal(size=(K, 3)), 0.05 * rng.normal(size=(G, 3))
    m = ArrayModel(positions8, accel_gain=Ta, accel_bias=ba, gyro_gain=Tg, gyro_bias=bg)
    s, w, dw = random_motion(rng, 4, rate=15.0)
    ya = m.accel(s, w, dw) + 0.3 * rng.normal(size=(4, K, 3))
    yg = m.gyro(w, G) + 0.05 * rng.normal(size=(4, G, 3))
    est = estimate_motion(ya, yg, positions8, accel_std=0.3, gyro_std=0.05, accel_gain=Ta,
                          accel_bias=ba, gyro_gain=Tg, gyro_bias=bg)
    for i in range(4):
        def resid(x):
            a = m.accel(x[None, 0:3], x[None, 3:6], x[None, 6:9])[0]
            g = m.gyro(x[None, 3:6], G)[0]
            return np.concatenate([((ya[i] - a) / 0.3).ravel(), ((yg[i] - g) / 0.05).ravel()])
        ref = least_squares(resid, np.concatenate([s[i], w[i], dw[i]]), xtol=1e-15, ftol=1e-15).x
        np.testing.assert_allclose(est.w[i], ref[3:6], atol=1e-8)
        np.testing.assert_allclose(est.s[i], ref[0:3], atol=1e-7)
    F = motion_information(est.w, positions8, accel_std=0.3, gyro_std=0.05, accel_gain=Ta,
                           gyro_gain=Tg)
    np.testing.assert_allclose(est.cov @ F, np.broadcast_to(np.eye(9), F.shape), atol=1e-8)


def test_cov_read_later_is_the_inverse_information_over_pieces_and_patterns(positions8, monkeypatch):
    # Several pieces (a small CHUNK), several patterns of valid
    # accelerometers, intrinsics and undetermined samples: the covariance
    # assembled at the first read equals the dense inverse of the Fisher
    # information of motion_information, and NaN where undetermined.
    import imuarray.fusion._batched as batched
    monkeypatch.setattr(batched, "CHUNK", 16)
    rng = np.random.default_rng(13)
    n, K = 50, 8
    Ta = np.eye(3) + 0.05 * rng.normal(size=(K, 3, 3))
    Tg = np.eye(3) + 0.05 * rng.normal(size=(K, 3, 3))
    s, w, dw = random_motion(rng, n, rate=20.0)
    m = ArrayModel(positions8, accel_gain=Ta, gyro_gain=Tg)
    ya = m.accel(s, w, dw) + SA * rng.normal(size=(n, K, 3))
    yg = m.gyro(w, K) + SG * rng.normal(size=(n, K, 3))
    av = rng.random((n, K)) > 0.15
    gv = rng.random((n, K)) > 0.2
    av[7, 2:] = False  # two accelerometers: undetermined
    gv[30] = False  # no gyroscope: undetermined
    est = estimate_motion(ya, yg, positions8, accel_std=SA, gyro_std=SG, accel_valid=av,
                          gyro_valid=gv, accel_gain=Ta, gyro_gain=Tg)
    assert not isinstance(est.__dict__["_cov"], np.ndarray)  # not assembled yet
    d = est.determined
    assert not d[7] and not d[30] and d.sum() >= n - 10
    F = motion_information(est.w[d], positions8, accel_std=SA, gyro_std=SG, accel_valid=av[d],
                           gyro_valid=gv[d], accel_gain=Ta, gyro_gain=Tg)
    dense = np.linalg.inv(F)
    sd = np.sqrt(np.diagonal(dense, axis1=1, axis2=2))
    np.testing.assert_allclose(est.cov[d] / (sd[:, :, None] * sd[:, None, :]),
                               dense / (sd[:, :, None] * sd[:, None, :]), rtol=0, atol=1e-10)
    assert np.isnan(est.cov[~d]).all()
    np.testing.assert_allclose(est.std[d], sd, rtol=1e-10)


def test_concatenated_pieces_equal_one_call(positions8):
    rng = np.random.default_rng(14)
    s, w, dw = random_motion(rng, 30, rate=10.0)
    ya, yg = readings(rng, positions8, s, w, dw)
    whole = estimate_motion(ya, yg, positions8, accel_std=SA, gyro_std=SG)
    parts = [estimate_motion(ya[a:a + 10], yg[a:a + 10], positions8, accel_std=SA, gyro_std=SG)
             for a in (0, 10, 20)]
    parts[1].cov  # one part read before, the others not
    both = Motion.concatenate(parts)
    for f in ("converged", "determined"):
        np.testing.assert_array_equal(getattr(both, f), getattr(whole, f))
    for f in ("s", "w", "dw"):  # the same to rounding (BLAS rounds by a row's place)
        np.testing.assert_allclose(getattr(both, f), getattr(whole, f), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(both.cov, whole.cov, rtol=1e-12, atol=0)
    assert both.iterations == max(p.iterations for p in parts)


def test_memory_layout_of_the_readings_does_not_matter(positions8):
    # Readings stored axis-major ([3][K] per sample, as Eq. 1's vectorised
    # readings come) or triad-major, with masked readings set to NaN.
    rng = np.random.default_rng(15)
    s, w, dw = random_motion(rng, 40, rate=10.0)
    ya, yg = readings(rng, positions8, s, w, dw)
    av = rng.random((40, 8)) > 0.1
    ya[~av] = np.nan
    est = {}
    for layout in ("axis-major", "triad-major"):
        a = np.ascontiguousarray(ya.transpose(0, 2, 1)).transpose(0, 2, 1)
        g = np.ascontiguousarray(yg.transpose(0, 2, 1)).transpose(0, 2, 1)
        if layout == "triad-major":
            a, g = np.ascontiguousarray(a), np.ascontiguousarray(g)
        assert a.flags.c_contiguous == (layout == "triad-major")
        est[layout] = estimate_motion(a, g, positions8, accel_std=SA, gyro_std=SG,
                                      accel_valid=av)
    e1, e2 = est.values()
    assert e1.determined.all() and e2.determined.all()
    np.testing.assert_allclose(e1.w, e2.w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(e1.dw, e2.dw, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(e1.cov, e2.cov, rtol=1e-10, atol=0)
