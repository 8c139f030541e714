"""scan: one entry per node found; a table with the model, serial, firmware, mode, fault."""

from __future__ import annotations

from typing import Any

from tkcli.device.model import DeviceModel, format_bitrate, format_firmware
from tkcli.device.nodes import format_nodes
from tkcli.ops.identity import Identity
from tkcli.ops.scan import ScanNode, ScanResult
from tkcli.render.common import bus_line, error_doc, fault_or_none, fault_text, head, mode_fields
from tkcli.render.node_fields import drive_fields, firmware_fields
from tkcli.render.output import Out


def _int(v: object) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def node_doc(model: DeviceModel, n: ScanNode) -> dict[str, Any]:
    ident = n.identity or Identity(n.node_id)
    if n.shared:
        # what one of the devices said is no identity of the ID: only the serials count
        ident = Identity(n.node_id, serials=ident.serials, answers=ident.answers)
    d: dict[str, Any] = ident.as_dict()
    tk = n.kind == "tk"
    name = n.value("device_name")
    d.update(kind=n.kind, shared=n.shared, serials=n.serials, heard=list(n.heard),
             answers=n.answers, nmt_state=n.nmt_state,
             device_name=name if isinstance(name, str) else None)
    d.update(firmware_fields(n.raw("firmware_version") if tk else None))
    d.update(mode_fields(model, _int(n.raw("control_mode")) if tk else None))
    d["fault"] = fault_or_none(model, _int(n.raw("last_fault"))) if tk else None
    d.update(drive_fields(n.raw("statusword") if tk else None))
    d["error"] = error_doc(n.error)
    if n.bitrate is not None:
        d["bitrate"] = n.bitrate
    return d


def document(result: ScanResult) -> dict[str, Any]:
    p = result.plan
    model = p.model
    doc = head("scan", p.bus, p.simulated)
    doc.update(probed=len(p.ids), duration_s=round(result.duration_s, 4),
               nodes=[node_doc(model, n) for n in result.nodes],
               heard_only=[{"node_id": n.node_id, "heard": list(n.heard),
                            "nmt_state": n.nmt_state} for n in result.heard_only],
               error_frames=result.error_frames,
               firmware_versions=result.firmware_versions,
               bus_time=result.bus.as_dict() if result.bus is not None else None)
    if result.autobaud is not None:
        doc["autobaud"] = result.autobaud
        doc["bitrates"] = [{"bitrate": rate, "nodes": ids,
                            "bus_time": bus.as_dict() if bus is not None else None}
                           for rate, ids, bus in result.per_rate]
    if p.expect_firmware is not None:
        outside = result.firmware_outside
        doc["expect_firmware"] = {"spec": str(p.expect_firmware),
                                  "outside": [n.node_id for n in outside],
                                  "ok": not outside}
    if p.expect is not None:
        doc["expect"] = {"expected": list(p.expect), "missing": result.missing,
                         "unexpected": result.unexpected,
                         "ok": not result.missing and not result.unexpected}
    return doc


def _row(model: DeviceModel, n: ScanNode, rates: bool = False) -> list[object]:
    ident = n.identity
    kind = n.kind
    serial = ",".join(map(str, n.serials))
    firmware = mode = fault = ""
    notes: list[str] = []
    if kind == "tk":
        assert ident is not None
        device = ident.model_name or "TK (unknown model)"
        firmware = firmware_fields(n.raw("firmware_version"))["firmware_version"] or "?"
        mode = mode_fields(model, _int(n.raw("control_mode")))["control_mode"] or "?"
        lf = _int(n.raw("last_fault"))
        fault = "?" if lf is None else "none" if lf == 0 else fault_text(model, lf)
        if drive_fields(n.raw("statusword"))["faulted"]:
            notes.append("FAULT active")
    elif kind == "foreign":
        assert ident is not None
        device = "not TK"
        name = n.value("device_name")
        named = f"{name}, " if isinstance(name, str) and name else ""
        notes.append(f"CiA 301 device (not TK): {named}{ident.describe()}")
    elif kind == "shared":
        device = "?"
        count = max(n.answers, len(n.serials))
        listed = f" (serials {', '.join(map(str, n.serials))})" if len(n.serials) > 1 else ""
        notes.append(f"DUPLICATE ID: {count} devices{listed}")
    else:
        device = "?"
        if "sdo" not in n.heard:
            notes.append("no SDO answer (" + "/".join(n.heard) + " only"
                         + ("; STOPPED" if n.nmt_state == "stopped" else "") + ")")
    if n.error is not None and "sdo" in n.heard:
        notes.append(n.error.message)
    row: list[object] = [n.node_id, device, serial, firmware, mode, fault, "; ".join(notes)]
    if rates:
        row.insert(1, format_bitrate(n.bitrate))
    return row


def human(result: ScanResult, out: Out) -> None:
    p = result.plan
    model = p.model
    out.line(bus_line(p.bus, p.simulated))
    rates = result.autobaud is not None
    if result.nodes:
        headers = ["node", "device", "serial", "firmware", "mode", "fault", "notes"]
        if rates:
            headers.insert(1, "bitrate")
        out.table(headers, [_row(model, n, rates) for n in result.nodes])
    tk = sum(1 for n in result.nodes if n.kind == "tk")
    bus = f"; {result.bus.text()}" if result.bus is not None else ""
    if len(result.per_rate) > 1:
        bus = "; " + "; ".join(f"{format_bitrate(rate)}: {format_nodes(ids) or 'none'}"
                               + (f", {t.text()}" if t is not None else "")
                               for rate, ids, t in result.per_rate)
    out.line(f"{len(result.nodes)} node(s) found ({tk} TK actuator(s)) in "
             f"{format_nodes(list(p.ids))}, {result.duration_s * 1000:.0f} ms{bus}")
    if result.heard_only:
        out.line(f"heard only (no answer to two SDO probes; not counted): node(s) "
                 f"{format_nodes([n.node_id for n in result.heard_only])} ("
                 + ", ".join(sorted({h for n in result.heard_only for h in n.heard})) + ")")
    versions = result.firmware_versions
    if len(versions) > 1:
        out.note("warning: firmware versions differ on this bus: " + "; ".join(
            f"{v} on node(s) {format_nodes(ids)}" for v, ids in versions.items()))
    for n in result.firmware_outside:
        out.note(f"node {n.node_id}: firmware {format_firmware(n.firmware or 0)} is outside "
                 f"--expect-firmware {p.expect_firmware}")
