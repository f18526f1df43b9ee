"""MCAP recordings (imuarray protobuf frames) and ROS 2 sensor_msgs/Imu interop."""

import importlib.metadata
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imuarray.datasets import (ArrayLog, Board, iter_mcap, mimu4444, read_mcap,
                               read_ros2_mcap, simulate, write_mcap, write_ros2_mcap)
from imuarray.datasets.mcap_io import SCHEMA_NAME, TOPIC, FrameClass, frame_descriptor_set
from imuarray.datasets.ros2_io import default_topics, imu_topics
from imuarray.errors import FormatError


@pytest.fixture(scope="module")
def log8():
    log = simulate(mimu4444(corners=True), duration=30.0, rate=100.0, seed=21, n_poses=3,
                   gyro_range=np.deg2rad(600.0))
    assert (~log.gyro_valid).any()  # saturated samples present
    return log


@pytest.fixture(scope="module")
def written(log8, tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "log.mcap"
    write_mcap(log8, path)
    return path


def _same(a, b, *, atol_time=1e-9):
    assert a.board == b.board
    assert np.abs(a.time - b.time).max() <= atol_time
    assert np.array_equal(a.accel, b.accel, equal_nan=True)
    assert np.array_equal(a.gyro, b.gyro, equal_nan=True)
    assert np.array_equal(a.accel_valid, b.accel_valid)
    assert np.array_equal(a.gyro_valid, b.gyro_valid)


def test_roundtrip_is_exact(log8, written):
    back = read_mcap(written)
    _same(log8, back)
    assert np.array_equal(back.pose, log8.pose)
    assert back.metadata["simulate"]["seed"] == 21
    assert back.metadata["mcap"]["units"].startswith('{"time"')
    assert back.metadata["mcap"]["library_version"] == importlib.metadata.version("imuarray")


def test_standard_tools_decode_the_file(log8, written):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(written, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == log8.n_samples  # one message per frame
        assert {c.topic for c in summary.channels.values()} == {TOPIC}
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert set(meta["imuarray"]) >= {"board", "units", "library_version"}
        for i, (schema, _, _, msg) in enumerate(reader.iter_decoded_messages()):
            assert schema.name == SCHEMA_NAME
            assert msg.time_ns == round(log8.time[i] * 1e9)
            assert np.array_equal(np.reshape(msg.accel, (8, 3)), log8.accel[i])
            assert list(msg.gyro_valid) == log8.gyro_valid[i].tolist()
            if i == 50:
                break
        # the chunk index serves time-range queries, CRCs hold
        f.seek(0)
        crc_reader = make_reader(f, validate_crcs=True)
        window = [m.log_time for _, _, m in crc_reader.iter_messages(
            starting_at=round(10e9), ending_before=round(12e9))]
        assert len(window) == 200 and window[0] == round(10e9)
    # a linear (non-seeking) pass sees the same messages and the message indexes
    from mcap.reader import NonSeekingReader
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader

    with open(written, "rb") as f:
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) \
            == log8.n_samples
    with open(written, "rb") as f:
        indexed = sum(len(r.records) for r in StreamReader(f, emit_chunks=True).records
                      if isinstance(r, MessageIndex))
    assert indexed == log8.n_samples


def test_log_without_pose_and_nan_invalid(tmp_path):
    board = Board.from_positions(np.zeros((2, 3)))
    a = np.ones((3, 2, 3))
    a[1, 0] = np.nan
    valid = np.ones((3, 2), bool)
    valid[1, 0] = False
    log = ArrayLog([0.0, 0.5, 1.0], a, np.zeros((3, 2, 3)), board=board, accel_valid=valid)
    back = read_mcap(write_mcap(log, tmp_path / "x.mcap"))
    _same(log, back)
    assert back.pose is None


def test_iter_mcap_streams_the_same_samples(log8, written):
    samples = list(iter_mcap(written))
    assert len(samples) == log8.n_samples
    for i in (0, 1234, log8.n_samples - 1):
        assert samples[i].time == pytest.approx(log8.time[i], abs=1e-9)
        assert np.array_equal(samples[i].gyro, log8.gyro[i])
        assert np.array_equal(samples[i].accel_valid, log8.accel_valid[i])
    window = list(iter_mcap(written, start=10.0, end=12.5))
    assert len(window) == 250 and window[0].time == pytest.approx(10.0)
    # an ArrayLog streams alike
    assert [s.time for s in log8.slice_time(10.0, 12.5)] == pytest.approx(
        [s.time for s in window], abs=1e-9)


def test_truncated_file_recovers_whole_messages_with_a_warning(log8, written, tmp_path):
    data = written.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2 + 123])
    with pytest.warns(UserWarning, match=r"truncated .* recovered (\d+) samples"):
        back = read_mcap(cut)
    assert 0.3 * log8.n_samples < back.n_samples < 0.7 * log8.n_samples
    _same(log8.slice_samples(0, back.n_samples), back)
    with pytest.warns(UserWarning, match="recovered"):
        assert sum(1 for _ in iter_mcap(cut)) == back.n_samples


def test_not_mcap_and_foreign_schema_are_format_errors(log8, tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(FormatError, match="not an MCAP file"):
        read_mcap(junk)
    ros2 = write_ros2_mcap(log8.slice_samples(0, 5), tmp_path / "ros2.mcap")
    with pytest.raises(FormatError, match=r"no imuarray.ArrayFrame channel.*read_ros2_mcap"):
        read_mcap(ros2)
    with pytest.raises(FormatError, match="not an MCAP file"):
        read_ros2_mcap(junk, ["/a"])


def test_frames_from_another_protobuf_encoder(tmp_path):
    """A writer that omits default fields (pose 0, time 0) still decodes."""
    from mcap.writer import Writer
    import json

    board = Board.from_positions(np.zeros((1, 3)))
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("imuarray", {"board": json.dumps(board.to_dict()), "has_pose": "true"})
        sid = w.register_schema(SCHEMA_NAME, "protobuf", frame_descriptor_set())
        cid = w.register_channel(TOPIC, "protobuf", sid)
        for i in range(3):
            m = FrameClass(time_ns=i * 10_000_000, accel=[1.0, 2.0, 3.0 + i],
                           gyro=[0.0, 0.0, 0.1], pose=i - 1)
            w.add_message(cid, i * 10_000_000, m.SerializeToString(), i * 10_000_000)
        w.finish()
    log = read_mcap(path)
    assert log.time.tolist() == [0.0, 0.01, 0.02]
    assert log.accel[:, 0, 2].tolist() == [3.0, 4.0, 5.0]
    assert log.pose.tolist() == [-1, 0, 1] and log.accel_valid.all()


def test_ros2_roundtrip_in_sensor_frames(log8, tmp_path):
    short = log8.slice_samples(0, 300)
    path = write_ros2_mcap(short, tmp_path / "r.mcap", frame="sensor")
    assert imu_topics(path) == default_topics(8)
    back = read_ros2_mcap(path, default_topics(8))
    _same(short, back)
    # read with frame="board" the bottom IMUs come out in their own axes
    raw = read_ros2_mcap(path, default_topics(8), frame="board")
    C = short.board.C_board_accel[1]
    assert np.allclose(raw.accel[:, 1] @ C.T, short.accel[:, 1])


def test_ros2_alignment_tolerance_and_masks(tmp_path):
    """Topics stamped a little apart are matched; missing messages masked."""
    from mcap_ros2.writer import Writer
    from imuarray.datasets.ros2_io import IMU_MSGDEF

    rng = np.random.default_rng(5)
    path = tmp_path / "bag.mcap"
    n, period = 50, 10_000_000
    dropped = {(1, 7), (2, 30)}
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/Imu", IMU_MSGDEF)
        for i in range(n):
            for k, topic in enumerate(["/left/imu", "/right/imu", "/top/imu"]):
                if (k, i) in dropped:
                    continue
                t = 10**9 + i * period + int(rng.integers(-1_000_000, 1_000_000))  # ±1 ms
                w.write_message(topic, schema, {
                    "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9},
                               "frame_id": "x"},
                    "orientation_covariance": [-1.0] + [0.0] * 8,
                    "angular_velocity": {"x": 0.0, "y": 0.0, "z": float(k)},
                    "linear_acceleration": {"x": float(i), "y": 0.0, "z": 9.8}},
                    log_time=t)
        w.finish()
    log = read_ros2_mcap(path, {"/right/imu": 1, "/left/imu": 0, "/top/imu": 2})
    assert log.n_samples == n
    assert log.metadata["ros2"]["tolerance_s"] == pytest.approx(0.0025, rel=0.3)
    assert np.abs(log.time - 1.0 - np.arange(n) * 0.01).max() < 1.1e-3
    assert (~log.accel_valid).sum() == 2 and not log.accel_valid[7, 1]
    assert not log.gyro_valid[30, 2]
    assert np.array_equal(log.accel[:, 0, 0], np.arange(n, dtype=float))
    assert np.array_equal(log.gyro[5, :, 2], [0.0, 1.0, 2.0])
    with pytest.raises(FormatError, match=r"no messages on topic\(s\) \['/absent'\]"):
        read_ros2_mcap(path, ["/left/imu", "/absent"])
    # a tolerance far below the skew splits frames and says so by the count
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        split = read_ros2_mcap(path, ["/left/imu", "/right/imu", "/top/imu"], tolerance=1e-6)
    assert split.n_samples > n


def test_ros2_truncated_and_foreign(log8, written, tmp_path):
    path = write_ros2_mcap(log8.slice_samples(0, 400), tmp_path / "r.mcap")
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(UserWarning, match=r"ROS 2 recording is truncated; recovered \d+ messages"):
        back = read_ros2_mcap(cut, default_topics(8))
    assert 50 < back.n_samples < 350
    full = log8.slice_samples(0, back.n_samples)
    complete = back.accel_valid.all(axis=1)  # the last frame may be partial
    assert np.array_equal(back.accel[complete], full.accel[complete])
    with pytest.raises(FormatError, match=r"carries imuarray.ArrayFrame \(protobuf\).*read_mcap"):
        read_ros2_mcap(written, [TOPIC])


def test_empty_log_and_numpy_metadata(tmp_path):
    board = Board.from_positions(np.zeros((2, 3)))
    empty = ArrayLog(np.zeros(0), np.zeros((0, 2, 3)), np.zeros((0, 2, 3)), board=board,
                     metadata={"seed": np.int64(4), "gains": np.ones(2)})
    back = read_mcap(write_mcap(empty, tmp_path / "empty.mcap"))
    assert back.n_samples == 0 and back.board == board
    assert back.metadata["seed"] == 4 and back.metadata["gains"] == [1.0, 1.0]
    bad = ArrayLog(np.zeros(1), np.zeros((1, 2, 3)), np.zeros((1, 2, 3)), board=board,
                   metadata={"x": object()})
    with pytest.raises(ValueError, match="metadata cannot be stored"):
        write_mcap(bad, tmp_path / "bad.mcap")


@settings(max_examples=25, deadline=None)
@given(K=st.integers(1, 5), n=st.integers(1, 40), seed=st.integers(0, 2**31 - 1),
       with_pose=st.booleans())
def test_roundtrip_property(tmp_path_factory, K, n, seed, with_pose):
    rng = np.random.default_rng(seed)
    G = int(rng.integers(0, K + 1))
    board = Board("b", rng.normal(size=(K, 3)) * 1e-2, np.broadcast_to(np.eye(3), (K, 3, 3)),
                  np.broadcast_to(np.eye(3), (G, 3, 3)), rng.integers(0, K, size=G))
    time = np.cumsum(rng.uniform(1e-3, 1.0, size=n)) - 0.5  # may start below 0
    accel, gyro = rng.normal(size=(n, K, 3)) * 50, rng.normal(size=(n, G, 3))
    av, gv = rng.random((n, K)) > 0.2, rng.random((n, G)) > 0.2
    accel[~av] = np.nan
    pose = rng.integers(-1, 4, size=n) if with_pose else None
    log = ArrayLog(time, accel, gyro, board=board, accel_valid=av, gyro_valid=gv, pose=pose)
    path = tmp_path_factory.mktemp("prop") / "p.mcap"
    back = read_mcap(write_mcap(log, path))
    _same(log, back, atol_time=0.5e-9 + 1e-15)
    assert (back.pose is None) == (pose is None)
    if pose is not None:
        assert np.array_equal(back.pose, pose)
    assert [s.time for s in iter_mcap(path)] == pytest.approx(back.time.tolist(), abs=0)
