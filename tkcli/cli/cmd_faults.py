"""tkcli faults: decode (faults NODES), clear (--clear) and watch (--watch)."""

from __future__ import annotations

import click

from tkcli.cli.runtime import Runtime, runtime, write_options
from tkcli.cli.types import NODES, SECONDS, Finite, NodeList


@click.command("faults", epilog="""\b
Examples:
  tkcli -i sim faults all                # every node: active fault, history, advice
  tkcli -i sim faults 3 --clear          # fault reset (never enables the drive)
  tkcli -i sim faults 3 --clear --dry-run
  tkcli -i sim faults all --watch        # stream EMCY and fault changes; Ctrl-C stops
  tkcli -i sim faults all --watch --duration 10 --json

\b
Exit codes: 0 no fault, 8 a fault is active (or --clear could not clear it, or
--watch saw one), 4/7 node(s) did not answer, 9 not a TK actuator or a shared ID.
Ctrl-C ends --watch normally; during --clear a begun reset still ends with
0x6040 = 0x0000, then exit 130 with what was done per node.""")
@click.argument("nodes", type=NODES, default="all")
@click.option("--clear", is_flag=True,
              help="Run the fault reset of the firmware reference on every faulted node: "
                   "0x6040=0x0000, 0x009B, poll 0x6041/0x2040, 0x0000.")
@click.option("--watch", is_flag=True,
              help="Stream EMCY frames and fault changes until Ctrl-C or --duration.")
@click.option("--duration", type=SECONDS, metavar="S",
              help="With --watch: stop after S seconds.")
@click.option("--poll", type=Finite(0, 60, unit="s"), default=0.25, show_default=True,
              metavar="S",
              help="With --watch: also read 0x6041/0x2040 every S seconds (0: EMCY only; "
                   "note a drive's fieldbus watchdog may count SDO traffic).")
@click.option("--reset-timeout", type=Finite(0.01, 60, unit="s"), default=1.0,
              show_default=True, metavar="S",
              help="With --clear: how long to poll for the fault bit to clear.")
@write_options
@click.pass_context
def faults(ctx: click.Context, nodes: NodeList, clear: bool, watch: bool,
           duration: float | None, poll: float, reset_timeout: float, dry_run: bool,
           yes: bool) -> None:
    """Decode active faults and the fault history; clear or watch them.

    NODES is 3, 1-6, 1,3,5-7 or all (default): every TK actuator found; other devices
    are listed as skipped. Per node: the active fault (the statusword 0x6041 decides;
    0x2040 names it) and the history (0x1003, newest first, where the device has it),
    each decoded against the TK fault table with its likely cause and recovery; winding
    and housing temperatures beside an over-temperature, the supply voltage (0x2032)
    beside a voltage fault.

    --clear keeps the history first, then resets each faulted node and reports it
    cleared, or still present and why. A node without a fault gets no write. The drive
    ends in Switch On Disabled; tkcli never enables it. A fault reset does not energise
    the motor, so there is no prompt (--yes is accepted).
    """
    _check(ctx, clear, watch, duration, dry_run)
    rt = runtime()
    if watch:
        _watch(rt, nodes, duration, poll)
        return
    if clear:
        from tkcli.ops import fault_reset
        from tkcli.render import fault_reset as render_reset

        with rt.link() as link:
            plan = fault_reset.plan(link, nodes.as_list(), reset_timeout)
            rt.execute(link, "faults --clear", plan, fault_reset.run, render_reset,
                       dry_run=dry_run, yes=yes)
        return
    from tkcli.ops import faults as job
    from tkcli.render import faults as render_faults

    with rt.link() as link:
        read = job.plan(link, nodes.as_list())
        rt.execute(link, "faults", read, job.run, render_faults)


def _check(ctx: click.Context, clear: bool, watch: bool, duration: float | None,
           dry_run: bool) -> None:
    """Options that do not go together: exit 2 before the bus is opened."""

    def refuse(text: str) -> None:
        raise click.UsageError(text, ctx)

    given = {name for name in ("poll", "reset_timeout")
             if ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT}
    if clear and watch:
        refuse("--clear and --watch do not combine; clear first, then watch")
    if duration is not None and not watch:
        refuse("--duration goes with --watch")
    if "poll" in given and not watch:
        refuse("--poll goes with --watch")
    if "reset_timeout" in given and not clear:
        refuse("--reset-timeout goes with --clear")
    if dry_run and not clear:
        refuse("--dry-run goes with --clear (reading faults sends no write)")


def _watch(rt: Runtime, nodes: NodeList, duration: float | None, poll: float) -> None:
    import sys
    import threading

    from tkcli.cli.streams import ctrl_c_stops, emit_line, finish
    from tkcli.ops import fault_watch
    from tkcli.render import fault_watch as render_watch

    as_json = rt.json or not sys.stdout.isatty()
    out = rt.out()
    with rt.link() as link:
        plan = fault_watch.plan(link, nodes.as_list(), duration, poll)
        rt.quiet()  # the stream's own lines from here on
        if not as_json:
            for line in render_watch.header(plan):
                out.line(line)
        ctx = rt.job_context()
        stop = ctx.stop or threading.Event()  # Ctrl-C during planning: already stopped
        ctx.stop = stop
        stream = fault_watch.run(link, plan, ctx)
        with ctrl_c_stops(stop):
            for ev in stream:
                if as_json:
                    emit_line(rt, render_watch.event_doc(plan, ev))
                else:
                    out.line(render_watch.event_line(plan.model, ev))
    finish(rt, stream.result, render_watch.summary(stream.result))
