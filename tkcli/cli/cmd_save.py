"""tkcli save."""

from __future__ import annotations

import click

from tkcli.cli.runtime import runtime, write_options
from tkcli.cli.types import NODES, NodeList


@click.command("save", epilog="""\b
Examples:
  tkcli -i sim save 3
  tkcli -i sim save all --yes""")
@click.argument("nodes", type=NODES)
@write_options
def save(nodes: NodeList, dry_run: bool, yes: bool) -> None:
    """Store the present configuration of NODES to EEPROM (0x1010 'save', once).

    A backup of each node's configuration is written first.
    """
    from tkcli.ops import save as job
    from tkcli.render import writes

    rt = runtime()
    rt.gate(nodes.many, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list())
        rt.execute(link, "save", plan, job.run, writes, dry_run=dry_run, yes=yes,
                   question=f"save the configuration of {nodes.describe()} to EEPROM?"
                   if nodes.many else None)
