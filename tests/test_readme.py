"""The README's quick start stays true: its test command is the one CI runs,
and its main-job command runs the demo."""

import re

from conftest import REPO


def quick_start():
    text = (REPO / "README.md").read_text()
    block = text.split("## Quick start", 1)[1].split("```", 2)[1]
    return [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.startswith("bash")]


def test_quick_start_is_two_commands():
    cmds = quick_start()
    assert len(cmds) == 2
    assert cmds[0].endswith("imuarray demo")


def test_ci_runs_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text()
    m = re.search(r'TEST_COMMAND="(.*)"', ci)
    assert m is not None
    assert quick_start()[1] == m.group(1)


def test_every_test_named_in_the_errors_doc_exists():
    """docs/errors.md cites tests as ``file::test`` (``bad`` and ``prop``
    abbreviate two files); each must be a test function in that file."""
    import ast

    text = (REPO / "docs" / "errors.md").read_text()
    table = text.split("| case |", 1)[1]
    alias = {"bad": "test_bad_input", "prop": "test_property_readers"}
    cited = re.findall(r"`((?:bad|prop|test_\w+)(?:::\w+)?)`", table)
    assert len(cited) > 40
    defined = {}
    missing = []
    for ref in cited:
        file, _, test = ref.partition("::")
        path = REPO / "tests" / f"{alias.get(file, file)}.py"
        if not path.exists():
            missing.append(ref)
            continue
        if path not in defined:
            defined[path] = {n.name for n in ast.walk(ast.parse(path.read_text()))
                             if isinstance(n, ast.FunctionDef)}
        if test and test not in defined[path]:
            missing.append(ref)
    assert missing == []


def test_the_api_tour_runs(tmp_path, monkeypatch):
    """The README's Python example runs as written, in a scratch directory,
    and its calibration is one a user would accept."""
    text = (REPO / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)
    cal, log, res = scope["cal"], scope["log"], scope["res"]
    assert cal.converged
    assert cal.positions.shape == (log.n_accel, 3) == res.positions[-1].shape
    assert (tmp_path / "run.yaml").exists() and (tmp_path / "run.mcap").exists()
