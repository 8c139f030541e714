"""The README agrees with the code: exit codes, commands, environment variables."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest
from conftest import Sim

from tkcli.cli.main import COMMANDS
from tkcli.errors import EXIT_CODES

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_exit_code_table_matches_the_code() -> None:
    """Every row of the README's exit-code table is the one in tkcli.errors."""
    rows = re.findall(r"^\| (\d+) \| (.+) \|$", README, re.M)
    assert [(int(c), text) for c, text in rows] == EXIT_CODES


def test_every_command_in_the_readme_exists() -> None:
    """Each `tkcli [opts] CMD` example names a real command."""
    used = set()
    blocks = re.findall(r"```sh\n(.*?)```", README, re.S)
    for line in "\n".join(blocks).splitlines():
        m = re.match(r"^\s*(?:[\w=$()\"]+\s+)*?tkcli((?:\s+-[-\w]+(?:\s+(?!-)\S+)?)*)\s+"
                     r"([a-z][a-z-]*)", line)
        if m:
            used.add(m.group(2))
    assert used, "no tkcli examples found"
    unknown = used - set(COMMANDS)
    assert not unknown, f"README uses unknown commands: {sorted(unknown)}"


def test_environment_variables_are_documented() -> None:
    """The TKCLI_* variables that the CLI reads appear in the README."""
    src = (ROOT / "tkcli" / "cli" / "main.py").read_text(encoding="utf-8")
    for var in sorted(set(re.findall(r'envvar="(TKCLI_\w+)"', src))):
        assert var in README, var


def test_the_python_example_of_the_readme_runs(sim: Sim, isolated: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's commissioning script works as printed, on a bench with a foreign
    device at node 20 (the environment selects this test's bench)."""
    assert sim.sim("init", "--generic", "20").exit_code == 0
    monkeypatch.setenv("TKCLI_CHANNEL", sim.channel)
    code = re.search(r"```python\n(.*?)```", README, re.S)
    assert code is not None
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code.group(1), "README.md", "exec"), {})
    text = out.getvalue()
    assert "TK actuators: [1, 2, 3, 4, 5, 6] others: [20]" in text
    assert "exit 9 node 20 is not a TK actuator" in text
    assert sim.node(3)["eeprom"]["kp"] == 35.0
