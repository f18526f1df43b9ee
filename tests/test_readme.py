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
