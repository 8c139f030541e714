"""tkcli set-node-id."""

from __future__ import annotations

import click

from tkcli.cli.runtime import allow_enabled_option, boot_timeout_option, runtime, write_options
from tkcli.cli.types import NODE, NodeType

NEW_ID = NodeType(1, 63)


@click.command("set-node-id", epilog="""\b
Examples:
  tkcli -i sim set-node-id 1 9 --yes
  tkcli -i sim set-node-id 1 9 --dry-run

The transaction: identify NODE (one TK actuator), check NEW_ID is free (SDO probe plus
one heartbeat period of listening), back up, write 0x2001, read back, save (0x1010),
reset the node, wait for its boot-up on NEW_ID, verify serial and 0x2001 there. A failure
or Ctrl-C before the reset writes the old ID back. If the node does not reappear, tkcli
searches IDs 1-127 for its serial and says where it is (exit 6).""")
@click.argument("node", type=NODE)
@click.argument("new_id", type=NEW_ID)
@boot_timeout_option
@allow_enabled_option
@write_options
def set_node_id(node: int, new_id: int, boot_timeout: float, allow_enabled: bool,
                dry_run: bool, yes: bool) -> None:
    """Change a node's ID (1-63), verified on the new ID."""
    from tkcli.ops import node_id as job
    from tkcli.render import node_id as render

    rt = runtime()
    job.check_ids(node, new_id)
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, node, new_id, boot_timeout=boot_timeout,
                        allow_enabled=allow_enabled)
        rt.execute(link, "set-node-id", plan, job.run, render, dry_run=dry_run, yes=yes,
                   question=f"change node {node} (serial {plan.ident.serial}) to node ID "
                            f"{new_id}? (the node is reset)")
