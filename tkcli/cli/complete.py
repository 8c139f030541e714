"""Shell completion of values (click's ``shell_complete``): parameter names, modes, profiles,
fault names, interfaces, files. The completion scripts (``tkcli completion SHELL``) ask
tkcli itself, so these lists are always the installed version's.

A ``file`` item makes the shell complete file names itself; it goes first, since bash's
script clears the list when it meets one and then adds the plain names after it (with
names that match, those are offered; else file names).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from click.shell_completion import CompletionItem

if TYPE_CHECKING:
    import click

    from tkcli.device.model import DeviceModel


def _matching(names: list[str], incomplete: str, help_of: dict[str, str] | None = None) \
        -> list[CompletionItem]:
    helps = help_of or {}
    return [CompletionItem(n, help=helps.get(n)) for n in names if n.startswith(incomplete)]


def _model(ctx: click.Context) -> DeviceModel:
    """The device model (completion runs outside any command: no Runtime may exist)."""
    from tkcli.cli.runtime import Runtime

    rt = ctx.find_object(Runtime) or Runtime()
    return rt.model


def complete_files(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    return [CompletionItem(incomplete, type="file")]


def complete_params(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """Every named parameter (``get 3 k`` -> kd, kp)."""
    model = _model(ctx)
    params = model.params
    return _matching(sorted(params), incomplete.lower(),
                     {n: f"{p.help} [{p.unit}]" if p.unit else p.help
                      for n, p in params.items()})


def complete_assignments(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """``set 3 k`` -> ``kd=``, ``kp=``; ``control_mode=i`` -> ``control_mode=impedance``
    (where the shell keeps the word whole)."""
    from tkcli.ops.params import settable_names

    model = _model(ctx)
    name, sep, value = incomplete.partition("=")
    if sep:
        p = model.params.get(name.lower())
        if p is not None and p.enum == "modes":
            return [CompletionItem(f"{name}={m}") for m in model.modes if m.startswith(value)]
        return []
    return [CompletionItem(f"{n}=", help=model.params[n].help)
            for n in settable_names(model) if n.startswith(incomplete.lower())]


def complete_modes(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    model = _model(ctx)
    return _matching(list(model.modes), incomplete.lower(),
                     {m: f"0x2020 = {v}" for m, v in model.modes.items()})


def complete_gain_profiles(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """The built-in gain profiles by name, or a file."""
    from tkcli.ops.profiles import builtin_profiles

    return [CompletionItem(incomplete, type="file"),
            *_matching(builtin_profiles(), incomplete)]


def complete_profile_files(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """What ``apply``/``diff`` take: a built-in profile or bus file by name, or a file."""
    from importlib import resources

    from tkcli.ops.profiles import BUILTIN_PACKAGE

    names = sorted(p.name[:-5] for p in resources.files(BUILTIN_PACKAGE).iterdir()
                   if p.name.endswith(".yaml"))
    return [CompletionItem(incomplete, type="file"), *_matching(names, incomplete)]


def complete_faults(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    model = _model(ctx)
    faults = list(model.faults.values())
    return _matching([f.slug for f in faults], incomplete.lower(),
                     {f.slug: f"{f.hex} {f.name}" for f in faults})


def complete_interfaces(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """``sim`` and every interface python-can knows (its plugins included)."""
    try:
        from can import VALID_INTERFACES
        names = sorted(VALID_INTERFACES)
    except Exception:  # a broken python-can install must not break the shell
        names = []
    items = _matching(["sim"], incomplete, {"sim": "the bundled virtual actuators"})
    return items + _matching([n for n in names if n != "sim"], incomplete)


def complete_backups(ctx: click.Context, param: click.Parameter, incomplete: str) \
        -> list[CompletionItem]:
    """The backup files by name (newest first), or a file."""
    import os

    from tkcli import paths
    from tkcli.ops.backups import find_backups

    try:
        found = find_backups(paths.backup_dir(os.environ))
    except Exception:
        found = []
    names = [b.path.name for b in sorted(found, key=lambda b: b.time, reverse=True)]
    return [CompletionItem(incomplete, type="file"), *_matching(names, incomplete)]
