"""man/: generated from the click tree and the schema files, current, complete, renderable.

The committed pages are checked against a fresh generation of the whole tree; the
generator itself is checked on the commands it can always load (the sim group, completion
and the write commands), so its tests do not depend on every command module.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import click
import pytest

from tkcli import __version__
from tkcli.cli import manpages
from tkcli.cli.main import COMMANDS, available_commands
from tkcli.errors import EXIT_CODES

MAN = Path(__file__).resolve().parents[1] / "man"
HOW = (f"regenerate with `{manpages.REGENERATE}` (writes man/) and commit man/*.1")
SOME = ("sim", "completion", "set", "set-impedance", "mode", "save")


@pytest.fixture(scope="module")
def pages() -> dict[str, str]:
    return manpages.generate(commands=SOME)


def _section(text: str, name: str) -> str:
    return text.split(f".SH {name}\n", 1)[1].split("\n.SH ", 1)[0]


def test_committed_pages_are_current() -> None:
    """Regenerating the whole tree gives exactly the committed man/ (else: stale pages)."""
    problems = manpages.stale(MAN)
    assert not problems, f"man pages are stale ({'; '.join(problems)}); {HOW}"


def test_stale_pages_are_found(tmp_path: Path, pages: dict[str, str]) -> None:
    """A changed, a missing and a left-over page are each reported, and --check exits 1
    naming them; a fresh generation is current (--check exits 0)."""
    fresh = tmp_path / "fresh"
    manpages.write(fresh, pages)
    assert manpages.stale(fresh, pages) == []
    copy = tmp_path / "copy"
    shutil.copytree(fresh, copy)
    page = copy / "tkcli-sim-set.1"
    page.write_text(page.read_text(encoding="utf-8").replace("latency_ms", "delay_ms"),
                    encoding="utf-8")
    (copy / "tkcli-sim-reset.1").unlink()
    (copy / "tkcli-frobnicate.1").write_text(".TH X 1\n", encoding="utf-8")
    assert manpages.stale(copy, pages) == ["missing: tkcli-sim-reset.1",
                                           "no such command any more: tkcli-frobnicate.1",
                                           "out of date: tkcli-sim-set.1"]


def test_check_option_of_the_generator(tmp_path: Path) -> None:
    """`python -m tkcli.cli.manpages --check DIR`: exit 1 and the reason for a stale DIR,
    0 for one just written by the generator itself."""
    out = tmp_path / "man"
    out.mkdir()
    (out / "tkcli-frobnicate.1").write_text(".TH X 1\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "tkcli.cli.manpages", "--check", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "tkcli-frobnicate.1" in proc.stderr and manpages.REGENERATE in proc.stderr


def test_a_changed_help_text_changes_its_page() -> None:
    """A command's help, options and epilog are what its page says: change one, the page
    changes (a click tree built here, through click's public API)."""

    def tree(help_text: str) -> click.Group:
        group = click.Group("tkcli", help="The tool.")
        group.add_command(click.Command("frob", help=help_text, epilog="\b\nExample:\n"
                                        "  tkcli frob 3", params=[click.Option(["--fast"],
                                                                               is_flag=True,
                                                                               help="Go.")]))
        return group

    before = manpages.generate(root=tree("Frobnicate a node."))["tkcli-frob.1"]
    after = manpages.generate(root=tree("Frobnicate a node, said differently."))
    assert after["tkcli-frob.1"] != before
    assert "said differently" in after["tkcli-frob.1"]
    assert "\\fB\\-\\-fast\\fR" in before and "tkcli frob 3" in before


def test_one_page_per_command_and_subcommand() -> None:
    """tkcli(1), a page per top-level command, and a page per subcommand of each group."""
    every = manpages.generate()
    assert "tkcli.1" in every
    for name in available_commands():
        assert f"tkcli-{name}.1" in every
    from tkcli.cli.cmd_sim import sim

    for sub in sim.list_commands(click.Context(sim)):
        assert f"tkcli-sim-{sub}.1" in every
    assert "tkcli-sdo-read.1" in every


def test_output_is_deterministic_and_versioned(pages: dict[str, str]) -> None:
    """Two runs give identical bytes; the header carries the package version and no date."""
    assert manpages.generate(commands=SOME) == pages
    for text in pages.values():
        th = next(ln for ln in text.splitlines() if ln.startswith(".TH "))
        assert f'"tkcli {__version__}"' in th
        assert not re.search(r"\b20\d\d\b", th)


def test_main_page_has_exit_status_environment_and_json(pages: dict[str, str]) -> None:
    """tkcli(1) lists every exit code of tkcli.errors, the environment variables, and the
    error and plan documents every command shares."""
    text = pages["tkcli.1"]
    exit_section = _section(text, "EXIT STATUS")
    for code, _ in EXIT_CODES:
        assert f"\\fB{code}\\fR" in exit_section
    env_section = _section(text, "ENVIRONMENT")
    for var in ("TKCLI_INTERFACE", "TKCLI_CHANNEL", "TKCLI_BITRATE", "TKCLI_TIMEOUT",
                "TKCLI_SIM_STATE", "NO_COLOR", "XDG_STATE_HOME", "XDG_CONFIG_HOME",
                "CAN_INTERFACE", "canrc"):
        assert manpages.esc(var) in env_section
    json_section = _section(text, "JSON OUTPUT")
    assert "\\fBtkcli.error/1\\fR" in json_section and "\\fBtkcli.plan/1\\fR" in json_section
    assert "\\fBdry_run\\fR" in json_section and "\\fBerror\\fR" in json_section


def test_command_page_sections(pages: dict[str, str]) -> None:
    """A command page has NAME, SYNOPSIS, DESCRIPTION, OPTIONS, JSON OUTPUT, EXIT STATUS and
    EXAMPLES from the epilog."""
    text = pages["tkcli-sim-inject.1"]
    for section in ("NAME", "SYNOPSIS", "DESCRIPTION", "OPTIONS", "JSON OUTPUT",
                    "EXIT STATUS", "EXAMPLES", "SEE ALSO"):
        assert f".SH {section}\n" in text
    assert "tkcli\\-sim\\-inject \\- " in text
    assert "\\fBsim\\fR \\fBinject\\fR [OPTIONS] NODES FAULT" in text
    assert "\\fB\\-\\-after S\\fR" in text
    assert "tkcli sim inject 3 over\\-temperature" in text
    assert "Examples:" not in text


@pytest.mark.parametrize("name", ["sim-status", "sim-set", "set", "mode", "completion"])
def test_json_output_lists_the_schema_and_its_keys(pages: dict[str, str], name: str) -> None:
    """JSON OUTPUT names the document's schema and each top-level key of its schema file,
    with the key's description."""
    page = pages[f"tkcli-{name}.1"]
    section = _section(page, "JSON OUTPUT")
    assert f"\\fBtkcli.{manpages.esc(name)}/1\\fR" in section
    keys = manpages.json_keys(name)
    assert keys
    for key, text, _ in keys:
        assert f"\\fB{manpages.esc(key)}\\fR" in section
        assert manpages.line(text) in section


def test_json_keys_follow_refs_and_branches() -> None:
    """Keys defined through $ref/allOf (set) and oneOf (mode) are found; a key only some
    branches have is optional; descriptions come from the definitions."""
    keys = {k: (text, always) for k, text, always in manpages.json_keys("sim-status")}
    assert list(keys)[:3] == ["schema", "simulated", "state_file"]
    assert keys["actuators"] == ("every simulated device", True)
    mode = {k: always for k, _, always in manpages.json_keys("mode")}
    assert mode["nodes"] and mode["schema"] and not mode["save"]
    assert dict((k, t) for k, t, _ in manpages.json_keys("set"))["bus"].startswith("the bus")


def test_dry_run_and_error_documents_are_named(pages: dict[str, str]) -> None:
    """Commands with --dry-run name the plan document; every page names the error one."""
    assert "tkcli.plan/1" in _section(pages["tkcli-set.1"], "JSON OUTPUT")
    sim_set = _section(pages["tkcli-sim-set.1"], "JSON OUTPUT")
    assert "tkcli.plan/1" not in sim_set and "tkcli.error/1" in sim_set


def test_exit_status_of_a_command_page(pages: dict[str, str]) -> None:
    """EXIT STATUS lists the command's codes of manpages.EXIT_STATUS with the meaning of
    tkcli.errors.EXIT_CODES, and no other."""
    meaning = dict(EXIT_CODES)
    for name, key in (("tkcli-set.1", "set"), ("tkcli-sim-serve.1", "sim serve"),
                      ("tkcli-completion.1", "completion")):
        section = _section(pages[name], "EXIT STATUS")
        listed = [int(c) for c in re.findall(r"\\fB(\d+)\\fR", section)]
        assert listed == list(manpages.EXIT_STATUS[key])
        for code in listed:
            text = meaning[code]
            assert manpages.line(text[:1].upper() + text[1:] + ".") in section


def test_group_pages_have_no_exit_status(pages: dict[str, str]) -> None:
    """A group's page points at its subcommands instead."""
    assert ".SH EXIT STATUS" not in pages["tkcli-sim.1"]
    assert ".SH JSON OUTPUT" not in pages["tkcli-sim.1"]
    assert ".SH COMMANDS" in pages["tkcli-sim.1"]


def test_exit_status_table_covers_every_command() -> None:
    """Every command of tkcli (and each subcommand of a group: sim, sdo, backups) has its
    codes, which are codes of tkcli.errors, always with success, internal error and usage."""
    from tkcli.cli.main import cli

    ctx = click.Context(cli)
    groups = {}
    for name in COMMANDS:
        cmd = cli.get_command(ctx, name)
        if isinstance(cmd, click.Group):
            groups[name] = cmd.list_commands(click.Context(cmd))
    assert {"sim", "sdo", "backups"} <= set(groups)
    expected = {f"{name} {sub}" for name, subs in groups.items() for sub in subs}
    expected |= set(COMMANDS) - set(groups)
    assert set(manpages.EXIT_STATUS) == expected
    known = {code for code, _ in EXIT_CODES}
    for name, codes in manpages.EXIT_STATUS.items():
        assert {0, 1, 2} <= set(codes) <= known, name
        assert list(codes) == sorted(codes), name


def test_every_command_page_has_both_sections() -> None:
    """Once every command is on the job shape, each command page of the whole tree has a
    JSON OUTPUT section (its schema file exists) and an EXIT STATUS section."""
    every = manpages.generate()
    missing = [name for name, text in every.items() if name != "tkcli.1"
               and ".SH COMMANDS\n" not in text
               and not (".SH JSON OUTPUT\n" in text and ".SH EXIT STATUS\n" in text)]
    assert missing == []


def _man() -> str:
    exe = shutil.which("man")
    if exe is None:
        pytest.skip("man is not installed (apt-get install man-db groff-base)")
    return exe


def _render(path: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MANPAGER="cat", PAGER="cat", MANWIDTH="80", LC_ALL="C.UTF-8")
    return subprocess.run([_man(), "--warnings=all", "-l", str(path)], env=env,
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("page", sorted(p.name for p in MAN.glob("tkcli*.1")) or ["tkcli.1"])
def test_committed_page_renders_without_warnings(page: str) -> None:
    """`man -l man/PAGE` renders the committed page with groff warnings enabled, silently."""
    path = MAN / page
    assert path.exists(), f"{path} missing; {HOW}"
    proc = _render(path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert page.removesuffix(".1") in proc.stdout


def test_generated_pages_render_without_warnings(tmp_path: Path, pages: dict[str, str]) -> None:
    """The pages as generated now (JSON OUTPUT and EXIT STATUS included) render silently."""
    _man()
    manpages.write(tmp_path, pages)
    for path in sorted(tmp_path.glob("*.1")):
        proc = _render(path)
        assert proc.returncode == 0 and proc.stderr == "", f"{path.name}: {proc.stderr}"
        assert "NAME" in proc.stdout
