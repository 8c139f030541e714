"""apply: the write pipeline's document plus the file, and one line per node."""

from __future__ import annotations

from typing import Any

from tkcli.ops.apply import ApplyPlan, ApplyResult
from tkcli.ops.compare import as_in_file, file_key
from tkcli.ops.write import NodeOutcome
from tkcli.render import writes
from tkcli.render.common import bus_line
from tkcli.render.output import Out


def document(result: ApplyResult) -> dict[str, Any]:
    doc = writes.document(result)
    p = result.plan
    if isinstance(p, ApplyPlan):
        doc["compared"] = [{"node_id": nw.node_id, "drive_state": nw.drive_state,
                            "matching": list(p.equal.get(nw.node_id, ()))}
                           for nw in p.nodes]
    doc["bus_time"] = result.bus.as_dict() if result.bus is not None else None
    return doc


def outcome_line(result: ApplyResult, o: NodeOutcome) -> str:
    model = result.plan.model
    saved = "; saved" if o.saved else ""
    if o.status in ("applied", "unchanged"):
        if not o.changes:
            return f"node {o.node_id}: unchanged{saved}"
        done = ", ".join(f"{file_key(c.param.name)} {as_in_file(model, c.param, c.before)} "
                         f"-> {as_in_file(model, c.param, c.read_back)}" for c in o.changes)
        return f"node {o.node_id}: applied {done} (verified){saved}"
    if o.status == "pending":
        return f"node {o.node_id}: not started; left: {o.state_text()}"
    what = "FAILED" if o.status == "failed" else "INTERRUPTED"
    err = f": {o.error.message}" if o.error is not None else ""
    return f"node {o.node_id}: {what}{err}; left: {o.state_text()}"


def human(result: ApplyResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    for o in result.outcomes:
        out.line(outcome_line(result, o))
    for s in p.skipped:
        out.line(f"node {s.node_id}: SKIPPED: {s.reason}")
    ok = [o for o in result.outcomes if o.ok]
    source = p.source if isinstance(p, ApplyPlan) else "the file"
    total = len(result.outcomes) + len([s for s in p.skipped if s.failed])
    out.line(f"done: {len(ok)} of {total} node(s) hold {source}"
             + (" (saved)" if p.save and ok else ""))
