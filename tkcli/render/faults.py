"""faults NODES: the document (schema tkcli.faults/1) and the human report."""

from __future__ import annotations

from typing import Any

from tkcli.device import cia402
from tkcli.device.emcy import code_class, error_register_bits
from tkcli.device.model import DeviceModel
from tkcli.ops.faults import (
    OVER_TEMPERATURE,
    POSITION_LIMIT,
    VOLTAGE_FAULTS,
    FaultsResult,
    Live,
    NodeFaults,
)
from tkcli.render.common import bus_line, error_doc, fault_doc, fault_text, head, hex_or_none
from tkcli.render.output import Out
from tkcli.render.writes import skip_doc


def active_fault(model: DeviceModel, faulted: bool | None, code: int) -> dict[str, Any] | None:
    """``fault``: the active fault decoded (code 0 with the fault bit set is the unknown
    0x0000), or null when there is none."""
    return fault_doc(model.fault(code)) if faulted else None


def state_fields(statusword: int | None) -> dict[str, Any]:
    state = None if statusword is None else cia402.decode_state(statusword)
    return {"statusword": statusword, "statusword_hex": hex_or_none(statusword),
            "drive_state": state,
            "drive_state_name": None if state is None else cia402.NAMES.get(state, state)}


def live_fields(live: Live) -> dict[str, Any]:
    return {"winding_temp_c": live.winding_temp, "housing_temp_c": live.housing_temp,
            "supply_voltage_v": live.supply_voltage, "position_rad": live.position}


def register_fields(value: int | None) -> dict[str, Any]:
    return {"error_register": value, "error_register_hex": hex_or_none(value, 2),
            "error_register_bits": None if value is None else error_register_bits(value)}


def node_doc(model: DeviceModel, nf: NodeFaults) -> dict[str, Any]:
    """One node of the faults document (also the ``before`` of a fault reset)."""
    read = nf.error is None
    d: dict[str, Any] = {"node_id": nf.node_id, "serial": nf.serial, "model": nf.model,
                         "faulted": nf.faulted if read else None,
                         "fault": active_fault(model, nf.faulted, nf.active_code)}
    d.update(state_fields(nf.statusword))
    d.update(last_fault=nf.last_fault, last_fault_hex=hex_or_none(nf.last_fault),
             error_code=nf.error_code, error_code_hex=hex_or_none(nf.error_code),
             error_code_class=code_class(model, nf.error_code))
    d.update(register_fields(nf.error_register))
    d.update(live_fields(nf.live))
    d["history"] = None if nf.history is None else [fault_doc(model.fault(c))
                                                    for c in nf.history]
    d["history_note"] = nf.history_note
    d["error"] = error_doc(nf.error)
    return d


def document(result: FaultsResult) -> dict[str, Any]:
    p = result.plan
    doc = head("faults", p.bus, p.simulated)
    doc["nodes"] = [node_doc(p.model, nf) for nf in result.nodes]
    doc["skipped"] = [skip_doc(s) for s in p.skipped]
    return doc


def beside(model: DeviceModel, live: Live, code: int) -> str | None:
    """The measured values that explain ``code``: temperatures, supply voltage, position."""
    if code == OVER_TEMPERATURE:
        parts = []
        if live.winding_temp is not None:
            parts.append(f"winding {live.winding_temp:.1f} °C")
        if live.housing_temp is not None:
            parts.append(f"housing {live.housing_temp:.1f} °C")
        lim = model.limits["over_temperature_c"]
        return ", ".join(parts) + f" (limit {lim:g} °C)" if parts else None
    if code in VOLTAGE_FAULTS:
        if live.supply_voltage is None:
            return "supply voltage: not readable (no 0x2032 on this firmware)"
        lo, hi = model.limits["under_voltage_v"], model.limits["over_voltage_v"]
        return f"supply {live.supply_voltage:.1f} V (allowed {lo:g}-{hi:g} V)"
    if code == POSITION_LIMIT and live.position is not None:
        return f"position {live.position:.3f} rad (limit ±π rad)"
    return None


def error_code_text(model: DeviceModel, nf: NodeFaults) -> str | None:
    """0x603F as a CiA 301 master reads it: the standard code and its class, or the note
    that the device put the TK code itself there."""
    code = nf.error_code
    if not code:
        return None
    if code in model.faults:
        return f"0x{code:04X} (the TK code itself, not a CiA 301/402 code)"
    f = model.fault_of_code(code)
    name = f": {f.emcy_name}" if f.known else ""
    return f"0x{code:04X} {code_class(model, code)}{name}"


def history_text(model: DeviceModel, nf: NodeFaults) -> str:
    if nf.history is None:
        return f"{nf.history_note or 'not available'}; 0x2040 alone shown"
    if not nf.history:
        return "empty"
    return ", ".join(fault_text(model, c) for c in nf.history)


def node_lines(model: DeviceModel, nf: NodeFaults) -> list[str]:
    n = nf.node_id
    if nf.error is not None:
        return [f"node {n}: NOT READ: {nf.error.message}"]
    state = cia402.NAMES.get(nf.drive_state or "unknown", "?")
    sw = "?" if nf.statusword is None else f"0x{nf.statusword:04X}"
    lines = []
    if nf.faulted:
        f = model.fault(nf.active_code)
        lines += [f"node {n}: FAULT {fault_text(model, f.code)} ({state}, statusword {sw})",
                  f"  cause:    {f.cause}", f"  recovery: {f.recovery}"]
        extra = beside(model, nf.live, f.code)
        if extra:
            lines.append(f"  now:      {extra}")
        standard = error_code_text(model, nf)
        if standard:
            lines.append(f"  0x603F:   {standard}")
    else:
        lines.append(f"node {n}: ok, no active fault ({state}, statusword {sw})")
        if nf.stale_code:
            lines.append(f"  0x2040 still reads {fault_text(model, nf.stale_code)} (not "
                         "active: the statusword shows no fault)")
    label = "history (0x1003, newest first):" if nf.history else "history:"
    lines.append(f"  {label} {history_text(model, nf)}")
    if nf.history and nf.history_note:
        lines.append(f"  ({nf.history_note})")
    return lines


def human(result: FaultsResult, out: Out) -> None:
    p = result.plan
    out.line(bus_line(p.bus, p.simulated))
    for nf in result.nodes:
        for line in node_lines(p.model, nf):
            out.line(line)
    for s in p.skipped:
        out.line(f"node {s.node_id}: skipped: {s.reason}")
