"""tkcli monitor: the JointState fields of each node, live."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODES, SECONDS, Finite, NodeList


@click.command("monitor", epilog="""\b
Examples:
  tkcli -i sim monitor 1-3                       # live table on a terminal; Ctrl-C stops
  tkcli -i sim monitor 1-3 --rate 50 --duration 2 --json
  tkcli -i sim monitor all --csv --duration 60 > joints.csv

\b
Units: position rad, velocity rad/s, torque Nm, temperatures °C (converted from the
CiA 402 values with the scaling of the node's actuator model). On a terminal a live
table (with NO_COLOR: plain rows, one per node per sample, no escape codes). Off a terminal, or
with --json, one JSON object per sample per line (schema tkcli.monitor/1):
  {"schema": "tkcli.monitor/1", "t": 0.02, "seq": 1, "nodes": [{"node_id": 1,
   "position_rad": 0.0, ...}]}
Ctrl-C ends the stream normally after a summary on stderr; exit 4/7 when node(s)
never answered.""")
@click.argument("nodes", type=NODES, default="all")
@click.option("--rate", type=Finite(0.1, 500, unit="Hz"), default=10.0, show_default=True,
              metavar="HZ", help="Samples per second (paced to an absolute schedule).")
@click.option("--duration", type=SECONDS, metavar="S",
              help="Stop after S seconds (default: until Ctrl-C).")
@click.option("--csv", "as_csv", is_flag=True,
              help="CSV with a header line, one row per node per sample.")
@json_option
def monitor(nodes: NodeList, rate: float, duration: float | None, as_csv: bool) -> None:
    """Stream position, velocity, torque, temperatures, mode and fault (JointState).

    NODES is 3, 1-6, 1,3,5-7 or all (default): every TK actuator found. Every sample
    reads all nodes at once.
    """
    import sys
    import threading

    from tkcli.cli.streams import ctrl_c_stops, finish
    from tkcli.ops import monitor as job
    from tkcli.render import monitor as render

    rt = runtime()
    if as_csv and rt.json:
        raise click.UsageError("--csv and --json do not combine; choose one")
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), rate, duration)
        rt.quiet()  # the samples from here on
        ctx = rt.job_context()
        ctx.stop = ctx.stop or threading.Event()  # Ctrl-C during planning: stopped
        stream = job.run(link, plan, ctx)
        # a person at a terminal gets a table: live (rich) unless NO_COLOR, then plain rows
        table = not as_csv and not rt.json and sys.stdout.isatty()
        live = table and rt.fancy
        with ctrl_c_stops(ctx.stop), render.sink(plan, as_csv=as_csv, live=live,
                                                  plain=table and not live,
                                                  out=rt.out()) as out:
            for sample in stream:
                out.update(sample)
                rt.emitted = not as_csv and not table
    finish(rt, stream.result, render.summary(stream.result))
