"""tkcli nmt."""

from __future__ import annotations

import click

from tkcli.cli.runtime import allow_enabled_option, boot_timeout_option, runtime, write_options
from tkcli.cli.types import NODES, Choice, NodeList

NMT_COMMANDS = ("start", "stop", "preop", "reset", "reset-comm")


@click.command("nmt", epilog="""\b
Examples:
  tkcli -i sim nmt start 1-6 --yes
  tkcli -i sim nmt reset 3
  tkcli -i sim nmt preop all --yes
  tkcli -i sim nmt start all --broadcast --yes

NODES are TK actuators (identity checked first); 'all' sends one frame per TK actuator
found and lists other devices as skipped. --broadcast sends one frame to node 0, which
reaches every device on the bus (also STOPPED ones, which answer no probe). A reset waits
for the boot-up of each node and reports it. A STOPPED node can be sent start, preop or
stop by its ID (its heartbeat tells that it is there); a reset needs its identity first.""")
@click.argument("command", type=Choice(NMT_COMMANDS))
@click.argument("nodes", type=NODES)
@click.option("--broadcast", is_flag=True,
              help="One frame to node 0: every device on the bus (NODES must be 'all').")
@boot_timeout_option
@allow_enabled_option
@write_options
def nmt(command: str, nodes: NodeList, broadcast: bool, boot_timeout: float,
        allow_enabled: bool, dry_run: bool, yes: bool) -> None:
    """Send an NMT command to NODES; a reset waits for the boot-ups."""
    from tkcli.ops import nmt as job
    from tkcli.render import nmt as render

    rt = runtime()
    job.check(command, nodes.as_list(), broadcast)
    many = nodes.many or broadcast
    rt.gate(many, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, command, nodes.as_list(), broadcast=broadcast,
                        boot_timeout=boot_timeout, allow_enabled=allow_enabled)
        target = "every device on the bus (broadcast)" if broadcast else nodes.describe()
        rt.execute(link, "nmt", plan, job.run, render, dry_run=dry_run, yes=yes,
                   question=f"send NMT {command} to {target}?" if many else None)
