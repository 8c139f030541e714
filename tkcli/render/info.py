"""info: per node its identity and every parameter it was asked for."""

from __future__ import annotations

from typing import Any

from tkcli.ops.info import InfoResult, NodeInfo
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.node_fields import firmware_fields, reading_doc
from tkcli.render.output import Out


def _str(n: NodeInfo, name: str) -> str | None:
    r = n.reading(name)
    return r.value if r is not None and isinstance(r.value, str) else None


def node_doc(n: NodeInfo) -> dict[str, Any]:
    ident = n.identity
    d: dict[str, Any] = {**ident.as_dict(), "kind": n.kind}
    fw = n.reading("firmware_version")
    d.update(firmware_fields(fw.raw if fw is not None and n.kind == "tk" else None))
    d.update(device_name=_str(n, "device_name"), hardware_version=_str(n, "hardware_version"),
             software_version=_str(n, "software_version"),
             params={r.param.name: reading_doc(r) for r in n.readings},
             error=error_doc(n.error))
    return d


def document(result: InfoResult) -> dict[str, Any]:
    p = result.plan
    doc = head("info", p.bus, p.simulated)
    doc["nodes"] = [node_doc(n) for n in result.nodes]
    return doc


def _title(n: NodeInfo) -> str:
    ident = n.identity
    if n.kind == "shared":
        serials = ", ".join(map(str, sorted(set(ident.serials))))
        return f"node {n.node_id}: DUPLICATE ID, {max(ident.answers, 2)} devices " \
               f"(serials {serials}): not read, the answers would be ambiguous"
    if n.kind == "unidentified":
        return f"node {n.node_id}: not identified: {n.error.message if n.error else '?'}"
    if n.kind == "foreign":
        name = _str(n, "device_name")
        named = f"{name}, " if name else ""
        return f"node {n.node_id}: not a TK actuator ({named}{ident.describe()}), " \
               f"serial {ident.serial}; CiA 301 objects only"
    fw = n.reading("firmware_version")
    firmware = fw.bare() if fw is not None and fw.ok else "?"
    return f"node {n.node_id}: {ident.model_name or 'TK (unknown model)'}, " \
           f"serial {ident.serial}, firmware {firmware}"


def human(result: InfoResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    for n in result.nodes:
        out.line("")
        out.line(_title(n))
        if not n.readings:
            continue
        rows = [[r.param.name, r.shown(), r.param.object, r.param.access]
                for r in n.readings]
        out.table(["parameter", "value", "object", "access"], rows)
