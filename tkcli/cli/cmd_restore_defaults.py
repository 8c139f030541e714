"""tkcli restore-defaults."""

from __future__ import annotations

import click

from tkcli.cli.runtime import allow_enabled_option, boot_timeout_option, runtime, write_options
from tkcli.cli.types import NODES, NodeList


@click.command("restore-defaults", epilog="""\b
Examples:
  tkcli -i sim restore-defaults 3 --yes
  tkcli -i sim restore-defaults all --dry-run

  tkcli -i sim restore-defaults 3 --include-id-and-bitrate --yes   # node 1 at 1M after

Gains, mode and heartbeat return to their factory values; node ID and bitrate are kept
(checked after the reset; on firmware whose load restores them too, the node is found by
its serial and given them back). --include-id-and-bitrate restores them as well, for one
node: the factory ID must be free (else exit 2, nothing written), and the node is verified
there. The 0x1011 'load' is sent once, never repeated. The backup written first brings the
old values back:
  tkcli -i sim apply BACKUP.yaml --save""")
@click.argument("nodes", type=NODES)
@click.option("--include-id-and-bitrate", is_flag=True,
              help="Restore node ID and bitrate to the factory values too (one node; the "
                   "factory ID must be free); verified there.")
@boot_timeout_option
@allow_enabled_option
@write_options
def restore_defaults(nodes: NodeList, include_id_and_bitrate: bool, boot_timeout: float,
                     allow_enabled: bool, dry_run: bool, yes: bool) -> None:
    """Restore factory defaults (0x1011 'load'), reset, report the values now in force."""
    from tkcli.ops import restore as job
    from tkcli.render import restore as render

    rt = runtime()
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), boot_timeout=boot_timeout,
                        allow_enabled=allow_enabled,
                        include_id_and_bitrate=include_id_and_bitrate)
        rt.execute(link, "restore-defaults", plan, job.run, render, dry_run=dry_run,
                   yes=yes, question=f"restore the factory defaults of {nodes.describe()} "
                                     + ("(node ID and bitrate included" if
                                        include_id_and_bitrate else "(gains, mode, heartbeat")
                                     + "; each node is reset)?")
