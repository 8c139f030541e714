"""tkcli faults (decode, --clear, --watch) and tkcli status."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.runtime import (
    Runtime,
    bus_line,
    dry_run_option,
    json_option,
    positive_seconds,
    runtime,
    yes_option,
)
from tkcli.errors import FaultActive, NoResponse, PartialFailure, TkError, UsageError
from tkcli.ops import nodes as node_ops

if TYPE_CHECKING:
    from tkcli.device.model import DeviceModel
    from tkcli.ops.faults import ClearResult, NodeFaults, WatchEvent
    from tkcli.ops.status import NodeStatus


def _fault_text(model: DeviceModel, code: int) -> str:
    f = model.fault(code)
    return f"{f.hex} {f.name}" if f.known else f"{f.hex} unknown fault"


def _node_fault_doc(model: DeviceModel, nf: NodeFaults) -> dict[str, Any]:
    from tkcli.device import cia402
    from tkcli.ops.faults import fault_doc

    d: dict[str, Any] = {"node_id": nf.node_id}
    if nf.error is not None:
        d.update(ok=False, faulted=None, error=nf.error.as_dict())
        return d
    d["faulted"] = nf.faulted
    d["ok"] = not nf.faulted
    d["active"] = fault_doc(model.fault(nf.active_code)) if nf.faulted else None
    d["last_fault"] = nf.last_fault
    d["stale_code"] = nf.stale_code or None
    d["statusword"] = nf.statusword
    d["statusword_hex"] = None if nf.statusword is None else f"0x{nf.statusword:04X}"
    d["fault_bit"] = nf.fault_bit
    d["drive_state"] = nf.drive_state
    d["drive_state_name"] = cia402.NAMES.get(nf.drive_state, nf.drive_state)
    d["error_code"] = nf.error_code
    d["error_code_hex"] = None if nf.error_code is None else f"0x{nf.error_code:04X}"
    d["error_register"] = nf.error_register
    d["error_register_hex"] = (None if nf.error_register is None
                               else f"0x{nf.error_register:02X}")
    d["live"] = nf.live.as_dict()
    d["history_available"] = nf.history is not None
    d["history"] = None if nf.history is None else [fault_doc(model.fault(c))
                                                    for c in nf.history]
    d["history_note"] = nf.history_note
    return d


def _beside(model: DeviceModel, nf: NodeFaults, code: int) -> str | None:
    """The measured values that explain ``code``: temperatures, supply voltage, position."""
    from tkcli.ops.faults import OVER_TEMPERATURE, POSITION_LIMIT, VOLTAGE_FAULTS

    live = nf.live
    if code == OVER_TEMPERATURE:
        parts = []
        if live.winding_temp is not None:
            parts.append(f"winding {live.winding_temp:.1f} °C")
        if live.housing_temp is not None:
            parts.append(f"housing {live.housing_temp:.1f} °C")
        lim = model.limits["over_temperature_c"]
        return ", ".join(parts) + f" (limit {lim:g} °C)" if parts else None
    if code in VOLTAGE_FAULTS:
        if live.supply_voltage is None:
            return "supply voltage: not readable (no 0x2032 on this firmware)"
        lo, hi = model.limits["under_voltage_v"], model.limits["over_voltage_v"]
        return f"supply {live.supply_voltage:.1f} V (allowed {lo:g}-{hi:g} V)"
    if code == POSITION_LIMIT and live.position is not None:
        return f"position {live.position:.3f} rad (limit ±π rad)"
    return None


def _print_node_faults(model: DeviceModel, nf: NodeFaults) -> None:
    from tkcli.device import cia402

    if nf.error is not None:
        click.echo(f"node {nf.node_id}: NOT READ: {nf.error.message}")
        return
    state = cia402.NAMES.get(nf.drive_state, nf.drive_state)
    sw = "?" if nf.statusword is None else f"0x{nf.statusword:04X}"
    if nf.faulted:
        f = model.fault(nf.active_code)
        click.echo(f"node {nf.node_id}: FAULT {_fault_text(model, f.code)} "
                   f"({state}, statusword {sw})")
        click.echo(f"  cause:    {f.cause}")
        click.echo(f"  recovery: {f.recovery}")
        extra = _beside(model, nf, f.code)
        if extra:
            click.echo(f"  now:      {extra}")
    else:
        click.echo(f"node {nf.node_id}: ok, no active fault ({state}, statusword {sw})")
        if nf.stale_code:
            click.echo(f"  0x2040 still reads {_fault_text(model, nf.stale_code)} (not active: "
                       "the statusword shows no fault)")
    if nf.history is None:
        click.echo(f"  history:  {nf.history_note or 'not available'}; 0x2040 alone shown")
    elif not nf.history:
        click.echo("  history:  empty")
    else:
        click.echo("  history (0x1003, newest first): "
                   + ", ".join(_fault_text(model, c) for c in nf.history))
        if nf.history_note:
            click.echo(f"  ({nf.history_note})")


def _unreachable(failed: list[int], total: int, first: TkError | None) -> None:
    if not failed:
        return
    if len(failed) == total:
        if total == 1 and first is not None:
            raise first
        raise NoResponse(f"node(s) {', '.join(map(str, failed))} could not be read",
                         node=failed[0], hint="`tkcli scan` lists the nodes that answer")
    raise PartialFailure(f"node(s) {', '.join(map(str, failed))} could not be read; the "
                         "others are shown", failed=failed)


@click.command(epilog="""\b
Examples:
  tkcli -i sim faults all                # every node: active fault, history, advice
  tkcli -i sim faults 3 --clear          # fault reset (never enables the drive)
  tkcli -i sim faults all --watch        # stream EMCY and fault changes; Ctrl-C stops
  tkcli -i sim faults all --watch --duration 10 --json

\b
Exit codes: 0 no fault, 8 a fault is active (or --clear could not clear it, or
--watch saw one), 4/7 node(s) did not answer.""")
@click.argument("nodes", default="all")
@click.option("--clear", is_flag=True,
              help="Run the fault reset of the firmware reference on every faulted node: "
                   "0x6040=0x0000, 0x009B, poll 0x6041/0x2040, 0x0000.")
@click.option("--watch", is_flag=True,
              help="Stream EMCY frames and fault changes until Ctrl-C or --duration.")
@click.option("--duration", type=float, callback=positive_seconds, metavar="S",
              help="With --watch: stop after S seconds.")
@click.option("--poll", type=click.FloatRange(0, 60), default=0.25, show_default=True,
              metavar="S",
              help="With --watch: also read 0x6041/0x2040 every S seconds (0: EMCY only; "
                   "note a drive's fieldbus watchdog counts SDO traffic).")
@click.option("--reset-timeout", type=click.FloatRange(0.01, 60), default=1.0,
              show_default=True, metavar="S",
              help="With --clear: how long to poll for the fault bit to clear.")
@dry_run_option
@yes_option
@json_option
def faults(nodes: str, clear: bool, watch: bool, duration: float | None, poll: float,
           reset_timeout: float, dry_run: bool, yes: bool) -> None:
    """Decode active faults and the fault history; clear or watch them.

    NODES is 3, 1-6, 1,3,5-7 or all (default). Per node: the active fault (0x2040 and the
    statusword 0x6041) and the history (0x1003, newest first, where the device has it),
    each decoded against the TK fault table with its likely cause and recovery; winding
    and housing temperatures beside an over-temperature, the supply voltage (0x2032)
    beside a voltage fault.

    --clear keeps the history first, then resets each faulted node and reports it
    cleared, or still present and why. A healthy node gets no write. The drive ends in
    Switch On Disabled; tkcli never enables it. No prompt: a fault reset does not
    energise the motor (--yes is accepted).
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import faults as ops

    rt = runtime()
    spec = parse_nodes(nodes)
    if clear and watch:
        raise UsageError("--clear and --watch do not combine; clear first, then watch")
    if duration is not None and not watch:
        raise UsageError("--duration needs --watch")
    if dry_run and not clear:
        raise UsageError("--dry-run goes with --clear (reading faults sends no write)")
    if dry_run:
        rt.print_plan(ops.clear_plan(spec, reset_timeout))
        return
    if watch:
        _watch(rt, spec, duration, poll)
        return
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        found = ops.read_faults(link, ids)
        results = None
        if clear:
            results = ops.clear_faults(link, ids, reset_timeout, before=found)
        bus, simulated = link.describe(), link.simulated
    if results is not None:
        _report_clear(rt, bus, simulated, results)
        return
    model = rt.model
    doc = {"bus": bus, "simulated": simulated,
           "nodes": [_node_fault_doc(model, nf) for nf in found]}

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        for nf in found:
            _print_node_faults(model, nf)

    rt.emit(doc, human)
    faulted = [nf.node_id for nf in found if nf.faulted]
    failed = [nf.node_id for nf in found if nf.error is not None]
    if faulted:
        codes = ", ".join(f"node {nf.node_id} {_fault_text(model, nf.active_code)}"
                          for nf in found if nf.faulted)
        unread = f"; not read: {', '.join(map(str, failed))}" if failed else ""
        raise FaultActive(f"fault active: {codes}{unread}", node=faulted[0],
                          hint=f"`tkcli faults {','.join(map(str, faulted))} --clear` once "
                               "the cause is gone", nodes=faulted)
    _unreachable(failed, len(found), next((nf.error for nf in found if nf.error), None))


def _report_clear(rt: Runtime, bus: str, simulated: bool, results: list[ClearResult]) -> None:
    from tkcli.device import cia402
    from tkcli.ops.faults import fault_doc

    model = rt.model
    docs = []
    for r in results:
        d: dict[str, Any] = {"node_id": r.node_id, "outcome": r.outcome,
                             "cleared": r.outcome == "cleared", "ok": r.ok,
                             "message": r.message,
                             "fault": fault_doc(model.fault(r.code)) if r.code else None,
                             "drive_state": r.drive_state,
                             "drive_state_name": (cia402.NAMES.get(r.drive_state, r.drive_state)
                                                  if r.drive_state else None),
                             "polls": r.polls, "elapsed_s": round(r.elapsed_s, 4),
                             "before": _node_fault_doc(model, r.before)}
        if r.after is not None:
            d["after"] = _node_fault_doc(model, r.after)
        if r.error is not None:
            d["error"] = r.error.as_dict()
        docs.append(d)
    doc = {"bus": bus, "simulated": simulated, "nodes": docs}

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        for r in results:
            state = cia402.NAMES.get(r.drive_state or "", r.drive_state or "?")
            if r.outcome == "cleared":
                click.echo(f"node {r.node_id}: {r.message}; now {state}")
            elif r.outcome == "not_faulted":
                click.echo(f"node {r.node_id}: {r.message}")
            elif r.outcome == "still_present":
                click.echo(f"node {r.node_id}: NOT CLEARED: {r.message}")
            else:
                click.echo(f"node {r.node_id}: FAILED: {r.message}")
            hist = r.before.history
            if r.outcome in ("cleared", "still_present") and hist:
                click.echo("  history kept (0x1003, newest first): "
                           + ", ".join(_fault_text(model, c) for c in hist))

    rt.emit(doc, human)
    still = [r for r in results if r.outcome == "still_present"]
    failed = [r for r in results if r.outcome == "failed"]
    if still:
        raise FaultActive("could not clear: " + "; ".join(
            f"node {r.node_id} {r.message}" for r in still), node=still[0].node_id,
            hint="remove the cause, then run --clear again",
            nodes=[r.node_id for r in still])
    _unreachable([r.node_id for r in failed], len(results),
                 failed[0].error if failed else None)


# -- watch -----------------------------------------------------------------------------


def _event_doc(model: DeviceModel, ev: WatchEvent) -> dict[str, Any]:
    from tkcli.device import cia402
    from tkcli.ops.faults import error_register_bits, fault_doc

    d: dict[str, Any] = {"t": round(ev.t, 4), "node_id": ev.node_id, "event": ev.kind}
    if ev.kind == "error":
        d["message"] = ev.message
        return d
    d["code"] = ev.code
    d["code_hex"] = f"0x{ev.code:04X}"
    if ev.kind == "emcy" and ev.code == 0:
        d.update(fault=None, reset=True, name="error reset / no error")
    elif ev.faulted:
        d["fault"] = fault_doc(model.fault(ev.code))
        d["name"] = d["fault"]["name"]
    else:
        d["fault"] = None
        d["name"] = "no fault"
    if ev.error_register is not None:
        d["error_register"] = ev.error_register
        d["error_register_hex"] = f"0x{ev.error_register:02X}"
        d["error_register_bits"] = error_register_bits(ev.error_register)
    if ev.drive_state is not None:
        d["drive_state"] = ev.drive_state
        d["drive_state_name"] = cia402.NAMES.get(ev.drive_state, ev.drive_state)
    d["faulted"] = ev.faulted
    if ev.kind == "change":
        d["previous"] = ev.previous
    if ev.latency_ms is not None:
        d["latency_ms"] = round(ev.latency_ms, 2)
    if ev.manufacturer and any(ev.manufacturer):
        d["manufacturer_hex"] = ev.manufacturer.hex()
    return d


def _event_line(model: DeviceModel, ev: WatchEvent) -> str:
    from tkcli.device import cia402
    from tkcli.ops.faults import error_register_bits

    head = f"{ev.t:8.3f} s  node {ev.node_id:<3}"
    if ev.kind == "error":
        return f"{head} NO ANSWER: {ev.message}"
    f = model.fault(ev.code)
    if ev.kind == "emcy":
        if ev.code == 0:
            return f"{head} EMCY 0x0000 error reset (fault cleared)"
        reg = ""
        if ev.error_register is not None:
            bits = ", ".join(error_register_bits(ev.error_register)) or "none"
            reg = f" [error register 0x{ev.error_register:02X}: {bits}]"
        return (f"{head} EMCY {_fault_text(model, ev.code)}{reg}; cause: {f.cause}; "
                f"recovery: {f.recovery}")
    state = cia402.NAMES.get(ev.drive_state or "", "")
    if ev.kind == "active":
        return f"{head} active at start: {_fault_text(model, ev.code)} ({state}); " \
               f"recovery: {f.recovery}"
    if not ev.faulted:
        return f"{head} fault cleared ({state})"
    return f"{head} fault now {_fault_text(model, ev.code)} ({state}); cause: {f.cause}; " \
           f"recovery: {f.recovery}"


def _watch(rt: Runtime, spec: list[int] | None, duration: float | None, poll: float) -> None:
    from tkcli.ops import faults as ops
    from tkcli.render.output import dump_json

    model = rt.model
    as_json = rt.json or not sys.stdout.isatty()
    counts = {"emcy": 0, "change": 0}
    faulted: set[int] = set()
    interrupted = False
    started = time.monotonic()
    with rt.link() as link:
        # event times count from the moment the bus is open (with -i sim: the bench runs),
        # so they compare with the moment a fault was due (`sim inject --after`)
        started = time.monotonic()
        ids = node_ops.resolve(link, spec, tk_only=True)
        bus, simulated = link.describe(), link.simulated
        if not as_json:
            click.echo(bus_line(bus, simulated))
            click.echo(f"watching node(s) {', '.join(map(str, ids))} for EMCY and fault "
                       "changes" + (f" for {duration:g} s" if duration else "; Ctrl-C stops"))
        try:
            for ev in ops.watch(link, ids, duration, poll, start=started):
                if ev.kind in counts:
                    counts[ev.kind] += 1
                if ev.faulted:
                    faulted.add(ev.node_id)
                if as_json:
                    dump_json(_event_doc(model, ev), compact=True)
                    rt.emitted = True
                else:
                    click.echo(_event_line(model, ev))
        except KeyboardInterrupt:
            # Ctrl-C is the normal end of a watch, not a failure
            interrupted = True
    elapsed = time.monotonic() - started
    how = "interrupted" if interrupted else "done"
    summary = (f"watch {how} after {elapsed:.1f} s: {counts['emcy']} EMCY, "
               f"{counts['change']} fault change(s)")
    if faulted:
        raise FaultActive(f"{summary}; fault(s) seen on node(s) "
                          f"{', '.join(map(str, sorted(faulted)))}",
                          node=min(faulted), nodes=sorted(faulted),
                          hint="`tkcli faults NODES` shows them with recovery advice")
    click.echo(summary + "; no fault seen", err=True)


# -- status ----------------------------------------------------------------------------


def _status_doc(model: DeviceModel, s: NodeStatus) -> dict[str, Any]:
    return s.as_dict(model)


@click.command(epilog="""\b
Examples:
  tkcli -i sim status all
  tkcli -i sim status 1-3 --json

\b
NMT state comes from the node's heartbeat (0x1017) heard during a short listen;
with heartbeats off it is shown as '?' (null in JSON). Exit 0 when every node
answered, whatever its fault (use `tkcli faults` for a fault exit code).""")
@click.argument("nodes", default="all")
@click.option("--listen", type=click.FloatRange(0, 10), default=1.5, show_default=True,
              metavar="S",
              help="Longest wait for a heartbeat (the wait is the nodes' own heartbeat "
                   "period plus a margin, never longer than S).")
@json_option
def status(nodes: str, listen: float) -> None:
    """One line per node: NMT state, CiA 402 state, mode, temperatures, fault.

    NODES is 3, 1-6, 1,3,5-7 or all (default).
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops.status import read_status

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        result = read_status(link, ids, listen)
        bus, simulated = link.describe(), link.simulated
    doc = {"bus": bus, "simulated": simulated,
           "nodes": [_status_doc(model, s) for s in result]}

    def human() -> None:
        from tkcli.render.output import table

        click.echo(bus_line(bus, simulated))
        rows = [s.row(model) for s in result]
        table(["node", "nmt", "drive", "mode", "winding °C", "housing °C", "fault"], rows,
              rich=rt.fancy)

    rt.emit(doc, human)
    failed = [s for s in result if s.error is not None and s.nmt_state is None]
    _unreachable([s.node_id for s in failed], len(result),
                 failed[0].error if failed else None)
