"""mode NODES (reading): one line per node, or the bare mode name for one node."""

from __future__ import annotations

from typing import Any

from tkcli.ops.mode import ReadResult
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def document(result: ReadResult) -> dict[str, Any]:
    p = result.plan
    doc = head("mode", p.bus, p.simulated)
    doc["nodes"] = [{"node_id": r.node_id, "control_mode": r.name,
                     "control_mode_value": r.value, "error": error_doc(r.error)}
                    for r in result.readings]
    doc["skipped"] = [skip_doc(s) for s in p.skipped]
    return doc


def human(result: ReadResult, out: Out) -> None:
    rs = result.readings
    if len(rs) == 1 and rs[0].error is None:
        out.line(str(rs[0].name))
        return
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    out.table(["node", "mode", "0x2020"],
              [[r.node_id, r.name if r.error is None else
                f"({r.error.kind.replace('_', ' ')})", "" if r.value is None else r.value]
               for r in rs])
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
