"""tkcli monitor: the JointState fields of each node, live."""

from __future__ import annotations

import csv
import sys
import time
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.runtime import json_option, positive_seconds, runtime
from tkcli.errors import NoResponse, PartialFailure

if TYPE_CHECKING:
    from tkcli.device.model import DeviceModel
    from tkcli.ops.monitor import Sample


def _fmt(v: float | None, spec: str) -> str:
    return "?" if v is None else format(v, spec)


def _live_table(model: DeviceModel, sample: Sample) -> Any:
    from rich.table import Table

    t = Table(title=f"t = {sample.t:.2f} s, sample {sample.seq}", title_justify="left",
              header_style="bold")
    for h in ("node", "position rad", "velocity rad/s", "torque Nm", "winding °C",
              "housing °C", "mode", "fault"):
        left = h in ("mode", "fault")
        t.add_column(h, justify="left" if left else "right", no_wrap=left)
    for js in sample.joints:
        if js.error is not None and js.position is None and js.mode is None:
            t.add_row(str(js.node_id), "no answer", "", "", "", "", "", "")
            continue
        mode = "?" if js.mode is None else model.mode_names.get(js.mode, str(js.mode))
        fault = "?" if js.fault_code is None else (
            "none" if js.fault_code == 0 else f"0x{js.fault_code:04X} "
            f"{model.fault(js.fault_code).name}")
        t.add_row(str(js.node_id), _fmt(js.position, "+.4f"), _fmt(js.velocity, "+.4f"),
                  _fmt(js.torque, "+.3f"), _fmt(js.temperature, ".1f"),
                  _fmt(js.housing_temperature, ".1f"), mode, fault)
    return t


@click.command(epilog="""\b
Examples:
  tkcli -i sim monitor 1-3                       # live table on a terminal; Ctrl-C stops
  tkcli -i sim monitor 1-3 --rate 50 --duration 2 --json
  tkcli -i sim monitor all --csv --duration 60 > joints.csv

\b
Units: position rad, velocity rad/s, torque Nm, temperatures °C (converted from the
CiA 402 values with the scaling of the node's actuator model). Off a terminal, or
with --json, one JSON object per sample per line:
  {"t": 0.02, "seq": 1, "nodes": [{"node_id": 1, "position": 0.0, ...}]}
Ctrl-C ends the stream normally (exit 0) after a summary on stderr.""")
@click.argument("nodes", default="all")
@click.option("--rate", type=click.FloatRange(0.1, 500), default=10.0, show_default=True,
              metavar="HZ", help="Samples per second (paced to an absolute schedule).")
@click.option("--duration", type=float, callback=positive_seconds, metavar="S",
              help="Stop after S seconds (default: until Ctrl-C).")
@click.option("--csv", "as_csv", is_flag=True,
              help="CSV with a header line, one row per node per sample.")
@json_option
def monitor(nodes: str, rate: float, duration: float | None, as_csv: bool) -> None:
    """Stream position, velocity, torque, temperatures, mode and fault (JointState).

    NODES is 3, 1-6, 1,3,5-7 or all (default). Every sample reads all nodes at once.
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.errors import UsageError
    from tkcli.ops import nodes as node_ops
    from tkcli.ops.monitor import CSV_HEADER, samples
    from tkcli.render.output import dump_json

    rt = runtime()
    spec = parse_nodes(nodes)
    if as_csv and rt.json:
        raise UsageError("--csv and --json do not combine; choose one")
    model = rt.model
    live_mode = not as_csv and not rt.json and sys.stdout.isatty()
    count = 0
    skipped = 0
    answered: set[int] = set()
    started = time.monotonic()
    interrupted = False
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        bus = link.describe() + (" -- SIMULATED actuators" if link.simulated else "")
        writer = csv.writer(sys.stdout, lineterminator="\n") if as_csv else None
        if writer is not None:
            writer.writerow(CSV_HEADER)
        live: Any = None
        if live_mode:
            from rich.console import Console
            from rich.live import Live

            click.echo(bus)
            live = Live(console=Console(), refresh_per_second=min(rate, 10.0),
                        auto_refresh=True, transient=False)
            live.start()
        try:
            for s in samples(link, ids, rate, duration):
                count += 1
                skipped += s.skipped
                answered.update(js.node_id for js in s.joints
                                if js.error is None or js.mode is not None)
                if writer is not None:
                    for js in s.joints:
                        writer.writerow(js.csv_row(s.t, s.seq))
                    sys.stdout.flush()
                elif live is not None:
                    live.update(_live_table(model, s))
                else:
                    dump_json({"t": round(s.t, 4), "seq": s.seq,
                               "nodes": [js.as_dict(model) for js in s.joints]},
                              compact=True)
                    rt.emitted = True
        except KeyboardInterrupt:
            # Ctrl-C is how a live monitor is normally stopped: a clean end, exit 0
            interrupted = True
        finally:
            if live is not None:
                live.stop()
    elapsed = time.monotonic() - started
    how = "interrupted" if interrupted else "done"
    note = f", {skipped} slot(s) skipped (bus too slow for {rate:g} Hz)" if skipped else ""
    click.echo(f"monitor {how}: {count} sample(s) of {len(ids)} node(s) in {elapsed:.1f} s"
               f"{note}", err=True)
    silent = [n for n in ids if n not in answered]
    if count and silent:
        if len(silent) == len(ids):
            raise NoResponse(f"node(s) {', '.join(map(str, silent))} never answered",
                             node=silent[0], hint="`tkcli scan` lists the nodes that answer")
        raise PartialFailure(f"node(s) {', '.join(map(str, silent))} never answered; the "
                             "others were sampled", failed=silent)
