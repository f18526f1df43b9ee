"""Per-sample weights in the full model's calibrator: a sample's
accelerometer (gyroscope) readings with their inverse variance scaled by a
weight of their own. The structured accumulation and back-substitution stay
exact against the generic Schur complement on the weighted blocks, with and
without masks; equal weights of c are the problem with σ/√c."""

import numpy as np
import pytest

from imuarray.calibration._structured_full import StructuredFull
from imuarray.calibration._structured_positions import StructuredPositions
from imuarray.calibration.problem import Data, Layout, Params
from imuarray.datasets import mimu4444, simulate
from schur_checks import assert_same, assert_step_same, generic


def weighted_data(lg, rng, *, masks):
    n, K = lg.accel_valid.shape
    av, gv = lg.accel_valid.copy(), lg.gyro_valid.copy()
    if masks:
        av[::5, 3] = av[::7, 1] = False
        gv[::3, 2] = gv[::4, 5] = False
    t = lg.truth
    return Data(lg.accel, lg.gyro, av, gv, t.accel_std, t.gyro_std,
                accel_weight=np.exp(rng.normal(0.0, 1.0, n)),
                gyro_weight=np.exp(rng.normal(0.0, 1.0, n)))


def state(lg, rng):
    t = lg.truth
    r = t.positions - t.positions[0]
    prm = Params(r + 1e-3 * rng.normal(size=(8, 3)),
                 t.accel_gain + 0.02 * rng.normal(size=(8, 3, 3)), t.accel_bias,
                 t.gyro_gain + 0.02 * rng.normal(size=(8, 3, 3)), t.gyro_bias)
    x = np.concatenate([t.s, t.w, t.dw], axis=1)
    return prm, x + 0.01 * rng.normal(size=x.shape)


@pytest.mark.parametrize("masks", [False, True])
def test_structured_full_with_sample_weights_equals_the_generic_schur(masks):
    lg = simulate(mimu4444(corners=True), duration=1.5, rate=100.0, seed=51, n_poses=0)
    rng = np.random.default_rng(51)
    data = weighted_data(lg, rng, masks=masks)
    layout = Layout(8, 8, full=True, reference=0)
    prm, x = state(lg, rng)
    seg = (np.arange(data.n) * 7) % 13
    ref, blk = generic(prm, x, data, layout, seg)
    sa = StructuredFull(data, layout)
    ours = sa.accumulate(prm, x, score_segment=seg, n_segments=13, chunk=53, workers=2, keep=True)
    assert_same(ours, ref)
    # the weights matter: the unweighted equations differ by far more than the tolerance
    plain = StructuredFull(Data(data.accel, data.gyro, data.accel_valid, data.gyro_valid,
                                data.accel_std, data.gyro_std), layout).accumulate(prm, x)
    assert np.abs(plain.S - ref.S).max() > 1e-3 * np.abs(ref.S).max()
    assert_step_same(sa, ours, ref, blk, layout, prm, x, data, rng)


def test_equal_weights_are_the_noise_levels_scaled():
    # weights of 4 on every accelerometer and 9 on every gyroscope reading:
    # the equations of σ_a/2 and σ_g/3
    lg = simulate(mimu4444(corners=True), duration=1.0, rate=100.0, seed=52, n_poses=0)
    rng = np.random.default_rng(52)
    t = lg.truth
    n = lg.n_samples
    w = Data(lg.accel, lg.gyro, lg.accel_valid, lg.gyro_valid, t.accel_std, t.gyro_std,
             accel_weight=np.full(n, 4.0), gyro_weight=np.full(n, 9.0))
    s = Data(lg.accel, lg.gyro, lg.accel_valid, lg.gyro_valid, t.accel_std / 2, t.gyro_std / 3)
    layout = Layout(8, 8, full=True, reference=0)
    prm, x = state(lg, rng)
    seg = np.arange(n) // 20
    a = StructuredFull(w, layout).accumulate(prm, x, score_segment=seg, n_segments=seg.max() + 1)
    b = StructuredFull(s, layout).accumulate(prm, x, score_segment=seg, n_segments=seg.max() + 1)
    assert_same(a, b)


def test_positions_model_refuses_sample_weights():
    lg = simulate(mimu4444(corners=True), duration=1.0, rate=100.0, seed=53, n_poses=0)
    data = weighted_data(lg, np.random.default_rng(53), masks=False)
    with pytest.raises(ValueError, match="per-sample weights are implemented for the full model"):
        StructuredPositions(data, Layout(8, 8, full=False, reference=0))


def test_calibration_with_negligible_weights_equals_leaving_the_samples_out():
    # The weights are given per sample of the log: samples 300..499 weighted
    # by 1e-12 give the positions of the calibration without them (masked).
    from imuarray.calibration.calibrate import _calibrate
    from imuarray.datasets import ArrayLog

    lg = simulate(mimu4444(corners=True), duration=12.0, rate=100.0, seed=54, n_poses=6,
                  pose_duration=0.5, timing=None)
    n = lg.n_samples
    moving = np.flatnonzero(np.asarray(lg.pose) < 0)
    out = moving[300:500]
    wa, wg = np.ones(n), np.ones(n)
    wa[out] = wg[out] = 1e-12
    opts = dict(model="full", method="gauss-newton", reference=0, initial=None,
                accel_std=lg.truth.accel_std, gyro_std=lg.truth.gyro_std, max_iter=None,
                tol=1e-14, progress=False, gravity=9.80665, covariance="white",
                segment_seconds=0.5, excitation_threshold=1e-3, workers=1)
    weighted = _calibrate(lg, sample_weights=(wa, wg), **opts)
    av, gv = lg.accel_valid.copy(), lg.gyro_valid.copy()
    av[out] = gv[out] = False
    masked = ArrayLog(lg.time, lg.accel, lg.gyro, board=lg.board, accel_valid=av,
                      gyro_valid=gv, pose=lg.pose)
    left_out = _calibrate(masked, **opts)
    plain = _calibrate(lg, **opts)
    np.testing.assert_allclose(weighted.positions, left_out.positions, rtol=0, atol=1e-9)
    assert np.abs(plain.positions - left_out.positions).max() > 1e-6  # the samples matter
    with pytest.raises(ValueError, match="sample_weights need model='full'"):
        _calibrate(lg, sample_weights=(wa, wg), **{**opts, "model": "positions"})
    with pytest.raises(ValueError, match="two arrays of"):
        _calibrate(lg, sample_weights=(wa[:-1], wg), **opts)
