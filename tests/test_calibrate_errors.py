"""Bad input to calibrate(): each gets a CalibrationError or ValueError that
names the problem and what to do, never a numpy traceback."""
import numpy as np
import pytest
from imuarray.calibration import CalibrationError, calibrate
from imuarray.datasets import Board, mimu4444, simulate

PERFECT = dict(accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0, gyro_bias_std=0.0)


@pytest.fixture(scope="module")
def moving():
    return simulate(mimu4444(corners=True), duration=3.0, rate=100.0, seed=81, n_poses=0, **PERFECT)


STD = dict(accel_std=0.04, gyro_std=0.0035)


def test_collinear_layout_is_refused_by_name():
    board = Board.from_positions(np.column_stack([np.arange(4) * 0.01, np.zeros(4), np.zeros(4)]))
    lg = simulate(board, duration=3.0, rate=100.0, seed=1, n_poses=0, **PERFECT)
    with pytest.raises(CalibrationError, match="collinear"):
        calibrate(lg, **STD)


def test_degenerate_initial_guess_is_refused_by_name(moving):
    with pytest.raises(ValueError, match="initial"):
        calibrate(moving, initial=np.zeros((8, 3)), **STD)


def test_all_gyroscopes_masked_says_so(moving):
    lg = moving._replace(gyro_valid=np.zeros_like(moving.gyro_valid))
    with pytest.raises(CalibrationError, match="gyro"):
        calibrate(lg, **STD)


def test_reference_accelerometer_masked_says_choose_another(moving):
    av = moving.accel_valid.copy()
    av[:, 0] = False
    with pytest.raises(CalibrationError, match="reference"):
        calibrate(moving._replace(accel_valid=av), **STD)


def test_masked_accelerometer_gets_advice_about_its_mask(moving):
    av = moving.accel_valid.copy()
    av[:, 3] = False
    with pytest.raises(CalibrationError, match=r"index 3.*(no valid reading|select_imus)"):
        calibrate(moving._replace(accel_valid=av), **STD)


@pytest.mark.parametrize("kwargs, match", [
    (dict(reference=1.5), "reference"),
    (dict(segment_seconds=float("nan")), "segment_seconds"),
    (dict(max_iter=-3), "max_iter"),
    (dict(model="full", gravity=float("nan")), "gravity"),
])
def test_bad_arguments(moving, kwargs, match):
    lg = moving
    if kwargs.get("model") == "full":
        lg = simulate(mimu4444(corners=True), duration=30.0, rate=100.0, seed=7, n_poses=20,
                      pose_duration=0.5)
    with pytest.raises(ValueError, match=match):
        calibrate(lg, **{**STD, **kwargs})


def test_not_an_arraylog():
    with pytest.raises(ValueError, match="ArrayLog"):
        calibrate(np.zeros((3, 8, 3)))


def test_accelerometers_in_g_are_refused_with_the_fix():
    import warnings
    lg = simulate(mimu4444(corners=True), duration=30.0, rate=100.0, seed=7, n_poses=20,
                  pose_duration=0.5)
    from imuarray.datasets import ArrayLog
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ArrayLog warns about the units too
        in_g = ArrayLog(lg.time, lg.accel / 9.80665, lg.gyro, board=lg.board,
                        accel_valid=lg.accel_valid, gyro_valid=lg.gyro_valid, pose=lg.pose)
    with pytest.raises(CalibrationError, match=r"not in m/s².*multiply them by 9\.80665"):
        calibrate(in_g, model="full")
