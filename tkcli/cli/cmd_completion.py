"""tkcli completion: print click's shell completion script for the ``tkcli`` entry point."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import Choice

COMPLETE_VAR = "_TKCLI_COMPLETE"
SHELLS = ("bash", "zsh", "fish")


def completion_script(shell: str, prog_name: str = "tkcli") -> str:
    """The script that makes ``shell`` ask ``tkcli`` itself (via _TKCLI_COMPLETE) for words."""
    from click.shell_completion import get_completion_class

    from tkcli.cli.main import cli

    cls = get_completion_class(shell)
    if cls is None:  # pragma: no cover - click.Choice already refused it
        raise click.BadParameter(f"unsupported shell {shell!r}")
    comp = cls(cli, {}, prog_name, COMPLETE_VAR)
    # ShellComplete.source() of bash runs `bash --version` to warn about bash < 4.4; the
    # template itself does not depend on it, so format it directly (no subprocess, no stderr
    # noise when bash is absent, e.g. when a zsh user writes the bash file for a container)
    return comp.source_template % comp.source_vars()


@click.command(epilog="""\b
Examples:
  tkcli completion bash > ~/.local/share/bash-completion/completions/tkcli
  tkcli completion zsh > ~/.zfunc/_tkcli   # with fpath+=(~/.zfunc) before compinit
  tkcli completion fish > ~/.config/fish/completions/tkcli.fish
  eval "$(tkcli completion bash)"       # this shell only""")
@click.argument("shell", type=Choice(SHELLS))
@json_option
def completion(shell: str) -> None:
    """Print the shell completion script for bash, zsh or fish.

    The script calls tkcli itself (with _TKCLI_COMPLETE set) to complete command names,
    options and choices, so it stays right after an upgrade. Install it once where your
    shell loads completions (see the examples), or eval it in a running shell.
    """
    from tkcli.render.common import schema

    script = completion_script(shell)
    doc = {"schema": schema("completion"), "shell": shell, "complete_var": COMPLETE_VAR,
           "script": script}
    runtime().report(doc, lambda out: out.line(script.removesuffix("\n")))
