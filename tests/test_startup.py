"""Start-up stays light: --help and --version never import python-can, canopen or rich."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = """
import sys
from tkcli.cli.main import run
code = run({args!r})
heavy = sorted(m for m in ("can", "canopen", "rich", "yaml") if m in sys.modules)
print("HEAVY=" + ",".join(heavy), file=sys.stderr)
sys.exit(code)
"""


HEAVY = ("can", "canopen", "rich", "yaml")


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["scan", "--help"],
                                  ["sim", "--help"], ["sim", "set", "-h"],
                                  ["sim", "serve", "-h"], ["completion", "-h"],
                                  ["set-impedance", "-h"]])
def test_help_imports_no_bus_libraries(args: list[str]) -> None:
    """Help and version output load none of the heavy libraries."""
    proc = subprocess.run([sys.executable, "-c", PROBE.format(args=args)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "HEAVY=\n" in proc.stderr, proc.stderr
    assert proc.stdout.strip()


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["-h"]])
def test_python_m_tkcli_imports_no_bus_libraries(args: list[str]) -> None:
    """`python -m tkcli --help/--version`, as a user runs it: python's own import log
    (-X importtime) lists none of the heavy libraries."""
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "tkcli", *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("tkcli ") if args == ["--version"] else "Usage:" in proc.stdout
    imported = {ln.rsplit("|", 1)[-1].strip().split(".")[0]
                for ln in proc.stderr.splitlines() if ln.startswith("import time:")}
    assert "tkcli" in imported  # the log is there
    assert imported.isdisjoint(HEAVY), sorted(imported & set(HEAVY))


def test_every_command_has_an_example() -> None:
    """Every command and subcommand has -h with an example in its epilog."""
    import click

    from tkcli.cli.main import cli

    ctx = click.Context(cli)
    missing = []

    def walk(group: click.Group, prefix: str) -> None:
        for name in group.list_commands(ctx):
            cmd = group.get_command(ctx, name)
            assert cmd is not None
            if "tkcli" not in (cmd.epilog or ""):
                missing.append(f"{prefix}{name}")
            if isinstance(cmd, click.Group):
                walk(cmd, f"{prefix}{name} ")

    walk(cli, "")
    assert missing == []
