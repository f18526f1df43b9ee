"""Each reading's own instant: carried by ArrayLog, written and read as
ROS 2 header stamps, and used by calibrate as the known read-out age."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from imuarray.calibration import calibrate
from imuarray.calibration.reading_times import centred_ages, known_ages
from imuarray.datasets import ArrayLog, mimu4444
from imuarray.datasets.ros2_io import default_topics, read_ros2_mcap, write_ros2_mcap
from imuarray.datasets.simulator import ReadoutTiming, Regime


def _stamped(log_):
    """The simulated log with every IMU's true gyroscope reading instant:
    the simulator reads chip k at ``t_i + readout_offset[i, k]``."""
    return log_.with_reading_time(log_.time[:, None] + log_.truth.readout_offset)


def _distance_um(a, b):
    """RMS distance of two calibrations' positions relative to triad 0, µm."""
    d = (a.positions - a.positions[0]) - (b.positions - b.positions[0])
    return float(np.sqrt(np.mean(d[1:] ** 2)) * 1e6)


def _rmse_um(cal, truth):
    p = cal.positions - cal.positions[0]
    q = truth.positions - truth.positions[0]
    return float(np.sqrt(np.mean((p - q) ** 2)) * 1e6)


@pytest.fixture(scope="module")
def handheld():
    return Regime.preset("mimu4444-handheld").simulate(mimu4444(corners=True), duration=4.0,
                                                        seed=3)


def test_log_methods_carry_reading_time(handheld):
    rng = np.random.default_rng(11)
    lg = handheld.with_reading_time(handheld.time[:, None]
                                    + rng.uniform(-1e-3, 1e-3, (handheld.n_samples, 8)))
    rt = lg.reading_time
    assert np.array_equal(lg.slice_samples(5, 40).reading_time, rt[5:40])
    t0, t1 = lg.time[10], lg.time[30]
    assert np.array_equal(lg.slice_time(t0, t1).reading_time, rt[10:30])
    sel = lg.select_imus([5, 0, 2])
    assert np.array_equal(sel.reading_time, rt[:, [5, 0, 2]])
    assert np.array_equal(lg.with_pose(np.full(lg.n_samples, -1)).reading_time, rt)
    assert np.array_equal(lg.reading_ages(), lg.time[:, None] - rt)
    assert lg.with_reading_time(None).reading_time is None
    assert handheld.reading_time is None and handheld.reading_ages() is None
    # the per-axis masks travel alongside, untouched
    assert np.array_equal(sel.gyro_axis_valid, lg.gyro_axis_valid[:, [5, 0, 2]])


@pytest.mark.parametrize("bad, match", [
    (lambda t: np.where(np.arange(8) == 3, np.nan, t[:, None]), "reading_time must be finite"),
    (lambda t: t[:, None] * 1e9 + np.zeros(8), "convert ns or ms to s"),
    (lambda t: t[:, None] + np.zeros(7), r"reading_time must have shape \(20, 8\)"),
])
def test_reading_time_checked(bad, match):
    board = mimu4444(corners=True)
    t = 1.0 + np.arange(20) / 62.5
    with pytest.raises(ValueError, match=match):
        ArrayLog(t, np.zeros((20, 8, 3)), np.zeros((20, 8, 3)), board=board,
                 reading_time=bad(t))


def test_simulator_instant_sign(handheld):
    """The simulator's delay convention: gyroscope k reads ω at
    ``t_i + readout_offset``, so the reading's age is ``−readout_offset``;
    the other sign misses by orders of magnitude more than the noise."""
    tr = handheld.truth
    ratios = {}
    for sign in (1, -1):
        inst = handheld.time[:, None] + sign * tr.readout_offset
        r = []
        for k in range(8):
            w = tr.motion.evaluate(inst[:, k])[1]
            pred = w @ tr.gyro_gain[k].T + tr.gyro_bias[k]
            ok = handheld.gyro_valid[:, k]
            r.append(np.sqrt(np.mean((handheld.gyro[ok, k] - pred[ok]) ** 2)) / tr.gyro_std[k])
        ratios[sign] = np.median(r)
    assert 0.85 < ratios[1] < 1.15
    assert ratios[-1] > 10
    assert np.allclose(known_ages(_stamped(handheld)), -tr.readout_offset, rtol=0, atol=1e-12)


def test_ros2_keeps_every_stamp_to_the_ns(tmp_path, handheld):
    lg = _stamped(handheld).slice_samples(1, None)  # stamps >= 0
    path = write_ros2_mcap(lg, tmp_path / "stamped.mcap")
    back = read_ros2_mcap(path, default_topics(8))
    sent = lg.accel_valid | lg.gyro_valid  # an IMU with neither sends no message
    assert back.n_samples == lg.n_samples and (~sent).any()
    ns_back = np.round(back.reading_time * 1e9).astype(np.int64)
    ns_true = np.round(lg.reading_time * 1e9).astype(np.int64)
    assert np.array_equal(ns_back[sent], ns_true[sent])
    # the frame time is the median stamp; an IMU without a message reads at it
    med = np.array([np.median(ns_true[i][sent[i]]) for i in range(lg.n_samples)])
    assert np.allclose(back.time * 1e9, med, rtol=0, atol=1e-3)
    assert np.array_equal(back.reading_time[~sent], np.broadcast_to(
        back.time[:, None], sent.shape)[~sent])
    # a log without reading instants comes back without them
    plain = read_ros2_mcap(write_ros2_mcap(handheld, tmp_path / "plain.mcap"),
                           default_topics(8))
    assert plain.reading_time is None


def test_equal_reading_times_leave_calibrate_unchanged():
    """Reading instants equal to the frame times (τ ≡ 0) change nothing: on
    a recording with read-out timing, calibrate estimates the sawtooth as
    it does without them."""
    log_ = Regime.preset("mimu4444-handheld").simulate(mimu4444(corners=True),
                                                        duration=20.0, seed=1)
    same = log_.with_reading_time(np.repeat(log_.time[:, None], 8, axis=1))
    assert known_ages(same) is None
    a, b = calibrate(log_, timing="auto"), calibrate(same, timing="auto")
    assert a.timing is not None and "ages" not in a.metadata["timing"]
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(a.position_cov, b.position_cov)
    assert a.timing == b.timing


def test_centred_ages_shift_every_age_alike():
    rng = np.random.default_rng(5)
    ages = rng.uniform(-1e-3, 0, (50, 4))
    valid = rng.uniform(size=(50, 4)) > 0.2
    c = centred_ages(ages, valid)
    assert abs(c[valid].mean()) < 1e-15
    assert np.allclose(c - ages, (c - ages)[0, 0], rtol=0, atol=1e-15)


def test_stamps_recover_positions_and_lag():
    """Separate IMUs, each read with its own white jitter (0.3 ms std, no
    sawtooth): the timing the residuals could show is not identifiable, the
    stamps give it. Positions against the same recording simulated with
    every reading at its frame time (what the timing costs at most):
    measured 54 µm RMS from it with the stamps, 107 µm without."""
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"),
                                 timing=ReadoutTiming(period=0.0, jitter=0.3e-3,
                                                      accel_delay=1.5e-3))
    board = mimu4444(corners=True)
    log_ = regime.simulate(board, duration=20.0, seed=1)
    still = dataclasses.replace(regime, timing=None).simulate(board, duration=20.0, seed=1)
    ignored = calibrate(log_, timing="auto")
    assert ignored.timing is None  # nothing the sawtooth estimate could use
    used = calibrate(_stamped(log_), timing="auto")
    reference = calibrate(still, timing="off")
    # the same seed draws the same noise and motion: the distance to the
    # simultaneous record's result is what the timing costs
    assert _distance_um(used, reference) < 0.7 * _distance_um(ignored, reference)
    assert _rmse_um(used, log_.truth) < 1.4 * _rmse_um(reference, still.truth)
    tm = used.timing
    assert used.metadata["timing"]["ages"] == "reading_time"
    assert 0 < tm.lag_std < 0.1e-3
    # a sign and presence check only (a lag of the wrong sign, or none, is
    # 1.5 ms or more off); its accuracy is the strict xfail below
    assert abs(tm.lag - 1.5e-3) < 0.5e-3


@pytest.mark.xfail(strict=True, reason="the first-order model's c trades with the instant its "
                   "motion refers to (calibration.reading_times.centred_ages): 1.23 ms "
                   "on this record for a simulated 1.5 ms, beyond its σ")
def test_stamps_recover_the_lag_within_its_sigma():
    regime = dataclasses.replace(Regime.preset("mimu4444-handheld"),
                                 timing=ReadoutTiming(period=0.0, jitter=0.3e-3,
                                                      accel_delay=1.5e-3))
    log_ = regime.simulate(mimu4444(corners=True), duration=20.0, seed=1)
    tm = calibrate(_stamped(log_), timing="auto").timing
    assert abs(tm.lag - 1.5e-3) < 3 * tm.lag_std, (tm.lag, tm.lag_std)


def test_imuarray_mcap_keeps_reading_times_to_the_ns(tmp_path, handheld):
    from imuarray.datasets import read_mcap, write_mcap

    lg = _stamped(handheld)
    back = read_mcap(write_mcap(lg, tmp_path / "stamped.mcap"))
    assert np.array_equal(np.round(back.reading_time * 1e9).astype(np.int64),
                          np.round(lg.reading_time * 1e9).astype(np.int64))
    assert np.array_equal(back.accel, lg.accel, equal_nan=True)
    assert np.array_equal(np.round(back.time * 1e9), np.round(lg.time * 1e9))
    assert read_mcap(write_mcap(handheld, tmp_path / "plain.mcap")).reading_time is None
    part = read_mcap(write_mcap(lg.slice_samples(0, 0), tmp_path / "empty.mcap"))
    assert part.reading_time.shape == (0, 8)
