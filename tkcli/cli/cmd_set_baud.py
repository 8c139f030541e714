"""tkcli set-baud."""

from __future__ import annotations

import click

from tkcli.cli.runtime import allow_enabled_option, boot_timeout_option, runtime, write_options
from tkcli.cli.types import NODES, NodeList


@click.command("set-baud", epilog="""\b
Examples:
  tkcli -i sim set-baud all 500k --yes
  tkcli -i sim -b 500k scan              # the bus at the new rate afterwards
  tkcli -i sim set-baud 3 1M --dry-run

RATE is 250k, 500k, 1M (or 250000...) or the index 0-2. All nodes are changed as one
transaction: write all, verify all, save all, reset all, reopen at the new rate, verify
all. A failure or Ctrl-C before the reset puts the old value back on every node. 'all' is
every TK actuator found, and is refused when the bus has another device (it would be cut
off). On socketcan tkcli prints the `ip link` commands that set the interface's rate.""")
@click.argument("nodes", type=NODES)
@click.argument("rate")
@boot_timeout_option
@allow_enabled_option
@write_options
def set_baud(nodes: NodeList, rate: str, boot_timeout: float, allow_enabled: bool,
             dry_run: bool, yes: bool) -> None:
    """Change the bitrate of one node or all of them (coordinated, verified)."""
    from tkcli.device.model import format_bitrate
    from tkcli.ops import baud as job
    from tkcli.render import baud as render

    rt = runtime()
    index = rt.model.baud_index(rate)
    text = format_bitrate(rt.model.baud_table[index])
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), index, boot_timeout=boot_timeout,
                        allow_enabled=allow_enabled)
        if nodes.all:
            question = f"change the bitrate of every node ({len(plan.nodes)}) to {text}bit/s?"
        else:
            question = (f"change the bitrate of {nodes.describe()} to {text}bit/s? The nodes "
                        "not named keep this bus's rate, so the named ones are silent on it "
                        "after their reset.")
        rt.execute(link, "set-baud", plan, job.run, render, dry_run=dry_run, yes=yes,
                   question=question)
