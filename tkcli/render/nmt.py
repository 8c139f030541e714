"""nmt: one line per node (sent; for a reset, its boot-up)."""

from __future__ import annotations

from typing import Any

from tkcli.ops.nmt import NmtOutcome, NmtResult
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def outcome_doc(o: NmtOutcome) -> dict[str, Any]:
    return {"node_id": o.node_id, "serial": o.serial, "model": o.model,
            "identity_checked": o.identity_checked, "status": o.status, "ok": o.ok,
            "sent": o.sent, "boot_up_heard": o.boot_up_heard,
            "boots_as": o.target.boots_as, "boots_at_bitrate": o.target.boots_at_rate,
            "state": o.state_text(),
            "error": error_doc(o.error)}


def document(result: NmtResult) -> dict[str, Any]:
    p = result.plan
    doc = head("nmt", p.bus, p.simulated)
    doc.update(command=p.command, broadcast=p.broadcast,
               broadcast_sent=result.broadcast_sent,
               boot_ups=result.boot_ups if p.reset else None,
               interrupted=result.interrupted,
               nodes=[outcome_doc(o) for o in result.outcomes],
               skipped=[skip_doc(s) for s in p.skipped])
    return doc


def human(result: NmtResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    if p.broadcast:
        out.line(f"all nodes (broadcast): NMT {p.command} "
                 + ("sent" if result.broadcast_sent else "NOT sent"))
    for o in result.outcomes:
        if p.broadcast and not p.reset:
            continue
        note = "" if o.identity_checked else " (STOPPED: identity not checked)"
        if not o.sent:
            text = f"{p.command} NOT sent"
        elif p.reset:
            text = o.state_text().replace("reset", p.command, 1)
        else:
            text = f"{p.command} sent"
        out.line(f"node {o.node_id}: NMT {text}{note}")
    if p.reset and p.broadcast:
        others = sorted(set(result.boot_ups) - {o.node_id for o in result.outcomes})
        if others:
            out.line(f"boot-up also heard from node(s) {', '.join(map(str, others))}")
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
