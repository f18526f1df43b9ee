"""CSV recordings: the column convention, units, masks, and CSV → MCAP → CSV."""

import warnings

import numpy as np
import pytest

from imuarray import FormatError
from imuarray.datasets import (ArrayLog, Board, mimu4444, open_recording, read_mcap, recording_kind,
                               simulate, write_mcap)
from imuarray.datasets.csv_io import read_csv, write_csv


@pytest.fixture
def log8():
    log = simulate(mimu4444(corners=True), duration=0.5, rate=100.0, seed=4, n_poses=0)
    rng = np.random.default_rng(4)
    av = rng.random(log.accel_valid.shape) > 0.1
    gv = rng.random(log.gyro_valid.shape) > 0.1
    accel = np.where(av[..., None], log.accel, np.nan)
    return ArrayLog(log.time, accel, log.gyro, board=log.board, accel_valid=av, gyro_valid=gv)


def assert_same_log(a, b, *, time_atol=0.0):
    assert a.board == b.board
    np.testing.assert_allclose(a.time, b.time, rtol=0, atol=time_atol)
    for f in ("accel_valid", "gyro_valid"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    for f, v in (("accel", "accel_valid"), ("gyro", "gyro_valid")):
        m = getattr(a, v)
        assert np.array_equal(getattr(a, f)[m], getattr(b, f)[m]), f


def test_csv_round_trip_bit_for_bit(tmp_path, log8):
    path = write_csv(log8, tmp_path / "log.csv")
    back = read_csv(path, log8.board)
    assert_same_log(log8, back)
    assert not np.isfinite(back.gyro[~back.gyro_valid]).any()  # invalid come back empty


def test_csv_mcap_csv_is_the_same_log(tmp_path, log8):
    first = read_csv(write_csv(log8, tmp_path / "a.csv"), log8.board)
    via = read_mcap(write_mcap(first, tmp_path / "a.mcap"))
    again = read_csv(write_csv(via, tmp_path / "b.csv"), log8.board)
    # MCAP stores integer ns: times within half a ns, readings and masks exact
    assert_same_log(first, again, time_atol=0.5e-9)


def test_units_by_header_and_by_option(tmp_path, log8):
    ref = read_csv(write_csv(log8, tmp_path / "si.csv"), log8.board)
    in_g = read_csv(write_csv(log8, tmp_path / "g.csv", accel_unit="g", gyro_unit="deg/s"),
                    log8.board)
    np.testing.assert_allclose(in_g.accel[in_g.accel_valid], ref.accel[ref.accel_valid],
                               rtol=1e-15, atol=0)
    np.testing.assert_allclose(in_g.gyro[in_g.gyro_valid], ref.gyro[ref.gyro_valid],
                               rtol=1e-15, atol=0)
    # no units in the header: the option says
    text = (tmp_path / "g.csv").read_text().replace("[g]", "").replace("[deg/s]", "")
    (tmp_path / "bare.csv").write_text(text)
    opt = read_csv(tmp_path / "bare.csv", log8.board, accel_unit="g", gyro_unit="deg/s")
    assert np.array_equal(opt.accel[opt.accel_valid], in_g.accel[in_g.accel_valid])
    with pytest.raises(ValueError, match=r"header says accel in g but accel_unit='m/s\^2'"):
        read_csv(tmp_path / "g.csv", log8.board, accel_unit="m/s^2")


def test_unit_slip_is_warned(tmp_path):
    log = simulate(mimu4444(corners=True), duration=2.0, rate=100.0, seed=2, n_poses=3)
    text = write_csv(log, tmp_path / "g.csv", accel_unit="g").read_text().replace("[g]", "")
    (tmp_path / "bare.csv").write_text(text)
    with pytest.warns(UserWarning, match="accel looks like g"):
        read_csv(tmp_path / "bare.csv", log.board)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_csv(tmp_path / "g.csv", log.board)  # declared: no warning


def test_empty_cells_mask_the_triad(tmp_path):
    board = Board.from_positions([[0.0, 0, 0], [0.01, 0, 0]])
    (tmp_path / "m.csv").write_text(
        "# two IMUs\ntime,a_ax,a_ay,a_az,a_gx,a_gy,a_gz,b_ax,b_ay,b_az,b_gx,b_gy,b_gz\n"
        "0.0,0,0,9.8,0,0,1,0,0,9.8,0,0,1\n"
        "0.1,0,,9.8,0,0,1,0,0,9.8, , ,\n"
        "0.2,0,0,9.8,0,0,1,0,0,9.8,0,0,1\n")
    log = read_csv(tmp_path / "m.csv", board)
    assert log.accel_valid.tolist() == [[True, True], [False, True], [True, True]]
    assert log.gyro_valid.tolist() == [[True, True], [True, False], [True, True]]


def test_sensor_frame_rotates_into_the_board(tmp_path, log8):
    path = write_csv(log8, tmp_path / "s.csv", frame="sensor")
    raw = read_csv(path, log8.board)  # read as if board frame
    back = read_csv(path, log8.board, frame="sensor")
    np.testing.assert_allclose(back.accel[back.accel_valid], log8.accel[log8.accel_valid],
                               rtol=0, atol=1e-13)
    assert not np.allclose(raw.accel[:, 1][raw.accel_valid[:, 1]],
                           log8.accel[:, 1][log8.accel_valid[:, 1]])


@pytest.mark.parametrize("edit, pattern", [
    (lambda h: h.replace("imu02_ay[m/s^2]", "imu02_gy[m/s^2]"),
     r"column 3 is 'imu02_gy\[m/s\^2\]' where the convention has \*ay \(IMU 0\)"),
    (lambda h: h.rsplit(",", 3)[0], r"46 columns for a board of 8 IMUs and 8 gyroscopes, which needs 49"),
    (lambda h: h.replace("imu02_ax[m/s^2]", "imu02_ax[ft/s^2]"),
     r"accel columns declare different units"),
    (lambda h: h.replace("[m/s^2]", "[ft/s]"), r"unknown accel unit 'ft/s'"),
    (lambda h: h.replace("time[s]", "time[h]"), r"unknown time unit 'h'"),
])
def test_bad_headers_are_named(tmp_path, log8, edit, pattern):
    lines = write_csv(log8, tmp_path / "x.csv").read_text().splitlines()
    lines[1] = edit(lines[1])
    (tmp_path / "y.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match=pattern):
        read_csv(tmp_path / "y.csv", log8.board)


def test_bad_cell_and_missing_board(tmp_path, log8):
    lines = write_csv(log8, tmp_path / "x.csv").read_text().splitlines()
    lines[3] = lines[3].replace(",", ",abc,", 1).replace(",abc,", ",abc", 1)
    (tmp_path / "y.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(FormatError, match="a cell is not a number"):
        read_csv(tmp_path / "y.csv", log8.board)
    assert recording_kind(tmp_path / "x.csv") == "csv"
    with pytest.raises(FormatError, match="does not carry its board; pass board="):
        open_recording(tmp_path / "x.csv")
    assert_same_log(log8, open_recording(tmp_path / "x.csv", board=log8.board))
