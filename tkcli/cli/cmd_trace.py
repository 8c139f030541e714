"""tkcli trace: the bus in CANopen and TK terms, live (listen-only) or from a log file."""

from __future__ import annotations

from pathlib import Path

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODES, SECONDS, Finite, NodeList


@click.command("trace", epilog="""\b
Examples:
  tkcli -i sim --record run.log set-baud all 500k --yes   # record a job...
  tkcli trace run.log                                     # ...and decode it
  tkcli trace run.log --node 3 --kind sdo,nmt --json
  tkcli -b 500k trace bus.blf --stats                     # frames, errors, bus load
  tkcli -i socketcan -c can0 trace --until 10             # live, listen-only

\b
A node's TK objects (0x2000-0x9FFF: names, SI units, faults) are decoded only when the
trace shows its identity (0x1018:1 = the TK vendor ID, 0x1018:4 = the serial of a TK
actuator seen under another ID, or an LSS configure node-ID of a slave selected by a TK
address) or --tk names it; elsewhere CiA 301 only.
Kinds: nmt, hb, sdo, emcy, sync, time, pdo, lss, error, raw.
--json: one object per event per line (schema tkcli.trace/1); with --stats one
document (tkcli.trace-stats/1).""")
@click.argument("file", required=False, metavar="[FILE]",
                type=click.Path(path_type=Path))
@click.option("--node", "nodes", type=NODES, metavar="NODES",
              help="Only events of these nodes (3, 1-6, 1,3,5-7); an NMT broadcast "
                   "reaches them too.")
@click.option("--kind", "kinds", metavar="K[,K...]",
              help="Only these kinds of event: nmt, hb, sdo, emcy, sync, time, pdo, lss, "
                   "error, raw.")
@click.option("--since", type=SECONDS, metavar="S",
              help="Only events from S seconds after the start (the first frame of a "
                   "file; the start of a live trace).")
@click.option("--until", type=SECONDS, metavar="S",
              help="Only events up to S seconds after the start; a live trace stops "
                   "there.")
@click.option("--all", "all_heartbeats", is_flag=True,
              help="Every heartbeat (and node guarding request), not only state changes.")
@click.option("--tk", "tk_nodes", type=NODES, metavar="NODES",
              help="Decode these nodes as TK actuators even when the trace does not show "
                   "their identity ('all' for every node); an identity answer of another "
                   "vendor still wins.")
@click.option("--stats", is_flag=True,
              help="Instead of the events: frames and bytes per node and kind, errors, "
                   "and bus load (% of the bitrate; give -b for a file) over time.")
@click.option("--interval", type=Finite(0.001, 3600, unit="s"), default=1.0,
              show_default=True, metavar="S",
              help="With --stats: the width of the bus-load buckets.")
@click.option("--frames", "show_frames", is_flag=True,
              help="Print each event's frames (candump form) under it.")
@json_option
def trace(file: Path | None, nodes: NodeList | None, kinds: str | None,
          since: float | None, until: float | None, all_heartbeats: bool,
          tk_nodes: NodeList | None, stats: bool, interval: float,
          show_frames: bool) -> None:
    """Decode the bus: NMT, boot-ups, heartbeat changes, SDO transfers (request and
    answer in one line, segmented ones reassembled), EMCY, SYNC, TIME, PDOs, LSS.

    FILE is a log python-can reads: candump .log, .asc, .blf, .trc, .csv (also .gz).
    Without FILE the trace listens to the selected bus (-i/-c/-b; the adapter in its
    listen-only mode where python-can has one for it) and sends nothing, until --until
    or Ctrl-C. Times are seconds since the first frame (file) or the start. An SDO
    request waits --timeout seconds of trace time (default 1) for its answer.
    """
    import sys
    import threading

    from tkcli.cli.streams import ctrl_c_stops, finish
    from tkcli.ops import trace as job
    from tkcli.render import trace as render

    rt = runtime()
    if show_frames and rt.json:
        raise click.UsageError("--frames is for the human form; --json has the frames")
    if stats and show_frames:
        raise click.UsageError("--stats shows no events; --frames does not combine with it")
    if rt.auto_bitrate:
        raise click.UsageError("-b auto probes the nodes when listening hears none; a "
                               "trace sends nothing: give the bitrate (-b 250k, 500k, 1M)")
    if file is not None and rt.record_given:
        # (TKCLI_RECORD is left alone here: a file trace opens no bus, records nothing)
        raise click.UsageError("--record records a bus; `trace FILE` reads a file and no "
                               "bus (python-can's can.logconvert converts log formats)")
    filters = job.Filters(frozenset(nodes.ids) if nodes is not None and nodes.ids else None,
                          job.parse_kinds(kinds), since, until)
    tk = frozenset(tk_nodes.ids or ()) if tk_nodes is not None else frozenset()
    tk_all = tk_nodes is not None and tk_nodes.ids is None
    options = job.Options(filters, tk, tk_all, all_heartbeats, stats, interval,
                          rt.timeout or job.DEFAULT_SDO_TIMEOUT)
    out = rt.out()
    if file is not None:
        plan = job.plan_file(rt.model, file, options, bitrate=rt.bitrate)
        stream = job.run(None, plan, rt.job_context())
        sink = render.Sink(plan, sys.stdout, as_json=rt.json, frames=show_frames)
        if not rt.json and not stats:
            out.line(render.header(plan))
        for e in stream:
            if not stats:
                sink.write(e)
                rt.emitted = rt.json
        sink.close()
    else:
        with rt.link(listen=True) as link:
            plan = job.plan_live(link, options)
            ctx = rt.job_context()
            ctx.stop = threading.Event()
            if not rt.json and not stats:
                out.line(render.header(plan))
            stream = job.run(link, plan, ctx)
            out.note(render.listening(plan))  # true from here: the frames are queued
            sink = render.Sink(plan, sys.stdout, as_json=rt.json, frames=show_frames)
            with ctrl_c_stops(ctx.stop):
                for e in stream:
                    if not stats:
                        sink.write(e)
                        rt.emitted = rt.json
            sink.close()
    result = stream.result
    if stats:
        if rt.json:
            rt.emit(render.stats_doc(result))
        else:
            render.stats_human(result, out)
    finish(rt, result, render.summary(result))
