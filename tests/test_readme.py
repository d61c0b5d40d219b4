"""The README contract: two set-up commands, and .ci/run calls the same test command."""

import re

from conftest import REPO


def _commands():
    text = (REPO / "README.md").read_text()
    block = re.search(r"## Set-up: two commands.*?```bash\n(.*?)```", text, re.S)
    assert block, "README must have the set-up block"
    return [ln for ln in block.group(1).splitlines() if ln and not ln.startswith("#")]


def test_readme_has_the_two_commands():
    cmds = _commands()
    assert len(cmds) == 2
    assert cmds[0].endswith("slipmon demo")
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text()
    assert _commands()[1] in ci
