"""tkcli backups list | show | prune."""

from __future__ import annotations

import os
from pathlib import Path

import click

from tkcli.cli.complete import complete_backups
from tkcli.cli.runtime import json_option, runtime, write_options
from tkcli.cli.types import Finite, Group


def _dir() -> Path:
    from tkcli import paths

    return paths.backup_dir(os.environ)


def _serial(ctx: click.Context, param: click.Parameter, value: str | None) -> int | None:
    if value is None:
        return None
    try:
        serial = int(value.strip(), 0)
    except ValueError:
        raise click.BadParameter(f"{value!r} is not a serial number (e.g. 24110079)",
                                 ctx, param) from None
    if not 0 <= serial <= 0xFFFFFFFF:
        raise click.BadParameter(f"{value} does not fit 0x1018:4 (32 bits)", ctx, param)
    return serial


@click.group(cls=Group, epilog="""\b
Examples:
  tkcli backups list
  tkcli backups list --serial 24110079
  tkcli backups show 24110079-20250301T101500.123456Z.yaml
  tkcli backups prune --keep 3 --dry-run
  tkcli backups prune --older-than 30 --yes

Every persistent change (set/set-impedance/mode --save, save, set-node-id, set-baud,
restore-defaults, apply --save, sdo write of 0x1010/0x1011) first writes the node's
configuration to $XDG_STATE_HOME/tkcli/backups/<serial>-<UTC time>.yaml, a bus file:
`tkcli apply FILE --save` puts it back.""")
def backups() -> None:
    """List, show and prune the configuration backups, by serial and date."""


@backups.command("list", epilog="""\b
Examples:
  tkcli backups list
  tkcli backups list --serial 24110079 --json""")
@click.option("--serial", callback=_serial, metavar="S", help="Only this actuator's.")
@json_option
def backups_list(serial: int | None) -> None:
    """Every backup, newest first: serial, time (UTC), node, the command it was taken
    before, and which is the newest of its serial."""
    from tkcli.ops import backups as job
    from tkcli.render import backups as render

    rt = runtime()
    rt.finish(job.list_backups(_dir(), serial), render.list_)


@backups.command("show", epilog="""\b
Examples:
  tkcli backups show 24110079-20250301T101500.123456Z.yaml
  tkcli backups show ~/.local/state/tkcli/backups/FILE.yaml --json""")
@click.argument("name", metavar="FILE", shell_complete=complete_backups)
@json_option
def backups_show(name: str) -> None:
    """One backup: when and before what it was taken, and its content (a bus file)."""
    from tkcli.ops import backups as job
    from tkcli.render import backups as render

    rt = runtime()
    rt.finish(job.show(_dir(), name), render.show)


@backups.command("prune", epilog="""\b
Examples:
  tkcli backups prune --keep 3 --dry-run      # what would go
  tkcli backups prune --keep 3 --yes          # the 3 newest of each serial stay
  tkcli backups prune --older-than 30 --yes   # older than 30 days go
  tkcli backups prune --keep 1 --older-than 7 --yes   # both rules must let a file go
  tkcli backups prune --older-than 365 --all --yes    # the newest of a serial too

A backup stays when any rule keeps it: --keep N keeps the newest N of each serial,
--older-than DAYS keeps the younger ones. The newest backup of each serial always
stays, unless --all. Deleting asks for confirmation on a terminal (--yes elsewhere).""")
@click.option("--keep", type=click.IntRange(0, 1_000_000), metavar="N",
              help="Keep the newest N backups of each serial.")
@click.option("--older-than", "older_than", type=Finite(0, 36500, unit="days"),
              metavar="DAYS", help="Delete backups older than DAYS days (e.g. 30, 0.5).")
@click.option("--all", "include_newest", is_flag=True,
              help="The newest backup of a serial may go too.")
@write_options
def backups_prune(keep: int | None, older_than: float | None, include_newest: bool,
                  dry_run: bool, yes: bool) -> None:
    """Delete old backups; the newest of each serial stays unless --all."""
    from tkcli.ops import backups as job
    from tkcli.render import backups as render

    rt = runtime()
    plan = job.plan_prune(_dir(), keep=keep, older_than_days=older_than,
                          include_newest=include_newest)
    if rt.dry(dry_run):
        rt.report(render.plan_document(plan), lambda out: render.plan_human(plan, out))
        return
    if plan.delete:
        rt.gate(True, yes)
        rt.confirm(f"delete {len(plan.delete)} of {len(plan.delete) + len(plan.kept)} "
                   f"backup(s) in {plan.backup_dir}?", yes)
    rt.finish(job.run_prune(plan), render.prune)
