"""status: one line per node (NMT, drive, mode, temperatures, fault)."""

from __future__ import annotations

from typing import Any

from tkcli.device import cia402
from tkcli.device.model import DeviceModel
from tkcli.ops.status import NodeStatus, StatusResult
from tkcli.render.common import bus_line, error_doc, fault_or_none, head, mode_fields
from tkcli.render.node_fields import drive_fields
from tkcli.render.output import Out


def node_doc(model: DeviceModel, s: NodeStatus) -> dict[str, Any]:
    ident = s.identity
    d: dict[str, Any] = {
        "node_id": s.node_id, "kind": s.kind, "tk": ident.tk and not ident.shared,
        "serial": None if ident.shared else ident.serial,
        "serials": sorted(set(ident.serials)),
        "model": None if ident.shared else ident.model_name,
        "nmt_state": s.nmt_state, "nmt_source": s.nmt_source,
        "heartbeat_ms": s.heartbeat_ms,
    }
    d.update(drive_fields(s.statusword))
    d.update(mode_fields(model, s.control_mode))
    d.update(winding_temp_c=s.winding_temp, housing_temp_c=s.housing_temp,
             fault=fault_or_none(model, s.last_fault), error=error_doc(s.error))
    return d


def document(result: StatusResult) -> dict[str, Any]:
    p = result.plan
    doc = head("status", p.bus, p.simulated)
    doc["nodes"] = [node_doc(p.model, s) for s in result.nodes]
    return doc


def _temp(v: float | None) -> str:
    return "?" if v is None else f"{v:.1f}"


def _row(model: DeviceModel, s: NodeStatus) -> list[str]:
    nmt = s.nmt_state or "?"
    if s.kind == "shared":
        serials = ", ".join(map(str, sorted(set(s.identity.serials))))
        return [str(s.node_id), nmt, f"DUPLICATE ID (serials {serials}): not read",
                "", "", "", ""]
    if s.kind == "foreign":
        return [str(s.node_id), nmt, f"not a TK actuator ({s.identity.describe()})",
                "", "", "", ""]
    if s.error is not None and s.statusword is None:
        drive = "no answer" + (" (no SDO in STOPPED)" if s.nmt_state == "stopped" else "")
    else:
        drive = cia402.NAMES.get(s.drive_state or "unknown", "?")
    mode = "?" if s.control_mode is None else \
        model.mode_names.get(s.control_mode, f"unknown ({s.control_mode})")
    if s.last_fault is None:
        fault = "?"
    elif s.last_fault == 0:
        fault = "fault bit set, code 0x0000" if s.faulted else "none"
    else:
        f = model.fault(s.last_fault)
        fault = f"{f.hex} {f.name if f.known else 'unknown'}" + (
            "" if s.faulted else " (last; not active)")
    return [str(s.node_id), nmt, drive, mode, _temp(s.winding_temp), _temp(s.housing_temp),
            fault]


def human(result: StatusResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    out.table(["node", "nmt", "drive", "mode", "winding °C", "housing °C", "fault"],
              [_row(p.model, s) for s in result.nodes])
