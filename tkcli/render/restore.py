"""restore-defaults: per node what was done, and the values now in force."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from tkcli.device.codec import real32
from tkcli.device.model import DeviceModel, Value
from tkcli.ops.restore import RestoreOutcome, RestoreResult
from tkcli.ops.write import NodeOutcome, shown
from tkcli.render.common import bus_line, error_doc, head, mode_fields
from tkcli.render.output import Out
from tkcli.render.writes import outcome_doc as write_outcome_doc
from tkcli.render.writes import skip_doc


def values_doc(model: DeviceModel, values: Mapping[str, Value]) -> dict[str, Any]:
    """Parameters by name in SI units; the mode as control_mode + control_mode_value."""
    out: dict[str, Any] = {}
    for k, v in values.items():
        if k == "control_mode":
            out.update(mode_fields(model, int(v) if isinstance(v, (int, float)) else None))
        elif k != "baud":
            out[k] = real32(v) if isinstance(v, float) else v
    return out


def outcome_doc(model: DeviceModel, o: RestoreOutcome) -> dict[str, Any]:
    return {"node_id": o.node_id, "serial": o.serial, "status": o.status, "ok": o.ok,
            "backup": str(o.backup) if o.backup else None, "load_sent": o.load_sent,
            "loaded": o.loaded, "reset_sent": o.reset_sent,
            "boot_up_heard": o.boot_up_heard, "before": values_doc(model, o.before),
            "values": values_doc(model, o.values), "found_at": o.found_at,
            "now_node_id": o.now_id if o.now_id is not None else (
                o.node_id if o.ok else None),
            "now_bitrate": o.now_bitrate, "put_back": o.put_back,
            "prepared": outcome_doc_or_none(o.prepared),
            "state": o.state_text(), "error": error_doc(o.error)}


def outcome_doc_or_none(o: NodeOutcome | None) -> dict[str, Any] | None:
    return None if o is None else write_outcome_doc(o)


def document(result: RestoreResult) -> dict[str, Any]:
    p = result.plan
    doc = head("restore-defaults", p.bus, p.simulated)
    doc.update(include_id_and_bitrate=p.include, interrupted=result.interrupted,
               nodes=[outcome_doc(p.model, o) for o in result.outcomes],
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
