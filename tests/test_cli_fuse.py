"""``imuarray fuse``, ``imuarray boards`` and ``--board NAME_OR_FILE``."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from imuarray.calibration import Calibration, calibrate
from imuarray.cli import main
from imuarray.datasets import Board, mimu4444, simulate, write_mcap
from imuarray.datasets.csv_io import write_csv


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuse")
    log = simulate(mimu4444(corners=True), duration=3.0, rate=100.0, seed=12, n_poses=0)
    write_mcap(log, d / "log.mcap")
    calibrate(log, model="positions").save(d / "cal.yaml")
    return d, log


def test_fuse_writes_ros2_by_default(recorded, capsys):
    d, log = recorded
    out = d / "imu.mcap"
    assert main(["fuse", str(d / "log.mcap"), "--init", str(d / "cal.yaml"), "-o", str(out),
                 "--topic", "/array/imu", "--frame-id", "array_link", "--force"]) == 0
    assert "wrote 300 messages" in capsys.readouterr().out
    with open(out, "rb") as f:
        msgs = list(make_reader(f, decoder_factories=[DecoderFactory()])
                    .iter_decoded_messages(topics=["/array/imu"]))
    assert len(msgs) == 300 and msgs[0][3].header.frame_id == "array_link"
    w = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                  for *_, m in msgs])
    assert np.sqrt(np.mean((w - log.truth.w) ** 2)) < 0.05  # rad/s, gauge rotation included


def test_fuse_imuarray_topic_csv_point_and_filter(recorded):
    d, log = recorded
    assert main(["fuse", str(d / "log.mcap"), "--init", str(d / "cal.yaml"), "-o",
                 str(d / "f.mcap"), "--to", "mcap", "--force"]) == 0
    with open(d / "f.mcap", "rb") as f:
        first = next(make_reader(f).iter_messages(topics=["/imuarray/fused"]))
    assert "angular_acceleration" in json.loads(first[2].data)
    for extra in ([], ["--point", "0.01,0.02,0"], ["--filter"]):
        out = d / f"f{len(extra)}.csv"
        assert main(["fuse", str(d / "log.mcap"), "--init", str(d / "cal.yaml"), "-o", str(out),
                     "--force", *extra]) == 0
        assert len(out.read_text().splitlines()) == 2 + 300
    at_ref = np.genfromtxt(d / "f0.csv", delimiter=",", skip_header=2)
    moved = np.genfromtxt(d / "f2.csv", delimiter=",", skip_header=2)
    assert np.array_equal(at_ref[:, 5:8], moved[:, 5:8])  # same ω
    assert not np.allclose(at_ref[:, 2:5], moved[:, 2:5])  # another specific force


@pytest.mark.parametrize("args, message", [
    (["--point", "1,2"], "--point must be three numbers"),
    (["--board", "nope"], "neither a built-in board"),
])
def test_fuse_errors_are_one_line(recorded, capsys, args, message):
    d, _ = recorded
    assert main(["fuse", str(d / "log.mcap"), "--init", str(d / "cal.yaml"), "-o",
                 str(d / "x.mcap"), "--force", *args]) == 2
    assert message in capsys.readouterr().err


def test_boards_lists_shows_and_saves(tmp_path, capsys):
    assert main(["boards"]) == 0
    out = capsys.readouterr().out
    assert "mimu4444 " in out and "mimu4444-corners" in out
    assert main(["boards", "mimu4444-corners", "--save", str(tmp_path / "b.yaml")]) == 0
    assert Board.load(tmp_path / "b.yaml") == mimu4444(corners=True)
    assert "imu29" in capsys.readouterr().out
    assert main(["boards", str(tmp_path / "b.yaml"), "--save", str(tmp_path / "b.yaml")]) == 2


def test_calibrate_a_csv_with_a_board_file(tmp_path, capsys):
    board = mimu4444(corners=True)
    board.save(tmp_path / "b.yaml")
    log = simulate(board, duration=3.0, rate=100.0, seed=2, n_poses=0)
    write_csv(log, tmp_path / "log.csv")
    assert main(["calibrate", str(tmp_path / "log.csv"), "--board", str(tmp_path / "b.yaml"),
                 "--model", "positions", "-o", str(tmp_path / "cal.yaml"), "--no-progress"]) == 0
    assert Calibration.load(tmp_path / "cal.yaml").n_accel == 8
    assert main(["calibrate", str(tmp_path / "log.csv"), "--model", "positions"]) == 2
    assert "does not carry its board" in capsys.readouterr().err


def test_convert_and_filter_take_a_board_for_csv(tmp_path):
    board = mimu4444(corners=True)
    log = simulate(board, duration=1.0, rate=100.0, seed=3, n_poses=0)
    write_csv(log, tmp_path / "log.csv")
    assert main(["convert", str(tmp_path / "log.csv"), str(tmp_path / "log.mcap"),
                 "--board", "mimu4444-corners"]) == 0
    from imuarray.datasets import read_mcap

    back = read_mcap(tmp_path / "log.mcap")
    assert np.array_equal(back.accel, log.accel) and back.board == board
    assert main(["filter", str(tmp_path / "log.csv"), "--board", "mimu4444-corners",
                 "--accel-std", "0.04", "--gyro-std", "0.004", "--no-progress"]) == 0


def test_fleet_run_of_csv_recordings_with_a_board_file(tmp_path, capsys):
    board = mimu4444(corners=True)
    board.save(tmp_path / "b.yaml")
    for seed in (1, 2):
        write_csv(simulate(board, duration=3.0, rate=100.0, seed=seed, n_poses=0),
                  tmp_path / f"sn{seed}.csv")
    rc = main(["calibrate", str(tmp_path / "sn1.csv"), str(tmp_path / "sn2.csv"), "--board",
               str(tmp_path / "b.yaml"), "--model", "positions", "--summary",
               str(tmp_path / "fleet.csv"), "--workers", "1", "--no-progress"])
    assert rc == 0, capsys.readouterr()
    assert all(Calibration.load(tmp_path / f"sn{s}.yaml").n_accel == 8 for s in (1, 2))
