"""Every docstring example of the installed imuarray package runs.

The modules are found with :func:`pkgutil.walk_packages` over the installed
package, so a module added or split later is tested without a change here.
Each module's examples run through :func:`doctest.testmod`: a failed example
fails the test, and a module whose docstrings hold examples (lines starting
with ``>>>``, read from its source with :mod:`ast`) must have every one of
them run, so that an example doctest cannot see (inside a nested function, or
on an object doctest skips) is reported instead of silently left unchecked.
"""

from __future__ import annotations

import ast
import doctest
import importlib
import importlib.util
import inspect
import pkgutil

import pytest

# Modules that must carry runnable examples: the user-facing ones whose
# names stay put. A module left out of this list is still walked and its
# examples, if any, still run.
MUST_HAVE_EXAMPLES = ["imuarray", "imuarray.plots", "imuarray.fusion.model",
                      "imuarray.fusion.motion", "imuarray.datasets.board",
                      "imuarray.datasets.log", "imuarray.datasets.simulator",
                      "imuarray.datasets.segment", "imuarray.datasets.mimu4444_bin",
                      "imuarray.datasets.ros2_io", "imuarray.calibration.calibrate",
                      "imuarray.calibration.crb"]


# The subpackages whose sources live outside imuarray/ (pyproject.toml's
# package-dir): an editable install maps them by name, so walking
# imuarray.__path__ alone would not reach them.
ROOTS = ["imuarray", "imuarray.fusion", "imuarray.datasets", "imuarray.calibration"]


def walk() -> list[str]:
    names = set(ROOTS)
    for root in ROOTS:
        package = importlib.import_module(root)
        names |= {m.name for m in pkgutil.walk_packages(package.__path__, prefix=root + ".")}
    return sorted(names)


MODULES = walk()


def examples_in_source(module) -> int:
    """How many ``>>>`` lines the module's own docstrings hold."""
    try:
        source = inspect.getsource(module)
    except (OSError, TypeError):
        return 0
    n = 0
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=True)
            if doc:
                n += sum(line.lstrip().startswith(">>>") for line in doc.splitlines())
    return n


def test_walk_finds_every_subpackage():
    for package in ("imuarray.fusion", "imuarray.datasets", "imuarray.calibration",
                    "imuarray.cli"):
        assert package in MODULES
    assert set(MUST_HAVE_EXAMPLES) <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_doctests(name):
    if name == "imuarray.plots" and importlib.util.find_spec("matplotlib") is None:
        pytest.skip("imuarray.plots needs matplotlib (the plots extra)")
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS, report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
    assert result.attempted == examples_in_source(module), (
        f"{name}: {examples_in_source(module)} examples in its docstrings, "
        f"{result.attempted} run by doctest")
    if name in MUST_HAVE_EXAMPLES:
        assert result.attempted > 0, f"{name} lost its docstring examples"
