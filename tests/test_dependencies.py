"""The installed package declares what its code imports, and nothing more.

Every third-party module the library imports at module level must come from
a runtime dependency; one imported inside a function (an optional feature)
from a runtime dependency or an extra; and every runtime dependency must be
imported by the library somewhere (a test-only tool belongs in an extra).
Read from the installed metadata and the installed sources, so it checks
what a user gets.
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.metadata
import inspect
import pkgutil
import re
import sys

ROOTS = ["imuarray", "imuarray.fusion", "imuarray.datasets", "imuarray.calibration"]


def _norm(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def declared():
    """{distribution: extra or None} from the installed metadata."""
    out = {}
    for req in importlib.metadata.requires("imuarray") or []:
        name = _norm(re.match(r"[A-Za-z0-9._-]+", req).group(0))
        extra = re.search(r"extra\s*==\s*['\"]([^'\"]+)['\"]", req)
        if extra is None:
            out[name] = None
        else:
            out.setdefault(name, extra.group(1))
    return out


@functools.lru_cache(maxsize=None)
def library_imports():
    """{top-level module: True if imported at module level somewhere}."""
    names = set(ROOTS)
    for root in ROOTS:
        package = importlib.import_module(root)
        names |= {m.name for m in pkgutil.walk_packages(package.__path__, prefix=root + ".")}
    found = {}
    for name in names:
        if name == "imuarray.plots":
            continue  # the plots extra; checked below by name
        tree = ast.parse(inspect.getsource(importlib.import_module(name)))
        for node in ast.walk(tree):
            for child in ast.iter_child_nodes(node):
                child._parent = node
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            else:
                continue
            top, p = True, node
            while getattr(p, "_parent", None) is not None:
                p = p._parent
                if isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    top = False
            for mod in mods:
                root = mod.split(".")[0]
                if root in sys.stdlib_module_names or root == "imuarray":
                    continue
                found[root] = found.get(root, False) or top
    return found


@functools.lru_cache(maxsize=None)
def _packages_distributions():
    return importlib.metadata.packages_distributions()


def _distributions(module):
    return {_norm(d) for d in _packages_distributions().get(module, [])}


def test_every_import_is_declared():
    deps, imports = declared(), library_imports()
    assert {"numpy", "mcap", "zstandard"} <= set(imports)  # the walk sees the library
    for module, at_top in sorted(imports.items()):
        dists = _distributions(module) & set(deps)
        assert dists, f"the library imports {module}, which no dependency or extra provides"
        if at_top:
            assert any(deps[d] is None for d in dists), (
                f"{module} is imported at module level but only an extra provides it")


def test_every_runtime_dependency_is_imported():
    deps, imports = declared(), library_imports()
    provided = set().union(*(_distributions(m) for m in imports))
    unused = sorted(d for d, extra in deps.items() if extra is None and d not in provided)
    assert not unused, f"runtime dependencies the library never imports: {unused}"


def test_reference_tools_are_extras_only():
    deps = declared()
    for tool in ("filterpy", "mcap-protobuf-support", "matplotlib", "pytest"):
        assert deps.get(tool) is not None, f"{tool} must be in an extra, not a runtime dependency"
