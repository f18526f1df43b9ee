"""The import rules of docs/architecture.md hold in the source tree.

The modules are found by walking the source directories and every import
statement is read with :mod:`ast` (including imports inside functions), so
the rules keep applying as modules are added, split or renamed. Nothing is
imported: a module that fails to import still gets checked.

Rules:

- ``imuarray.fusion`` imports nothing from ``imuarray.datasets``,
  ``imuarray.calibration``, ``imuarray.cli`` or ``imuarray.plots``;
- ``imuarray.fusion.model`` imports no other imuarray module;
- ``imuarray.datasets`` imports nothing from ``imuarray.calibration``,
  ``imuarray.cli`` or ``imuarray.plots``;
- ``imuarray.calibration`` imports nothing from ``imuarray.plots``;
- no module outside ``imuarray.cli`` imports ``imuarray.cli``;
- the package root (``src/imuarray/__init__.py``, ``src/imuarray/errors.py``)
  imports no subpackage;
- no module imports an underscore name from another module (a name that two
  modules share is public API of a small named internal module, such as a
  ``_batched`` module's ``inv3``; importing that module itself is fine).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import REPO

# Source directory -> the package it installs as (pyproject.toml, package-dir).
SOURCE_DIRS = {"src/imuarray": "imuarray", "fusion": "imuarray.fusion",
               "datasets": "imuarray.datasets", "calibration": "imuarray.calibration"}


@dataclass(frozen=True)
class Import:
    """One imported name: ``from target import name`` (name None for a
    plain ``import target``), in module ``importer`` at ``line``."""
    importer: str
    target: str
    name: str | None
    line: int


def discover(root: Path = REPO, source_dirs: dict[str, str] = SOURCE_DIRS) -> dict[str, Path]:
    """Module name -> source file, for every .py file under the source dirs."""
    modules = {}
    for directory, package in source_dirs.items():
        base = root / directory
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if ".venv" in parts or "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([package, *parts])] = path
    return modules


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def _resolve(node: ast.ImportFrom, package: str) -> str:
    if not node.level:
        return node.module
    base = package.split(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports_of(name: str, path: Path) -> list[Import]:
    """Every import in one module, relative imports resolved to absolute names."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if _is_package(path) else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [Import(name, alias.name, None, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, package)
            found += [Import(name, target, alias.name, node.lineno) for alias in node.names]
    return found


def private_attribute_uses(name: str, path: Path, modules: dict[str, Path]) -> list[Import]:
    """``mod._name`` where ``mod`` is an imuarray module bound by
    ``import imuarray.x as mod`` or ``from imuarray import x as mod``: the
    attribute form of reaching into another module's private names."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if _is_package(path) else name.rpartition(".")[0]
    bound = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname and alias.name in modules:
                    bound[alias.asname] = alias.name
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node, package)
            for alias in node.names:
                if f"{target}.{alias.name}" in modules:
                    bound[alias.asname or alias.name] = f"{target}.{alias.name}"
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and bound.get(node.value.id) not in (None, name) and _private(node.attr)):
            found.append(Import(name, bound[node.value.id], node.attr, node.lineno))
    return found


def _private(attr: str) -> bool:
    return attr.startswith("_") and not (attr.startswith("__") and attr.endswith("__"))


def _within(target: str, package: str) -> bool:
    return target == package or target.startswith(package + ".")


def all_imports(modules: dict[str, Path]) -> list[Import]:
    return [imp for name, path in modules.items() for imp in imports_of(name, path)]


def layer_violations(modules: dict[str, Path]) -> list[str]:
    """Imports against the direction rules, as 'importer:line -> target'."""
    bad = []
    for imp in all_imports(modules):
        target = imp.target if imp.name is None else f"{imp.target}.{imp.name}"
        if not _within(imp.target, "imuarray"):
            continue
        src, where = imp.importer, f"{imp.importer}:{imp.line} -> {target}"
        forbidden = []
        if _within(src, "imuarray.fusion"):
            forbidden = ["imuarray.datasets", "imuarray.calibration", "imuarray.cli",
                         "imuarray.plots"]
        if _within(src, "imuarray.datasets"):
            forbidden = ["imuarray.calibration", "imuarray.cli", "imuarray.plots"]
        if _within(src, "imuarray.calibration"):
            forbidden = ["imuarray.cli", "imuarray.plots"]
        if not _within(src, "imuarray.cli"):
            forbidden.append("imuarray.cli")
        if any(_within(target, f) for f in forbidden):
            bad.append(where)
        elif src == "imuarray.fusion.model":
            bad.append(where)
        elif src in ("imuarray", "imuarray.errors") and (
                imp.target not in ("imuarray", "imuarray.errors")
                or target in modules and target not in ("imuarray", "imuarray.errors")):
            bad.append(where)
    return sorted(set(bad))


def private_violations(modules: dict[str, Path]) -> list[str]:
    """Underscore names taken from another imuarray module, as
    'importer:line -> module.name'. Importing a module whose own name starts
    with an underscore (an internal module) is allowed."""
    bad = []
    uses = all_imports(modules) + [u for name, path in modules.items()
                                   for u in private_attribute_uses(name, path, modules)]
    for imp in uses:
        if imp.name is None or not _within(imp.target, "imuarray") or not _private(imp.name):
            continue
        if f"{imp.target}.{imp.name}" in modules or imp.target == imp.importer:
            continue
        bad.append(f"{imp.importer}:{imp.line} -> {imp.target}.{imp.name}")
    return sorted(set(bad))


@pytest.fixture(scope="module")
def modules():
    return discover()


def test_discovery_finds_every_package_and_known_modules(modules):
    for package in SOURCE_DIRS.values():
        assert package in modules, f"{package} has no __init__.py under its source dir"
    for known in ("imuarray.errors", "imuarray.fusion.model", "imuarray.fusion.motion",
                  "imuarray.datasets.board", "imuarray.datasets.log",
                  "imuarray.calibration.calibrate", "imuarray.cli"):
        assert known in modules
    assert len(modules) >= 30
    assert sum(len(imports_of(n, p)) for n, p in modules.items()) > 100


def test_imports_point_the_documented_way(modules):
    assert layer_violations(modules) == []


def test_no_underscore_name_is_imported_across_modules(modules):
    assert private_violations(modules) == []


# The checkers themselves, on a small synthetic tree: each rule must catch
# what it is for, and leave alone what it allows.

def _tree(tmp_path, files):
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return discover(tmp_path, SOURCE_DIRS)


BASE = {"src/imuarray/__init__.py": "from imuarray.errors import ImuArrayError\n",
        "src/imuarray/errors.py": "class ImuArrayError(Exception):\n    pass\n",
        "src/imuarray/cli/__init__.py": "from imuarray.datasets import log\n",
        "fusion/__init__.py": "from .model import f\n",
        "fusion/model.py": "import numpy as np\n\ndef f():\n    return np\n",
        "fusion/_batched.py": "def inv3(a):\n    return a\n",
        "fusion/motion.py": "from imuarray.fusion._batched import inv3\n"
                            "from imuarray.fusion import _batched\n"
                            "from . import model as _m\n",
        "datasets/__init__.py": "",
        "datasets/log.py": "from imuarray.fusion.model import f\n",
        "calibration/__init__.py": "",
        "calibration/problem.py": "from imuarray.datasets import log\n"
                                  "from imuarray.fusion import motion\n"}


def test_a_clean_tree_passes(tmp_path):
    modules = _tree(tmp_path, BASE)
    assert set(modules) >= {"imuarray", "imuarray.cli", "imuarray.fusion._batched",
                            "imuarray.datasets.log", "imuarray.calibration.problem"}
    assert layer_violations(modules) == []
    assert private_violations(modules) == []


@pytest.mark.parametrize("rel, text, expected", [
    ("fusion/motion.py", "def g():\n    from imuarray.datasets.log import x\n",
     "imuarray.fusion.motion:2 -> imuarray.datasets.log.x"),
    ("fusion/motion.py", "from ..calibration import problem\n",
     "imuarray.fusion.motion:1 -> imuarray.calibration.problem"),
    ("fusion/model.py", "from imuarray.errors import ImuArrayError\n",
     "imuarray.fusion.model:1 -> imuarray.errors.ImuArrayError"),
    ("datasets/log.py", "import imuarray.calibration.problem\n",
     "imuarray.datasets.log:1 -> imuarray.calibration.problem"),
    ("calibration/problem.py", "from imuarray.cli import main\n",
     "imuarray.calibration.problem:1 -> imuarray.cli.main"),
    ("calibration/problem.py", "from imuarray import plots\n",
     "imuarray.calibration.problem:1 -> imuarray.plots"),
    ("src/imuarray/errors.py", "from imuarray import fusion\n",
     "imuarray.errors:1 -> imuarray.fusion"),
])
def test_layer_rule_catches(tmp_path, rel, text, expected):
    modules = _tree(tmp_path, {**BASE, rel: text})
    assert layer_violations(modules) == [expected]


@pytest.mark.parametrize("text, expected", [
    ("from imuarray.fusion.motion import _inv3\n",
     "imuarray.calibration.problem:1 -> imuarray.fusion.motion._inv3"),
    ("def g():\n    from ..fusion.motion import _CHUNK\n",
     "imuarray.calibration.problem:2 -> imuarray.fusion.motion._CHUNK"),
    ("from imuarray.fusion import motion\nmotion._m\n",
     "imuarray.calibration.problem:2 -> imuarray.fusion.motion._m"),
    ("import imuarray.fusion.motion as mo\nfrom imuarray.fusion import motion as mo2\n"
     "mo2._m\n", "imuarray.calibration.problem:3 -> imuarray.fusion.motion._m"),
])
def test_private_rule_catches(tmp_path, text, expected):
    modules = _tree(tmp_path, {**BASE, "calibration/problem.py": text})
    assert private_violations(modules) == [expected]
