"""diff: one line per difference (or "no differences"), and the document of every node."""

from __future__ import annotations

from typing import Any

from tkcli.device.codec import real32
from tkcli.device.model import DeviceModel, Value
from tkcli.device.nodes import format_nodes
from tkcli.ops.compare import as_in_file
from tkcli.ops.diff import Difference, DiffResult, NodeDiff
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def _v(value: Value | None) -> Value | None:
    return real32(value) if isinstance(value, float) else value


def difference_doc(model: DeviceModel, d: Difference) -> dict[str, Any]:
    p = d.param
    return {
        "kind": d.kind, "param": p.name if p else ("serial" if d.kind == "serial" else None),
        "object": p.object if p else None, "unit": (p.unit or None) if p else None,
        "device": _v(d.device), "file": _v(d.file),
        "device_display": as_in_file(model, p, d.device) if p else (
            None if d.device is None else str(d.device)),
        "file_display": as_in_file(model, p, d.file) if p else (
            None if d.file is None else str(d.file)),
        "note": d.note or None, "error": error_doc(d.error)}


def node_doc(model: DeviceModel, n: NodeDiff) -> dict[str, Any]:
    ident = n.identity
    return {"node_id": n.node_id, "serial": ident.serial, "model": ident.model_name,
            "equal": n.same, "differences": [difference_doc(model, d) for d in n.differences],
            "matching": list(n.equal)}


def document(result: DiffResult) -> dict[str, Any]:
    p = result.plan
    doc = head("diff", p.bus, p.simulated)
    diffs = result.differences
    doc.update(file=p.source, equal=not diffs, difference_count=len(diffs),
               nodes=[node_doc(result.model, n) for n in result.nodes],
               skipped=[skip_doc(s) for s in p.skipped])
    return doc


def human(result: DiffResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    out.line(f"compared with {p.source}: node(s) {format_nodes([n.node_id for n in result.nodes])}")
    diffs = result.differences
    for d in diffs:
        out.line(d.text(result.model))
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
    if not diffs:
        out.line("no differences")
    else:
        ids = sorted({d.node_id for d in diffs})
        out.line(f"{len(diffs)} difference(s) on node(s) {format_nodes(ids)}")
