"""tkcli status."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODES, Finite, NodeList


@click.command(epilog="""\b
Examples:
  tkcli -i sim status
  tkcli -i sim status 1-3 --json

\b
The NMT state comes from the node's heartbeat (0x1017), heard during a short listen;
with heartbeats off it is shown as '?' (null in JSON). A STOPPED node answers no SDO
but its heartbeat still says 'stopped'. Exit 0 when every node answered, whatever its
fault (`tkcli faults` gives a fault its exit code); 4/7 when nodes did not answer;
9 for a shared ID. Devices of other vendors show their NMT state only.""")
@click.argument("nodes", type=NODES, default="all")
@click.option("--listen", type=Finite(0, 10, unit="s"), default=1.5, show_default=True,
              metavar="S",
              help="Longest wait for a heartbeat (the wait is the nodes' own heartbeat "
                   "period plus a margin, never longer than S).")
@json_option
def status(nodes: NodeList, listen: float) -> None:
    """One line per node: NMT state, CiA 402 state, mode, temperatures, fault.

    NODES is 3, 1-6, 1,3,5-7 or all (default).
    """
    from tkcli.ops import status as job
    from tkcli.render import status as render_status

    rt = runtime()
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), listen)
        rt.execute(link, "status", plan, job.run, render_status)
