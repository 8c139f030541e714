"""set-node-id: what was done, in order, and where the node is now."""

from __future__ import annotations

from typing import Any

from tkcli.ops.node_id import NodeIdResult
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import outcome_doc


def document(result: NodeIdResult) -> dict[str, Any]:
    p = result.plan
    doc = head("set-node-id", p.bus, p.simulated)
    rb = result.rollback
    doc.update(
        node_id=p.old_id, new_node_id=p.new_id, serial=p.ident.serial,
        model=p.ident.model_name,
        backup=str(result.backup) if result.backup else None,
        write=outcome_doc(result.write),
        rollback=None if rb is None else {"resave": rb.resave, "done": rb.done,
                                          "error": error_doc(rb.error)},
        reset_sent=result.reset_sent, boot_up_heard=result.boot_up_heard,
        booted_elsewhere=result.booted_elsewhere, verified=result.verified,
        found_at=result.found_at, state=result.state_text(), done=result.done,
        interrupted=result.interrupted, error=error_doc(result.failure()))
    return doc


def human(result: NodeIdResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    for line in result.done:
        out.line(f"  {line}")
    if result.verified:
        out.line(f"node {p.old_id} (serial {p.ident.serial}) is now node {p.new_id}: verified")
    else:
        out.line(f"node {p.old_id} (serial {p.ident.serial}): {result.state_text()}")
