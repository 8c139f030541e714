"""export ros2-canopen: the files written and the joint -> node ID -> namespace table."""

from __future__ import annotations

from typing import Any

from tkcli.ops.export_ros2 import DOCS, TABLE_FILE, ExportResult
from tkcli.render.common import schema
from tkcli.render.output import Out


def document(result: ExportResult) -> dict[str, Any]:
    p = result.plan
    return {
        "schema": schema("export-ros2-canopen"),
        "robot": p.robot.name,
        "source": p.robot.source,
        "directory": str(p.directory),
        "documentation": DOCS,
        "buses": [{"bus": b.name, "interface": b.bus.interface, "channel": b.bus.channel,
                   "bitrate": b.bus.bitrate, "master_node_id": b.master_id,
                   "bus_yml": str(p.directory / b.path), "document": b.document}
                  for b in p.buses],
        "joints": [{"joint": r.joint, "bus": r.bus, "node_id": r.node_id, "model": r.model,
                    "namespace": r.namespace, "driver_node": r.driver_node,
                    "dcf": str(p.directory / r.dcf)} for r in p.rows],
        "table": str(p.directory / TABLE_FILE),
        "files": [str(f) for f in result.written],
        "warnings": list(p.warnings),
    }


def human(result: ExportResult, out: Out) -> None:
    p = result.plan
    out.line(f"robot {p.robot.name}: wrote {len(result.written)} file(s) into {p.directory} "
             f"(ros2_canopen, one bus configuration per bus)")
    for b in p.buses:
        out.line(f"  {b.path}: master node ID {b.master_id}, "
                 f"{sum(1 for r in p.rows if r.bus == b.name)} joint(s)")
    out.line(f"  {TABLE_FILE}: the table below")
    out.table(["joint", "bus", "node ID", "model", "namespace", "driver node", "DCF"],
              [[r.joint, r.bus, str(r.node_id), r.model, r.namespace, r.driver_node, r.dcf]
               for r in p.rows])
    for w in p.warnings:
        out.note(f"warning: {w}")
