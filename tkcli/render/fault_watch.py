"""faults --watch: one JSON line per event (schema tkcli.faults-watch/1) or one text line."""

from __future__ import annotations

from typing import Any

from tkcli.device import cia402
from tkcli.device.emcy import TK_FORM, error_class, error_register_bits
from tkcli.device.model import DeviceModel
from tkcli.ops.fault_watch import (
    ACTIVE,
    ANSWERING,
    EMCY,
    SILENT,
    WatchEvent,
    WatchPlan,
    WatchResult,
)
from tkcli.render.common import bus_line, fault_doc, fault_text, head, hex_or_none
from tkcli.render.faults import register_fields, state_fields


def event_doc(plan: WatchPlan, ev: WatchEvent) -> dict[str, Any]:
    model = plan.model
    d = head("faults-watch", plan.bus, plan.simulated)
    d.update(t=round(ev.t, 4), node_id=ev.node_id, event=ev.kind, faulted=ev.faulted,
             fault=fault_doc(model.fault(ev.code)) if ev.code else None,
             previous=ev.previous, previous_hex=hex_or_none(ev.previous))
    d.update(state_fields(ev.statusword))
    d.update(register_fields(ev.error_register))
    em = ev.emcy
    d["emcy"] = None if em is None else {
        "code": em.code, "hex": f"0x{em.code:04X}",
        "class": None if em.form == TK_FORM else error_class(em.code),
        "form": em.form, "manufacturer_hex": em.manufacturer.hex().upper(),
        "latency_ms": None if ev.latency_ms is None else round(ev.latency_ms, 2)}
    d["message"] = ev.message or None
    return d


def event_line(model: DeviceModel, ev: WatchEvent) -> str:
    head_ = f"{ev.t:8.3f} s  node {ev.node_id:<3}"
    state = cia402.NAMES.get(ev.drive_state or "", "")
    f = model.fault(ev.code)
    advice = f"cause: {f.cause}; recovery: {f.recovery}"
    if ev.kind == SILENT:
        return f"{head_} NO ANSWER: {ev.message}"
    if ev.kind == EMCY and ev.emcy is not None:
        em = ev.emcy
        if em.reset:
            return f"{head_} EMCY 0x0000 error reset (fault cleared)"
        bits = ", ".join(error_register_bits(em.error_register)) or "none"
        reg = f" [error register 0x{em.error_register:02X}: {bits}]"
        cls = f"EMCY 0x{em.code:04X} (" + ("the TK code itself" if em.form == TK_FORM
                                           else error_class(em.code)) + ")"
        if ev.code:
            return f"{head_} {cls}: {fault_text(model, ev.code)}{reg}; {advice}"
        return f"{head_} {cls}, no TK fault code{reg}"
    if ev.kind == ACTIVE:
        return f"{head_} active at start: {fault_text(model, ev.code)} ({state}); " \
               f"recovery: {f.recovery}"
    if ev.kind == ANSWERING:
        now = fault_text(model, ev.code) if ev.faulted else "no fault"
        return f"{head_} answers again: {now} ({state})"
    if not ev.faulted:
        return f"{head_} fault cleared ({state})"
    return f"{head_} fault now {fault_text(model, ev.code)} ({state}); {advice}"


def watching_line(plan: WatchPlan) -> str:
    ids = ", ".join(str(t.node_id) for t in plan.targets)
    until = f" for {plan.duration:g} s" if plan.duration else "; Ctrl-C stops"
    return f"watching node(s) {ids} for EMCY and fault changes{until}"


def header(plan: WatchPlan) -> list[str]:
    lines = [bus_line(plan.bus, plan.simulated), watching_line(plan)]
    lines += [f"node {s.node_id}: skipped: {s.reason}" for s in plan.skipped]
    return lines


def summary(result: WatchResult) -> str:
    how = "interrupted" if result.interrupted else "done"
    seen = "; no fault seen" if not result.faulted else \
        f"; fault(s) seen on node(s) {', '.join(map(str, sorted(result.faulted)))}"
    return (f"watch {how} after {result.elapsed_s:.1f} s: {result.counts[EMCY]} EMCY, "
            f"{result.counts['change']} fault change(s){seen}")
