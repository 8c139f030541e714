"""The README agrees with the code: exit codes, commands, environment variables."""

from __future__ import annotations

import re
from pathlib import Path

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
