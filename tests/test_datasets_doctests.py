"""The examples in the docstrings of imuarray.datasets (and the convert CLI) run."""

import doctest
import importlib

import pytest

MODULES = ["imuarray.datasets.board", "imuarray.datasets.log", "imuarray.datasets.simulator",
           "imuarray.datasets.segment", "imuarray.datasets.mimu4444_bin",
           "imuarray.datasets.mcap_io", "imuarray.datasets.ros2_io",
           "imuarray.cli.cmd_convert"]


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0
    if name != "imuarray.cli.cmd_convert":
        assert result.attempted > 0
