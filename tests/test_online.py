"""The online self-calibrating filter (imuarray.fusion.online) on simulated
logs: it is the streaming form of the batch calibrator (same optimum within a
fraction of σ), its σ and NIS are consistent on data that fit the model, and
its errors say what to do."""

import numpy as np
import pytest

from imuarray.calibration import calibrate
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.datasets import ArrayLog, Board, simulate
from imuarray.datasets.simulator import ACCEL_NOISE_DENSITY as ACCEL_DENSITY
from imuarray.datasets.simulator import GYRO_NOISE_DENSITY as GYRO_DENSITY
from imuarray.fusion.model import accel_physical, remove_intrinsics
from imuarray.fusion.online import OnlineCalibrator

from conftest import mimu4444_positions

R8 = mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]



def _log(seed, *, duration=40.0, n_poses=12, intrinsics=True, noise=1.0):
    """8 IMUs at 62.5 Hz; ``noise`` scales the simulator's white noise (30:
    the size of the real boards' misfit)."""
    board = Board.from_positions(R8 - R8[0])
    kw = {} if intrinsics else dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0,
                                    gyro_bias_std=0.0)
    return simulate(board, duration=duration, rate=62.5, seed=seed, n_poses=n_poses,
                    peak_rate=np.deg2rad(800.0), accel_noise_density=noise * ACCEL_DENSITY,
                    gyro_noise_density=noise * GYRO_DENSITY, **kw)


@pytest.fixture(scope="module")
def sim_full():
    """One simulated log with intrinsics and 12 static poses, the filter
    from the nominal layout and the batch full model on the same log."""
    log = _log(11)
    f = OnlineCalibrator(log.board.positions, n_gyro=log.n_gyro)
    res = f.run(log)
    cal = calibrate(log, model="full")
    return log, f, res, cal


def test_known_intrinsics_streaming_equals_the_batch_positions_model():
    """With the intrinsics known the filter is the streaming form of
    ``calibrate(model="positions")``: same optimum within a small part of σ."""
    log = _log(11)
    t = truth_in_gauge(log.truth.positions, log.truth.accel_gain, log.truth.accel_bias,
                       log.truth.gyro_gain, log.truth.gyro_bias)
    corrected = ArrayLog(log.time, remove_intrinsics(log.accel, gain=t.Ta, bias=t.ba),
                         remove_intrinsics(log.gyro, gain=t.Tg, bias=t.bg), board=log.board,
                         accel_valid=log.accel_valid, gyro_valid=log.gyro_valid, pose=log.pose)
    cal = calibrate(corrected, model="positions", accel_std=0.0308, gyro_std=6.9e-4)
    f = OnlineCalibrator(log.board.positions, n_gyro=8, intrinsics="fixed", accel_std=0.0308,
                         gyro_std=6.9e-4, huber=None)
    res = f.run(corrected)
    sd = np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:]
    d = (res.final_positions - cal.positions)[1:] / sd
    assert np.sqrt(np.mean(d ** 2)) < 0.15, np.round(d, 2)  # measured 0.05
    ratio = np.sqrt(np.diag(res.final_position_cov.reshape(21, 21))) / sd.ravel()
    assert 0.8 < np.median(ratio) < 1.25


def test_nis_and_misfit_scale_are_one_on_white_noise(sim_full):
    log, f, res, cal = sim_full
    # white noise: the misfit scales are the noise (κ ≈ 1) and NIS/dof ≈ 1
    assert 0.9 < res.misfit_scale < 1.1 and 0.8 < f.local_misfit < 1.25
    assert 0.93 < res.mean_nis_dof < 1.07
    assert res.nothing_share == 0.0 and res.downweighted_share < 0.01


def test_static_poses_give_the_noise_levels_and_intrinsics(sim_full):
    log, f, res, cal = sim_full
    assert res.n_static_poses == 12
    np.testing.assert_allclose(f.accel_bias, cal.accel_bias, atol=5e-3)
    np.testing.assert_allclose(f.accel_gain, cal.accel_gain, atol=5e-4)
    # the pooled within-pose scatter, as the batch calibrator estimates it
    lvl = OnlineCalibrator(log.board.positions, n_gyro=8)
    for p in range(12):
        sel = log.pose == p
        a, g = log.accel[sel], log.gyro[sel]
        lvl.update_static(a.mean(0), np.full(8, sel.sum()), g.mean(0), np.full(8, sel.sum()),
                          accel_scatter=((a - a.mean(0)) ** 2).sum(axis=(0, 2)),
                          gyro_scatter=((g - g.mean(0)) ** 2).sum(axis=(0, 2)))
    np.testing.assert_allclose(lvl.accel_std, cal.accel_std, rtol=1e-9)
    np.testing.assert_allclose(lvl.gyro_std, cal.gyro_std, rtol=1e-9)


def test_known_intrinsics_one_sample_fits_the_motion_exactly():
    rng = np.random.default_rng(3)
    r = R8 - R8[0]
    f = OnlineCalibrator(r, accel_std=0.01, gyro_std=0.001, n_gyro=8, intrinsics="fixed")
    s, w, dw = rng.normal(size=3) * 5, rng.normal(size=3) * 8, rng.normal(size=3) * 300
    a = accel_physical(s[None], w[None], dw[None], r)[0]
    res = f.update(a, np.tile(w, (8, 1)), time=0.0)
    np.testing.assert_allclose(res.motion, np.r_[s, w, dw], atol=1e-9)
    assert res.used and res.dof == 48 - 9 and res.nis < 1e-12
    np.testing.assert_allclose(f.positions, r, atol=1e-12)  # nothing to correct


def test_outlier_is_downweighted_not_dropped():
    log = _log(5, duration=20.0, n_poses=0, intrinsics=False)
    f = OnlineCalibrator(log.board.positions, accel_std=0.04, gyro_std=0.0035,
                         n_gyro=log.n_gyro, intrinsics="fixed", initial_misfit=1.0)
    for i in range(200):
        f.update(log.accel[i], log.gyro[i], time=log.time[i], accel_valid=log.accel_valid[i],
                 gyro_valid=log.gyro_valid[i])
    a = log.accel[200].copy()
    a[3] += 5.0  # 125 σ on one triad
    res = f.update(a, log.gyro[200], time=log.time[200])
    assert 0 < res.accel_weight[3] < 0.1 and np.all(np.delete(res.accel_weight, 3) > 0.5)


def test_sample_without_gyroscope_is_left_out():
    f = OnlineCalibrator(R8, accel_std=0.04, gyro_std=0.0035, n_gyro=8, intrinsics="fixed")
    res = f.update(np.zeros((8, 3)), np.zeros((8, 3)), time=0.0, gyro_valid=np.zeros(8, bool))
    assert not res.used and res.dof == 0 and f.n_used == 0


def test_errors_say_what_to_do():
    with pytest.raises(ValueError, match="intrinsics must be one of"):
        OnlineCalibrator(R8, n_gyro=8, intrinsics="some")
    with pytest.raises(ValueError, match=r"accel_std must be a positive scalar .* every σ finite and > 0"):
        OnlineCalibrator(R8, n_gyro=8, accel_std=np.inf, gyro_std=0.01)
    log = _log(2, duration=4.0, n_poses=0)
    with pytest.raises(ValueError, match="pass accel_std= and gyro_std="):
        OnlineCalibrator(log.board.positions, n_gyro=8).run(log)


def test_unexcited_coordinates_are_named():
    f = OnlineCalibrator(R8, accel_std=0.04, gyro_std=0.0035, n_gyro=8, intrinsics="fixed")
    assert len(f.not_excited()) == 21  # nothing seen yet: the prior decides all


def test_position_nees_in_the_95_band_on_the_realistic_regime(handheld_runs):
    """Seeded Monte Carlo on the simulator's ``mimu4444-handheld`` regime
    (62.5 Hz, hand-held bursts, saturation, per-chip read-out timing, the real
    noise, shocks that grow with the rotation rate), the default filter
    (``timing="auto"``: it locks on the regime's sawtooth and corrects the
    readings; ``misfit_weights="cells"``): the position NEES at checkpoints
    every 2 s of motion (once every coordinate is excited) must lie in the
    95 % χ²(21) band at least 90 % of the time.

    Measured (seeds 0–3, 60 checkpoints; ``benchmarks/study_online_nees.py``):
    57 in the band (95.0 %), median NEES 22.7. The test can fail: with every
    σ 20 % too small (NEES × 1.44) the same checkpoints give 37 of 60
    (61.7 %), with every σ 20 % too large 53 of 60 (88.3 %)."""
    from scipy.stats import chi2

    lo, hi = chi2.ppf([0.025, 0.975], 21)
    assert all(run["filter"].timing_locked for run in handheld_runs.values())
    nees = np.concatenate([run["nees"] for run in handheld_runs.values()])
    assert nees.size >= 40
    inside = (nees > lo) & (nees < hi)
    assert np.mean(inside) >= 0.9, (np.mean(inside), np.round(nees, 1))


@pytest.fixture(scope="module")
def white_fixed():
    """The filter with known intrinsics on 20 s of white-noise motion (the
    model holds): 40 sandwich segments."""
    log = _log(7, duration=20.0, n_poses=0, intrinsics=False)
    f = OnlineCalibrator(log.board.positions, accel_std=0.0308, gyro_std=6.9e-4,
                         n_gyro=log.n_gyro, intrinsics="fixed", initial_misfit=1.0)
    for i in range(log.n_samples):
        f.update(log.accel[i], log.gyro[i], time=log.time[i], accel_valid=log.accel_valid[i],
                 gyro_valid=log.gyro_valid[i])
    return log, f


def test_corrected_block_score_is_the_leave_one_out_change(white_fixed):
    """A block's corrected score moves θ as leaving the block out does
    (the linearised delete-one-block jackknife, CR3)."""
    log, f = white_fixed
    Lam, eta = f._information()
    k = f.misfit_scale
    th = np.linalg.solve(Lam, eta)
    for a, S in f._segs[:3]:
        th_out = np.linalg.solve(Lam - S / k, eta - a / k)
        u = f._corrected_score(Lam, a - S @ th, S)
        np.testing.assert_allclose(np.linalg.solve(Lam, u), th - th_out, rtol=1e-7,
                                   atol=1e-9 * np.abs(th - th_out).max())


def test_design_effect_is_one_when_the_model_holds(white_fixed):
    """On white noise the plain scores, against what the model expects of
    them (leverages counted), give a design effect of one, and the reported
    position σ is the model's."""
    log, f = white_fixed
    U, lam, c = f._sandwich_parts()
    assert U.shape[1] == len(f._segs) + 1 and 0.0 <= lam <= 1.0
    assert 0.85 < c < 1.15, c  # measured 1.09 (σ 20 % off: 0.69 or 1.44)
    model = np.sqrt(np.diag(np.linalg.inv(f._information()[0]))[:21])
    ratio = np.sqrt(np.diag(f.position_cov.reshape(21, 21))) / model
    assert 0.85 < np.median(ratio) < 1.15, np.round(ratio, 2)  # measured 1.04
