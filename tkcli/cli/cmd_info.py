"""tkcli info."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODES, NodeList


@click.command(epilog="""\b
Examples:
  tkcli -i sim info 3
  tkcli -i sim info all --json

\b
A device of another vendor is shown with its CiA 301 objects only (0x1000,
0x1008-0x100A, 0x1018). Exit 7 when some nodes could not be read (the others are
shown), 9 when two devices share a named ID.""")
@click.argument("nodes", type=NODES)
@json_option
def info(nodes: NodeList) -> None:
    """Everything a node tells about itself and its configuration.

    NODES is 3, 1-6, 1,3,5-7 or all.
    """
    from tkcli.ops import info as job
    from tkcli.render import info as render_info

    rt = runtime()
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list())
        rt.execute(link, "info", plan, job.run, render_info)
