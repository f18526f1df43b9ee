"""Board description files: the built-in boards, the round trip, the errors."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from imuarray import SchemaError
from imuarray.datasets import Board, mimu4444
from imuarray.datasets.board_file import (BUILTIN_BOARDS, board_from_yaml, board_to_yaml,
                                          builtin_board, resolve_board)
from imuarray.datasets.imu_spec import ImuSpec

from conftest import mimu4444_positions

C_BOTTOM = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
CORNERS = [2, 3, 4, 5, 26, 27, 28, 29]


def test_builtin_boards_are_the_layout_of_the_data_readme():
    """The shipped YAML gives the numbers of the layout formula bit for bit."""
    i = np.arange(32)
    C = np.where((i % 2 == 1)[:, None, None], C_BOTTOM, np.eye(3))
    full, corners = mimu4444(), mimu4444(corners=True)
    assert (full.name, corners.name) == ("MIMU4444", "MIMU4444-corners")
    assert np.array_equal(full.positions, mimu4444_positions())
    assert np.array_equal(full.C_board_accel, C) and np.array_equal(full.C_board_gyro, C)
    assert np.array_equal(full.gyro_imu, i)
    assert np.array_equal(corners.positions, mimu4444_positions()[CORNERS])
    assert np.array_equal(corners.C_board_accel, C[CORNERS])
    assert np.array_equal(corners.gyro_imu, np.arange(8))
    assert [s.name for s in corners.imus] == [f"imu{k:02d}" for k in CORNERS]
    assert corners.imus[0].accel_range == 16 * 9.80665
    assert corners.imus[0].gyro_range == np.deg2rad(2000.0)
    # the corners board is the full board's selection
    sub, _ = full.select(CORNERS)
    assert np.array_equal(sub.positions, corners.positions) and sub.imus == corners.imus
    assert [builtin_board(n).n_accel for n in BUILTIN_BOARDS] == [32, 8, 8]
    # the measured board is the corners' layout with its axes' sensing points
    measured = mimu4444(corners=True, measured=True)
    assert measured.has_axis_offsets and not corners.has_axis_offsets
    assert measured.with_axis_offsets(None) == corners


def test_builtin_returns_fresh_arrays():
    a = mimu4444()
    a.positions[0, 0] = 1.0
    assert mimu4444().positions[0, 0] == pytest.approx(-9.45e-3)


@st.composite
def boards(draw):
    K = draw(st.integers(1, 5))
    floats = st.floats(-10.0, 10.0, allow_nan=False, allow_subnormal=True)
    positions = np.array(draw(st.lists(st.tuples(floats, floats, floats), min_size=K,
                                       max_size=K)))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    C_accel = Rotation.random(K, random_state=rng).as_matrix()
    n_gyro = draw(st.lists(st.integers(0, 2), min_size=K, max_size=K))
    gyro_imu = np.repeat(np.arange(K), n_gyro)
    order = rng.permutation(gyro_imu.size)
    gyro_imu = gyro_imu[order]
    same = draw(st.booleans())
    C_gyro = (C_accel[gyro_imu] if same
              else Rotation.random(gyro_imu.size, random_state=rng).as_matrix())
    pos_float = st.one_of(st.none(), st.floats(1e-9, 1e4, allow_nan=False))
    if draw(st.booleans()):
        imus = tuple(ImuSpec(f"imu {k} é", rostopic=draw(st.one_of(
            st.none(), st.just(f"/array/imu{k}/data"))), accel_noise_density=draw(pos_float),
            gyro_random_walk=draw(pos_float), gyro_range=draw(pos_float),
            update_rate=draw(pos_float)) for k in range(K))
    else:
        imus = None
    name = draw(st.text(min_size=1, max_size=12).filter(lambda s: s.strip() == s and s))
    offsets = std = None
    if draw(st.booleans()):  # per-axis sensing points, within 1 cm of the position
        small = st.floats(-5e-3, 5e-3, allow_nan=False, allow_subnormal=True)
        offsets = np.array(draw(st.lists(small, min_size=9 * K, max_size=9 * K))).reshape(K, 3, 3)
        if draw(st.booleans()):
            sigma = st.floats(0.0, 1e-3, allow_nan=False, allow_subnormal=True)
            std = np.array(draw(st.lists(sigma, min_size=9 * K, max_size=9 * K))).reshape(K, 3, 3)
    return Board(name, positions, C_accel, C_gyro.reshape(-1, 3, 3), gyro_imu, imus,
                 offsets, std)


@settings(max_examples=60, deadline=None)
@given(boards())
def test_round_trip_bit_for_bit(board):
    text = board_to_yaml(board)
    back = board_from_yaml(text)
    assert back == board
    assert (back.imus is None) == (board.imus is None)
    for f in ("positions", "axis_offsets", "axis_offset_std"):  # bit for bit, -0.0 included
        a, b = getattr(board, f), getattr(back, f)
        assert (a is None and b is None) or a.tobytes() == b.tobytes()
    assert ("board_format: 2" in text) == (board.axis_offsets is not None)


def test_save_load_and_resolve(tmp_path):
    b = mimu4444(corners=True)
    path = b.save(tmp_path / "b.yaml")
    assert Board.load(path) == b and resolve_board(str(path)) == b
    with pytest.raises(FileExistsError, match="overwrite=True"):
        b.save(path)
    b.save(path, overwrite=True)
    with pytest.raises(ValueError, match="neither a built-in board"):
        resolve_board(str(tmp_path / "absent.yaml"))


def test_kalibr_T_i_b_is_read_as_the_inverse():
    C = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    r = np.array([0.01, -0.02, 0.003])
    T_i_b = np.eye(4)
    T_i_b[:3, :3] = C.T
    T_i_b[:3, 3] = -C.T @ r
    text = ("board_format: 1\nname: k\nimu0:\n  T_i_b: " + str(np.eye(4).tolist())
            + "\n  gyroscope: 0\nimu1:\n  rostopic: /imu1\n  T_i_b: " + str(T_i_b.tolist())
            + "\n  gyroscope: 1\n  gyroscope_noise_density: 1e-4\n")
    b = board_from_yaml(text)
    assert [s.name for s in b.imus] == ["imu0", "imu1"]  # named by their keys
    assert np.allclose(b.positions[1], r, atol=1e-15, rtol=0)
    assert np.allclose(b.C_board_accel[1], C, atol=1e-15, rtol=0)
    assert b.imus[1].rostopic == "/imu1" and b.imus[1].gyro_noise_density == 1e-4


GOOD = """board_format: 1
name: pair
imu0:
  T_b_i: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
  gyroscope: 0
imu1:
  T_b_i: [[1, 0, 0, 0.02], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
  gyroscope: 1
"""


@pytest.mark.parametrize("old, new, pattern", [
    ("board_format: 1", "board_format: 3", r"board_format: written by a newer imuarray"),
    ("board_format: 1\n", "", r"board_format: missing"),
    ("  gyroscope: 1\n", "", r"imu1\.gyroscope: missing"),
    ("  gyroscope: 1\n", "  gyroscope: 0\n", r"imu1\.gyroscope: gyroscope 0 already belongs "
                                              r"to imu0"),
    ("  gyroscope: 1\n", "  gyroscope: 2\n", r"gyroscope: the gyroscope indices must be 0 … 1"),
    ("  gyroscope: 1\n", "  gyroscope: one\n", r"imu1\.gyroscope: must be a gyroscope index"),
    ("[1, 0, 0, 0.02]", "[2, 0, 0, 0.02]", r"imu1\.T_b_i: the rotation is not orthonormal"),
    ("[1, 0, 0, 0.02]", "[1, 0, 0.02]", r"imu1\.T_b_i: must be a 4 × 4 matrix"),
    ("[1, 0, 0, 0.02]", "[1, 0, 0, x]", r"imu1\.T_b_i: must be a number; got 'x'"),
    ("[0, 0, 0, 1]]\n  gyroscope: 1", "[0, 0, 1, 1]]\n  gyroscope: 1",
     r"imu1\.T_b_i: the last row must be \[0, 0, 0, 1\]"),
    ("  gyroscope: 1\n", "  gyroscope: 1\n  gyro_noise: 3\n", r"imu1\.gyro_noise: unknown field"),
    ("  gyroscope: 1\n", "  gyroscope: 1\n  gyroscope_range: -3\n",
     r"imu1\.gyroscope_range: must be positive \(rad/s\)"),
    ("imu1:", "imu2:", r"imu2: unknown field \(IMU blocks are imu0, imu1, \.\.\. without gaps"),
    ("name: pair", "name: [pair]", r"name: must be a string"),
    ("  gyroscope: 1\n", "  gyroscope: 1\n  name: imu0\n", r"imu1\.name: 'imu0' is already "
                                                            r"the name of imu0"),
    ("  gyroscope: 1\n", "  gyroscope: 1\n  rostopic: 5\n", r"imu1\.rostopic: must be a topic"),
    ("imu1:\n", "imu1:\n  C_b_g: [[1, 0, 0], [0, 1, 0], [0, 0, 2]]\n",
     r"imu1\.C_b_g: the rotation is not orthonormal"),
])
def test_schema_errors_name_the_imu_and_field(old, new, pattern):
    assert old in GOOD
    good = board_from_yaml(GOOD)
    assert good.n_accel == 2 and good.imus is None  # geometry only
    with pytest.raises(SchemaError, match=pattern):
        board_from_yaml(GOOD.replace(old, new, 1), source="b.yaml")


def test_not_yaml_or_not_a_mapping():
    with pytest.raises(SchemaError, match=r"b.yaml is not valid YAML"):
        board_from_yaml("a: [1, 2", source="b.yaml")
    with pytest.raises(SchemaError, match=r"not a board description"):
        board_from_yaml("- 1\n- 2\n", source="b.yaml")
