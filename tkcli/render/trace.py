"""trace: one line per event (human), one JSON object per event (``tkcli.trace/1``), and
the statistics (``tkcli.trace-stats/1``)."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any, TextIO

from tkcli.device.model import format_bitrate
from tkcli.ops.trace import TracePlan, TraceResult
from tkcli.render.common import bus_line, fault_doc, schema
from tkcli.render.output import Out, plain_table
from tkcli.trace.events import Event, Fields, FrameRef
from tkcli.trace.objects import shown

EVENT_SCHEMA = schema("trace")
STATS_SCHEMA = schema("trace-stats")
_LINE = json.JSONEncoder(separators=(",", ":"))  # one, not one per event (json.dumps)


def frame_text(frame: FrameRef) -> str:
    """candump's compact form, as :class:`~tkcli.link.frames.CanFrame` writes it."""
    cob, data = frame
    ident = f"{cob:03X}" if cob <= 0x7FF else f"{cob:08X}"
    return f"{ident}#{data.hex().upper()}"


def _label(f: Fields) -> str:
    name, obj = f.get("name"), f.get("object")
    if name and obj:
        return f"{name} ({obj})"
    return str(obj or "")


def _sdo(e: Event) -> str:
    f = e.fields
    result = f["result"]
    action = f["action"]
    if action == "frame":
        return f"SDO {f.get('data_hex')}: {f.get('detail')}"
    text = f"{action} {_label(f)}"
    nodes = f.get("nodes")
    if isinstance(nodes, list):
        text += f" of nodes {_ranges([n for n in nodes if isinstance(n, int)])}"
    shown = f.get("value_text")
    if shown is not None:
        text += f" = {shown}"
        if f.get("unit") and not str(shown).endswith(str(f["unit"])):
            text += f" {f['unit']}"
    if f.get("segmented"):
        text += f" [segmented, {f.get('size')} bytes]"
    if result == "ok":
        text += ": ok"
    elif result == "abort":
        by = " (by the client)" if f.get("aborted_by") == "client" else ""
        text += f": abort {f['abort_code_hex']} {f['abort_text']}{by}"
    elif result == "invalid":
        text += f": invalid answer: {f.get('invalid') or f.get('detail')}"
    elif result == "no answer":
        text += f": no answer ({f.get('detail')})"
    else:
        text += f": {f.get('detail')}"
    if f.get("identity"):
        text += f" -- {f['identity']}"
    if f.get("note"):
        text += f" ({f['note']})"
    return text


def _ranges(nodes: list[int]) -> str:
    """``4-9,12``"""
    parts: list[tuple[int, int]] = []
    for n in sorted(nodes):
        if parts and parts[-1][1] == n - 1:
            parts[-1] = (parts[-1][0], n)
        else:
            parts.append((n, n))
    return ",".join(f"{a}-{b}" if b > a else str(a) for a, b in parts)


def _nmt(e: Event) -> str:
    f = e.fields
    target = "all nodes" if f["broadcast"] else f"node {e.node}" if e.node is not None \
        else f"node {f['target']} (not a node ID)"
    return f"NMT {f['command']} ({f['command_hex']}) -> {target}"


def _hb(e: Event) -> str:
    f = e.fields
    if f.get("guard_request"):
        return "node guarding request"
    if f["boot_up"]:
        return "boot-up"
    was = f" (was {f['previous']})" if f.get("previous") else ""
    return f"heartbeat: {f['nmt_state']}{was}"


def _emcy(e: Event) -> str:
    f = e.fields
    if f["reset"]:
        return "EMCY 0x0000 error reset (no error)"
    names = f["error_register_bits"]
    bits = (", ".join(map(str, names)) if isinstance(names, list) else "") or "none"
    reg = f"[error register {f['error_register_hex']}: {bits}]"
    cls = str(f["error_class"] or "the TK code itself")
    if f.get("error_name"):
        cls += f": {f['error_name']}"
    head = f"EMCY {f['error_code_hex']} ({cls})"
    if e.fault is not None:
        fl = e.fault
        name = fl.name if fl.known else "unknown fault"
        return f"{head}: TK fault {fl.hex} {name}; cause: {fl.cause}; " \
               f"recovery: {fl.recovery} {reg}"
    text = f"{head} {reg}, manufacturer field {f['manufacturer_hex']}"
    if f.get("note"):
        text += f" ({f['note']})"
    return text


def _sync(e: Event) -> str:
    c = e.fields["counter"]
    return "SYNC" if c is None else f"SYNC counter {c}"


def _time(e: Event) -> str:
    return f"TIME {e.fields['time']}"


def _pdo(e: Event) -> str:
    f = e.fields
    values = f.get("values")
    if not isinstance(values, list):
        data = " ".join(f"{b:02X}" for b in e.frames[0][1]) or "(no data)"
        why = f.get("problem") or "mapping unknown"
        return f"{f['pdo']} {data} ({why})"
    parts = []
    for v in values:  # a million of these in a long log: shown() inlined
        assert isinstance(v, dict)
        text = v["text"]
        if text is None:
            text = f"{v['value']} {v['unit']}" if v["unit"] else str(v["value"])
        parts.append(f"{v['name'] or v['object']} = {text}")
    return f"{f['pdo']} " + (", ".join(parts) if parts else "(nothing mapped)")


def _value_text(v: dict[str, Any]) -> str:
    return shown(v["value"], v["unit"], v["text"])


def _lss(e: Event) -> str:
    f = e.fields
    value = "" if f["value"] is None else f" {f['value']}"
    if f["from"] == "master" and f["cs"] == 0x04 and f["value"] in (0, 1):
        value = ": waiting" if f["value"] == 0 else ": configuration"
    news = f" -- {f['identity']}" if f.get("identity") else ""
    return f"LSS {f['from']}: {f['service']}{value}{news}"


def _error(e: Event) -> str:
    return "error frame"


def _raw(e: Event) -> str:
    f = e.fields
    tags = "".join(t for t, on in ((" (remote)", f.get("remote")),
                                   (" (extended ID)", f.get("extended"))) if on)
    return f"{frame_text(e.frames[0])}{tags}"


_TEXT: dict[str, Callable[[Event], str]] = {
    "sdo": _sdo, "nmt": _nmt, "hb": _hb, "emcy": _emcy, "sync": _sync, "time": _time,
    "pdo": _pdo, "lss": _lss, "error": _error, "raw": _raw}


def event_text(e: Event) -> str:
    return _TEXT[e.kind](e)


_WHO = [f"{'node ' + str(n):<8}" for n in range(128)]  # the column, made once
_KIND = {k: f"{k:<5}" for k in _TEXT}


def _who(e: Event) -> str:
    if e.node is not None:
        return _WHO[e.node] if 0 <= e.node < 128 else f"node {e.node}"
    return f"{'all' if e.kind == 'nmt' else '-':<8}"


def event_line(e: Event, frames: bool = False) -> str:
    line = f"{e.t:12.6f}  {_KIND[e.kind]} {_who(e)} {event_text(e)}"
    if frames:
        line += "\n" + "\n".join(f"{'':22}{frame_text(fr)}" for fr in e.frames)
    return line


def event_doc(e: Event, bus: str, simulated: bool) -> dict[str, Any]:
    cob = e.frames[0][0] if e.frames else None
    doc: dict[str, Any] = {"schema": EVENT_SCHEMA, "bus": bus, "simulated": simulated,
                           "t": round(e.t, 6), "kind": e.kind,
                           "node_id": e.node, "cob_id": cob,
                           "cob_id_hex": None if cob is None else f"0x{cob:03X}",
                           "text": event_text(e)}
    doc.update(e.fields)
    if e.kind == "pdo":
        doc["data_hex"] = e.frames[0][1].hex().upper()
        values = doc["values"]
        if isinstance(values, list):
            doc["values"] = [{**v, "text": _value_text(v)} for v in values]
    elif e.kind == "emcy":
        doc["fault"] = fault_doc(e.fault) if e.fault is not None else None
    doc["frames"] = [frame_text(fr) for fr in e.frames]
    return doc


class Sink:
    """Where the events go: lines or JSON lines, flushed per event only when live."""

    def __init__(self, plan: TracePlan, stream: TextIO, *, as_json: bool,
                 frames: bool) -> None:
        self.stream = stream
        self.as_json = as_json
        self.live = plan.source == "live"
        self.frames = frames
        self.bus = plan.bus
        self.simulated = plan.simulated

    def write(self, e: Event) -> None:
        if self.as_json:
            self.stream.write(_LINE.encode(event_doc(e, self.bus, self.simulated)) + "\n")
        else:
            self.stream.write(event_line(e, self.frames) + "\n")
        if self.live:
            self.stream.flush()

    def close(self) -> None:
        self.stream.flush()


def header(plan: TracePlan) -> str:
    if plan.source == "live":
        return bus_line(plan.bus, plan.simulated)
    assert plan.file is not None
    return f"file: {plan.bus} ({plan.file.format})"


def listening(plan: TracePlan) -> str:
    until = f" for {plan.filters.until:g} s" if plan.filters.until is not None else \
        "; Ctrl-C stops"
    return f"listening (nothing is sent){until}"


def summary(result: TraceResult) -> str:
    how = "interrupted" if result.interrupted else "done"
    dropped = f", {result.dropped} frame(s) DROPPED" if result.dropped else ""
    return (f"trace {how}: {result.frames} frame(s), {result.events} event(s), "
            f"{result.duration_s:.3f} s{dropped}")


# -- statistics ----------------------------------------------------------------------------


def _pct(value: float | None) -> float | None:
    return None if value is None else round(value, 3)


def stats_doc(result: TraceResult) -> dict[str, Any]:
    st = result.stats
    assert st is not None
    duration = result.duration_s
    rate = result.bitrate
    nodes = []
    for node in sorted(st.per_node, key=lambda n: -1 if n is None else n):
        kinds = st.per_node[node]
        nodes.append({"node_id": node,
                      "frames": sum(c.frames for c in kinds.values()),
                      "bytes": sum(c.bytes for c in kinds.values()),
                      "kinds": {k: {"frames": c.frames, "bytes": c.bytes}
                                for k, c in sorted(kinds.items())}})
    mean = 100.0 * st.bits / (rate * duration) if rate and duration > 0 else None
    load = [{"t": round(start, 6), "width_s": round(width, 6), "frames": b.frames,
             "bits": b.bits, "load_pct": _pct(pct)}
            for start, width, b, pct in st.load(rate, duration)]
    peak = max((x["load_pct"] for x in load if x["load_pct"] is not None), default=None)
    return {"schema": STATS_SCHEMA, "bus": result.bus, "simulated": result.simulated,
            "source": result.source, "bitrate": rate, "duration_s": round(duration, 6),
            "frames": st.frames, "bytes": st.octets, "bits": st.bits,
            "nodes": nodes,
            "kinds": {k: {"frames": c.frames, "bytes": c.bytes}
                      for k, c in sorted(st.per_kind.items())},
            "errors": dict(sorted(st.errors.items())),
            "interval_s": st.interval,
            "load_mean_pct": _pct(mean), "load_peak_pct": peak, "load": load}


def stats_human(result: TraceResult, out: Out) -> None:
    doc = stats_doc(result)
    rate = result.bitrate
    out.line(f"{result.bus}: {doc['frames']} frame(s), {doc['bytes']} byte(s), "
             f"{doc['bits']} bit(s) on the wire in {result.duration_s:.3f} s")
    rows = []
    # nodes in a row with the same counts (a scan's probes of free IDs) share one row
    groups: list[tuple[list[int | None], dict[str, Any]]] = []
    for n in doc["nodes"]:
        last = groups[-1] if groups else None
        if last is not None and n["node_id"] is not None and last[0][-1] is not None and \
                last[0][-1] == n["node_id"] - 1 and last[1] == n["kinds"]:
            last[0].append(n["node_id"])
        else:
            groups.append(([n["node_id"]], n["kinds"]))
    for ids, kinds in groups:
        if ids[0] is None:
            who = "bus"
        elif len(ids) == 1:
            who = str(ids[0])
        else:
            who = f"{ids[0]}-{ids[-1]} (each)"
        for kind, c in kinds.items():
            rows.append((who, kind, c["frames"], c["bytes"]))
    out.table(("node", "kind", "frames", "bytes"), rows)
    errors = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in doc["errors"].items())
    out.line(f"errors: {errors or 'none'}")
    if not rate:
        out.line("bus load: bitrate unknown (give -b RATE, e.g. tkcli -b 500k trace FILE "
                 "--stats)")
        return
    out.line(f"bus load at {format_bitrate(rate)}bit/s: mean {_num(doc['load_mean_pct'])} %, "
             f"peak {_num(doc['load_peak_pct'])} % ({doc['interval_s']:g} s buckets)")
    out.line(plain_table(("t (s)", "frames", "bits", "load %"),
                         [(f"{x['t']:.3f}", x["frames"], x["bits"], _num(x["load_pct"]))
                          for x in doc["load"]]))


def _num(v: float | None) -> str:
    return "?" if v is None else f"{v:.2f}"
