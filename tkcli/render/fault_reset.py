"""faults --clear: the document (schema tkcli.faults-clear/1) and the per-node report."""

from __future__ import annotations

from typing import Any

from tkcli.device import cia402
from tkcli.ops.fault_reset import CLEARED, NOT_FAULTED, STILL_PRESENT, ClearResult, NodeClear
from tkcli.render.common import bus_line, error_doc, fault_doc, fault_text, head, hex_or_none
from tkcli.render.faults import live_fields, node_doc, state_fields
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def outcome_doc(result: ClearResult, o: NodeClear) -> dict[str, Any]:
    model = result.plan.model
    d: dict[str, Any] = {"node_id": o.node_id, "serial": o.serial, "status": o.status,
                         "cleared": o.status == CLEARED, "message": o.message,
                         "fault": fault_doc(model.fault(o.code)) if o.code else None,
                         "controlwords": [f"0x{cw:04X}" for cw in o.sent],
                         "controlword": o.controlword,
                         "controlword_hex": hex_or_none(o.controlword)}
    d.update(state_fields(o.statusword))
    d.update(last_fault=o.last_fault, last_fault_hex=hex_or_none(o.last_fault),
             polls=o.polls, elapsed_s=round(o.elapsed_s, 4))
    d["live"] = None if o.live is None else live_fields(o.live)
    d["before"] = node_doc(model, o.before)
    d["error"] = error_doc(o.error)
    return d


def document(result: ClearResult) -> dict[str, Any]:
    p = result.plan
    doc = head("faults-clear", p.bus, p.simulated)
    doc.update(interrupted=result.interrupted, reset_timeout_s=p.timeout,
               nodes=[outcome_doc(result, o) for o in result.nodes],
               skipped=[skip_doc(s) for s in p.skipped])
    return doc


def human(result: ClearResult, out: Out) -> None:
    p = result.plan
    model = p.model
    out.line(bus_line(p.bus, p.simulated))
    for o in result.nodes:
        state = cia402.NAMES.get(o.drive_state or "unknown", "?")
        if o.status == CLEARED:
            out.line(f"node {o.node_id}: {o.message}; now {state}")
        elif o.status == NOT_FAULTED:
            out.line(f"node {o.node_id}: {o.message}")
        elif o.status == STILL_PRESENT:
            out.line(f"node {o.node_id}: NOT CLEARED: {o.message}")
        else:
            state_text = f"; now {state}" if o.statusword is not None else ""
            out.line(f"node {o.node_id}: {o.status.upper()}: {o.message or 'not started'} "
                     f"({o.writes_text()}"
                     f"{state_text})")
        hist = o.before.history
        if o.status in (CLEARED, STILL_PRESENT) and hist:
            out.line("  history kept (0x1003, newest first): "
                     + ", ".join(fault_text(model, c) for c in hist))
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
