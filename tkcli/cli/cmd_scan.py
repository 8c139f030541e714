"""tkcli scan."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NodeList, NodesType

ID_RANGE = NodesType(allow_all=False)


@click.command(epilog="""\b
Examples:
  tkcli -i sim scan
  tkcli -i sim scan --range 1-63 --expect 1-6
  tkcli -i socketcan -c can0 -b 1M scan --json

\b
Exit 0: every node found was identified, one device per ID (and the set is the
expected one). 4: nothing answered (try -b auto). 7: a node answered but could not
be identified or read. 9: two devices share an ID, or --expect differs.""")
@click.option("--range", "id_range", type=ID_RANGE, default="1-127", metavar="NODES",
              show_default=True, help="Node IDs to probe.")
@click.option("--expect", type=ID_RANGE, metavar="NODES",
              help="Exit 9 unless exactly these nodes are found.")
@json_option
def scan(id_range: NodeList, expect: NodeList | None) -> None:
    """Find every node on the bus and identify it.

    Sends paced SDO probes to every ID in the range while listening for boot-up,
    heartbeat and EMCY frames, then identifies each node (0x1018) and reads a TK
    actuator's name, firmware, control mode, last fault and drive state. Devices of
    other vendors are shown with their CiA 301 identity only; two devices answering
    on one ID are flagged with both serials.
    """
    from tkcli.ops import scan as job
    from tkcli.render import scan as render_scan

    rt = runtime()
    ids = list(id_range.ids or ())
    rt.progress(f"scanning {len(ids)} IDs ...")
    with rt.link() as link:
        plan = job.plan(link, ids, None if expect is None else list(expect.ids or ()))
        rt.execute(link, "scan", plan, job.run, render_scan)
