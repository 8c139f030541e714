"""man/: generated from the click tree, current, complete, and renderable with man -l."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tkcli import __version__
from tkcli.cli import manpages
from tkcli.cli.main import available_commands
from tkcli.errors import EXIT_CODES

MAN = Path(__file__).resolve().parents[1] / "man"
HOW = (f"regenerate with `{manpages.REGENERATE}` (writes man/) and commit man/*.1")


def _committed() -> dict[str, str]:
    return {p.name: p.read_text(encoding="utf-8") for p in sorted(MAN.glob("tkcli*.1"))}


def test_committed_pages_are_current(tmp_path: Path) -> None:
    """Regenerating into a temp dir gives exactly the committed man/ (else: stale pages)."""
    manpages.write(tmp_path / "man")
    fresh = {p.name: p.read_text(encoding="utf-8") for p in (tmp_path / "man").glob("*.1")}
    committed = _committed()
    missing = sorted(set(fresh) - set(committed))
    extra = sorted(set(committed) - set(fresh))
    changed = sorted(n for n in set(fresh) & set(committed) if fresh[n] != committed[n])
    problems = []
    if missing:
        problems.append(f"missing: {', '.join(missing)}")
    if extra:
        problems.append(f"no such command any more: {', '.join(extra)}")
    if changed:
        problems.append(f"out of date: {', '.join(changed)}")
    assert not problems, f"man pages are stale ({'; '.join(problems)}); {HOW}"


def test_a_changed_help_text_makes_the_pages_stale(monkeypatch: pytest.MonkeyPatch) -> None:
    """Editing a command's help without regenerating changes that command's page."""
    from tkcli.cli.cmd_scan import scan

    before = manpages.generate()["tkcli-scan.1"]
    monkeypatch.setattr(scan, "help", "Find every node, said differently.")
    after = manpages.generate()
    assert after["tkcli-scan.1"] != before
    assert "said differently" in after["tkcli-scan.1"]


def test_one_page_per_command_and_subcommand() -> None:
    """tkcli(1), a page per top-level command, and a page per subcommand of each group."""
    pages = manpages.generate()
    assert "tkcli.1" in pages
    for name in available_commands():
        assert f"tkcli-{name}.1" in pages
    from tkcli.cli.cmd_sim import sim

    for sub in sim.list_commands(None):  # type: ignore[arg-type]
        assert f"tkcli-sim-{sub}.1" in pages
    assert "tkcli-sim-init.1" in pages
    assert "tkcli-sdo-read.1" in pages


def test_output_is_deterministic_and_versioned() -> None:
    """Two runs give identical bytes; the header carries the package version and no date."""
    first, second = manpages.generate(), manpages.generate()
    assert first == second
    for text in first.values():
        th = next(ln for ln in text.splitlines() if ln.startswith(".TH "))
        assert f'"tkcli {__version__}"' in th
        assert not re.search(r"\b20\d\d\b", th)


def test_main_page_has_exit_status_and_environment() -> None:
    """tkcli(1) lists every exit code of tkcli.errors and the environment variables."""
    text = manpages.generate()["tkcli.1"]
    exit_section = text.split(".SH EXIT STATUS", 1)[1].split(".SH ", 1)[0]
    for code, _ in EXIT_CODES:
        assert f"\\fB{code}\\fR" in exit_section
    env_section = text.split(".SH ENVIRONMENT", 1)[1].split(".SH ", 1)[0]
    for var in ("TKCLI_INTERFACE", "TKCLI_CHANNEL", "TKCLI_BITRATE", "TKCLI_TIMEOUT",
                "TKCLI_SIM_STATE", "NO_COLOR", "XDG_STATE_HOME", "XDG_CONFIG_HOME",
                "CAN_INTERFACE", "canrc"):
        assert manpages.esc(var) in env_section


def test_command_page_sections() -> None:
    """A command page has NAME, SYNOPSIS, DESCRIPTION, OPTIONS and EXAMPLES from the epilog."""
    text = manpages.generate()["tkcli-sim-inject.1"]
    for section in ("NAME", "SYNOPSIS", "DESCRIPTION", "OPTIONS", "EXAMPLES", "SEE ALSO"):
        assert f".SH {section}\n" in text
    assert "tkcli\\-sim\\-inject \\- " in text
    assert "\\fBsim\\fR \\fBinject\\fR [OPTIONS] NODES FAULT" in text
    assert "\\fB\\-\\-after S\\fR" in text
    assert "tkcli sim inject 3 over\\-temperature" in text
    assert "Examples:" not in text


def _man() -> str:
    exe = shutil.which("man")
    if exe is None:
        pytest.skip("man is not installed (apt-get install man-db groff-base)")
    return exe


@pytest.mark.parametrize("page", sorted(p.name for p in MAN.glob("tkcli*.1")) or ["tkcli.1"])
def test_page_renders_without_warnings(page: str) -> None:
    """`man -l man/PAGE` renders the committed page with groff warnings enabled, silently."""
    exe = _man()
    path = MAN / page
    assert path.exists(), f"{path} missing; {HOW}"
    env = dict(os.environ, MANPAGER="cat", PAGER="cat", MANWIDTH="80", LC_ALL="C.UTF-8")
    proc = subprocess.run([exe, "--warnings=all", "-l", str(path)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    name = page.removesuffix(".1")
    assert "NAME" in proc.stdout
    assert name in proc.stdout
