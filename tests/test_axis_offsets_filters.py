"""Each accelerometer axis at its own sensing point (the accelerometer size
effect: P. G. Savage, "Strapdown Analytics", Strapdown Associates, 2000) in
the streaming filters: the shared model's one-sample term and Jacobian, the
EKF's measurement (compiled loops and numpy reference alike), zeros leaving
both filters bit for bit as without offsets, and, on simulated logs whose
bottom-side triads read their x and y axes 0.5 mm further along their own
axis, positions that end closer to the truth with the true offsets than
without them or with them reversed."""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from imuarray.fusion.ekf import ArrayEKF
from imuarray.fusion.model import (MOTION_SLICES, accel_physical, axis_offset_accel,
                                   axis_offset_linearization)
from imuarray.fusion.online import OnlineCalibrator

from test_ekf import ACCEL_STD, GYRO_STD, board8, handheld_motion, random_filter, samples
from test_model import numeric_jacobian

CHI2_21_999 = 46.797  # χ²(21) quantile at 0.999


def bottom_offsets(K, along=5e-4):
    """The bottom-side triads' (odd indices) x and y axes ``along`` m
    further along their own axis, as the real board shows."""
    d = np.zeros((K, 3, 3))
    d[1::2, 0, 0] = d[1::2, 1, 1] = along
    return d


def test_one_sample_term_is_eq1_at_each_axis_point_and_its_jacobian():
    rng = np.random.default_rng(3)
    r = 0.01 * rng.standard_normal((5, 3))
    d = 1e-3 * rng.standard_normal((5, 3, 3))
    for _ in range(4):
        x = np.r_[rng.normal(0, 5, 3), rng.normal(0, 8, 3), rng.normal(0, 500, 3)]
        a, J = axis_offset_linearization(x[3:6], x[6:9], d)
        np.testing.assert_allclose(a, axis_offset_accel(x[None, 3:6], x[None, 6:9], d)[0],
                                   rtol=1e-12, atol=1e-15)
        # Eq. 1 plus the term is, axis by axis, Eq. 1 at r_k + δ_ka
        full = accel_physical(x[None, 0:3], x[None, 3:6], x[None, 6:9], r)[0] + a
        for k in range(5):
            for ax in range(3):
                at = accel_physical(x[None, 0:3], x[None, 3:6], x[None, 6:9],
                                    (r[k] + d[k, ax])[None])[0, 0, ax]
                assert full[k, ax] == pytest.approx(at, rel=1e-12, abs=1e-12)
        f = lambda x: axis_offset_linearization(x[3:6], x[6:9], d)[0]
        np.testing.assert_allclose(J, numeric_jacobian(f, x), rtol=1e-6, atol=1e-9)
        assert not J[..., 0:3].any()


def test_ekf_measurement_with_offsets_matches_finite_differences():
    """Prediction and dense Jacobian in the whole state (motion, positions,
    biases): the offsets change the motion columns, not the positions'."""
    rng = np.random.default_rng(5)
    d = 1e-3 * rng.standard_normal((5, 3, 3))
    ekf, _, _ = random_filter(rng, accel_bias_std=0.1, axis_offsets=d)
    plain, _, _ = random_filter(np.random.default_rng(5), accel_bias_std=0.1)
    plain.x = ekf.x
    x0 = ekf.x

    def h(x):
        ekf.x = x
        return ekf.linearize()[0].ravel()

    H = ekf.measurement_matrix(1)[:15]
    np.testing.assert_allclose(H, numeric_jacobian(h, x0), rtol=1e-6, atol=1e-8)
    ekf.x = x0
    H0 = plain.measurement_matrix(1)[:15]
    np.testing.assert_array_equal(H[:, 9:], H0[:, 9:])
    assert np.abs(H[:, 3:9] - H0[:, 3:9]).max() > 1e-4
    w, dw = x0[MOTION_SLICES["w"]], x0[MOTION_SLICES["dw"]]
    np.testing.assert_allclose(ekf.linearize()[0] - plain.linearize()[0],
                               axis_offset_accel(w[None], dw[None], d)[0], rtol=1e-10, atol=1e-13)


def test_ekf_step_with_offsets_equals_the_numpy_reference():
    d = 1e-3 * np.random.default_rng(7).standard_normal((5, 3, 3))
    out = []
    for kernels in ("numba", "numpy"):
        ekf, accel, gyro = random_filter(np.random.default_rng(2), axis_offsets=d)
        ekf.kernels = kernels
        res = ekf.update(accel, gyro)
        ekf.predict(0.016)
        out.append((ekf, res))
    (a, ra), (b, rb) = out
    sd = np.sqrt(np.diagonal(b.P))
    np.testing.assert_allclose((a.x - b.x) / sd, 0, atol=1e-9)
    np.testing.assert_allclose(ra.accel_nis, rb.accel_nis, rtol=1e-9)
    np.testing.assert_allclose(ra.nis, rb.nis, rtol=1e-9)


def test_from_calibration_takes_the_calibrations_offsets():
    d = bottom_offsets(4)
    cal = SimpleNamespace(positions=board8()[:4], position_cov=np.tile(1e-8 * np.eye(3), (4, 1, 1)),
                          reference=0, accel_gain=None, accel_bias=None, gyro_gain=None,
                          gyro_bias=None, accel_std=0.01, gyro_std=0.002, axis_offsets=d)
    assert np.array_equal(ArrayEKF.from_calibration(cal).axis_offsets, d)
    del cal.axis_offsets  # a calibration without them: one point per triad
    assert ArrayEKF.from_calibration(cal).axis_offsets is None
    with pytest.raises(ValueError, match=r"axis_offsets must be finite offsets in m of shape "
                                         r"\(4, 3, 3\)"):
        ArrayEKF(board8()[:4], accel_std=0.01, gyro_std=0.01, axis_offsets=np.zeros((4, 3)))


def _ekf_case(seed, n=1250, rate=62.5):
    """The 8-IMU board, hand-held motion at 62.5 Hz, the bottom triads' x and
    y axes read 0.5 mm out along their own axis; start 1 mm off."""
    rng = np.random.default_rng(seed)
    r = board8()
    t = np.arange(n) / rate
    s, w, dw = handheld_motion(rng, t)
    d = bottom_offsets(8)
    accel = (accel_physical(s, w, dw, r) + axis_offset_accel(w, dw, d)
             + ACCEL_STD * rng.standard_normal((n, 8, 3)))
    gyro = w[:, None, :] + GYRO_STD * rng.standard_normal((n, 8, 3))
    r0 = r + 1e-3 * rng.standard_normal(r.shape)
    r0[0] = 0.0
    return r, r0, d, samples(t, accel, gyro)


def _block_nees(err, cov):
    """Σ_k e_kᵀ C_k⁻¹ e_k over the non-reference triads (the filter's
    per-triad blocks; 21 dof)."""
    return float(sum(e @ np.linalg.solve(C, e) for e, C in zip(err[1:], cov[1:])))


def test_ekf_with_the_true_offsets_ends_closer_to_the_truth():
    r, r0, d, data = _ekf_case(0)
    out = {}
    for name, delta in (("none", None), ("true", d), ("reversed", -d)):
        res = ArrayEKF(r0, accel_std=ACCEL_STD, gyro_std=GYRO_STD, axis_offsets=delta).run(data)
        err = res.final_positions - r
        out[name] = (np.sqrt(np.mean(err[1:] ** 2)), _block_nees(err, res.final_position_cov))
    # measured (seeds 0-2, 30 s): none 129-165 µm, true 13-32 µm, reversed 249-320 µm
    assert out["true"][0] < 0.3 * out["none"][0]
    assert out["reversed"][0] > 1.5 * out["none"][0]
    assert out["true"][1] < CHI2_21_999 < out["none"][1]


def test_zero_offsets_leave_the_ekf_bit_for_bit():
    r, r0, _, data = _ekf_case(1, n=200)
    a = ArrayEKF(r0, accel_std=ACCEL_STD, gyro_std=GYRO_STD).run(data)
    b = ArrayEKF(r0, accel_std=ACCEL_STD, gyro_std=GYRO_STD,
                 axis_offsets=np.zeros((8, 3, 3))).run(data)
    for name in ("positions", "omega", "nis", "position_std"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.final_position_cov, b.final_position_cov)


def _handheld_log(seed, duration, offsets):
    """The ``mimu4444-handheld`` regime (62.5 Hz, 12 static poses first),
    simultaneous read-out, each bottom triad's x and y axes at its own point."""
    from imuarray.datasets import mimu4444
    from imuarray.datasets.simulator import Regime

    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"), n_poses=12, timing=None,
                                 axis_offsets=offsets)
    return regime.simulate(mimu4444(corners=True), duration=duration, seed=seed)


@pytest.fixture(scope="module")
def online_offsets_runs():
    """The online filter from the nominal layout on one 30 s hand-held log
    with offsets: without them, with the true ones and with them reversed."""
    from imuarray.calibration.solvers import truth_in_gauge

    d = bottom_offsets(8)
    log = _handheld_log(0, 30.0, d)
    tr = log.truth
    truth = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                           tr.gyro_bias).r
    out = {}
    for name, delta in (("none", None), ("true", d), ("reversed", -d)):
        f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, axis_offsets=delta)
        res = f.run(log)
        e = (res.final_positions - truth)[1:].ravel()
        out[name] = dict(rms=np.sqrt(np.mean(e ** 2)), res=res, filter=f,
                         nees=e @ np.linalg.solve(res.final_position_cov.reshape(21, 21), e))
    return out


def test_online_with_the_true_offsets_ends_closer_to_the_truth(online_offsets_runs):
    o = online_offsets_runs
    # measured (seed 0): none 82.4 µm (NEES 806), true 14.1 µm (20.2), reversed
    # 147.5 µm (1155)
    assert o["true"]["rms"] < 0.2 * o["none"]["rms"]
    assert o["reversed"]["rms"] > 1.5 * o["none"]["rms"]
    assert o["true"]["nees"] < CHI2_21_999 < o["none"]["nees"]
    # the readings fit the model: their misfit is the white noise's (true
    # 0.96, none 3.77; the filters' misfit scales are in units of their
    # misfit weights)
    misfit = {k: o[k]["filter"].white_misfit for k in ("true", "none")}
    assert 0.9 < misfit["true"] < 1.1 < 2.0 < misfit["none"], misfit


def test_zero_offsets_leave_the_online_filter_bit_for_bit():
    log = _handheld_log(2, 12.0, None)
    runs = [OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro, axis_offsets=d).run(log)
            for d in (None, np.zeros((8, 3, 3)))]
    a, b = runs
    for name in ("positions", "omega", "position_std", "nis"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.final_position_cov, b.final_position_cov)


def test_timed_fit_with_the_offsets_fits_their_readings():
    """The online filter's timed fit on noiseless simultaneous readings
    whose axes sit at their own points: with the offsets the motion is the
    truth and the timing terms vanish; without them the fit misses."""
    from imuarray.fusion._online_timed import timed_fit

    rng = np.random.default_rng(9)
    r = board8()
    d = bottom_offsets(8)
    s, w, dw = np.array([0.5, -1.0, 9.8]), np.array([4.0, -3.0, 6.0]), np.array([900.0, -400, 700])
    ya = accel_physical(s[None], w[None], dw[None], r)[0] + axis_offset_accel(w[None], dw[None], d)[0]
    yg = np.tile(w, (8, 1))
    I = np.tile(np.eye(3), (8, 1, 1))
    m0 = np.r_[s, w, dw] + rng.normal(0, 1e-3, 9)
    kw = dict(period=1e-3, remainder_std=0.06e-3)
    args = (ya, yg, np.full(8, 1 / 0.01), np.full(8, 1 / 0.001), I, np.zeros((8, 3)), I,
            np.zeros((8, 3)), r, m0, np.zeros(8), 0.0)
    da, dg, z = timed_fit(*args, axis_offsets=d, **kw)[:3]
    np.testing.assert_allclose(z[:9], np.r_[s, w, dw], rtol=0, atol=1e-6)
    assert np.abs(da).max() < 1e-9 and np.abs(dg).max() < 1e-9
    z_plain = timed_fit(*args, **kw)[2]  # measured: ω̇ off by 0.14 rad/s²
    assert np.abs(z_plain[:9] - np.r_[s, w, dw]).max() > 0.05
