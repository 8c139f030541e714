"""commission: the record as the JSON document (``tkcli.commission/1``) and for people."""

from __future__ import annotations

from typing import Any

from tkcli.ops.commission import CommissionResult
from tkcli.ops.commission_buses import BusesResult, record_document_buses
from tkcli.ops.commission_record import record_document
from tkcli.render.common import bus_line
from tkcli.render.output import Out

STATUS_WORDS = {"done": "done", "failed": "FAILED", "interrupted": "INTERRUPTED",
                "skipped": "skipped", "not_run": "-"}


def document(result: CommissionResult | BusesResult) -> dict[str, Any]:
    if isinstance(result, BusesResult):
        return record_document_buses(result)
    return record_document(result)


def _stage_rows(stages: list[dict[str, Any]]) -> list[list[str]]:
    rows = []
    for s in stages:
        t = "" if s["duration_s"] is None else f"{s['duration_s']:.2f} s"
        rows.append([str(s["number"]), s["name"], STATUS_WORDS.get(s["status"], s["status"]),
                     t, s["summary"]])
    return rows


def human(result: CommissionResult | BusesResult, out: Out) -> None:
    doc = document(result)
    buses = doc.get("buses")
    if buses:
        # the report per bus: its bus, its stages; then the robot's joints and record
        out.line(f"commission {doc['robot']['name']} ({doc['mode']}) on {len(buses)} buses, "
                 f"factory {doc['factory']['text']}")
        for b in buses:
            out.line("")
            out.line(f"bus {b['name']}: " + bus_line(b["bus"], b["simulated"])[5:]
                     + f"; robot bitrate {b['bitrate_text']}bit/s: {b['status']}")
            out.table(["#", "stage", "status", "time", "summary"], _stage_rows(b["stages"]))
        record = next((s for s in doc["stages"] if s["number"] == 7), None)
        if record is not None:
            out.line(f"stage 7 (record): {STATUS_WORDS.get(record['status'], record['status'])}"
                     f" {record['summary']}")
    else:
        out.line(bus_line(doc["bus"], doc["simulated"]))
        out.line(f"commission {doc['robot']['name']} ({doc['mode']}): robot bitrate "
                 f"{doc['bitrate_text']}bit/s, factory {doc['factory']['text']}")
        out.table(["#", "stage", "status", "time", "summary"], _stage_rows(doc["stages"]))
    joints = []
    for j in doc["joints"]:
        g = j["gains"] or {}
        fault = "-" if j["faulted"] is None else "none" if not j["faulted"] else \
            (j["fault"] or {}).get("name", "?")
        joints.append([j["name"], *([j.get("bus", "")] if buses else []), str(j["node_id"]),
                       _v(j["serial"]), j["model"],
                       _v(j["firmware_version"]), j["status"], _v(j["control_mode"]),
                       _v(g.get("kp")), _v(g.get("kd")), _v(j["heartbeat_ms"]), fault])
    out.table(["joint", *(["bus"] if buses else []), "node", "serial", "model", "firmware",
               "where", "mode", "kp", "kd", "heartbeat", "fault"], joints)
    for w in doc["warnings"]:
        out.line(f"warning: {w}")
    if doc["joints_left"]:
        out.line(f"still without an actuator: {', '.join(doc['joints_left'])}")
    files = doc["files"]
    if files:
        traces = [v for k, v in files.items() if k == "trace" or k.startswith("trace.")]
        out.line(f"record: {files.get('record')} (report {files.get('report')}"
                 + (f", trace {', '.join(traces)}" if traces else "") + ")")
    status = doc["status"]
    if status == "commissioned":
        rate = doc["bitrate_text"] if buses else f"{doc['bitrate_text']}bit/s"
        out.line(f"robot {doc['robot']['name']} commissioned: every joint at its ID and "
                 f"{rate}, configured, saved and verified after a reset")
    elif status in ("assigning", "assigned"):
        nxt = "connect the next actuator and run the same command again" \
            if doc["joints_left"] else "run without --next to finish"
        out.line(f"step done: {nxt}")


def _v(x: Any) -> str:
    if x is None:
        return "-"
    return f"{x:g}" if isinstance(x, float) else str(x)
