"""Commissioning stage 7, the record (DESIGN §12): ``records/<robot>-<UTC>.json`` (schema
``tkcli.commission/1``), a Markdown report of the same for people, and the frame trace of
the run in candump format (``.log``), written with python-can's own writer as the frames
pass the Link. A resumed run continues the same three files.
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tkcli import __version__
from tkcli.device.codec import real32
from tkcli.device.model import DeviceModel, format_bitrate, format_firmware
from tkcli.errors import UsageError
from tkcli.files import write_atomic

if TYPE_CHECKING:
    from tkcli.link import Frame, Link
    from tkcli.ops.commission import CommissionPlan, CommissionResult, StageOutcome

SCHEMA = "tkcli.commission/1"
MAX_BYTES = 4 * 1024 * 1024


# -- the files of a run ----------------------------------------------------------------------


def files_for(plan: CommissionPlan, stamp: str) -> dict[str, str]:
    """The record, report and trace paths: the resumed record's, or new ones."""
    if plan.resume is not None:
        return dict(plan.resume.files)
    d = plan.options.records_dir
    assert d is not None
    d = d.absolute()  # a later --resume may run from another directory
    base = d / f"{plan.robot.name}-{stamp}"
    n = 1
    while base.with_suffix(".json").exists() or base.with_suffix(".log").exists():
        n += 1
        base = d / f"{plan.robot.name}-{stamp}-{n}"
    out = {"record": str(base.with_suffix(".json")), "report": str(base.with_suffix(".md")),
           "configuration": str(base.with_suffix(".bus.yaml"))}
    if plan.options.trace:
        out["trace"] = str(base.with_suffix(".log"))
    return out


class Trace:
    """Every frame the Link sends and receives, appended to a candump log as it passes."""

    def __init__(self, path: Path) -> None:
        import can

        path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.CanutilsLogWriter(str(path), channel="can0", append=True)
        self._lock = threading.Lock()
        self.frames = 0

    def __call__(self, direction: str, frame: Frame) -> None:
        from tkcli.link.record import message

        msg = message(direction, frame, frame.timestamp)  # error and remote frames as such
        with self._lock:
            self._writer.on_message_received(msg)
            self.frames += 1

    def close(self) -> None:
        with self._lock:
            self._writer.stop()

    @classmethod
    @contextlib.contextmanager
    def attached(cls, link: Link, plan: CommissionPlan, res: CommissionResult) \
            -> Iterator[Trace | None]:
        """The trace of this run on ``link`` (none without a records directory)."""
        if plan.options.records_dir is None:
            yield None
            return
        from tkcli.ops.commission import utc_text

        res.files = files_for(plan, utc_text(res.started).replace("-", "").replace(":", ""))
        if "trace" not in res.files:
            yield None
            return
        try:
            trace = cls(Path(res.files["trace"]))
        except OSError as exc:
            raise UsageError(f"cannot write the trace {res.files['trace']}: {exc}",
                             hint="give --records a directory you can write") from None
        link.observers.append(trace)
        try:
            yield trace
        finally:
            with contextlib.suppress(ValueError):
                link.observers.remove(trace)
            trace.close()


def write_record(res: CommissionResult) -> dict[str, str]:
    """The JSON record and the Markdown report (atomically)."""
    doc = record_document(res)
    try:
        write_atomic(Path(res.files["record"]), json.dumps(doc, indent=1) + "\n")
        write_atomic(Path(res.files["report"]), markdown(doc))
        if res.read_back and "configuration" in res.files:
            write_atomic(Path(res.files["configuration"]), configuration(res))
    except OSError as exc:
        raise UsageError(f"cannot write the record {res.files['record']}: {exc}",
                         hint="give --records a directory you can write") from None
    return res.files


# -- the document ----------------------------------------------------------------------------


def _hex(v: int | None, width: int = 8) -> str | None:
    return None if v is None else f"0x{v:0{width}X}"


def stage_doc(s: StageOutcome) -> dict[str, Any]:
    return {"number": s.number, "name": s.name, "status": s.status, "summary": s.summary,
            "started_utc": s.started, "duration_s": s.duration_s, "attempt": s.attempt,
            "error": s.error}


def record_document(res: CommissionResult) -> dict[str, Any]:
    """The record, and ``commission --json``'s document: schema ``tkcli.commission/1``."""
    from tkcli.ops.commission import utc_text

    plan = res.plan
    robot = plan.robot
    model = _model()
    bus = robot.buses[plan.robot_bus]
    err = res.failure()
    doc: dict[str, Any] = {
        "schema": SCHEMA, "tool": "tkcli", "tool_version": __version__,
        "robot": {"name": robot.name, "file": robot.source, "description": robot.description},
        "bus": plan.bus, "simulated": plan.simulated,
        "bitrate": bus.bitrate, "bitrate_text": format_bitrate(bus.bitrate),
        "factory": {"node_id": robot.factory.node_id, "bitrate": robot.factory.bitrate,
                    "text": robot.factory.text()},
        "status": res.status, "mode": plan.mode,
        "started_utc": utc_text(res.started),
        "finished_utc": utc_text(res.finished) if res.finished else None,
        "duration_s": res.duration_s,
        "joints": [{**_joint_doc(model, j), "bus": robot.joint(j.name).bus}
                   for j in res.joints],
        "joints_left": list(res.left),
        "devices": [{**_device_doc(res, d.name), "bus": d.bus}
                    for d in robot.devices_on(plan.robot_bus)],
        "stages": [stage_doc(s) for s in res.stages],
        "warnings": list(res.warnings),
        "attempts": list(res.attempts),
        "files": {k: v for k, v in res.files.items()
                  if k != "configuration" or res.read_back or Path(v).exists()},
        "exit_code": 0 if err is None else err.exit_code,
        "error": None if err is None else err.as_dict(),
    }
    if doc["error"] is not None:
        doc["error"].pop("result", None)
    return doc


def _model() -> DeviceModel:
    from tkcli.device.model import load_model

    return load_model()


def _joint_doc(model: DeviceModel, j: Any) -> dict[str, Any]:
    c = j.config
    f = j.faults
    fault = None
    if f is not None and f.faulted:
        # common.json's fault form, as render.common.fault_doc gives it (ops cannot import
        # render: the record is written by the library)
        ft = model.fault(f.active_code)
        fault = {"code": ft.code, "hex": ft.hex, "name": ft.name, "known": ft.known,
                 "slug": ft.slug, "cause": ft.cause, "recovery": ft.recovery}
    gains = None if c is None else {k: real32(getattr(c, k))
                                    for k in ("kp", "kd", "theta_ref", "tau_sat")}
    return {
        "name": j.name, "node_id": j.node_id, "serial": j.serial, "model": j.model,
        "firmware_version": format_firmware(j.firmware) if j.firmware is not None else None,
        "firmware_hex": _hex(j.firmware),
        "status": j.status or "missing", "assigned_by": j.assigned,
        "bitrate": j.rate,
        "gains": gains,
        "control_mode": None if c is None else model.mode_names.get(c.control_mode,
                                                                    "unknown"),
        "control_mode_value": None if c is None else c.control_mode,
        "heartbeat_ms": None if c is None else c.heartbeat,
        "verified": c is not None,
        "faulted": None if f is None else f.faulted,
        "fault": fault,
        "fault_history": None if f is None or f.history is None else [
            f"0x{code:04X}" for code in f.history],
        "winding_temp_c": None if f is None else f.live.winding_temp,
        "housing_temp_c": None if f is None else f.live.housing_temp,
        "supply_voltage_v": None if f is None else f.live.supply_voltage,
    }


def _device_doc(res: CommissionResult, name: str) -> dict[str, Any]:
    d = next(x for x in res.plan.robot.devices if x.name == name)
    f = res.devices.get(name)
    ident = f.ident if f is not None else None
    return {"name": name, "node_id": d.node_id, "found": f is not None,
            "bitrate": f.rate if f is not None else None,
            "vendor_id_hex": _hex(ident.vendor_id) if ident else None,
            "product_code_hex": _hex(ident.product_code) if ident else None}


def configuration(res: CommissionResult) -> str:
    """The commissioned configuration as read back in stage 5: a bus file (§9) that
    ``tkcli diff`` compares and ``tkcli apply`` restores, each node pinned to its serial."""
    from tkcli.ops.profiles import BUS_FORMAT, VERSION, to_yaml

    model = _model()
    doc: dict[str, object] = {
        "format": BUS_FORMAT, "version": VERSION,
        "comment": f"robot {res.plan.robot.name} as commissioned "
                   f"{res.finished_utc_text()}, read back after a reset",
        "nodes": {n: c.bus_entry(model) for n, c in sorted(res.read_back.items())}}
    return to_yaml(doc)


def markdown(doc: dict[str, Any]) -> str:
    """The same record for people."""
    r = doc["robot"]
    lines = [f"# Commissioning record: {r['name']}", "",
             f"- status: **{doc['status']}** (exit code {doc['exit_code']})",
             f"- robot file: `{r['file']}`",
             f"- bus: {doc['bus']}" + (" (SIMULATED actuators)" if doc["simulated"] else ""),
             f"- robot bitrate: {doc['bitrate_text']}bit/s; factory: {doc['factory']['text']}",
             f"- started {doc['started_utc']}, finished {doc['finished_utc']} "
             f"({doc['duration_s']} s); tkcli {doc['tool_version']}", ""]
    if doc["error"]:
        lines += [f"**Error:** {doc['error']['message']}", ""]
    several = bool(doc.get("buses"))  # a robot on several buses: each joint's bus too
    lines += ["## Joints", "",
              "| joint | " + ("bus | " if several else "") + "node | serial | model | "
              "firmware | mode | kp | kd | theta_ref | tau_sat | heartbeat | fault | "
              "winding °C |",
              "|---|" + ("---|" if several else "") + "---|---|---|---|---|---|---|---|---|"
              "---|---|---|"]
    for j in doc["joints"]:
        g = j["gains"] or {}
        fault = "none" if j["faulted"] is False else (j["fault"] or {}).get("name", "?") \
            if j["faulted"] else "?"

        def v(x: Any) -> str:
            return "?" if x is None else f"{x:g}" if isinstance(x, float) else str(x)

        bus = f"{j.get('bus', '')} | " if several else ""
        lines.append(f"| {j['name']} | {bus}{j['node_id']} | {v(j['serial'])} | {j['model']} | "
                     f"{v(j['firmware_version'])} | {v(j['control_mode'])} | "
                     f"{v(g.get('kp'))} | {v(g.get('kd'))} | {v(g.get('theta_ref'))} | "
                     f"{v(g.get('tau_sat'))} | {v(j['heartbeat_ms'])} | {fault} | "
                     f"{v(j['winding_temp_c'])} |")
    if doc["joints_left"]:
        lines += ["", f"Still without an actuator: {', '.join(doc['joints_left'])}"]
    if doc["devices"]:
        lines += ["", "## Other devices", ""]
        lines += [f"- {d['name']}: node {d['node_id']}, "
                  + ("found" if d["found"] else "not found") for d in doc["devices"]]
    lines += ["", "## Stages", "", "| # | stage | status | time | summary |",
              "|---|---|---|---|---|"]
    for s in doc["stages"]:
        t = "" if s["duration_s"] is None else f"{s['duration_s']:.2f} s"
        summary = s["summary"].replace("|", "/")
        if s["error"]:
            summary += f" — {s['error']['message']}".replace("|", "/")
        lines.append(f"| {s['number']} | {s['name']} | {s['status']} | {t} | {summary} |")
    if doc["warnings"]:
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in doc["warnings"]]
    lines += ["", "## Runs", ""]
    lines += [f"- attempt {a['attempt']} ({a['mode']}"
              + (", resumed" if a["resumed"] else "") + f"): {a['started_utc']} to "
              f"{a['finished_utc']}, {a['status']}" for a in doc["attempts"]]
    files = doc["files"]
    if files.get("trace"):
        lines += ["", f"Frame trace (candump): `{files['trace']}`"]
    if files.get("configuration"):
        lines += [f"Configuration as read back (tkcli-bus, for `tkcli diff` and "
                  f"`tkcli apply`): `{files['configuration']}`"]
    return "\n".join(lines) + "\n"


# -- resuming --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PreviousRun:
    """What ``--resume RECORD`` takes from an earlier record."""

    path: str
    robot: str
    files: dict[str, str]
    serials: dict[int, str]  # serial -> joint name
    assigned: dict[str, str]  # joint name -> how its ID was assigned
    attempts: list[dict[str, Any]]
    stages: dict[int, Any] = field(default_factory=dict)  # number -> StageOutcome

    def stage(self, number: int) -> StageOutcome | None:
        got: StageOutcome | None = self.stages.get(number)
        return got


def load_record(path: str | Path) -> PreviousRun:
    """A record written by ``commission``; UsageError (exit 2) for anything else."""
    from tkcli.files import read_text
    from tkcli.ops.commission import StageOutcome

    p = Path(path)
    hint = "give the .json record that an earlier `tkcli commission` wrote (records/...)"
    if not p.exists():
        raise UsageError(f"{p}: no such record file", hint=hint)
    try:  # a regular file of a record's size (a FIFO or a device would block)
        text = read_text(p, limit=MAX_BYTES)
    except UsageError as exc:
        raise UsageError(exc.message, hint=hint) from None
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise UsageError(f"{p}: not a commissioning record ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise UsageError(f"{p}: not a commissioning record (schema {SCHEMA})")
    try:
        files = {k: str(v) for k, v in doc["files"].items()}
        files.setdefault("record", str(p))
        serials = {int(j["serial"]): str(j["name"]) for j in doc["joints"]
                   if j.get("serial") is not None and j.get("status") != "missing"}
        assigned = {str(j["name"]): str(j["assigned_by"]) for j in doc["joints"]
                    if j.get("assigned_by")}
        stages = {int(s["number"]): StageOutcome(int(s["number"]), str(s["status"]),
                                                 str(s.get("summary") or ""),
                                                 s.get("started_utc"), s.get("duration_s"),
                                                 s.get("error"), int(s.get("attempt", 1)))
                  for s in doc["stages"]}
        return PreviousRun(str(p), str(doc["robot"]["name"]), files, serials, assigned,
                           list(doc.get("attempts", [])), stages)
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{p}: not a usable commissioning record ({exc})") from None
