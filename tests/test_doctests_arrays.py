"""The docstring examples of the board-file, CSV and fused-stream modules run."""

import doctest
import importlib

import pytest

MODULES = ["imuarray.datasets.board_file", "imuarray.datasets.imu_spec",
           "imuarray.datasets.csv_io", "imuarray.datasets.fused_io",
           "imuarray.datasets._layout", "imuarray.fusion.fused", "imuarray.calibration.fuse"]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0
