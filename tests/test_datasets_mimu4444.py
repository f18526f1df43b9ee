"""The MIMU4444 data.bin reader and the static segmentation: synthetic
frames for the format's corner cases, and the real recordings when present."""

import os
from pathlib import Path

import numpy as np
import pytest

from imuarray.datasets import load_mimu4444, mimu4444, segment_static, simulate
from imuarray.datasets.mimu4444_bin import (ACCEL_SCALE, FRAME_SIZE, GYRO_SCALE, TICK_RATE,
                                            decode_mimu4444, encode_mimu4444)
from imuarray.datasets.segment import moving_std
from imuarray.errors import FormatError

TICKS = 1_024_000  # one 16 ms sample of the 64 MHz clock


def _data_dir():
    env = os.environ.get("IMUARRAY_MIMU4444")
    path = Path(env) if env else (Path(__file__).resolve().parents[1].parent
                                  / "shared" / "data" / "mimu4444")
    return path if (path / "exp_1" / "data.bin").exists() else None


DATA = _data_dir()
needs_data = pytest.mark.skipif(DATA is None, reason="MIMU4444 recordings absent "
                                "(../shared/data/mimu4444 or $IMUARRAY_MIMU4444)")


def _raw(n, seed=0):
    rng = np.random.default_rng(seed)
    raw = rng.integers(-3000, 3000, size=(n, 8, 6)).astype(np.int16)
    return raw


def test_scaling_rotation_and_time():
    raw = _raw(4)
    log = decode_mimu4444(encode_mimu4444(raw, ticks=5 + TICKS * np.arange(4)))
    assert np.allclose(log.time, np.arange(4) * 0.016)
    assert np.allclose(log.accel[:, 0], raw[:, 0, :3] * ACCEL_SCALE)  # top: identity
    # bottom IMU: board = C · sensor with C = [[0,-1,0],[-1,0,0],[0,0,-1]]
    sensor = raw[:, 1, 3:] * GYRO_SCALE
    assert np.allclose(log.gyro[:, 1], np.column_stack([-sensor[:, 1], -sensor[:, 0],
                                                        -sensor[:, 2]]))
    assert GYRO_SCALE == pytest.approx(np.deg2rad(1 / 16.4))
    assert log.metadata["n_bad_frames"] == 0
    assert log.board == mimu4444(corners=True, measured=True)


def test_timestamp_and_counter_wrap():
    n = 10
    ticks = (2**32 - 3 * TICKS) + TICKS * np.arange(n)  # wraps after 3 frames
    counter = 2**16 - 2 + np.arange(n)
    log = decode_mimu4444(encode_mimu4444(_raw(n), ticks=ticks, counter=counter))
    assert np.allclose(np.diff(log.time), TICKS / TICK_RATE)
    assert log.metadata["n_lost_frames"] == 0


def test_bad_checksum_frames_are_skipped_counted_and_warned():
    n = 20
    data = bytearray(encode_mimu4444(_raw(n), ticks=TICKS * np.arange(n)))
    data[4 + 5 * FRAME_SIZE + 40] ^= 0xFF  # corrupt a reading in frame 5
    data[4 + 9 * FRAME_SIZE + 104] ^= 0x01  # and the checksum of frame 9
    data += b"\xaa\x00\x01"  # a partial trailing frame is no error
    with pytest.warns(UserWarning, match=r"skipped 2 corrupted frame\(s\).*kept 18"):
        log = decode_mimu4444(bytes(data))
    assert log.n_samples == 18 and log.metadata["n_bad_frames"] == 2
    assert log.metadata["trailing_bytes"] == 3
    assert np.allclose(log.time[5], 6 * 0.016)


def test_resynchronises_after_a_lost_byte():
    n = 30
    data = encode_mimu4444(_raw(n, seed=1), ticks=TICKS * np.arange(n))
    cut = 4 + 10 * FRAME_SIZE + 50
    with pytest.warns(UserWarning, match=r"skipped 1 corrupted frame"):
        log = decode_mimu4444(data[:cut] + data[cut + 1:])
    assert log.n_samples == n - 1
    assert log.metadata["n_lost_frames"] == 0  # the counter shows the frame was sent


def test_saturated_readings_are_masked():
    raw = _raw(3)
    raw[1, 2, 4] = 32767
    raw[2, 5, 0] = -32768
    log = decode_mimu4444(encode_mimu4444(raw, ticks=TICKS * np.arange(3)))
    assert (~log.gyro_valid).sum() == 1 and not log.gyro_valid[1, 2]
    assert (~log.accel_valid).sum() == 1 and not log.accel_valid[2, 5]


def test_not_a_recording(tmp_path):
    p = tmp_path / "data.bin"
    p.write_bytes(b"\x00" * 300)
    with pytest.raises(FormatError, match="not a MIMU4444 data.bin"):
        load_mimu4444(p)
    for tail in (b"\x00" * 300, b"\xaa\x00\x01"):  # no frame / only a partial one
        p.write_bytes(bytes.fromhex("a02800c8") + tail)
        with pytest.raises(FormatError, match="no valid MIMU4444 frame"):
            load_mimu4444(p)


def test_moving_std_matches_numpy():
    x = np.random.default_rng(3).normal(size=(200, 3)) + 100.0
    got = moving_std(x, 21)
    i = 57
    assert got[i] == pytest.approx(np.linalg.norm(x[i - 10:i + 11].std(axis=0)), rel=1e-9)
    assert np.isnan(got[:10]).all() and np.isfinite(got[10:-10]).all()


def test_segment_static_on_simulated_poses():
    log = simulate(mimu4444(corners=True), duration=200.0, rate=62.5, seed=8, n_poses=10,
                   pose_duration=8.0, transition_duration=2.0)
    seg = segment_static(log)
    assert seg.n_poses == 10
    for p, (s, e) in enumerate(seg.static):
        truth = log.truth.pose[s:e]
        assert np.all(truth == p)  # every detected sample really is still in pose p
        assert e - s > 0.8 * 8.0 * 62.5  # and most of the pose is found
    assert seg.dynamic[1] == log.n_samples
    assert log.time[seg.dynamic[0]] == pytest.approx(100.0, abs=2.5)
    assert np.array_equal(seg.pose >= 0, np.isin(np.arange(log.n_samples),
                          np.concatenate([np.arange(s, e) for s, e in seg.static])))


def test_segment_static_without_static_phase():
    log = simulate(mimu4444(corners=True), duration=20.0, rate=62.5, seed=8, n_poses=0)
    seg = segment_static(log)
    assert seg.n_poses == 0 and seg.dynamic == (0, log.n_samples)
    with pytest.raises(ValueError, match="needs an ArrayLog"):
        segment_static(np.zeros(3))


# ---------------------------------------------------------------- real data
@pytest.fixture(scope="module", params=["exp_1", "exp_4"])
def real(request):
    if DATA is None:
        pytest.skip("MIMU4444 recordings absent (../shared/data/mimu4444 or $IMUARRAY_MIMU4444)")
    return load_mimu4444(DATA / request.param / "data.bin")


def test_real_positions_csv_matches_the_board():
    if DATA is None:
        pytest.skip("MIMU4444 recordings absent")
    rows = [line.split(",") for line in (DATA / "IMU_positions.csv").read_text().splitlines()]
    csv = np.array([[float(v) for v in row[1:]] for row in rows[1:4]]).T
    assert np.allclose(mimu4444(corners=True).positions, csv, atol=1e-12)


def test_real_frames(real):
    m = real.metadata
    assert 37_000 <= m["n_frames"] <= 39_500
    assert m["n_bad_frames"] == 0 and m["n_lost_frames"] == 0
    assert real.rate == pytest.approx(62.5, rel=1e-3)
    assert 0.01 < (~real.gyro_valid).mean() < 0.06  # README: ~3 % saturated gyros


def test_real_static_segments_and_norms(real):
    seg = segment_static(real)
    assert 18 <= seg.n_poses <= 22
    assert seg.dynamic[1] == real.n_samples and seg.dynamic[0] > real.n_samples // 2
    a = np.where(real.accel_valid[..., None], real.accel, np.nan)
    means = np.array([np.nanmean(a[s:e], axis=0) for s, e in seg.static])  # (poses, 8, 3)
    array_norm = np.linalg.norm(means.mean(axis=1), axis=-1)
    assert np.all(np.abs(array_norm / 9.81 - 1) < 0.02)  # every pose, array mean
    # each IMU averaged over the poses (its bias cancels over the sphere)
    imu_norm = np.linalg.norm(means, axis=-1).mean(axis=0)
    assert np.all(np.abs(imu_norm / 9.81 - 1) < 0.02)
    # while moving the board spins beyond 1000 °/s
    g = real.gyro[seg.dynamic[0]:seg.dynamic[1]]
    assert np.rad2deg(np.abs(g).max()) > 1000
