"""``imuarray convert``: data.bin → MCAP → ROS 2 MCAP → MCAP."""

import argparse

import numpy as np
import pytest

from imuarray.cli import cmd_convert
from imuarray.cli import main
from imuarray.datasets import read_mcap, read_ros2_mcap
from imuarray.datasets.mimu4444_bin import encode_mimu4444
from imuarray.datasets.ros2_io import default_topics


@pytest.fixture
def data_bin(tmp_path):
    rng = np.random.default_rng(31)
    raw = rng.integers(-2000, 2000, size=(40, 8, 6)).astype(np.int16)
    path = tmp_path / "data.bin"
    path.write_bytes(encode_mimu4444(raw, ticks=1_024_000 * np.arange(40)))
    return path


def test_convert_chain(data_bin, tmp_path, capsys):
    mcap, ros2, back = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    assert main(["convert", str(data_bin), str(mcap)]) == 0
    assert "wrote 40 samples of 8 IMUs" in capsys.readouterr().out
    assert main(["convert", str(mcap), str(ros2), "--to", "ros2"]) == 0
    assert read_ros2_mcap(ros2, default_topics(8)).n_samples == 40
    assert main(["convert", str(ros2), str(back)]) == 0
    a, c = read_mcap(mcap), read_mcap(back)
    assert np.array_equal(a.accel, c.accel) and a.board == c.board
    assert np.abs(a.time - c.time).max() < 1e-9


def test_existing_output_needs_force(data_bin, tmp_path, capsys):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"keep me")
    args = argparse.Namespace(input=str(data_bin), output=str(out), to="mcap", topics=None,
                              force=False)
    with pytest.raises(FileExistsError, match="output exists"):
        cmd_convert.run(args)
    assert main(["convert", str(data_bin), str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert out.read_bytes() == b"keep me"
    assert main(["convert", str(data_bin), str(out), "--force"]) == 0
    assert read_mcap(out).n_samples == 40


def test_unknown_input_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "x.bin"
    bad.write_bytes(b"hello")
    assert main(["convert", str(bad), str(tmp_path / "y.mcap")]) == 2
    assert "neither a MIMU4444 data.bin nor an MCAP file" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "missing.bin"), str(tmp_path / "y.mcap")]) == 2
