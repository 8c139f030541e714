"""commission: the record as the JSON document (``tkcli.commission/1``) and for people."""

from __future__ import annotations

from typing import Any

from tkcli.ops.commission import CommissionResult
from tkcli.ops.commission_record import record_document
from tkcli.render.common import bus_line
from tkcli.render.output import Out

STATUS_WORDS = {"done": "done", "failed": "FAILED", "interrupted": "INTERRUPTED",
                "skipped": "skipped", "not_run": "-"}


def document(result: CommissionResult) -> dict[str, Any]:
    return record_document(result)


def human(result: CommissionResult, out: Out) -> None:
    doc = record_document(result)
    out.line(bus_line(doc["bus"], doc["simulated"]))
    out.line(f"commission {doc['robot']['name']} ({doc['mode']}): robot bitrate "
             f"{doc['bitrate_text']}bit/s, factory {doc['factory']['text']}")
    rows = []
    for s in doc["stages"]:
        t = "" if s["duration_s"] is None else f"{s['duration_s']:.2f} s"
        rows.append([str(s["number"]), s["name"], STATUS_WORDS.get(s["status"], s["status"]),
                     t, s["summary"]])
    out.table(["#", "stage", "status", "time", "summary"], rows)
    joints = []
    for j in doc["joints"]:
        g = j["gains"] or {}
        fault = "-" if j["faulted"] is None else "none" if not j["faulted"] else \
            (j["fault"] or {}).get("name", "?")
        joints.append([j["name"], str(j["node_id"]), _v(j["serial"]), j["model"],
                       _v(j["firmware_version"]), j["status"], _v(j["control_mode"]),
                       _v(g.get("kp")), _v(g.get("kd")), _v(j["heartbeat_ms"]), fault])
    out.table(["joint", "node", "serial", "model", "firmware", "where", "mode", "kp", "kd",
               "heartbeat", "fault"], joints)
    for w in doc["warnings"]:
        out.line(f"warning: {w}")
    if doc["joints_left"]:
        out.line(f"still without an actuator: {', '.join(doc['joints_left'])}")
    files = doc["files"]
    if files:
        out.line(f"record: {files.get('record')} (report {files.get('report')}"
                 + (f", trace {files['trace']}" if files.get("trace") else "") + ")")
    status = doc["status"]
    if status == "commissioned":
        out.line(f"robot {doc['robot']['name']} commissioned: every joint at its ID and "
                 f"{doc['bitrate_text']}bit/s, configured, saved and verified after a reset")
    elif status in ("assigning", "assigned"):
        nxt = "connect the next actuator and run the same command again" \
            if doc["joints_left"] else "run without --next to finish"
        out.line(f"step done: {nxt}")


def _v(x: Any) -> str:
    if x is None:
        return "-"
    return f"{x:g}" if isinstance(x, float) else str(x)
