"""get: the bare value of one parameter (for ``$(tkcli get 3 kp)``), or name = value lines."""

from __future__ import annotations

from typing import Any

from tkcli.ops.get import GetResult
from tkcli.render.common import bus_line, head
from tkcli.render.node_fields import reading_doc
from tkcli.render.output import Out


def document(result: GetResult) -> dict[str, Any]:
    p = result.plan
    ident = p.identity
    doc = head("get", p.bus, p.simulated)
    doc.update(node_id=p.node_id, tk=ident.tk, serial=ident.serial, model=ident.model_name,
               raw=p.raw, params={r.param.name: reading_doc(r) for r in result.readings})
    return doc


def human(result: GetResult, out: Out) -> None:
    p = result.plan
    rs = result.readings
    if len(rs) == 1 and rs[0].ok:
        out.line(rs[0].bare(p.raw))
        return
    out.line(bus_line(p.bus, p.simulated))
    for r in rs:
        out.line(f"{r.param.name} = {r.shown(p.raw)}")
