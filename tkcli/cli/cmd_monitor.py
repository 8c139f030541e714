"""tkcli monitor: the JointState fields of each node, live."""

from __future__ import annotations

from pathlib import Path

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODES, SECONDS, Finite, NodeList


@click.command("monitor", epilog="""\b
Examples:
  tkcli -i sim monitor 1-3                       # live table on a terminal; Ctrl-C stops
  tkcli -i sim monitor 1-3 --rate 50 --duration 2 --json
  tkcli -i sim monitor all --csv --duration 60 > joints.csv
  tkcli -i sim monitor 3 --plot position,torque  # live chart on a terminal
  tkcli -i sim monitor 1-6 --duration 10 --json --plot-file joints.png > joints.jsonl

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
@click.option("--plot", "plot", metavar="SIGNALS",
              help="Chart these signals live on a terminal instead of the table: "
                   "position, velocity, torque, winding_temp, housing_temp (comma-separated).")
@click.option("--plot-file", type=click.Path(dir_okay=False, path_type=Path),
              metavar="FILE", help='At the end, a PNG or SVG picture of the --plot signals '
                                   '(default position); pip install "tkcli[plot]".')
@click.option("--sdo", "sdo_only", is_flag=True,
              help="Sample over SDO only, never by SYNC (on a bus where another master "
                   "produces SYNC).")
@json_option
def monitor(nodes: NodeList, rate: float, duration: float | None, as_csv: bool,
            plot: str | None, plot_file: Path | None, sdo_only: bool) -> None:
    """Stream position, velocity, torque, temperatures, mode and fault (JointState).

    NODES is 3, 1-6, 1,3,5-7 or all (default): every TK actuator found. Every sample
    reads all nodes at once: where every node is OPERATIONAL and has TPDOs with position,
    velocity, torque and statusword at every SYNC, one SYNC per sample brings them
    (temperatures, mode and fault code over SDO every 10th sample); else over SDO.
    """
    import sys
    import threading

    from tkcli.cli.streams import ctrl_c_stops, finish
    from tkcli.ops import monitor as job
    from tkcli.render import monitor as render

    rt = runtime()
    if as_csv and rt.json:
        raise click.UsageError("--csv and --json do not combine; choose one")
    from tkcli.errors import TkError
    from tkcli.render import monitor_chart

    try:
        signals = monitor_chart.parse_signals(plot) if plot is not None else None
    except TkError as exc:
        raise click.UsageError(exc.message) from None
    terminal = not as_csv and not rt.json and sys.stdout.isatty()
    if signals is not None and not terminal and plot_file is None:
        raise click.UsageError("--plot charts live on a terminal (without --json or --csv);"
                               " add --plot-file FILE.png for a picture instead")
    if plot_file is not None:
        from tkcli.render.plot import check_plot_file

        check_plot_file(plot_file)
    history = monitor_chart.History(signals or ["position"]) if plot_file else None
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), rate, duration, sync=not sdo_only)
        rt.quiet()  # the samples from here on
        ctx = rt.job_context()
        ctx.stop = ctx.stop or threading.Event()  # Ctrl-C during planning: stopped
        stream = job.run(link, plan, ctx)
        # a person at a terminal gets a table: live (rich) unless NO_COLOR, then plain rows;
        # with --plot a chart instead (live, or with NO_COLOR drawn once at the end)
        chart = signals is not None and terminal
        table = terminal and not chart
        live = table and rt.fancy
        if chart:
            from tkcli.render.common import bus_line

            rt.out().line(bus_line(plan.bus, plan.simulated))
        sink = monitor_chart.LiveChart(plan, signals or [], rt.fancy) if chart else \
            render.sink(plan, as_csv=as_csv, live=live, plain=table and not live,
                        out=rt.out())
        with ctrl_c_stops(ctx.stop), sink as out:
            for sample in stream:
                out.update(sample)
                if history is not None:
                    history.add(sample)
                rt.emitted = not as_csv and not table and not chart
    if history is not None and plot_file is not None:
        monitor_chart.picture(history, plan, plot_file)
    finish(rt, stream.result, render.summary(stream.result))
