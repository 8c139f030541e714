"""commission of a robot whose joints are on several buses (DESIGN §12, §15).

Each bus is commissioned by the one-bus job (:mod:`tkcli.ops.commission`, stages 1-6) on a
Link of its own; the buses are independent (each its own factory batch, IDs, bitrate), so
they run in parallel, a thread per bus, except when stage 2 asks a person for each
actuator (a terminal): then one bus after the other, so that one question is asked at a
time. Stage 7 is this module's: ONE record for the whole robot (``tkcli.commission/1``:
every joint with its ``bus``, the stages merged, and per bus in ``buses`` its own stages,
status and trace), ONE Markdown report with a section per bus, and a candump trace per
bus (``<record>.<bus>.log``: a trace is one bus's frames). ``--resume RECORD`` continues
each bus after its own last finished stage.

The exit code (§6, §15), as ``--bus a,b`` gives it for other commands: 130 when
interrupted; every bus failing with one code: that code; only a fault (8) or a mismatch (9)
beside successes: 8 (else 9); else, some buses failed: 7, naming each failed bus and its
error.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tkcli.device.model import format_bitrate
from tkcli.errors import Interrupted, PartialFailure, TkError, UsageError
from tkcli.link import Link
from tkcli.ops import commission as one
from tkcli.ops import job, resets
from tkcli.ops.commission import (
    DONE,
    FAILED,
    INTERRUPTED,
    NAMES,
    NOT_RUN,
    SKIPPED,
    CommissionPlan,
    CommissionResult,
    Options,
    StageOutcome,
    utc_now,
    utc_text,
)
from tkcli.ops.commission_record import (
    SCHEMA,
    PreviousRun,
    Trace,
    configuration,
    markdown,
    record_document,
    stage_doc,
)
from tkcli.ops.robot import Robot


@dataclass(frozen=True)
class BusesPlan:
    robot: Robot
    options: Options  # the caller's (records_dir here; the buses' plans have none)
    plans: dict[str, CommissionPlan]  # bus -> its one-bus plan
    resume: BusesRecord | None = None

    @property
    def buses(self) -> list[str]:
        return list(self.plans)

    @property
    def bus(self) -> str:
        return "; ".join(f"{b}: {p.bus}" for b, p in self.plans.items())

    @property
    def simulated(self) -> bool:
        return all(p.simulated for p in self.plans.values())

    @property
    def parallel(self) -> bool:
        """A person asked for each actuator: one bus at a time."""
        return not self.options.interactive

    @property
    def mode(self) -> str:
        return next(iter(self.plans.values())).mode

    @property
    def steps(self) -> tuple[job.Step, ...]:
        out: list[job.Step] = []
        for bus, p in self.plans.items():
            out.append(job.Step(None, job.NOTE, f"bus {bus} ({p.bus}):"))
            out += p.steps
        return tuple(out)


@dataclass(frozen=True)
class BusesRecord:
    """An earlier several-bus record: its files and, per bus, what a one-bus run resumes."""

    path: str
    files: dict[str, str]
    attempts: list[dict[str, Any]]
    buses: dict[str, PreviousRun]


def plan(links: Mapping[str, Link], robot: Robot, options: Options, *,
         resume: BusesRecord | None = None) -> BusesPlan:
    """Per bus with joints, the one-bus plan on that bus's Link (checks only, no frame)."""
    buses = [b for b in robot.buses if robot.joints_on(b)]
    missing = [b for b in buses if b not in links]
    if missing:
        raise UsageError(f"no bus opened for {', '.join(missing)}")
    inner = dataclasses.replace(options, records_dir=None, trace=False)
    plans = {}
    for b in buses:
        previous = resume.buses.get(b) if resume is not None else None
        plans[b] = one.plan(links[b], robot, inner, resume=previous, bus=b)
    return BusesPlan(robot, options, plans, resume)


def dry_run(links: Mapping[str, Link], plan: BusesPlan, ctx: job.JobContext) -> BusesPlan:
    """Every bus's dry run (stage 1 run, it only reads), one bus after the other."""
    plans = {b: one.dry_run(links[b], p, _on_bus(ctx, b)) for b, p in plan.plans.items()}
    return dataclasses.replace(plan, plans=plans)


@dataclass
class BusesResult:
    plan: BusesPlan
    started: datetime.datetime
    results: dict[str, CommissionResult] = field(default_factory=dict)
    record_stage: StageOutcome | None = None
    files: dict[str, str] = field(default_factory=dict)
    attempts: list[dict[str, Any]] = field(default_factory=list)
    finished: datetime.datetime | None = None
    duration_s: float = 0.0
    errors: dict[str, TkError] = field(default_factory=dict)  # a bus whose run raised

    @property
    def command(self) -> str:
        return "commission"

    @property
    def interrupted(self) -> bool:
        return any(r.interrupted for r in self.results.values())

    @property
    def status(self) -> str:
        if self.interrupted:
            return "interrupted"
        if self.failure() is not None:
            return "failed"
        if self.plan.options.next_:
            return "assigning" if any(r.left for r in self.results.values()) else "assigned"
        return "commissioned"

    def bus_failures(self) -> dict[str, TkError]:
        out = dict(self.errors)
        for bus, r in self.results.items():
            err = r.failure()
            if err is not None:
                out[bus] = err
        return out

    def failure(self) -> TkError | None:
        if self.interrupted:
            account = "; ".join(f"bus {b}: {_account(r)}" for b, r in self.results.items())
            return Interrupted(f"commission interrupted; {account}",
                               hint="`tkcli commission ROBOT --resume RECORD` continues each "
                                    "bus after its last finished stage")
        failed = self.bus_failures()
        record = self.record_stage.failure if self.record_stage is not None else None
        if not failed:
            return record if record is None else \
                type(record)(f"stage 7 (record): {record.message}", hint=record.hint)
        text = "; ".join(f"bus {b}: {e.message}" for b, e in failed.items())
        if record is not None:
            text += f"; stage 7 (record): {record.message}"
        first = next(iter(failed.values()))
        codes = {e.exit_code for e in failed.values()}
        if len(failed) >= len(self.plan.plans) and len(codes) == 1:
            return type(first)(text, hint=first.hint, node=first.node)
        if codes <= {8, 9}:  # a fault or a mismatch is all there is (as cli.fanout.worst)
            worst = next(e for e in failed.values() if e.exit_code == min(codes))
            return type(worst)(text, hint=worst.hint, node=worst.node)
        ok = [b for b in self.plan.plans if b not in failed]
        return PartialFailure(text + (f"; bus(es) {', '.join(ok)} done" if ok else ""),
                              node=first.node,
                              hint="fix what the failed bus(es) report, then `tkcli "
                                   "commission ROBOT --resume RECORD`")


def _account(r: CommissionResult) -> str:
    return ", ".join(f"stage {s.number} ({s.name}) {s.status}" for s in r.stages
                     if s.status != NOT_RUN) or "nothing done"


def _on_bus(ctx: job.JobContext, bus: str, stop: threading.Event | None = None) \
        -> job.JobContext:
    """The context for one bus's run: its events say which bus they are about."""
    def events(event: job.Event) -> None:
        ctx.events(dataclasses.replace(event, text=f"bus {bus}: {event.text}",
                                       data={**event.data, "bus": bus}))

    return dataclasses.replace(ctx, events=events, stop=stop if stop is not None else ctx.stop)


def run(links: Mapping[str, Link], plan: BusesPlan, ctx: job.JobContext) -> BusesResult:
    res = BusesResult(plan, utc_now())
    if plan.resume is not None:
        res.attempts = list(plan.resume.attempts)
    t0 = ctx.clock.now()
    with resets.stop_on_sigint(ctx) as stop, _traces(links, plan, res):
        if plan.parallel and len(plan.plans) > 1:
            threads = [threading.Thread(target=_run_bus, name=f"commission-{b}",
                                        args=(links[b], b, p, ctx, stop, res), daemon=True)
                       for b, p in plan.plans.items()]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
        else:
            for b, p in plan.plans.items():
                _run_bus(links[b], b, p, ctx, stop, res)
                if stop.is_set():
                    break
        res.finished = utc_now()
        res.duration_s = round(ctx.clock.now() - t0, 3)
    if plan.options.records_dir is not None:
        started = utc_text(utc_now())
        t1 = ctx.clock.now()
        ctx.tell("progress", "stage 7 (record)", None, phase="record", stage=7)
        try:
            write_record(res)
            res.record_stage = StageOutcome(7, DONE, f"{res.files['record']} (+ report, "
                                                     f"{len(plan.plans)} trace(s))", started,
                                            round(ctx.clock.now() - t1, 3), None,
                                            _attempt_number(plan))
        except TkError as exc:
            res.record_stage = StageOutcome(7, FAILED, "", started,
                                            round(ctx.clock.now() - t1, 3), exc.as_dict(),
                                            _attempt_number(plan), exc)
        write_record(res, quiet=True)  # the record now says that stage 7 was done
    return res


def _run_bus(link: Link, bus: str, p: CommissionPlan, ctx: job.JobContext,
             stop: threading.Event, res: BusesResult) -> None:
    try:
        res.results[bus] = one.run(link, p, _on_bus(ctx, bus, stop))
    except TkError as exc:  # a bus that could not be worked at all; the others go on
        res.errors[bus] = exc


def _attempt_number(plan: BusesPlan) -> int:
    return 1 + (len(plan.resume.attempts) if plan.resume is not None else 0)


# -- the files -------------------------------------------------------------------------------


def files_for(plan: BusesPlan, stamp: str) -> dict[str, str]:
    if plan.resume is not None:
        return dict(plan.resume.files)
    d = plan.options.records_dir
    assert d is not None
    d = d.absolute()
    base = d / f"{plan.robot.name}-{stamp}"
    n = 1
    while base.with_suffix(".json").exists():
        n += 1
        base = d / f"{plan.robot.name}-{stamp}-{n}"
    out = {"record": str(base.with_suffix(".json")), "report": str(base.with_suffix(".md"))}
    # the configuration read back: a bus file per bus (a bus file is one bus's nodes)
    out.update({f"configuration.{b}": str(base.with_suffix(f".{b}.bus.yaml"))
                for b in plan.plans})
    if plan.options.trace:
        out.update({f"trace.{b}": str(base.with_suffix(f".{b}.log")) for b in plan.plans})
    return out


@contextlib.contextmanager
def _traces(links: Mapping[str, Link], plan: BusesPlan, res: BusesResult) -> Iterator[None]:
    """A candump trace per bus, as the one-bus run keeps one (none without --records)."""
    if plan.options.records_dir is None:
        yield
        return
    res.files = files_for(plan, utc_text(res.started).replace("-", "").replace(":", ""))
    attached: list[tuple[Link, Trace]] = []
    try:
        for b in plan.plans:
            path = res.files.get(f"trace.{b}")
            if path is None:
                continue
            try:
                trace = Trace(Path(path))
            except OSError as exc:
                raise UsageError(f"cannot write the trace {path}: {exc}",
                                 hint="give --records a directory you can write") from None
            links[b].observers.append(trace)
            attached.append((links[b], trace))
        yield
    finally:
        for link, trace in attached:
            with contextlib.suppress(ValueError):
                link.observers.remove(trace)
            trace.close()


def write_record(res: BusesResult, *, quiet: bool = False) -> dict[str, str]:
    from tkcli.files import write_atomic

    doc = record_document_buses(res)
    try:
        write_atomic(Path(res.files["record"]), json.dumps(doc, indent=1) + "\n")
        write_atomic(Path(res.files["report"]), markdown_buses(doc))
        for b, r in res.results.items():
            path = res.files.get(f"configuration.{b}")
            if r.read_back and path is not None:
                write_atomic(Path(path), configuration(r))
    except OSError as exc:
        if quiet:
            return res.files
        raise UsageError(f"cannot write the record {res.files['record']}: {exc}",
                         hint="give --records a directory you can write") from None
    return res.files


# -- the document ----------------------------------------------------------------------------

_WORST = (FAILED, INTERRUPTED, NOT_RUN)


def merged_stage(number: int, per_bus: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
    """One stage across the buses: failed/interrupted if any is; done once every bus has
    done it (or did it in an earlier run); the longest time (they ran side by side)."""
    statuses = [s["status"] for s in per_bus.values()]
    status = next((w for w in _WORST if w in statuses), None)
    if status is None:
        status = SKIPPED if all(s == SKIPPED for s in statuses) else DONE
    starts = [s["started_utc"] for s in per_bus.values() if s["started_utc"]]
    times = [s["duration_s"] for s in per_bus.values() if s["duration_s"] is not None]
    errors = {b: s["error"] for b, s in per_bus.items() if s["error"]}
    error = None
    if errors:
        first = next(iter(errors.values()))
        error = {**first, "message": "; ".join(f"bus {b}: {e['message']}"
                                               for b, e in errors.items())}
    return {"number": number, "name": NAMES[number], "status": status,
            "summary": "; ".join(f"{b}: {s['summary'] or s['status']}"
                                 for b, s in per_bus.items()),
            "started_utc": min(starts) if starts else None,
            "duration_s": max(times) if times else None,
            "attempt": max(s["attempt"] for s in per_bus.values()), "error": error}


def record_document_buses(res: BusesResult) -> dict[str, Any]:
    """The robot's one record (``tkcli.commission/1``, with ``buses``)."""
    plan = res.plan
    robot = plan.robot
    per_bus: dict[str, dict[str, Any]] = {}
    for b in plan.plans:
        r = res.results.get(b)
        per_bus[b] = record_document(r) if r is not None else _missing_bus(res, b)
    err = res.failure()
    stage_docs: list[dict[str, Any]] = []
    for n in range(1, 7):
        got = {b: next((s for s in d["stages"] if s["number"] == n), None)
               for b, d in per_bus.items()}
        present = {b: s for b, s in got.items() if s is not None}
        if present:
            stage_docs.append(merged_stage(n, present))
    if res.record_stage is not None:
        stage_docs.append(stage_doc(res.record_stage))
    else:
        stage_docs.append(stage_doc(StageOutcome(7, NOT_RUN, "no record directory given",
                                                 attempt=_attempt_number(plan))))
    rates = {robot.buses[b].bitrate for b in plan.plans}
    first = next(iter(per_bus.values()))
    attempt = {"attempt": _attempt_number(plan), "mode": plan.mode,
               "resumed": plan.resume is not None, "started_utc": utc_text(res.started),
               "finished_utc": utc_text(res.finished or utc_now()), "status": res.status,
               "stages": [{"number": s["number"], "status": s["status"]} for s in stage_docs
                          if s["status"] != SKIPPED],
               "error": None if err is None else err.message}
    doc: dict[str, Any] = {
        "schema": SCHEMA, "tool": first["tool"], "tool_version": first["tool_version"],
        "robot": first["robot"],
        "bus": "; ".join(f"{b}: {d['bus']}" for b, d in per_bus.items()),
        "simulated": all(d["simulated"] for d in per_bus.values()),
        "bitrate": next(iter(rates)) if len(rates) == 1 else None,
        "bitrate_text": ", ".join(f"{d['bitrate_text']} ({b})" for b, d in per_bus.items()),
        "factory": first["factory"], "status": res.status, "mode": plan.mode,
        "started_utc": utc_text(res.started),
        "finished_utc": utc_text(res.finished) if res.finished else None,
        "duration_s": res.duration_s,
        "joints": [j for d in per_bus.values() for j in d["joints"]],
        "joints_left": [j for d in per_bus.values() for j in d["joints_left"]],
        "devices": [x for d in per_bus.values() for x in d["devices"]],
        "stages": stage_docs,
        "warnings": [f"bus {b}: {w}" for b, d in per_bus.items() for w in d["warnings"]],
        "attempts": [*res.attempts, attempt],
        "files": {k: v for k, v in res.files.items()
                  if not k.startswith("configuration.") or _read_back(res, k) or
                  Path(v).exists()},
        "buses": [{"name": b, "bus": d["bus"], "simulated": d["simulated"],
                   "bitrate": d["bitrate"], "bitrate_text": d["bitrate_text"],
                   "status": d["status"], "joints": [j["name"] for j in d["joints"]],
                   "stages": [s for s in d["stages"] if s["number"] != 7],
                   "exit_code": d["exit_code"], "error": d["error"],
                   "trace": res.files.get(f"trace.{b}")}
                  for b, d in per_bus.items()],
        "exit_code": 0 if err is None else err.exit_code,
        "error": None if err is None else err.as_dict(),
    }
    if doc["error"] is not None:
        doc["error"].pop("result", None)
    return doc


def _read_back(res: BusesResult, key: str) -> bool:
    r = res.results.get(key.partition(".")[2])
    return r is not None and bool(r.read_back)


def _missing_bus(res: BusesResult, bus: str) -> dict[str, Any]:
    """A bus whose run did not start (its Link failed): its joints, not found."""
    from tkcli import __version__

    robot = res.plan.robot
    spec = robot.buses[bus]
    err = res.errors.get(bus)
    joint = {"serial": None, "firmware_version": None, "firmware_hex": None,
             "status": "missing", "assigned_by": None, "bitrate": None, "gains": None,
             "control_mode": None, "control_mode_value": None, "heartbeat_ms": None,
             "verified": False, "faulted": None, "fault": None, "fault_history": None,
             "winding_temp_c": None, "housing_temp_c": None, "supply_voltage_v": None}
    return {
        "tool": "tkcli", "tool_version": __version__,
        "robot": {"name": robot.name, "file": robot.source, "description": robot.description},
        "bus": res.plan.plans[bus].bus, "simulated": res.plan.plans[bus].simulated,
        "bitrate": spec.bitrate, "bitrate_text": format_bitrate(spec.bitrate),
        "factory": {"node_id": robot.factory.node_id, "bitrate": robot.factory.bitrate,
                    "text": robot.factory.text()},
        "status": "failed",
        "joints": [{"name": j.name, "node_id": j.node_id, "model": j.model, "bus": bus,
                    **joint} for j in robot.joints_on(bus)],
        "joints_left": [], "devices": [], "warnings": [],
        "stages": [stage_doc(StageOutcome(1, FAILED, "", error=err.as_dict() if err else None,
                                          attempt=_attempt_number(res.plan)))],
        "exit_code": err.exit_code if err else 1, "error": err.as_dict() if err else None}


def markdown_buses(doc: dict[str, Any]) -> str:
    """The report: the robot's summary, then a section per bus (its stages and joints)."""
    text = markdown(doc).replace(f"robot bitrate: {doc['bitrate_text']}bit/s",
                                 "bitrates: " + ", ".join(f"{b['bitrate_text']}bit/s "
                                                          f"({b['name']})"
                                                          for b in doc["buses"]))
    lines = [text.rstrip("\n"), "", "## Per bus", ""]
    for b in doc["buses"]:
        lines += [f"### Bus {b['name']}", "",
                  f"- bus: {b['bus']}" + (" (SIMULATED actuators)" if b["simulated"] else ""),
                  f"- bitrate: {b['bitrate_text']}bit/s; status: **{b['status']}** (exit "
                  f"code {b['exit_code']})",
                  f"- joints: {', '.join(b['joints'])}"]
        if b["trace"]:
            lines.append(f"- frame trace (candump): `{b['trace']}`")
        conf = doc["files"].get(f"configuration.{b['name']}")
        if conf:
            lines.append(f"- configuration as read back (tkcli-bus, for `tkcli --bus "
                         f"{b['name']} diff` and `apply`): `{conf}`")
        if b["error"]:
            lines.append(f"- error: {b['error']['message']}")
        lines += ["", "| # | stage | status | time | summary |", "|---|---|---|---|---|"]
        for s in b["stages"]:
            t = "" if s["duration_s"] is None else f"{s['duration_s']:.2f} s"
            summary = (s["summary"] or "").replace("|", "/")
            if s["error"]:
                summary += f" — {s['error']['message']}".replace("|", "/")
            lines.append(f"| {s['number']} | {s['name']} | {s['status']} | {t} | {summary} |")
        lines.append("")
    return "\n".join(lines)


# -- resuming --------------------------------------------------------------------------------


def load_buses_record(path: str | Path, previous: PreviousRun) -> BusesRecord | None:
    """The per-bus resume of a several-bus record (None: a one-bus record)."""
    from tkcli.files import read_text

    doc = json.loads(read_text(Path(path)))
    buses = doc.get("buses")
    if not isinstance(buses, list):
        return None
    try:
        per_bus: dict[str, PreviousRun] = {}
        for b in buses:
            name = str(b["name"])
            names = set(b["joints"])
            joints = [j for j in doc["joints"] if j["name"] in names]
            stages = {int(s["number"]): StageOutcome(int(s["number"]), str(s["status"]),
                                                     str(s.get("summary") or ""),
                                                     s.get("started_utc"),
                                                     s.get("duration_s"), s.get("error"),
                                                     int(s.get("attempt", 1)))
                      for s in b["stages"]}
            per_bus[name] = PreviousRun(
                previous.path, previous.robot, previous.files,
                {int(j["serial"]): str(j["name"]) for j in joints
                 if j.get("serial") is not None and j.get("status") != "missing"},
                {str(j["name"]): str(j["assigned_by"]) for j in joints
                 if j.get("assigned_by")},
                list(previous.attempts), stages)
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{path}: not a usable commissioning record ({exc})") from None
    return BusesRecord(previous.path, dict(previous.files), list(previous.attempts), per_bus)
