"""tkcli completion: the scripts, and completion answers through click's machinery."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import check_schema, invoke


def _complete(shell: str, words: str, cword: int | str) -> list[str]:
    """Ask the real entry point (a subprocess, as the shell does) for completions.

    bash and zsh pass the index of the word under the cursor; fish passes the word itself.
    """
    env = dict(os.environ, _TKCLI_COMPLETE=f"{shell}_complete", COMP_WORDS=words,
               COMP_CWORD=str(cword))
    proc = subprocess.run([sys.executable, "-m", "tkcli"], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines()


@pytest.mark.parametrize("shell", ["bash", "zsh", "fish"])
def test_script_for_each_shell(shell: str) -> None:
    """Each shell gets a non-empty script that calls back into tkcli via _TKCLI_COMPLETE."""
    r = invoke("completion", shell)
    assert r.exit_code == 0, r.stderr
    assert r.stdout.strip()
    assert "_TKCLI_COMPLETE" in r.stdout
    assert "tkcli" in r.stdout
    assert r.stderr == ""


@pytest.mark.parametrize("shell", ["bash", "zsh", "fish"])
def test_script_json(shell: str) -> None:
    """--json (after or before the command) wraps the same script in one
    tkcli.completion/1 document."""
    r = invoke("completion", shell, "--json")
    assert r.exit_code == 0
    doc = r.json
    check_schema(doc)
    assert doc["schema"] == "tkcli.completion/1"
    assert doc["shell"] == shell
    assert doc["complete_var"] == "_TKCLI_COMPLETE"
    assert doc["script"].rstrip("\n") == invoke("completion", shell).stdout.rstrip("\n")
    assert invoke("--json", "completion", shell).json == doc


def test_unknown_shell_json_is_an_error_document() -> None:
    r = invoke("completion", "tcsh", "--json")
    assert r.exit_code == 2
    check_schema(r.json)
    assert r.json["error"]["type"] == "usage"


def test_unknown_shell_is_usage_error() -> None:
    """An unsupported shell is exit 2 with one error line naming the choices."""
    r = invoke("completion", "tcsh")
    assert r.exit_code == 2
    assert r.stderr.startswith("error: ")
    assert "bash" in r.stderr and "zsh" in r.stderr and "fish" in r.stderr
    assert r.stdout == ""


def test_bash_completes_lazy_command_names() -> None:
    """`tkcli sca<TAB>` offers scan, although the group imports command modules lazily."""
    assert _complete("bash", "tkcli sca", 1) == ["plain,scan"]


def test_bash_completes_after_global_options() -> None:
    """Global options before the command do not confuse completion."""
    words = _complete("bash", "tkcli -i sim s", 3)
    assert "plain,scan" in words
    assert "plain,sim" in words


def test_completes_subcommands_of_a_lazy_group() -> None:
    """The sim group (loaded on demand) completes its subcommands, serve included."""
    words = _complete("bash", "tkcli sim in", 2)
    assert "plain,init" in words
    assert "plain,inject" in words
    assert _complete("bash", "tkcli sim se", 2) == ["plain,serve", "plain,set"]


def test_completes_options_of_a_subcommand() -> None:
    """Options complete too: `tkcli sim serve --`."""
    words = _complete("bash", "tkcli sim serve --", 3)
    for opt in ("--port", "--host", "--allow-remote-host", "--bitrate", "--json"):
        assert f"plain,{opt}" in words


def test_zsh_completes_choices_with_descriptions() -> None:
    """zsh gets (type, value, description) triples; here the shells of `completion`."""
    lines = _complete("zsh", "tkcli completion ", 2)
    values = lines[1::3]
    assert values == ["bash", "zsh", "fish"]


def test_fish_completes_command_names() -> None:
    """fish gets `type,value` lines with the command's short help."""
    lines = _complete("fish", "tkcli sca", "sca")
    assert len(lines) == 1
    assert lines[0].startswith("plain,scan\t")
    assert "Find every node" in lines[0]


def test_bash_script_in_a_real_bash() -> None:
    """Sourcing the bash script and pressing TAB after `tkcli sca` yields `scan`."""
    bash = shutil.which("bash")
    exe = Path(sys.executable).with_name("tkcli")
    if bash is None or not exe.exists():
        pytest.skip("needs bash and the installed tkcli entry point")
    script = invoke("completion", "bash").stdout
    prog = (script + "\nCOMP_WORDS=(tkcli sca); COMP_CWORD=1\n"
            "_tkcli_completion tkcli\nprintf '%s\\n' \"${COMPREPLY[@]}\"\n")
    env = dict(os.environ, PATH=f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run([bash, "--norc", "--noprofile", "-c", prog], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["scan"]


def _in_bash(*lines: str) -> list[list[str]]:
    """Source the bash script in a real bash and press TAB after each command line (the
    last word is the one being completed); the words bash would offer, per line."""
    bash = shutil.which("bash")
    exe = Path(sys.executable).with_name("tkcli")
    if bash is None or not exe.exists():
        pytest.skip("needs bash and the installed tkcli entry point")
    prog = [invoke("completion", "bash").stdout]
    for text in lines:
        words = text.split(" ")
        quoted = " ".join(f"'{w}'" for w in words)
        prog.append(f"COMP_WORDS=({quoted}); COMP_CWORD={len(words) - 1}; COMPREPLY=()\n"
                    "_tkcli_completion tkcli 2>/dev/null\n"
                    "printf '%s\\n' \"${COMPREPLY[@]}\" '--'\n")
    env = dict(os.environ, PATH=f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run([bash, "--norc", "--noprofile", "-c", "\n".join(prog)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out: list[list[str]] = [[]]
    for word in proc.stdout.splitlines():
        if word == "--":
            out.append([])
        elif word:
            out[-1].append(word)
    return out[:-1]


def test_value_completion_in_a_real_bash() -> None:
    """Parameter names, modes, profiles, fault names and interfaces complete in bash."""
    got = _in_bash("tkcli -i sim get 3 k", "tkcli set 3 ta", "tkcli mode 3 ",
                   "tkcli set-impedance 3 --profile s", "tkcli apply st",
                   "tkcli sim inject 3 over-", "tkcli -i so", "tkcli -i s")
    assert got[0] == ["kd", "kp"]
    assert got[1] == ["tau_sat="]
    assert got[2] == ["position", "velocity", "torque", "impedance"]
    assert got[3] == ["soft", "stiff"]
    assert got[4] == ["stiff"]
    assert got[5] == ["over-temperature", "over-voltage", "over-current"]
    assert "socketcan" in got[6] and all(w.startswith("so") for w in got[6])
    assert "sim" in got[7] and "slcan" in got[7]


def test_file_arguments_complete_as_files() -> None:
    """FILE arguments ask the shell for file names (bash: compopt -o default); a profile
    name that matches comes with it."""
    assert _complete("bash", "tkcli batch ", 2) == ["file,"]
    assert _complete("bash", "tkcli apply so", 2) == ["file,so", "plain,soft"]
    assert _complete("bash", "tkcli dump all -o ", 4) == ["file,"]


def test_backup_names_complete(isolated: Path) -> None:
    d = isolated / "state" / "tkcli" / "backups"
    d.mkdir(parents=True)
    (d / "24110079-20250301T101500.000000Z.yaml").write_text("format: tkcli-bus\n")
    (d / "24110116-20250302T101500.000000Z.yaml").write_text("format: tkcli-bus\n")
    words = _complete("bash", "tkcli backups show 2411007", 3)
    assert words == ["file,2411007", "plain,24110079-20250301T101500.000000Z.yaml"]
