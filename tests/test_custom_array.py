"""The custom-array walkthrough of docs/custom_array.md, step by step, on a
simulated plate of four separate IMUs recorded as a foreign ROS 2 bag."""

import re

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from conftest import REPO
from imuarray.calibration import Calibration
from imuarray.calibration.solvers import truth_in_gauge
from imuarray.cli import main
from imuarray.datasets import Board, open_recording, simulate
from imuarray.datasets.ros2_io import IMU_MSGDEF, IMU_TYPE

DOC = REPO / "docs" / "custom_array.md"


def _doc_board_yaml():
    return re.search(r"```yaml\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)


def _write_foreign_bag(log, path, topics, offsets):
    """What ``ros2 bag record`` gives for separate IMUs: one topic each,
    readings in each IMU's own axes, each with its own stamps, no imuarray
    metadata."""
    from mcap_ros2.writer import Writer

    b = log.board
    a_s = np.einsum("kji,nkj->nki", b.C_board_accel, log.accel)
    g_s = np.einsum("kji,nkj->nki", b.C_board_gyro, log.gyro)
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(IMU_TYPE, IMU_MSGDEF)
        for i in range(log.n_samples):
            for k, topic in enumerate(topics):
                t = int(round((1.0 + log.time[i] + offsets[k]) * 1e9))  # stamps > 0
                a, g = a_s[i, k], g_s[i, k]
                w.write_message(topic, schema, {
                    "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9},
                               "frame_id": f"imu{k}_link"},
                    "orientation_covariance": [-1.0] + [0.0] * 8,
                    "angular_velocity": dict(zip("xyz", map(float, g))),
                    "linear_acceleration": dict(zip("xyz", map(float, a)))},
                    log_time=t, publish_time=t)
        w.finish()


@pytest.fixture(scope="module")
def walkthrough(tmp_path_factory):
    d = tmp_path_factory.mktemp("plate")
    (d / "my_array.yaml").write_text(_doc_board_yaml(), encoding="utf-8")
    board = Board.load(d / "my_array.yaml")
    log = simulate(board, duration=62.0, rate=50.0, seed=8, n_poses=12, pose_duration=3.0,
                   transition_duration=0.5, position_std=1e-3)
    topics = [s.rostopic for s in board.imus]
    _write_foreign_bag(log, d / "bag.mcap", topics, offsets=[0.0, 4e-4, -3e-4, 8e-4])
    rc_cal = main(["calibrate", str(d / "bag.mcap"), "--board", str(d / "my_array.yaml"),
                   "-o", str(d / "cal.yaml"), "--no-progress"])
    rc_fuse = main(["fuse", str(d / "bag.mcap"), "--board", str(d / "my_array.yaml"),
                    "--init", str(d / "cal.yaml"), "-o", str(d / "fused.mcap")])
    return d, board, log, rc_cal, rc_fuse


def test_the_bag_reads_in_the_board_frame(walkthrough):
    d, board, log, _, _ = walkthrough
    back = open_recording(d / "bag.mcap", board=board)
    assert back.n_samples == log.n_samples and back.accel_valid.all()
    np.testing.assert_allclose(back.accel, log.accel, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.gyro, log.gyro, rtol=0, atol=1e-12)


def test_calibration_finds_the_true_layout(walkthrough):
    d, board, log, rc_cal, _ = walkthrough
    assert rc_cal == 0
    cal = Calibration.load(d / "cal.yaml")
    tr = log.truth
    g = truth_in_gauge(tr.positions, tr.accel_gain, tr.accel_bias, tr.gyro_gain, tr.gyro_bias)
    nominal = board.positions - board.positions[0]
    err_cal = np.sqrt(np.mean((cal.positions - g.r)[1:] ** 2))
    err_nominal = np.sqrt(np.mean((nominal - g.r)[1:] ** 2))
    assert err_nominal > 5e-4  # the plate was assembled about 1 mm off its drawing
    assert err_cal < err_nominal / 10, (err_cal, err_nominal)


def test_fused_stream_is_one_better_imu(walkthrough):
    d, board, log, _, rc_fuse = walkthrough
    assert rc_fuse == 0
    with open(d / "fused.mcap", "rb") as f:  # the inspection step of the walkthrough
        msgs = [m for _, _, _, m in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/imu/data"])]
    assert len(msgs) == log.n_samples
    assert {m.header.frame_id for m in msgs} == {"board"}
    sd_w = np.array([np.sqrt(np.mean(np.diag(np.reshape(m.angular_velocity_covariance, (3, 3)))))
                     for m in msgs])
    cal = Calibration.load(d / "cal.yaml")
    # four gyroscopes and the accelerometers: as good as the four averaged, or better
    combined = 1 / np.sqrt(np.sum(1 / cal.gyro_std ** 2))
    assert np.median(sd_w) < 1.02 * combined < cal.gyro_std.min() / 1.9
    assert all(m.orientation_covariance[0] == -1 for m in msgs[:10])


def test_export_uses_the_board_files_topics(walkthrough, tmp_path):
    from imuarray.datasets import write_ros2_mcap
    from imuarray.datasets.ros2_io import imu_topics

    _, board, log, _, _ = walkthrough
    path = write_ros2_mcap(log.slice_samples(0, 5), tmp_path / "out.mcap")
    assert imu_topics(path) == [s.rostopic for s in board.imus]
