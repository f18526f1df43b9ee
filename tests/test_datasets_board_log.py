"""Board, ArrayLog, Truth and Sample: construction, validation, subsets."""

import numpy as np
import pytest

from imuarray.datasets import ArrayLog, Board, Sample, mimu4444, simulate
from imuarray.datasets.board import MIMU4444_C_BOTTOM
from imuarray.fusion.model import accel_physical


def _log(n=5, K=2, **kw):
    board = Board.from_positions(np.arange(3 * K, dtype=float).reshape(K, 3) * 1e-3)
    return ArrayLog(np.arange(n) * 0.01, np.zeros((n, K, 3)), np.zeros((n, K, 3)),
                    board=board, **kw)


def test_mimu4444_layout():
    b = mimu4444()
    assert (b.n_accel, b.n_gyro) == (32, 32)
    assert np.allclose(np.unique(b.positions[:, 0]), [-9.45e-3, -3.15e-3, 3.15e-3, 9.45e-3])
    assert np.allclose(np.unique(b.positions[:, 2]), [-1e-3, 1e-3])
    assert np.array_equal(b.C_board_accel[1], MIMU4444_C_BOTTOM)
    assert np.array_equal(b.C_board_gyro[0], np.eye(3))
    # every grid point carries one top and one bottom IMU
    assert len({tuple(p) for p in b.positions.round(6)}) == 32


def test_mimu4444_corners_match_the_csv_order():
    c = mimu4444(corners=True)
    expected = np.array([[-9.45, 9.45, 1], [-9.45, 9.45, -1], [-9.45, -9.45, 1],
                         [-9.45, -9.45, -1], [9.45, 9.45, 1], [9.45, 9.45, -1],
                         [9.45, -9.45, 1], [9.45, -9.45, -1]]) * 1e-3
    assert np.allclose(c.positions, expected, atol=1e-12)
    assert np.array_equal(c.C_board_accel[1::2], np.broadcast_to(MIMU4444_C_BOTTOM, (4, 3, 3)))


def test_board_validation_messages():
    with pytest.raises(ValueError, match=r"positions must have shape \(K, 3\)"):
        Board.from_positions(np.zeros((3, 2)))
    bad = np.eye(3)[None] * 2
    with pytest.raises(ValueError, match=r"C_board_accel\[0\] is not orthonormal"):
        Board("b", np.zeros((1, 3)), bad, np.eye(3)[None], np.array([0]))
    with pytest.raises(ValueError, match="gyro_imu holds an IMU index outside 0..0"):
        Board("b", np.zeros((1, 3)), np.eye(3)[None], np.eye(3)[None], np.array([1]))


def test_board_select_and_dict_roundtrip():
    b, g = mimu4444().select([5, 2])
    assert np.allclose(b.positions, mimu4444().positions[[5, 2]])
    assert g.tolist() == [5, 2] and b.gyro_imu.tolist() == [0, 1]
    assert Board.from_dict(b.to_dict()) == b
    with pytest.raises(ValueError, match="IMU indices repeat"):
        mimu4444().select([1, 1])
    with pytest.raises(ValueError, match="not a board description"):
        Board.from_dict({"name": "x"})


@pytest.mark.parametrize("kwargs, match", [
    (dict(time=[0.0, 0.1, 0.1]), r"strictly increasing; time\[2\]"),
    (dict(time=[0.0, np.nan, 0.2]), r"time must be finite; time\[1\]"),
    (dict(accel=np.zeros((3, 3, 3))), r"accel must have shape \(3, 2, 3\)"),
    (dict(gyro=np.zeros((3, 2, 3), dtype=complex)), "gyro must hold real numbers"),
    (dict(accel_valid=np.ones((3, 2))), "accel_valid must be a bool array"),
    (dict(pose=[0, -2, 1]), r"pose\[1\] = -2"),
    (dict(pose=[0.0, 1.0, 2.0]), "pose must be an integer array"),
])
def test_arraylog_validation_names_field_and_index(kwargs, match):
    args = dict(time=[0.0, 0.1, 0.2], accel=np.zeros((3, 2, 3)), gyro=np.zeros((3, 2, 3)))
    args.update(kwargs)
    t, a, g = args.pop("time"), args.pop("accel"), args.pop("gyro")
    with pytest.raises(ValueError, match=match):
        ArrayLog(t, a, g, board=Board.from_positions(np.zeros((2, 3))), **args)


def test_nan_allowed_only_where_invalid():
    a = np.zeros((4, 2, 3))
    a[2, 1, 0] = np.nan
    valid = np.ones((4, 2), dtype=bool)
    board = Board.from_positions(np.zeros((2, 3)))
    with pytest.raises(ValueError,
                       match=r"non-finite reading marked valid at \[sample, sensor\] = \[2, 1\]"):
        ArrayLog(np.arange(4.0), a, np.zeros((4, 2, 3)), board=board)
    valid[2, 1] = False
    log = ArrayLog(np.arange(4.0), a, np.zeros((4, 2, 3)), board=board, accel_valid=valid)
    assert log.accel_valid.sum() == 7


def test_properties_iteration_and_slices():
    log = _log(n=10, pose=np.arange(10) % 3 - 1)
    assert (log.n_samples, log.n_accel, log.n_gyro) == (10, 2, 2)
    assert log.rate == pytest.approx(100.0)
    samples = list(log)
    assert len(samples) == 10 and isinstance(samples[0], Sample)
    assert samples[3].time == pytest.approx(0.03) and samples[3].accel.shape == (2, 3)
    sub = log.slice_samples(2, 5)
    assert sub.n_samples == 3 and sub.pose.tolist() == [1, -1, 0]
    assert log.slice_time(0.015, 0.045).time.round(3).tolist() == [0.02, 0.03, 0.04]
    assert log.slice_time(None, None).n_samples == 10
    assert log.with_pose(None).pose is None
    with pytest.raises(ValueError, match="rate needs at least 2 samples"):
        log.slice_samples(0, 1).rate


def test_select_imus_moves_truth_reference_through_eq1():
    log = simulate(mimu4444(corners=True), duration=2.0, rate=100.0, seed=4, n_poses=0,
                   accel_noise_density=0.0, gyro_noise_density=0.0, accel_gain_std=0.0,
                   accel_bias_std=0.0)
    sub = log.select_imus([3, 6])
    tr = sub.truth
    assert np.array_equal(sub.accel, log.accel[:, [3, 6]])
    assert np.allclose(tr.positions, log.truth.positions[[3, 6]])
    # with unit gains and no bias the reading of the new triad 0 is truth.s itself
    assert np.allclose(sub.accel[:, 0], tr.s, atol=1e-9)
    r = (log.truth.positions[6] - log.truth.positions[3])[None]
    assert np.allclose(accel_physical(tr.s, tr.w, tr.dw, r)[:, 0], sub.accel[:, 1], atol=1e-9)
