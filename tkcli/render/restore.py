"""restore-defaults: per node what was done, and the values now in force."""

from __future__ import annotations

from typing import Any

from tkcli.device.codec import real32
from tkcli.device.model import Value
from tkcli.ops.restore import RestoreOutcome, RestoreResult
from tkcli.ops.write import shown
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def _v(value: Value) -> Value:
    return real32(value) if isinstance(value, float) else value


def outcome_doc(o: RestoreOutcome) -> dict[str, Any]:
    return {"node_id": o.node_id, "serial": o.serial, "status": o.status, "ok": o.ok,
            "backup": str(o.backup) if o.backup else None, "load_sent": o.load_sent,
            "loaded": o.loaded, "reset_sent": o.reset_sent,
            "boot_up_heard": o.boot_up_heard,
            "before": {k: _v(v) for k, v in o.before.items() if k != "baud"},
            "values": {k: _v(v) for k, v in o.values.items()}, "found_at": o.found_at,
            "state": o.state_text(), "error": error_doc(o.error)}


def document(result: RestoreResult) -> dict[str, Any]:
    p = result.plan
    doc = head("restore-defaults", p.bus, p.simulated)
    doc.update(interrupted=result.interrupted,
               nodes=[outcome_doc(o) for o in result.outcomes],
               skipped=[skip_doc(s) for s in p.skipped])
    return doc


def human(result: RestoreResult, out: Out) -> None:
    p = result.plan
    model = p.model
    out.line(bus_line(p.bus, p.simulated))
    rows = []
    for o in result.outcomes:
        if not o.ok:
            what = "INTERRUPTED" if o.status == "interrupted" else "FAILED"
            err = f": {o.error.message}" if o.error is not None else ""
            out.line(f"node {o.node_id}: {what}{err}; left: {o.state_text()}")
            continue
        out.line(f"node {o.node_id}: {o.state_text()} after the reset")
        for k, v in o.values.items():
            param = model.param(k)
            before = o.before.get(k)
            rows.append([o.node_id, k, shown(model, param, v), param.unit,
                         "" if before is None else f"(was {shown(model, param, before)})"])
    if rows:
        out.table(["node", "param", "value", "unit", ""], rows)
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
