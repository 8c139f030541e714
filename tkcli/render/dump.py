"""dump: the bus file on stdout (or the file written), the nodes left out on stderr."""

from __future__ import annotations

from typing import Any

from tkcli.device.nodes import format_nodes
from tkcli.ops.dump import DumpResult
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def document(result: DumpResult) -> dict[str, Any]:
    p = result.plan
    models = result.models
    doc = head("dump", p.bus, p.simulated)
    doc.update(
        file=str(result.written) if result.written is not None else None,
        nodes=[{"node_id": c.node_id, "serial": c.serial, "model": models.get(c.node_id)}
               for c in result.configs],
        failed=[{"node_id": n, "error": error_doc(e)} for n, e in result.failed],
        skipped=[skip_doc(s) for s in p.skipped],
        document=result.document)
    if p.dcf_dir is not None:
        doc.update(format="dcf", directory=str(p.dcf_dir),
                   files=[str(f) for f in result.dcf_files])
    return doc


def human(result: DumpResult, out: Out) -> None:
    p = result.plan
    if p.dcf_dir is not None:
        out.line(bus_line(p.bus, p.simulated))
        ids = [c.node_id for c in result.configs]
        if result.dcf_files:
            out.line(f"wrote {len(result.dcf_files)} DCF(s) into {p.dcf_dir} for node(s) "
                     f"{format_nodes(ids)}:")
            for f in result.dcf_files:
                out.line(f"  {f.name}")
    elif result.written is None:
        # stdout is the bus file itself, so that `tkcli dump all > bus.yaml` works
        if result.configs:
            out.stream.write(result.text)
            out.stream.flush()
    else:
        out.line(bus_line(p.bus, p.simulated))
        ids = [c.node_id for c in result.configs]
        out.line(f"wrote {result.written}: {len(ids)} node(s) ({format_nodes(ids)})")
    for s in p.skipped:
        out.note(f"node {s.node_id}: skipped: {s.reason}")
    for n, e in result.failed:
        out.note(f"node {n}: not dumped: {e.message}")
