"""``fuse(log, cal)`` with the calibration's read-out timing: the readings
are brought to each frame's instant before they are fused
(``calibration.fuse.frame_readings``), with the sawtooth estimated again on
the recording fused (its phases belong to it).

What is checked: on the simulator's hand-held MIMU4444 regime the sensors
agree much better with the fused motion (``residual_spread`` of the
corrected readings) than without the timing, on the recording the
calibration came from and on another one; a calibration without timing,
or ``timing="off"``, fuses the readings as recorded, bit for bit; bad
arguments and a recording that does not show the sawtooth are said.
"""

import dataclasses

import numpy as np
import pytest

from imuarray.calibration import calibrate, fuse
from imuarray.calibration.fuse import frame_readings, residual_spread
from imuarray.datasets import mimu4444
from imuarray.datasets.simulator import Regime

from conftest import shocks_everywhere

# shocks all through the motion: the timing terms the main misfit everywhere
REGIME = dataclasses.replace(shocks_everywhere(Regime.preset("mimu4444-handheld")), n_poses=8)


@pytest.fixture(scope="module")
def recordings():
    """Two 10 s hand-held records of one board (seeds 5 and 6) and the
    default (timing-aware) full-model calibration of the first."""
    own = REGIME.simulate(mimu4444(corners=True), duration=10.0, seed=5)
    other = REGIME.simulate(mimu4444(corners=True), duration=10.0, seed=6)
    cal = calibrate(own, model="full")
    assert cal.timing is not None
    return own, other, cal


def _spread(log_, cal, timing):
    accel, gyro, source = frame_readings(log_, cal, timing=timing)
    fused = fuse(log_, cal, timing=timing)
    return np.array(residual_spread(log_, cal, fused, readings=(accel, gyro))), source


@pytest.mark.parametrize("which, gyro_max, accel_max", [("own", 0.3, 0.5), ("other", 0.6, 0.6)])
def test_timing_makes_the_sensors_agree_with_the_fused_motion(recordings, which, gyro_max,
                                                                accel_max):
    """Gyroscope and accelerometer spread about the fused motion with the
    timing over without it: measured 0.19 / 0.36 on the calibration's own
    record and 0.47 / 0.42 on the other (phases estimated again; on the
    preset, whose shocks grow with the rotation rate, 0.55 / 0.60); the
    readings as recorded give 1."""
    own, other, cal = recordings
    log_ = own if which == "own" else other
    on, source = _spread(log_, cal, "auto")
    off, none = _spread(log_, cal, "off")
    assert source == "sawtooth" and none is None
    gyro_ratio, accel_ratio = on / off
    assert gyro_ratio < gyro_max and accel_ratio < accel_max


def test_without_timing_the_readings_are_fused_as_recorded(recordings):
    own, _, cal = recordings
    plain = dataclasses.replace(cal, timing=None)
    a = fuse(own, plain)
    b = fuse(own, cal, timing="off")
    for x, y in ((a.omega, b.omega), (a.domega, b.domega), (a.specific_force, b.specific_force),
                 (a.cov, b.cov)):
        np.testing.assert_array_equal(x, y)
    accel, gyro, source = frame_readings(own, plain)
    assert source is None
    np.testing.assert_array_equal(accel, own.accel)
    np.testing.assert_array_equal(gyro, own.gyro)


def test_bad_timing_argument_is_refused(recordings):
    own, _, cal = recordings
    with pytest.raises(ValueError, match="timing must be one of"):
        fuse(own, cal, timing="on")


def test_a_recording_without_the_sawtooth_is_fused_as_recorded_with_a_warning(recordings):
    """Readings simultaneous (the same regime without read-out timing): the
    sawtooth explains nothing, so nothing is corrected, and that is said."""
    _, _, cal = recordings
    still = dataclasses.replace(REGIME, timing=None).simulate(mimu4444(corners=True),
                                                              duration=10.0, seed=7)
    with pytest.warns(UserWarning, match="does not show the calibration's read-out timing"):
        accel, gyro, source = frame_readings(still, cal)
    assert source is None
    np.testing.assert_array_equal(gyro, still.gyro)


def test_readings_of_another_shape_are_refused(recordings):
    own, _, cal = recordings
    fused = fuse(own, cal, timing="off")
    with pytest.raises(ValueError, match="readings must have the log's shapes"):
        residual_spread(own, cal, fused, readings=(own.accel[:-1], own.gyro))


@pytest.mark.parametrize("flag", ["auto", "off"])
def test_cli_fuse_takes_the_timing_flag(recordings, tmp_path, flag, capsys):
    """``imuarray fuse --timing auto|off`` writes what ``fuse(..., timing=)``
    gives with the calibration file it reads (ω column of the CSV, to its
    17 digits)."""
    from imuarray.cli import main
    from imuarray.datasets import write_mcap

    own, _, cal = recordings
    rec = tmp_path / "rec.mcap"
    write_mcap(own, rec)
    cal.save(tmp_path / "cal.yaml")
    out = tmp_path / "fused.csv"
    assert main(["fuse", str(rec), "--init", str(tmp_path / "cal.yaml"), "-o", str(out),
                 "--timing", flag]) == 0
    with open(out, encoding="utf-8") as f:
        comment, header = f.readline(), f.readline().strip().split(",")
    assert "np.float64" not in comment  # the point as plain numbers
    table = np.genfromtxt(out, delimiter=",", skip_header=2)
    from imuarray.calibration import Calibration

    want = fuse(own, Calibration.load(tmp_path / "cal.yaml"), timing=flag).omega
    got = table[:, [header.index(f"w_{c}[rad/s]") for c in "xyz"]]
    got = np.where(table[:, [1]] > 0, got, np.nan)
    # the recording read back from MCAP agrees to round-off (1e-12 relative);
    # the two timing modes differ by far more, which this tolerance sees
    other = fuse(own, Calibration.load(tmp_path / "cal.yaml"),
                 timing="off" if flag == "auto" else "auto").omega
    ok = np.isfinite(want).all(axis=1)
    assert np.sqrt(np.mean((other - want)[ok] ** 2)) > 1e-3
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
