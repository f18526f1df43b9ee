"""Per-axis sensing points of a board's accelerometers (``Board.axis_offsets``):
validation, subsets, dictionaries, board files and the log formats that embed
the board."""

import json

import numpy as np
import pytest

from imuarray import SchemaError
from imuarray.datasets import (ArrayLog, Board, mimu4444, read_mcap, read_ros2_mcap, simulate,
                               write_mcap, write_ros2_mcap)
from imuarray.datasets import board_file
from imuarray.datasets.board_file import board_from_yaml, board_to_yaml, builtin_board
from imuarray.datasets.ros2_io import default_topics


def _offsets(K, seed):
    """Offsets of the size the real board shows (σ 0.3 mm), the first triad's
    zero, and their σ; not round numbers, so that a lossy copy shows."""
    rng = np.random.default_rng(seed)
    d = rng.normal(0.0, 3e-4, (K, 3, 3))
    d[0] = 0.0
    s = np.abs(rng.normal(0.0, 2e-5, (K, 3, 3)))
    return d, s


@pytest.fixture
def board8():
    d, s = _offsets(8, 1)
    return mimu4444(corners=True).with_axis_offsets(d, s)


def _bits(a):
    return None if a is None else (a.dtype.str, a.shape, a.tobytes())


def _same_bits(a, b):
    assert a == b
    for f in ("positions", "C_board_accel", "C_board_gyro", "axis_offsets", "axis_offset_std"):
        assert _bits(getattr(a, f)) == _bits(getattr(b, f)), f


def test_default_is_none_and_with_axis_offsets_returns_a_new_board():
    b = mimu4444(corners=True)
    assert b.axis_offsets is None and b.axis_offset_std is None and not b.has_axis_offsets
    d, s = _offsets(8, 2)
    b2 = b.with_axis_offsets(d, s)
    assert b2.has_axis_offsets and not b.has_axis_offsets
    assert np.array_equal(b2.axis_offsets, d) and np.array_equal(b2.axis_offset_std, s)
    d[1, 0, 0] = 1e-3  # the board holds its own copy
    assert b2.axis_offsets[1, 0, 0] != 1e-3
    assert b2.name == b.name and np.array_equal(b2.positions, b.positions)
    assert b2 != b  # the offsets take part in ==
    assert b2.with_axis_offsets(None) == b
    assert b2.with_axis_offsets(None).axis_offset_std is None
    only = b.with_axis_offsets(b2.axis_offsets)
    assert only.axis_offset_std is None and only != b2  # σ compared too
    other = b2.axis_offsets.copy()
    other[3, 2, 1] += 1e-9
    assert b.with_axis_offsets(other, b2.axis_offset_std) != b2


@pytest.mark.parametrize("offsets, std, match", [
    (np.zeros((8, 3)), None, r"axis_offsets must have shape \(8, 3, 3\) in metres"),
    (np.zeros((7, 3, 3)), None, r"axis_offsets must have shape \(8, 3, 3\)"),
    ("nan@5", None, r"axis_offsets\[5\] contains NaN or inf"),
    ("far@2,1", None, r"axis_offsets\[2, 1\] is 10\.01 mm from the triad's position, "
                      r"beyond 10 mm"),
    (np.zeros((8, 3, 3)), np.zeros((8, 3)),
     r"axis_offset_std must have the shape of axis_offsets \(8, 3, 3\)"),
    (np.zeros((8, 3, 3)), "neg@4,0,2", r"axis_offset_std\[4, 0, 2\] = -1e-06; a σ is finite "
                                       r"and >= 0"),
    (np.zeros((8, 3, 3)), "inf@0,1,1", r"axis_offset_std\[0, 1, 1\] = inf"),
    (None, np.zeros((8, 3, 3)), r"axis_offset_std given without axis_offsets"),
])
def test_validation_names_the_field_and_index(offsets, std, match):
    def fill(spec):
        if not isinstance(spec, str):
            return spec
        kind, at = spec.split("@")
        a = np.zeros((8, 3, 3))
        idx = tuple(int(i) for i in at.split(","))
        a[idx] = {"nan": np.nan, "far": 0.0, "neg": -1e-6, "inf": np.inf}[kind]
        if kind == "far":  # 10.01 mm in a direction that no component alone exceeds
            a[idx] = np.array([6e-3, 6e-3, 5.1e-3]) * 10.01e-3 / np.linalg.norm(
                [6e-3, 6e-3, 5.1e-3])
        return a

    b = mimu4444(corners=True)
    with pytest.raises(ValueError, match=match):
        Board(b.name, b.positions, b.C_board_accel, b.C_board_gyro, b.gyro_imu, b.imus,
              fill(offsets), fill(std))


def test_a_limit_of_1_cm_is_inclusive():
    d = np.zeros((2, 3, 3))
    d[1, 0] = [0.006, 0.008, 0.0]  # exactly 1 cm
    b = Board.from_positions(np.zeros((2, 3))).with_axis_offsets(d)
    assert np.linalg.norm(b.axis_offsets[1, 0]) == 0.01


def test_select_keeps_the_rows_of_the_kept_imus(board8):
    sub, g = board8.select([5, 2, 7])
    assert g.tolist() == [5, 2, 7]
    assert np.array_equal(sub.axis_offsets, board8.axis_offsets[[5, 2, 7]])
    assert np.array_equal(sub.axis_offset_std, board8.axis_offset_std[[5, 2, 7]])
    only, _ = board8.with_axis_offsets(board8.axis_offsets).select([-1])
    assert np.array_equal(only.axis_offsets, board8.axis_offsets[[7]])
    assert only.axis_offset_std is None
    assert mimu4444(corners=True).select([1])[0].axis_offsets is None


def test_dict_round_trip_is_bit_for_bit(board8):
    d = board8.to_dict()
    assert d["axis_offsets_m"] == board8.axis_offsets.tolist()
    back = Board.from_dict(json.loads(json.dumps(d)))
    _same_bits(back, board8)
    plain = mimu4444(corners=True).to_dict()
    assert "axis_offsets_m" not in plain and "axis_offset_std_m" not in plain
    assert Board.from_dict(plain).axis_offsets is None
    no_std = board8.with_axis_offsets(board8.axis_offsets).to_dict()
    assert "axis_offsets_m" in no_std and "axis_offset_std_m" not in no_std
    with pytest.raises(ValueError, match="axis_offset_std given without axis_offsets"):
        Board.from_dict({**plain, "axis_offset_std_m": d["axis_offset_std_m"]})


def test_builtin_board_copies_the_offsets(monkeypatch, board8):
    monkeypatch.setattr(board_file, "_parsed_builtin", lambda name: board8)
    b = builtin_board("mimu4444-corners")
    _same_bits(b, board8)
    assert not np.shares_memory(b.axis_offsets, board8.axis_offsets)
    assert not np.shares_memory(b.axis_offset_std, board8.axis_offset_std)


# ---------------------------------------------------------------- board files
def test_board_file_round_trip_bit_for_bit_and_format(board8, tmp_path):
    text = board_to_yaml(board8)
    assert "\nboard_format: 2\n" in text
    assert text.count("accelerometer_axis_offsets:") == 8
    assert text.count("accelerometer_axis_offsets_std:") == 8
    _same_bits(board_from_yaml(text), board8)
    path = board8.save(tmp_path / "b.yaml")
    _same_bits(Board.load(path), board8)
    # tiny and subnormal offsets survive the text too
    d = board8.axis_offsets.copy()
    d[1, 0] = [1e-5, 5e-324, -2.5e-9]
    b = board8.with_axis_offsets(d)
    _same_bits(board_from_yaml(board_to_yaml(b)), b)
    assert "accelerometer_axis_offsets_std" not in board_to_yaml(b)


def test_board_without_offsets_is_written_as_format_1():
    b = mimu4444(corners=True)
    text = board_to_yaml(b)
    assert "\nboard_format: 1\n" in text and "axis_offsets" not in text
    assert text == board_to_yaml(b.with_axis_offsets(np.zeros((8, 3, 3))).with_axis_offsets(None))


def _two_imus(extra0="", extra1="", version=2):
    return (f"board_format: {version}\nname: pair\n"
            "imu0:\n  T_b_i: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
            f"  gyroscope: 0\n{extra0}"
            "imu1:\n  T_b_i: [[1, 0, 0, 0.02], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n"
            f"  gyroscope: 1\n{extra1}")


ZERO = "  accelerometer_axis_offsets: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]\n"
HALF = "  accelerometer_axis_offsets: [[5.0e-4, 0, 0], [0, 5.0e-4, 0], [0, 0, 0]]\n"
STD = "  accelerometer_axis_offsets_std: [[1.0e-5, 1.0e-5, 1.0e-5], [1.0e-5, 1.0e-5, 1.0e-5], " \
      "[1.0e-5, 1.0e-5, 1.0e-5]]\n"


def test_a_hand_written_file_reads():
    b = board_from_yaml(_two_imus(ZERO, HALF + STD.replace("1.0e-5", "2.0e-5"), version=2)
                        .replace("imu0:\n", "imu0:\n" + STD))
    assert b.axis_offsets[1].tolist() == [[5e-4, 0, 0], [0, 5e-4, 0], [0, 0, 0]]
    assert b.axis_offset_std[0, 2, 2] == 1e-5 and b.axis_offset_std[1, 0, 1] == 2e-5
    assert board_from_yaml(_two_imus(version=2)).axis_offsets is None  # format 2 needs none


@pytest.mark.parametrize("extra0, extra1, version, pattern", [
    (ZERO, "", 2, r"b\.yaml: imu1\.accelerometer_axis_offsets: missing, but imu0 gives it; "
                  r"give it for every IMU or for none"),
    ("", HALF, 2, r"imu0\.accelerometer_axis_offsets: missing, but imu1 gives it"),
    (ZERO + STD, HALF, 2, r"imu1\.accelerometer_axis_offsets_std: missing, but imu0 gives it"),
    (ZERO, STD, 2, r"imu1\.accelerometer_axis_offsets_std: given without "
                   r"accelerometer_axis_offsets"),
    (ZERO, HALF, 1, r"imu0\.accelerometer_axis_offsets: needs board_format: 2 \(readers of "
                    r"format 1 do not know the field\)"),
    (ZERO, HALF.replace("5.0e-4, 0, 0]", "0.0071, 0.0071, 0]"), 2,
     r"imu1\.accelerometer_axis_offsets: board axis x senses 10\.04 mm from the position, "
     r"beyond 10 mm"),
    (ZERO, "  accelerometer_axis_offsets: [[0, 0, 0], [0, 0, 0]]\n", 2,
     r"imu1\.accelerometer_axis_offsets: must be a 3 × 3 matrix"),
    (ZERO, HALF.replace("5.0e-4, 0, 0]", "5.0e-4, x, 0]"), 2,
     r"imu1\.accelerometer_axis_offsets: must be a number; got 'x'"),
    (ZERO + STD, HALF + STD.replace("[1.0e-5, 1.0e-5, 1.0e-5]]", "[1.0e-5, -1.0e-5, 1.0e-5]]"),
     2, r"imu1\.accelerometer_axis_offsets_std: a σ must be >= 0"),
])
def test_board_file_errors_name_the_imu_and_field(extra0, extra1, version, pattern):
    with pytest.raises(SchemaError, match=pattern):
        board_from_yaml(_two_imus(extra0, extra1, version), source="b.yaml")


# ---------------------------------------------------------------- logs
@pytest.fixture(scope="module")
def log_with_offsets():
    d, s = _offsets(8, 3)
    board = mimu4444(corners=True).with_axis_offsets(d, s)
    log = simulate(board, duration=1.0, rate=100.0, seed=5, n_poses=0)
    assert log.board is board or log.board == board
    return log


def test_select_imus_keeps_the_offsets(log_with_offsets):
    sub = log_with_offsets.select_imus([6, 1])
    assert np.array_equal(sub.board.axis_offsets, log_with_offsets.board.axis_offsets[[6, 1]])
    assert np.array_equal(sub.board.axis_offset_std,
                          log_with_offsets.board.axis_offset_std[[6, 1]])


def test_mcap_round_trip_keeps_the_offsets(log_with_offsets, tmp_path):
    log = log_with_offsets
    back = read_mcap(write_mcap(log, tmp_path / "log.mcap"))
    _same_bits(back.board, log.board)
    assert np.array_equal(back.accel, log.accel)


def test_ros2_round_trip_keeps_the_offsets(log_with_offsets, tmp_path):
    log = log_with_offsets.slice_samples(0, 20)
    path = write_ros2_mcap(log, tmp_path / "ros2.mcap")
    back = read_ros2_mcap(path, default_topics(8))
    _same_bits(back.board, log.board)


def test_a_log_rebuilt_on_its_board_keeps_it(log_with_offsets):
    log = log_with_offsets
    again = ArrayLog(log.time, log.accel, log.gyro, board=log.board)
    assert again.board.axis_offsets is log.board.axis_offsets
    assert log.slice_samples(2, 5).board == log.board
