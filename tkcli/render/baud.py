"""set-baud: one row per node (was, now), the -b to use from now on, the OS commands."""

from __future__ import annotations

from typing import Any

from tkcli.device.model import format_bitrate
from tkcli.device.nodes import format_nodes
from tkcli.ops.baud import BaudNode, BaudResult
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import outcome_doc


def node_doc(result: BaudResult, n: BaudNode) -> dict[str, Any]:
    p = result.plan
    rb = n.rollback
    return {
        "node_id": n.node_id, "serial": n.serial, "old_index": n.old_index,
        "old_bitrate": p.model.baud_table.get(n.old_index), "write": outcome_doc(n.write),
        "save": outcome_doc(n.save), "backup": str(n.save.backup) if n.save.backup else None,
        "rolled_back": None if rb is None else rb.done,
        "rollback_error": error_doc(rb.error) if rb is not None else None,
        "reset_sent": n.reset_sent, "verified": n.verified, "seen_at": n.seen_at,
        "state": n.state_text(p.model, p.index), "error": error_doc(n.error)}


def document(result: BaudResult) -> dict[str, Any]:
    p = result.plan
    doc = head("set-baud", p.bus, p.simulated)
    doc.update(
        baud_index=p.index, bitrate=p.rate, bitrate_text=p.rate_text,
        old_bitrate=p.old_rate, all=not p.named, changed=not p.nothing_to_do,
        reopened=result.reopened, os_commands=list(p.os_commands),
        use_bitrate=result.use_bitrate, interrupted=result.interrupted,
        nodes=[node_doc(result, n) for n in result.nodes],
        error=error_doc(result.failure()))
    return doc


def human(result: BaudResult, out: Out) -> None:
    p = result.plan
    model = p.model
    out.line(bus_line(p.bus, p.simulated))
    if p.nothing_to_do:
        out.line(f"every node is already at {p.rate_text}bit/s; nothing to do")
        return
    out.table(["node", "serial", "was", "now"],
              [[n.node_id, n.serial, format_bitrate(model.baud_table.get(n.old_index)),
                n.state_text(model, p.index)] for n in result.nodes])
    if p.os_commands and result.reset_sent:
        out.line("the nodes were reset to the new rate; now set the interface to it:")
        for c in p.os_commands:
            out.line(f"  sudo {c}")
        out.line(f"then check: tkcli -b {p.rate_text} scan")
    rate = result.use_bitrate
    if rate is None:
        return
    if p.named:
        ids = format_nodes([n.node_id for n in result.nodes])
        out.note(f"node(s) {ids} now talk at {rate}bit/s: reach them with -b {rate} (or "
                 f"TKCLI_BITRATE={rate}); nodes not named keep their bitrate")
    else:
        out.note(f"'all' was the {len(result.nodes)} TK actuator(s) that answered; a node "
                 "that was silent keeps its bitrate")
        out.note(f"from now on use -b {rate} (or TKCLI_BITRATE={rate})")
