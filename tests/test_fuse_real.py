"""The fused ω on a real MIMU4444 run: with the calibration the sensors agree
with it better than with the nominal layout (the point of self-calibration,
on recorded data). Calibrated on every 4th sample of one run, judged on
other samples of it (every 4th, offset by 2); in motion the calibration's
read-out timing makes them agree much better still."""

import dataclasses

import numpy as np
import pytest

from conftest import mimu4444_data_dir
from imuarray.calibration import calibrate, fuse
from imuarray.calibration.fuse import frame_readings, nominal_calibration, residual_spread
from imuarray.datasets import ArrayLog, load_mimu4444, segment_static

DATA = mimu4444_data_dir()
pytestmark = pytest.mark.skipif(
    DATA is None, reason="MIMU4444 recordings absent (../shared/data/mimu4444 or "
                         "$IMUARRAY_MIMU4444)")


def _every_4th(log, offset):
    s = slice(offset, None, 4)
    return ArrayLog(log.time[s], log.accel[s], log.gyro[s], board=log.board,
                    accel_valid=log.accel_valid[s], gyro_valid=log.gyro_valid[s])


@pytest.fixture(scope="module")
def spreads():
    run = load_mimu4444(DATA / "exp_1" / "data.bin")
    cal = calibrate(_every_4th(run, 0), model="full", progress=False)
    test = _every_4th(run, 2)
    seg = segment_static(test)
    nominal = nominal_calibration(test.board, accel_std=cal.accel_std, gyro_std=cal.gyro_std)
    out = {}
    for name, c, timing in (("nominal", nominal, "auto"), ("calibrated", cal, "auto"),
                            ("calibrated, timing off", cal, "off")):
        readings = frame_readings(test, c, timing=timing)[:2]
        fused = fuse(test, c, timing=timing)
        for phase, keep in (("static", seg.pose >= 0),
                            ("dynamic", np.arange(test.n_samples) >= seg.dynamic[0])):
            sub = dataclasses.replace(fused, valid=fused.valid & keep)
            out[phase, name] = residual_spread(test, c, sub, statistic="robust",
                                               readings=readings)
    return out


def test_calibrated_layout_agrees_better_with_the_fused_omega(spreads):
    for phase in ("static", "dynamic"):
        (g_nom, a_nom), (g_cal, a_cal) = spreads[phase, "nominal"], spreads[phase, "calibrated"]
        assert g_cal < g_nom and a_cal < a_nom, (phase, spreads)
    # at rest the gyroscope biases dominate the nominal spread; calibrated, the
    # spread is the white noise (≈ 0.2 °/s per sample on these chips)
    (g_nom, a_nom), (g_cal, a_cal) = spreads["static", "nominal"], spreads["static", "calibrated"]
    assert g_cal < 0.5 * g_nom and a_cal < 0.5 * a_nom
    assert np.rad2deg(g_cal) < 0.3


def test_read_out_timing_makes_the_sensors_agree_in_motion(spreads):
    """In motion, bringing the readings to each frame's instant (the
    calibration's timing, the sawtooth estimated again on the judged
    samples) leaves a small part of the spread of the readings as recorded:
    robust σ measured 0.066 × (gyroscopes) and 0.40 × (accelerometers);
    the readings as recorded give 1."""
    (g_on, a_on) = spreads["dynamic", "calibrated"]
    (g_off, a_off) = spreads["dynamic", "calibrated, timing off"]
    assert g_on < 0.2 * g_off and a_on < 0.6 * a_off, spreads
