"""The online self-calibrating filter on a real MIMU4444 recording (a slice
of exp_1: its static poses and the first 45 s of hand-held motion), from the
nominal layout with no other argument, against the batch full-model
calibration of the same slice. Skips when the recordings are absent."""

import numpy as np
import pytest

from imuarray.calibration import calibrate
from imuarray.datasets import ArrayLog, load_mimu4444, segment_static
from imuarray.fusion.online import OnlineCalibrator

from conftest import mimu4444_data_dir

DATA = mimu4444_data_dir()
needs_data = pytest.mark.skipif(DATA is None, reason="MIMU4444 recordings absent "
                                "(../shared/data/mimu4444 or $IMUARRAY_MIMU4444)")
MOVING_SECONDS = 45.0


@pytest.fixture(scope="module")
def real_slice():
    log_ = load_mimu4444(DATA / "exp_1" / "data.bin")
    seg = segment_static(log_)
    a = seg.dynamic[0]
    idx = np.r_[np.flatnonzero(seg.pose >= 0), a:a + int(MOVING_SECONDS * log_.rate)]
    sl = ArrayLog(log_.time[idx], log_.accel[idx], log_.gyro[idx], board=log_.board,
                  accel_valid=log_.accel_valid[idx], gyro_valid=log_.gyro_valid[idx],
                  pose=seg.pose[idx])
    # without the read-out timing: compare with the batch of that model
    f = OnlineCalibrator(sl.board.positions, n_gyro=sl.n_gyro, timing="off",
                         axis_offsets=sl.board.axis_offsets)
    res = f.run(sl)
    return sl, f, res, calibrate(sl, model="full", timing="off")


@pytest.fixture(scope="module")
def real_slice_timed(real_slice):
    """The filter with the read-out timing (``timing="auto"``) and uniform
    weights (its misfit scale is then comparable with ``timing="off"``'s)."""
    sl = real_slice[0]
    f = OnlineCalibrator(sl.board.positions, n_gyro=sl.n_gyro,
                         axis_offsets=sl.board.axis_offsets, misfit_weights="off")
    return f, f.run(sl)


@needs_data
def test_online_from_nominal_meets_the_batch(real_slice):
    sl, f, res, cal = real_slice
    d = (res.final_positions - cal.positions)[1:]
    assert np.sqrt(np.mean(d ** 2)) < 30e-6
    sd = np.sqrt(np.diag(res.final_position_cov.reshape(21, 21)))
    sd_b = np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:].ravel()
    assert np.all((sd / sd_b > 0.5) & (sd / sd_b < 2.0))
    assert 0.7 <= res.mean_nis_dof <= 1.5
    assert res.nothing_share < 0.02 and res.downweighted_share < 0.02
    # the misfit, not the static scatter, sets the scale: residuals ~40x the noise
    assert 300 < res.misfit_scale < 5000


@needs_data
def test_online_timing_locks_and_explains_the_misfit(real_slice, real_slice_timed):
    """With the default timing="auto" the filter finds every chip's sawtooth
    in the slice, the beats lie in the MIMU4444 chips' band (−2.6 to
    +1.1 Hz, ±0.2), the lag c is 1.45–1.52 ms ± 0.15 ms, and the corrected
    readings' misfit scale falls by more than 3× (the batch: accelerometer
    residual 1.2–1.5 → 0.44–0.54 m/s²) while NIS and the down-weighting stay
    in their bands."""
    _, _, res_off, _ = real_slice
    f, res = real_slice_timed
    assert f.timing_locked
    assert np.all((f.readout_beat > -2.8) & (f.readout_beat < 1.3)), f.readout_beat
    assert 1.3e-3 < f.lag < 1.67e-3, f.lag
    assert res.misfit_scale < res_off.misfit_scale / 3, (res.misfit_scale, res_off.misfit_scale)
    assert 0.7 <= res.mean_nis_dof <= 1.5
    assert res.nothing_share < 0.02 and res.downweighted_share < 0.02


@needs_data
def test_default_filter_meets_the_weighted_batch(real_slice, real_slice_timed):
    """The default filter (read-out timing, ``misfit_weights="cells"``) from
    the nominal layout with no other argument ends nearer the default
    (timed, weighted) batch of the slice than with uniform weights, with a
    σ within 2× of the batch's (median) where the uniform weights' is not.
    Measured: 13.7 µm and σ 1.61 times the batch's (median), against 28.4 µm
    and 3.02 (``benchmarks/study_online_weights.py --real-slice 45``)."""
    sl = real_slice[0]
    _, res_u = real_slice_timed
    cal = calibrate(sl, model="full")
    f = OnlineCalibrator(sl.board.positions, n_gyro=sl.n_gyro,
                         axis_offsets=sl.board.axis_offsets)
    assert f.misfit_weights == "cells"
    res = f.run(sl)
    assert f.timing_locked
    sd_b = np.sqrt(np.diagonal(cal.position_cov, axis1=1, axis2=2))[1:].ravel()
    rms, ratio = {}, {}
    for k, r in (("cells", res), ("uniform", res_u)):
        rms[k] = np.sqrt(np.mean((r.final_positions - cal.positions)[1:] ** 2))
        ratio[k] = np.median(np.sqrt(np.diag(r.final_position_cov.reshape(21, 21))) / sd_b)
    assert rms["cells"] < 0.8 * rms["uniform"], rms
    assert ratio["cells"] < 0.75 * ratio["uniform"], ratio
    assert 0.5 < ratio["cells"] < 2.0 < ratio["uniform"], ratio
    assert 0.7 <= res.mean_nis_dof <= 1.5
    assert res.nothing_share < 0.02 and res.downweighted_share < 0.02
