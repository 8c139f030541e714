"""set, set-impedance, mode, save: one document and one table for the write pipeline."""

from __future__ import annotations

from typing import Any

from tkcli.device.codec import real32
from tkcli.device.model import Value
from tkcli.device.nodes import format_nodes
from tkcli.ops.write import Change, NodeOutcome, Skip, WriteResult, shown
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out


def _v(value: Value | None) -> Value | None:
    return real32(value) if isinstance(value, float) else value


def change_doc(c: Change) -> dict[str, Any]:
    return {"param": c.param.name, "object": c.param.object, "unit": c.param.unit or None,
            "before": _v(c.before), "value": _v(c.value), "read_back": _v(c.read_back),
            "written": c.written, "verified": c.verified}


def outcome_doc(o: NodeOutcome) -> dict[str, Any]:
    return {"node_id": o.node_id, "serial": o.serial, "status": o.status, "ok": o.ok,
            "changes": [change_doc(c) for c in o.changes], "save": o.save, "saved": o.saved,
            "backup": str(o.backup) if o.backup else None, "state": o.state_text(),
            "error": error_doc(o.error)}


def skip_doc(s: Skip) -> dict[str, Any]:
    return {"node_id": s.node_id, "reason": s.reason, "failed": s.failed,
            "identity": s.identity.as_dict() if s.identity is not None else None}


def document(result: WriteResult) -> dict[str, Any]:
    p = result.plan
    doc = head(p.command, p.bus, p.simulated)
    doc.update(save=p.save, interrupted=result.interrupted,
               nodes=[outcome_doc(o) for o in result.outcomes],
               skipped=[skip_doc(s) for s in p.skipped])
    doc.update({k: v for k, v in p.extra.items()})
    return doc


def human(result: WriteResult, out: Out) -> None:
    p = result.plan
    model = p.model
    out.line(bus_line(p.bus, p.simulated))
    rows = []
    for o in result.outcomes:
        for c in o.changes:
            after = shown(model, c.param, c.read_back) if c.written else "-"
            status = "verified" if c.verified else "NOT VERIFIED" if c.written else \
                "not written"
            rows.append([o.node_id, c.param.name, shown(model, c.param, c.before), "->",
                         after, c.param.unit, status])
    if rows:
        out.table(["node", "param", "before", "", "after", "unit", "status"], rows)
    saved = [o.node_id for o in result.outcomes if o.saved]
    unsaved = [o.node_id for o in result.outcomes if o.save and not o.saved]
    ram = [o.node_id for o in result.outcomes if not o.save and o.written]
    if saved:
        out.line(f"saved to EEPROM (0x1010): node(s) {format_nodes(saved)}")
    if unsaved:
        out.line(f"NOT saved to EEPROM: node(s) {format_nodes(unsaved)}")
    if ram:
        out.line(f"not saved: node(s) {format_nodes(ram)} hold the new values in RAM only, "
                 "until the next reset or power-cycle (--save keeps them)")
    for o in result.outcomes:
        if o.status in ("failed", "interrupted"):
            what = "FAILED" if o.status == "failed" else "INTERRUPTED"
            err = f": {o.error.message}" if o.error is not None else ""
            out.line(f"node {o.node_id}: {what}{err}; left: {o.state_text()}")
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
