"""The ``imuarray filter`` subcommand, end to end on a small simulated log."""

import json

import numpy as np
import pytest

from imuarray.cli import main
from imuarray.datasets import Board, simulate, write_mcap

from conftest import mimu4444_positions


@pytest.fixture
def log_file(tmp_path):
    r = mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]
    board = Board.from_positions(r - r[0])
    log = simulate(board, duration=2.0, rate=100.0, seed=3, n_poses=0, position_std=0.0,
                   accel_gain_std=0.0, accel_bias_std=0.0, gyro_gain_std=0.0,
                   gyro_bias_std=0.0)
    path = tmp_path / "log.mcap"
    write_mcap(log, path)
    return path, log


def test_filter_writes_csv_and_refuses_to_overwrite(log_file, tmp_path, capsys):
    path, log = log_file
    out = tmp_path / "est.csv"
    args = ["filter", str(path), "-o", str(out), "--accel-std", "0.05", "--gyro-std", "0.005",
            "--decimate", "10", "--no-progress"]
    assert main(args) == 0
    head = out.read_text().splitlines()[0].split(",")
    assert head[:4] == ["time_s", "s_x_mps2", "s_y_mps2", "s_z_mps2"] and head[-1] == "dof"
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    # every tenth sample, and the last one: 200 samples end inside the
    # filter's buffer, whose replay at the end gives the final state
    assert data.shape == (21, len(head))
    np.testing.assert_allclose(data[:, 0], np.r_[log.time[::10], log.time[-1]])
    # the positions stay near the truth (the simulated log has no offsets)
    r = data[-1, 10:10 + 24].reshape(8, 3)
    assert np.abs(r - log.board.positions).max() < 2e-3
    assert "filtered 200 samples" in capsys.readouterr().out
    assert main(args) == 2
    assert "pass --force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0


def test_filter_writes_mcap(log_file, tmp_path):
    from mcap.reader import make_reader

    path, _ = log_file
    out = tmp_path / "est.mcap"
    assert main(["filter", str(path), "-o", str(out), "--accel-std", "0.05",
                 "--gyro-std", "0.005", "--no-progress"]) == 0
    with open(out, "rb") as fh:
        msgs = [json.loads(m.data) for _, _, m in make_reader(fh).iter_messages()]
    assert len(msgs) == 200
    assert np.shape(msgs[-1]["positions"]) == (8, 3) and msgs[-1]["dof"] > 0


def test_filter_needs_noise_levels_without_init(log_file, capsys):
    path, _ = log_file
    assert main(["filter", str(path), "--no-progress"]) == 2
    assert "--accel-std" in capsys.readouterr().err


def test_filter_starts_from_a_calibration(log_file, tmp_path, capsys):
    from imuarray.calibration import calibrate

    path, log = log_file
    cal = calibrate(log, model="positions")
    cal_path = tmp_path / "cal.yaml"
    cal.save(cal_path)
    out = tmp_path / "est.csv"
    assert main(["filter", str(path), "--init", str(cal_path), "-o", str(out),
                 "--no-progress"]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    r0 = data[0, 10:10 + 24].reshape(8, 3)
    # the first estimate starts from the calibration (one update away from it)
    assert np.abs(r0 - cal.positions).max() < 1e-4
    assert main(["filter", str(path), "--init", str(tmp_path / "missing.yaml"),
                 "--no-progress"]) == 2


def test_filter_with_no_argument_takes_noise_and_intrinsics_from_the_static_poses(tmp_path,
                                                                                 capsys):
    r = mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]
    log = simulate(Board.from_positions(r - r[0]), duration=24.0, rate=62.5, seed=4,
                   n_poses=8)
    path = tmp_path / "log.mcap"
    write_mcap(log, path)
    out = tmp_path / "est.csv"
    assert main(["filter", str(path), "-o", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "8 static poses" in text and "intrinsics all" in text
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    sd = data[-1, 10 + 24:10 + 48].reshape(8, 3)
    assert np.all(sd[1:] > 0) and np.all(sd[1:] < 1e-3)


def test_filter_says_which_coordinates_are_not_yet_excited(tmp_path, capsys):
    r = mimu4444_positions()[[2, 3, 4, 5, 26, 27, 28, 29]]
    # spinning about the board's z axis only: no motion determines the z
    # components of the positions
    log = simulate(Board.from_positions(r - r[0]), duration=10.0, rate=62.5, seed=4,
                   n_poses=0, motion="single-axis", accel_gain_std=0.0, accel_bias_std=0.0,
                   gyro_gain_std=0.0, gyro_bias_std=0.0)
    path = tmp_path / "log.mcap"
    write_mcap(log, path)
    assert main(["filter", str(path), "--accel-std", "0.03", "--gyro-std", "0.0007",
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "not yet excited: r1.z, r2.z, r3.z, r4.z, r5.z, r6.z, r7.z —" in text
