"""The streaming filter with per-chip read-out timing
(``ArrayEKF.from_calibration(cal)`` with ``cal.timing``): every sample's
readings brought to the frame instant before the update.

- on the simulator's hand-held MIMU4444 regime the position error against
  the truth is smaller with the timing than without;
- a calibration without timing (or ``timing=False``) gives the filter of
  the constructor without any timing argument, bit for bit;
- on the recording the calibration was estimated on, the readings the
  filter corrects are the batch's (``timed_readings``, what ``apply()``
  uses) and the run is the timing-free filter on those readings;
- on another time axis the phases are acquired from the log (the
  calibration's shifted by the beats) and tracked.
"""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from imuarray.calibration import calibrate
from imuarray.calibration.timing import READINGS_ROUNDS, timed_readings
from imuarray.datasets import ArrayLog, mimu4444
from imuarray.datasets.simulator import Regime
from imuarray.fusion import _ekf_timing
from imuarray.fusion.ekf import ArrayEKF

REGIME = Regime.preset("mimu4444-handheld")


def _shifted(log_, dt):
    """The same readings on a time axis ``dt`` seconds later: the chips'
    phases on it are ``φ − ν dt``."""
    return ArrayLog(log_.time + dt, log_.accel, log_.gyro, board=log_.board,
                    accel_valid=log_.accel_valid, gyro_valid=log_.gyro_valid, pose=log_.pose)


@pytest.fixture(scope="module")
def calibrated():
    """10 s of the hand-held regime with 8 static poses, calibrated with the
    default (timing-aware) full model."""
    regime = dataclasses.replace(REGIME, n_poses=8)
    log_ = regime.simulate(mimu4444(corners=True), duration=10.0, seed=5)
    cal = calibrate(log_, model="full")
    assert cal.timing is not None
    return log_, cal


def _truth_calibration(log_):
    """The simulator's truth as a calibration: its intrinsics, positions and
    read-out timing in the age convention (beat −ν, phase −φ, the same c)."""
    tr = log_.truth
    K = tr.positions.shape[0]
    timing = SimpleNamespace(period=tr.readout_period, phase=(-tr.readout_phase) % 1.0,
                             beat=-tr.beat_frequency, lag=tr.accel_delay,
                             remainder_std=0.06e-3)
    return SimpleNamespace(positions=tr.positions - tr.positions[0],
                           position_cov=np.broadcast_to((50e-6) ** 2 * np.eye(3), (K, 3, 3)),
                           reference=0, accel_gain=tr.accel_gain, accel_bias=tr.accel_bias,
                           gyro_gain=tr.gyro_gain, gyro_bias=tr.gyro_bias,
                           accel_std=tr.accel_std, gyro_std=tr.gyro_std, timing=timing)


def test_timing_lowers_the_position_error_on_the_handheld_regime():
    """Eleven seeded 8 s records of the hand-held regime with its shocks
    all through the motion (``conftest.shocks_everywhere``), the filter
    started from the truth 50 µm off-guard (σ 50 µm): the final position
    error with the timing over the error without, median over the records,
    is below 0.6 (measured 0.477; 9 of 11 records lower; over seeds 1–41
    0.56, 29 lower); a correction that does nothing gives 1. On the preset,
    whose shocks grow with the rotation rate, the same records give 0.90
    (7 of 11 lower): the misfit beyond first order in the fastest samples
    then dominates the unweighted filter's error."""
    from conftest import shocks_everywhere

    regime = dataclasses.replace(shocks_everywhere(REGIME), n_poses=0)
    ratios = []
    for seed in range(1, 12):
        log_ = regime.simulate(mimu4444(corners=True), duration=8.0, seed=seed)
        cal = _truth_calibration(log_)
        err = {}
        for timing in ("auto", False):
            res = ArrayEKF.from_calibration(cal, timing=timing).run(log_)
            err[timing] = np.sqrt(np.mean((res.final_positions - cal.positions)[1:] ** 2))
        ratios.append(err["auto"] / err[False])
    ratios = np.array(ratios)
    assert np.median(ratios) < 0.6, ratios
    assert np.sum(ratios < 1) >= 8, ratios


def test_timing_gain_does_not_move_with_rounding():
    """The readings as the timing corrects them, changed by 1e-12 m/s² and
    1e-13 rad/s (what separates two implementations of the timed solve), on
    three records of the test above where the gate's choices used to follow
    such changes: the final positions move by less than 5 µm (measured 0.50
    µm on seed 4, below 0.001 on 9 and 10; with the gate's leave-one-out
    covariance ``R − H P⁺ Hᵀ`` formed by subtraction 614, 130 and 141 µm)
    and the ratio of the errors with and without the timing by less than
    0.01 (measured 4e-4; by subtraction 0.63, 0.09 and 0.14)."""
    regime = dataclasses.replace(REGIME, n_poses=0)
    rng = np.random.default_rng(2)
    for seed in (4, 9, 10):
        log_ = regime.simulate(mimu4444(corners=True), duration=8.0, seed=seed)
        cal = _truth_calibration(log_)

        def final(accel, gyro):
            got = ArrayEKF.from_calibration(cal, timing=False).run(ArrayLog(
                log_.time, accel, gyro, board=log_.board, accel_valid=log_.accel_valid,
                gyro_valid=log_.gyro_valid))
            return got.final_positions

        def err(p):
            return np.sqrt(np.mean((p - cal.positions)[1:] ** 2))

        ekf = ArrayEKF.from_calibration(cal)
        ya, yg = ekf.readout.correct_log(log_.time, log_.accel, log_.gyro, log_.accel_valid,
                                         log_.gyro_valid)
        assert ekf.readout.source == "recording"
        ref, off = final(ya, yg), err(final(log_.accel, log_.gyro))
        for _ in range(2):
            got = final(ya + 1e-12 * rng.standard_normal(ya.shape),
                        yg + 1e-13 * rng.standard_normal(yg.shape))
            assert np.abs(got - ref).max() < 5e-6, (seed, np.abs(got - ref).max())
            assert abs(err(got) - err(ref)) / off < 0.01, seed


def test_calibration_without_timing_gives_todays_filter(calibrated):
    """Without timing the filter is the constructor's without any timing
    argument, bit for bit: no correction object, the same states, σ, NIS."""
    log_, cal = calibrated
    plain = dataclasses.replace(cal, timing=None)
    ref = ArrayEKF(cal.positions, accel_std=cal.accel_std, gyro_std=cal.gyro_std,
                   position_std=np.array(cal.position_cov) + 1e-12 * np.eye(3), reference=0,
                   accel_gain=cal.accel_gain, accel_bias=cal.accel_bias,
                   gyro_gain=cal.gyro_gain, gyro_bias=cal.gyro_bias)
    expected = ref.run(log_)
    for ekf in (ArrayEKF.from_calibration(plain), ArrayEKF.from_calibration(cal, timing=False),
                ArrayEKF.from_calibration(cal, timing="off")):
        assert ekf.readout is None
        got = ekf.run(log_)
        for name in ("final_positions", "final_position_cov", "positions", "position_std",
                     "nis", "omega", "specific_force", "accel_gated"):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), name)


def test_corrected_readings_are_the_batch_ones(calibrated):
    """On the calibration's own recording (``"recording"``, and ``"auto"``,
    which finds the acquired phases within 0.1 cycle of the calibration's)
    the readings are those of ``timed_readings``, exactly, and the run is the
    timing-free filter on them."""
    log_, cal = calibrated
    assert _ekf_timing.ROUNDS == READINGS_ROUNDS
    ya, yg = timed_readings(log_, cal)
    corrected = ArrayLog(log_.time, ya, yg, board=log_.board, accel_valid=log_.accel_valid,
                         gyro_valid=log_.gyro_valid, pose=log_.pose)
    expected = ArrayEKF.from_calibration(cal, timing=False).run(corrected)
    for mode in ("recording", "auto"):
        ekf = ArrayEKF.from_calibration(cal, timing=mode)
        a, g = ekf.readout.correct_log(log_.time, log_.accel, log_.gyro, log_.accel_valid,
                                       log_.gyro_valid)
        np.testing.assert_array_equal(a, ya)
        np.testing.assert_array_equal(g, yg)
        ekf = ArrayEKF.from_calibration(cal, timing=mode)
        got = ekf.run(log_)
        assert ekf.readout.source == "recording"
        np.testing.assert_array_equal(got.final_positions, expected.final_positions)
        np.testing.assert_array_equal(got.nis, expected.nis)
    # any iterable of samples is read in and corrected alike
    got = ArrayEKF.from_calibration(cal, timing="recording").run(iter(log_))
    np.testing.assert_array_equal(got.final_positions, expected.final_positions)
    assert ekf.readout.phase_distance < _ekf_timing.SAME_PHASE
    # the correction is not nothing
    moving = np.asarray(log_.pose) < 0
    assert np.median(np.abs(yg[moving] - log_.gyro[moving])) > 1e-3  # rad/s


def test_streaming_update_with_time_is_the_run(calibrated):
    """``update(..., time=t)`` sample by sample corrects each sample as the
    run corrects the whole log (to rounding: the motion fits of one sample
    and of all differ in the last bits, measured 2.6e-13 m/s² and
    1.7e-12 rad/s at most), and gives the run's filter (the hand-held
    filter carries those bits to 0.03 µm in the positions); without
    ``time`` the readings are taken as given (already corrected)."""
    log_, cal = calibrated
    start = int(np.flatnonzero(np.asarray(log_.pose) < 0)[0])
    log_ = log_.slice_samples(start, start + 150)  # moving samples
    ekf = ArrayEKF.from_calibration(cal, timing="recording")
    expected = ekf.run(log_)
    ya, yg = ekf.readout.correct_log(log_.time, log_.accel, log_.gyro, log_.accel_valid,
                                     log_.gyro_valid)
    ekf = ArrayEKF.from_calibration(cal, timing="recording")
    given = ArrayEKF.from_calibration(cal, timing="recording")
    t_prev = None
    for i in range(log_.n_samples):
        a, g, av, gv = log_.accel[i], log_.gyro[i], log_.accel_valid[i], log_.gyro_valid[i]
        a0, g0 = ekf.readout.correct_sample(log_.time[i], a, g, av, gv)
        np.testing.assert_allclose(a0, ya[i], rtol=0, atol=1e-10)
        np.testing.assert_allclose(g0, yg[i], rtol=0, atol=1e-10)
        for f in (ekf, given):
            if t_prev is None:
                f.initialize(a0, g0, accel_valid=av, gyro_valid=gv)
            else:
                f.predict(log_.time[i] - t_prev)
        ekf.update(a, g, accel_valid=av, gyro_valid=gv, time=log_.time[i])
        given.update(a0, g0, accel_valid=av, gyro_valid=gv)
        t_prev = log_.time[i]
    np.testing.assert_array_equal(ekf.x, given.x)
    np.testing.assert_allclose(ekf.positions, expected.final_positions, rtol=0, atol=1e-7)
    assert np.abs(ekf.positions - ArrayEKF.from_calibration(cal, timing=False).run(
        log_).final_positions).max() > 1e-6  # the correction is not nothing


def test_filter_motion_uses_the_timing(calibrated):
    """The fused stream of the filter (``fusion.fused.filter_motion``, what
    ``fuse(log, cal, method="ekf")`` runs) with the timing is the one without
    it on the batch's corrected readings, bit for bit."""
    from imuarray.fusion.fused import filter_motion

    log_, cal = calibrated
    log_ = log_.slice_samples(0, 200)
    ya, yg = timed_readings(log_, cal)
    got = filter_motion(ArrayEKF.from_calibration(cal, timing="recording"), log_.time,
                        log_.accel, log_.gyro, accel_valid=log_.accel_valid,
                        gyro_valid=log_.gyro_valid)
    want = filter_motion(ArrayEKF.from_calibration(cal, timing=False), log_.time, ya, yg,
                         accel_valid=log_.accel_valid, gyro_valid=log_.gyro_valid)
    np.testing.assert_array_equal(got.omega, want.omega)
    np.testing.assert_array_equal(got.specific_force, want.specific_force)


def test_another_time_axis_acquires_the_phases(calibrated):
    """On the same readings 0.37 s later the calibration's phases are off by
    ``ν · 0.37`` cycles: ``"auto"`` acquires them from the log (the whole
    10 s is its window), within 0.15 cycle of the calibration's shifted
    ones and 0.03 in the median over the chips (measured 0.10 and 0.007);
    ``"recording"`` keeps the calibration's."""
    log_, cal = calibrated
    dt = 0.37
    sh = _shifted(log_, dt)
    ekf = ArrayEKF.from_calibration(cal)
    res = ekf.run(sh)
    ro = ekf.readout
    assert ro.source == "acquired" and ro.phase_distance > _ekf_timing.SAME_PHASE
    t_mid = 0.5 * (sh.time[0] + sh.time[-1])
    expected = cal.timing.phase - cal.timing.beat * dt
    d = (ro.phase + ro.beat * t_mid - expected - cal.timing.beat * t_mid + 0.5) % 1.0 - 0.5
    assert np.all(np.abs(d) < 0.15) and np.median(np.abs(d)) < 0.03, d
    assert np.all(np.isfinite(res.final_positions))
    fixed = ArrayEKF.from_calibration(cal, timing="recording")
    fixed.run(sh)
    assert fixed.readout.source == "recording"
    np.testing.assert_array_equal(fixed.readout.phase, cal.timing.phase)


def test_tracked_ages_follow_the_simulated_ones():
    """30 s of the hand-held regime on a time axis 0.37 s later than the
    timing given (the truth's): the phases are acquired from the first 400
    fast samples, then tracked. Over the last 300 samples every chip's
    tracked age lies within 0.2 cycle of the simulated one (median), and
    within 0.06 cycle of the chips' common offset (measured 0.018 and 0.01),
    where the phases given are off by more than 0.25 cycle on some chip."""
    regime = dataclasses.replace(REGIME, n_poses=0)
    log_ = regime.simulate(mimu4444(corners=True), duration=30.0, seed=1)
    cal = _truth_calibration(log_)
    sh = _shifted(log_, 0.37)
    ekf = ArrayEKF.from_calibration(cal)
    ekf.run(sh)
    ro = ekf.readout
    assert ro.source == "acquired" and ro.tracker.n_updates.min() > 500
    P = cal.timing.period
    t = sh.time[-300:, None]
    true_age = (-log_.truth.readout_offset[-300:]) % P

    def off(phase, beat):
        return np.median(((P * ((phase + beat * t) % 1.0) - true_age) / P + 0.5) % 1.0 - 0.5,
                         axis=0)

    d = off(ro.phase, ro.beat)
    assert np.all(np.abs(d) < 0.2), d
    assert np.all(np.abs(d - np.median(d)) < 0.06), d
    assert np.max(np.abs(off(cal.timing.phase, cal.timing.beat))) > 0.25


def test_timing_errors_say_what_to_do(calibrated):
    _, cal = calibrated
    plain = dataclasses.replace(cal, timing=None)
    with pytest.raises(ValueError, match="carries none: pass timing=False"):
        ArrayEKF.from_calibration(plain, timing="recording")
    with pytest.raises(ValueError, match="timing must be one of"):
        ArrayEKF.from_calibration(cal, timing="yes")
    with pytest.raises(ValueError, match="one chip per triad.*timing=False"):
        ArrayEKF(cal.positions, accel_std=0.04, gyro_std=np.full(4, 0.003),
                 readout_timing=cal.timing)
    assert ArrayEKF.from_calibration(plain).readout is None  # auto: nothing to use
