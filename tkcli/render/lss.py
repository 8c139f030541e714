"""lss scan|assign|identify|store: documents (``tkcli.lss-<sub>/1``) and human forms."""

from __future__ import annotations

from typing import Any

from tkcli.device.model import DeviceModel
from tkcli.link.lss import UNCONFIGURED, LssAddress
from tkcli.ops.lss import AssignResult, ScanResult, SelectedResult, model_name
from tkcli.render.common import bus_line, error_doc, head
from tkcli.render.output import Out


def address_doc(model: DeviceModel, a: LssAddress) -> dict[str, Any]:
    return {"vendor_id": a.vendor_id, "vendor_id_hex": f"0x{a.vendor_id:08X}",
            "product_code": a.product_code, "product_code_hex": f"0x{a.product_code:08X}",
            "revision": a.revision, "revision_hex": f"0x{a.revision:08X}",
            "serial": a.serial, "model": model_name(model, a)}


def _node(value: int | None) -> int | None:
    return None if value is None or value == UNCONFIGURED else value


# -- scan ------------------------------------------------------------------------------------


class scan:
    @staticmethod
    def document(result: ScanResult) -> dict[str, Any]:
        p = result.plan
        doc = head("lss-scan", p.bus, p.simulated)
        doc.update(found=[address_doc(p.model, a) for a in result.found],
                   other_unconfigured=result.other_unconfigured,
                   configured_tk_products=[f"0x{c:08X}" for c in result.configured_tk],
                   requests=result.requests, timeout_s=round(p.timeout, 6),
                   error=error_doc(result.failure()))
        return doc

    @staticmethod
    def human(result: ScanResult, out: Out) -> None:
        p = result.plan
        out.line(bus_line(p.bus, p.simulated))
        if not result.found:
            return
        rows = [[a.serial, model_name(p.model, a) or "?", f"0x{a.product_code:08X}",
                 f"0x{a.revision:08X}"] for a in result.found]
        out.table(["serial", "model", "product", "revision"], rows)
        out.line(f"{len(result.found)} unconfigured TK actuator(s) (LSS fastscan, "
                 f"{result.requests} requests); next: tkcli lss assign SERIAL NODE_ID")


# -- assign ----------------------------------------------------------------------------------


class assign:
    @staticmethod
    def document(result: AssignResult) -> dict[str, Any]:
        p = result.plan
        doc = head("lss-assign", p.bus, p.simulated)
        doc.update(serial=p.address.serial, model=model_name(p.model, p.address),
                   address=address_doc(p.model, p.address), node_id=p.node_id,
                   previous_node_id=_node(result.old_id),
                   was_unconfigured=result.old_id == UNCONFIGURED if result.old_id is not None
                   else None,
                   selected=result.selected, configured=result.configured,
                   stored=result.stored, reset_sent=result.reset_sent,
                   pending=result.pending, boot_up_heard=result.boot_up_heard,
                   verified=result.verified, state=result.state_text(),
                   interrupted=result.interrupted, error=error_doc(result.failure()))
        return doc

    @staticmethod
    def human(result: AssignResult, out: Out) -> None:
        p = result.plan
        out.line(bus_line(p.bus, p.simulated))
        out.line(result.state_text() + (": verified" if result.verified else ""))


# -- store and identify ----------------------------------------------------------------------


class selected:
    @staticmethod
    def document(result: SelectedResult) -> dict[str, Any]:
        p = result.plan
        doc = head(p.command, p.bus, p.simulated)
        doc.update(serial=p.address.serial, model=model_name(p.model, p.address),
                   address=address_doc(p.model, p.address), selected=result.selected)
        if p.command == "lss-store":
            doc["stored"] = result.stored
        else:
            doc.update(read=address_doc(p.model, result.read) if result.read else None,
                       node_id=_node(result.node_id),
                       configured=None if result.node_id is None
                       else result.node_id != UNCONFIGURED)
        doc["error"] = error_doc(result.failure())
        return doc

    @staticmethod
    def human(result: SelectedResult, out: Out) -> None:
        p = result.plan
        out.line(bus_line(p.bus, p.simulated))
        serial = p.address.serial
        if p.command == "lss-store":
            if result.stored:
                out.line(f"serial {serial}: LSS configuration stored (node ID and bit timing "
                         "kept at power-up)")
            return
        if result.read is not None:
            nid = result.node_id
            where = "unconfigured (node ID 0xFF)" if nid == UNCONFIGURED else f"node ID {nid}"
            out.line(f"serial {serial}: {result.read.text()}; {where}")
