"""A command run on several buses (``--bus a,b``): one ``tkcli.buses/1`` document, or a
table with a bus column (:mod:`tkcli.cli.fanout` runs the parts)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from tkcli.render.common import bus_line, schema
from tkcli.render.output import Out

if TYPE_CHECKING:
    from tkcli.cli.fanout import Part

# what a row shows of a node, in this order, where the command's documents have it
COLUMNS = ("model", "serial", "firmware_version", "status", "equal", "nmt_state", "drive_state",
           "control_mode", "winding_temp_c", "fault", "error")


def _nodes(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The node objects of one bus's document (``get``: the document is one node)."""
    nodes = doc.get("nodes")
    if isinstance(nodes, list):
        return [n for n in nodes if isinstance(n, dict)]
    if "node_id" in doc:
        return [{k: v for k, v in doc.items() if k not in ("schema", "bus", "simulated")}]
    return []


def document(parts: list[Part], exit_code: int) -> dict[str, Any]:
    first = next((p.document for p in parts if p.document is not None), None)
    command = str((first or {}).get("schema", "tkcli.buses/1"))[len("tkcli."):].split("/")[0]
    return {
        "schema": schema("buses"),
        "command": command,
        "simulated": any(bool((p.document or {}).get("simulated")) for p in parts),
        "exit_code": exit_code,
        "buses": [{"bus": p.bus, "exit_code": p.code,
                   "connection": (p.document or {}).get("bus"),
                   "document": p.document, "error": _error(p)} for p in parts],
        "nodes": [{"bus": p.bus, **n} for p in parts if p.document is not None
                  for n in _nodes(p.document)],
    }


def _error(p: Part) -> dict[str, Any] | None:
    err = p.error
    if err is None:
        return None
    err = {k: v for k, v in err.items() if k != "result"}  # the document is beside it
    return err


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, dict):
        if "name" in value and "hex" in value:  # a fault object
            return f"{value['hex']} {value['name']}"
        if "message" in value:
            return str(value["message"])
        return ", ".join(f"{k}={v}" for k, v in value.items())
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def human(parts: list[Part], out: Out) -> None:
    if parts and all(str((p.document or {}).get("schema", "")).startswith("tkcli.plan/")
                     or p.document is None for p in parts):
        _plans(parts, out)
        return
    for p in parts:
        doc = p.document
        if doc is not None and isinstance(doc.get("bus"), str):
            out.line(f"{p.bus} " + bus_line(doc["bus"], bool(doc.get("simulated"))))
    nodes = [(p.bus, n) for p in parts if p.document is not None for n in _nodes(p.document)]
    params = sorted({k for _, n in nodes for k in (n.get("params") or {})
                     if isinstance(n.get("params"), dict)}) if nodes else []
    cols = [c for c in COLUMNS if any(c in n and n[c] is not None for _, n in nodes)]
    cols = [c for c in cols if c != "error" or any(n.get("error") for _, n in nodes)]
    rows = []
    for bus, n in nodes:
        row = [bus, _cell(n.get("node_id"))]
        row += [_cell(n.get(c)) for c in cols]
        row += [_cell(_param(n, k)) for k in params]
        rows.append(row)
    if rows:
        out.table(["bus", "node", *[c.replace("_", " ") for c in cols], *params], rows)
    for p in parts:
        if p.code:
            err = p.error or {}
            out.line(f"bus {p.bus}: exit {p.code}: {err.get('message', 'failed')}")
        elif p.document is not None and not _nodes(p.document):
            out.line(f"bus {p.bus}: done")


def _param(node: dict[str, Any], key: str) -> Any:
    value = (node.get("params") or {}).get(key)
    if isinstance(value, dict) and "value" in value:
        return value["value"]
    return value


def _plans(parts: list[Part], out: Out) -> None:
    """Dry runs: each bus's sequence, as the command's own dry run numbers it."""
    for p in parts:
        doc = p.document
        if doc is None:
            out.line(f"bus {p.bus}: exit {p.code}: {(p.error or {}).get('message', 'failed')}")
            continue
        out.line(f"{p.bus} " + bus_line(str(doc.get("bus")), bool(doc.get("simulated"))))
        out.line("dry run: nothing is sent. The sequence would be:")
        for i, step in enumerate(doc.get("steps", []), 1):
            out.line(f"  {i}. {step.get('text')}")
