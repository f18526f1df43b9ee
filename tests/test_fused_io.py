"""Writers of the fused stream, read back by independent decoders."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from imuarray.datasets.fused_io import (fused_csv_columns, write_fused_csv, write_fused_mcap,
                                        write_fused_ros2)
from imuarray.fusion.fused import FusedImu


@pytest.fixture
def fused():
    rng = np.random.default_rng(21)
    n = 40
    L = rng.normal(size=(n, 9, 9)) * 1e-2
    cov = L @ np.swapaxes(L, 1, 2)
    valid = np.ones(n, bool)
    valid[[3, 17]] = False
    f, w, dw = (rng.normal(size=(n, 3)) * s for s in (10.0, 5.0, 100.0))
    for a in (f, w, dw):
        a[~valid] = np.nan
    cov[~valid] = np.nan
    return FusedImu(np.array([0.01, 0.0, -0.002]), f, w, dw, cov, valid,
                    time=1.5 + np.arange(n) / 200.0)


def test_ros2_imu_messages_decode_with_covariances_row_major(tmp_path, fused):
    path, count = write_fused_ros2(fused, tmp_path / "imu.mcap", topic="/array/imu",
                                   frame_id="imu_array_link", source="run.bin")
    assert count == 38
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        msgs = list(reader.iter_decoded_messages(topics=["/array/imu"]))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(msgs) == 38
    keep = np.flatnonzero(fused.valid)
    for (schema, channel, message, m), i in zip(msgs, keep):
        assert schema.name == "sensor_msgs/msg/Imu" and channel.message_encoding == "cdr"
        assert m.header.frame_id == "imu_array_link"
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == round(fused.time[i] * 1e9)
        assert message.log_time == round(fused.time[i] * 1e9)
        assert m.orientation_covariance[0] == -1.0
        w, a = m.angular_velocity, m.linear_acceleration
        assert [w.x, w.y, w.z] == fused.omega[i].tolist()
        assert [a.x, a.y, a.z] == fused.specific_force[i].tolist()
        # row-major: element (r, c) at 3 r + c
        assert list(m.angular_velocity_covariance) == fused.cov[i, 3:6, 3:6].ravel().tolist()
        assert list(m.linear_acceleration_covariance) == fused.cov[i, 0:3, 0:3].ravel().tolist()
    assert json.loads(meta["imuarray"]["point_m"]) == fused.point.tolist()
    assert meta["imuarray"]["source"] == "run.bin"


def test_imuarray_topic_carries_domega_with_its_schema(tmp_path, fused):
    jsonschema = pytest.importorskip("jsonschema")
    path, count = write_fused_mcap(fused, tmp_path / "fused.mcap")
    assert count == 40
    with open(path, "rb") as f:
        reader = make_reader(f)
        rows = list(reader.iter_messages(topics=["/imuarray/fused"]))
    schema, channel, _ = rows[0]
    assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
    spec = json.loads(schema.data)
    for i, (_, _, message) in enumerate(rows):
        msg = json.loads(message.data)
        assert msg["valid"] == bool(fused.valid[i])
        if not fused.valid[i]:
            assert msg["angular_acceleration"] is None
            continue
        jsonschema.validate(msg, spec)
        dw = msg["angular_acceleration"]
        assert [dw["x"], dw["y"], dw["z"]] == fused.domega[i].tolist()
        assert msg["angular_acceleration_covariance"] == fused.cov[i, 6:9, 6:9].ravel().tolist()
        assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == \
            round(fused.time[i] * 1e9)


def test_csv_holds_everything_exactly(tmp_path, fused):
    path, n = write_fused_csv(fused, tmp_path / "fused.csv")
    lines = path.read_text().splitlines()
    assert lines[1].split(",") == fused_csv_columns() and n == 40
    table = np.genfromtxt(lines[2:], delimiter=",")
    assert np.array_equal(table[:, 0], fused.time)
    assert np.array_equal(table[:, 1].astype(bool), fused.valid)
    ok = fused.valid
    assert np.array_equal(table[ok, 5:8], fused.omega[ok])
    assert np.array_equal(table[ok, 8:11], fused.domega[ok])
    assert np.array_equal(table[ok, 11:20], fused.cov[ok, 0:3, 0:3].reshape(-1, 9))
    assert np.isnan(table[~ok, 2:]).all()  # empty cells


def test_writers_refuse_a_stream_without_times(tmp_path, fused):
    import dataclasses

    no_time = dataclasses.replace(fused, time=None)
    for write in (write_fused_ros2, write_fused_mcap, write_fused_csv):
        with pytest.raises(ValueError, match="needs its sample times"):
            write(no_time, tmp_path / "x.mcap")
    with pytest.raises(ValueError, match="absolute ROS topic name"):
        write_fused_ros2(fused, tmp_path / "x.mcap", topic="imu")
    with pytest.raises(ValueError, match="stamps cannot be negative"):
        write_fused_ros2(dataclasses.replace(fused, time=fused.time - 10), tmp_path / "x.mcap")
