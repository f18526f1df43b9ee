"""Per-axis sensing points in the calibration (``imuarray.calibration.axis_points``):
known offsets removed from the readings, the positions' sensitivity to them,
and the per-sample misfit weights."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imuarray.calibration import calibrate
from imuarray.calibration.axis_points import (misfit_weights, offset_position_sensitivity,
                                              resolve_axis_offsets)
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.calibration.timing import TimingData, moving_timing_data
from imuarray.datasets import mimu4444, segment_static, simulate
from imuarray.datasets.simulator import Regime


def _bottom_offsets(K, along):
    """The bottom-side triads' (odd indices) x and y axes ``along`` m further
    along their own axis, as the real board shows."""
    d = np.zeros((K, 3, 3))
    d[1::2, 0, 0] = d[1::2, 1, 1] = along
    return d


def _rel(r):
    return r[1:] - r[:1]


@pytest.fixture(scope="module")
def offset_log():
    """A 62.5 Hz hand-held log whose bottom triads' x and y axes sense 0.5 mm
    further along their own axis (the simulator reads each axis at its own
    point and instant)."""
    board = mimu4444(corners=True)
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"),
                                 axis_offsets=_bottom_offsets(board.n_accel, 5e-4))
    return regime.simulate(board, duration=90.0, seed=4)


def test_known_offsets_bring_the_positions_to_the_truth(offset_log):
    tr = offset_log.truth
    true = _rel(truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain,
                               tr.gyro_bias).r)
    with_, without = (calibrate(offset_log, model="full", axis_offsets=d)
                      for d in (tr.axis_offsets, "off"))
    err_with = np.sqrt(np.mean((_rel(with_.positions) - true) ** 2))
    err_without = np.sqrt(np.mean((_rel(without.positions) - true) ** 2))
    sig = np.sqrt(np.mean(with_.position_std[1:] ** 2))
    # the offsets move the points by about 100 µm: without them the error is
    # 3–4 σ (seeds 4, 5: 96, 127 µm, σ 30 µm), with them 1.4 σ (41, 42 µm)
    assert with_.timing is not None
    assert err_without > 2.5 * sig, (err_without, sig)
    assert err_with < 0.5 * err_without, (err_with, err_without)
    assert err_with < 1.7 * sig, (err_with, sig)
    assert with_.metadata["axis_offsets"].startswith("removed")
    assert "axis_offsets" not in without.metadata


def test_zero_offsets_leave_the_calibration_as_it_is():
    log_ = simulate(mimu4444(corners=True), duration=6.0, rate=100.0, seed=2, n_poses=0)
    a = calibrate(log_, accel_std=0.04, gyro_std=0.0035)
    b = calibrate(log_, accel_std=0.04, gyro_std=0.0035, axis_offsets=np.zeros((8, 3, 3)))
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.position_cov, b.position_cov)


def test_the_sensitivity_predicts_how_the_positions_move():
    """``offset_position_sensitivity`` against calibrating twice: offsets
    changed by a random 0.2 mm move the positions as ``G Δδ`` says."""
    board = mimu4444(corners=True)
    log_ = simulate(board, duration=40.0, rate=100.0, seed=5, n_poses=12)
    rng = np.random.default_rng(11)
    d0 = _bottom_offsets(board.n_accel, 4e-4)
    dd = rng.normal(scale=2e-4, size=d0.shape)
    dd[0] = 0.0
    c0, c1 = (calibrate(log_, model="full", timing="off", axis_offsets=d) for d in (d0, d0 + dd))
    pose = np.asarray(segment_static(log_).pose)
    idx, pb, (s, w, dw) = moving_timing_data(log_.with_pose(pose), c0, pose)
    ok = np.all(np.isfinite(dw), axis=1)
    G = offset_position_sensitivity(w[ok], dw[ok], c0.positions, pb.accel_valid[ok],
                                    c0.accel_std, reference=0)
    moved = _rel(c1.positions) - _rel(c0.positions)
    predicted = (G @ dd.ravel()).reshape(-1, 3)[1:]
    rms = np.sqrt(np.mean(moved ** 2))
    assert rms > 20e-6  # the change is far above the solver's tolerance
    assert 0.85 < np.sqrt(np.mean(predicted ** 2)) / rms < 1.15
    assert np.sqrt(np.mean((predicted - moved) ** 2)) < 0.3 * rms


def test_misfit_weights_follow_the_misfit_of_like_motion():
    """Residuals whose variance grows with |ω|: each sample's weight is the
    inverse of the variance of its motion's cell, floored at the white
    noise."""
    rng = np.random.default_rng(7)
    n, K = 20000, 4
    w = rng.normal(size=(n, 3)) * rng.uniform(0.1, 40.0, size=(n, 1))
    dw = rng.normal(scale=100.0, size=(n, 3))
    f = 1.0 + (np.linalg.norm(w, axis=1) / 10.0) ** 2  # variance, units of the white
    r = np.zeros((K, 3))
    eye = np.broadcast_to(np.eye(3), (K, 3, 3)).copy()
    sa, sg = np.full(K, 0.04), np.full(K, 0.003)
    from imuarray.fusion.model import accel_physical

    s = rng.normal(size=(n, 3))
    accel = accel_physical(s, w, dw, r) + rng.normal(size=(n, K, 3)) * sa[:, None] * np.sqrt(f)[:, None, None]
    gyro = w[:, None, :] + rng.normal(size=(n, K, 3)) * sg[:, None]
    ones = np.ones((n, K), bool)
    pb = TimingData(np.arange(n) / 62.5, accel, gyro, ones, ones, eye, np.zeros((K, 3)),
                    eye.copy(), np.zeros((K, 3)), r, sa, sg)
    idx = np.arange(n) + 5
    wa, wg, info = misfit_weights(idx, pb, (s, w, dw), n + 10)
    assert np.all(wa[:5] == 1.0) and np.all(wa[-5:] == 1.0)
    fast = np.linalg.norm(w, axis=1) > 30.0
    # within a cell |ω| varies; the weights follow 1/f on average to ~10 %
    ratio = wa[idx][fast] * f[fast]
    assert 0.85 < np.median(ratio) < 1.15
    slow = np.linalg.norm(w, axis=1) < 3.0
    assert np.median(wa[idx][slow]) > 0.8
    # the gyroscopes fit their white noise: weights at the floor's 1, within chance
    assert np.median(wg[idx]) > 0.9
    assert info["accel_misfit"] > 5.0


def test_bad_axis_offsets_are_refused():
    log_ = simulate(mimu4444(corners=True), duration=2.0, rate=100.0, seed=1, n_poses=0)
    with pytest.raises(ValueError, match="shape"):
        resolve_axis_offsets(log_, np.zeros((7, 3, 3)))
    with pytest.raises(ValueError, match="1 cm"):
        resolve_axis_offsets(log_, np.full((8, 3, 3), 0.02))
    with pytest.raises(ValueError, match="axis_offsets must be one of"):
        resolve_axis_offsets(log_, "boards")
    with pytest.raises(ValueError, match="weights must be one of"):
        calibrate(log_, weights="on")


def test_apply_removes_what_the_offsets_add():
    """The same simulated motion and noise read at per-axis points and at one
    point per triad: after apply() with the offsets the two corrected logs
    agree to a small part of what the offsets add."""
    board = mimu4444(corners=True)
    kw = dict(duration=30.0, rate=100.0, seed=6, n_poses=12)
    d = _bottom_offsets(board.n_accel, 1e-3)
    log_, plain = simulate(board, axis_offsets=d, **kw), simulate(board, **kw)
    cal = calibrate(log_, model="full", timing="off", axis_offsets=d)
    one_point = dataclasses.replace(cal, axis_offsets=None, axis_offset_std=None)
    out, ref = cal.apply(log_), one_point.apply(plain)
    assert out.board.axis_offsets is None
    ok = log_.accel_valid & plain.accel_valid
    added = np.sqrt(np.mean((log_.accel - plain.accel)[ok] ** 2))
    left = np.sqrt(np.mean((out.accel - ref.accel)[ok] ** 2))
    untouched = np.sqrt(np.mean((one_point.apply(log_).accel - ref.accel)[ok] ** 2))
    assert added > 0.02  # m/s² (0.031 measured): about the white noise
    assert untouched > 0.9 * added
    assert left < 0.03 * added, (left, added)  # 0.7 % measured
