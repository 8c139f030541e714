"""tkcli set."""

from __future__ import annotations

from typing import Any

import click

from tkcli.cli.complete import complete_assignments
from tkcli.cli.runtime import runtime, save_option, write_options
from tkcli.cli.types import ASSIGNMENT, NODE


@click.command("set", epilog="""\b
Examples:
  tkcli -i sim set 3 kp=35 kd=2
  tkcli -i sim set 3 control_mode=impedance heartbeat=500 --save
  tkcli -i sim set 3 kp=35 --dry-run
  tkcli -i sim set 3 theta_ref=90deg heartbeat=0.5s

A value may carry its unit: the parameter's own (kp=35Nm/rad), degrees for an angle
(theta_ref=90deg or 90°), ms or s for a time (heartbeat=500ms or 0.5s); a plain number
is in the parameter's own unit (SI: rad, Nm...; heartbeat in ms). Node ID and bitrate
have their own transactions: set-node-id, set-baud.""")
@click.argument("node", type=NODE)
@click.argument("assignments", nargs=-1, required=True, metavar="PARAM=VALUE...",
                type=ASSIGNMENT, shell_complete=complete_assignments)
@save_option
@write_options
def set_(node: int, assignments: tuple[Any, ...], save: bool, dry_run: bool,
         yes: bool) -> None:
    """Write named parameters of one node; each is read back (optional --save).

    Every value is checked against the device model before the first frame.
    """
    from tkcli.ops import set_params
    from tkcli.render import writes

    rt = runtime()
    with rt.link() as link:
        plan = set_params.plan(link, node, list(assignments), save)
        rt.execute(link, "set", plan, set_params.run, writes, dry_run=dry_run, yes=yes)
