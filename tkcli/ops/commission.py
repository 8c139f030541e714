"""commission ROBOT.yaml: from a box of factory-fresh actuators to a commissioned, recorded
robot (DESIGN §12).

Seven stages, each a job of the plan/run shape over the jobs that already exist:
1 find (:mod:`commission_find`), 2 assign (:mod:`commission_assign`: LSS or one joint at a
time), 3 bitrate (set-baud), 4 configure (apply, saved), 5 verify (reset, read back,
compare), 6 health (faults), 7 record (:mod:`commission_record`: JSON, Markdown and the
frame trace). Each stage is reported with its time. A failing stage stops the stages that
change something; the record is always written. ``--next`` runs stages 1 and 2 for the one
actuator present and records that step. ``--resume RECORD`` runs stage 1 again (it only
reads) and continues after the last stage the record says was done, in the same record.

Nothing here enables a drive: no controlword is ever sent.
"""

from __future__ import annotations

import dataclasses
import datetime
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from tkcli.device.model import format_bitrate
from tkcli.errors import Interrupted, PartialFailure, TkError, UsageError
from tkcli.link import Link
from tkcli.ops import commission_assign as assign
from tkcli.ops import commission_find as find
from tkcli.ops import job, resets
from tkcli.ops.backup import NodeConfig
from tkcli.ops.commission_find import AT_ID, Survey
from tkcli.ops.commission_record import PreviousRun, Trace, write_record
from tkcli.ops.robot import Robot

if TYPE_CHECKING:  # stages 3-6 are imported when they run (a --next step never needs them)
    from tkcli.ops import commission_stages as stages
    from tkcli.ops.faults import NodeFaults

STAGES = ((1, "find"), (2, "assign"), (3, "bitrate"), (4, "configure"), (5, "verify"),
          (6, "health"), (7, "record"))
NAMES = dict(STAGES)
DONE, FAILED, INTERRUPTED, SKIPPED, NOT_RUN = ("done", "failed", "interrupted", "skipped",
                                               "not_run")


def utc_now() -> datetime.datetime:
    return datetime.datetime.now(datetime.timezone.utc)


def utc_text(t: datetime.datetime) -> str:
    return t.strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass(frozen=True)
class Options:
    """What the caller decides for a commissioning run."""

    next_: bool = False  # stages 1-2 for the one actuator present, then the record
    interactive: bool = False  # ask for each actuator and wait for it (a terminal)
    cut_off_devices: bool = False  # stage 3 may leave declared devices at the old rate
    allow_enabled: bool = False
    boot_timeout: float = resets.BOOT_TIMEOUT
    lss_timeout: float | None = None
    records_dir: Path | None = None  # None: no record files (a library caller's choice)
    trace: bool = True  # with records_dir: the frame trace beside the record


@dataclass(frozen=True)
class CommissionPlan:
    bus: str
    simulated: bool
    robot: Robot
    robot_bus: str
    options: Options
    resume: PreviousRun | None = None
    steps: tuple[job.Step, ...] = ()  # a dry run's: stage 1 as run, stage 2 as planned

    @property
    def mode(self) -> str:
        return "next" if self.options.next_ else \
            "interactive" if self.options.interactive else "full"


def plan(link: Link, robot: Robot, options: Options, *,
         resume: PreviousRun | None = None, bus: str | None = None) -> CommissionPlan:
    """Checks that need no frame: which bus of the robot ``link`` is (``bus``; a robot with
    several buses is :mod:`commission_buses`'s, a bus at a time), the record's robot."""
    if bus is None:
        if len(robot.buses) > 1:
            raise UsageError(f"{robot.source} has {len(robot.buses)} buses "
                             f"({', '.join(robot.buses)}): commission them together "
                             "(one Link per bus) or name the bus")
        bus = next(iter(robot.buses))
    elif bus not in robot.buses:
        raise UsageError(f"{robot.source} has no bus {bus!r}; its buses: "
                         f"{', '.join(robot.buses)}")
    if resume is not None and resume.robot != robot.name:
        raise UsageError(f"{resume.path} is a record of robot {resume.robot!r}, not "
                         f"{robot.name!r}", hint="give the record of this robot's run")
    return CommissionPlan(link.describe(), link.simulated, robot, bus, options, resume)


def dry_run(link: Link, plan: CommissionPlan, ctx: job.JobContext) -> CommissionPlan:
    """The plan with stage 1 run (it only reads) and stage 2 planned: what a dry run shows."""
    known = plan.resume.serials if plan.resume is not None else {}
    fp = find.plan(link, plan.robot, plan.robot_bus, known)
    steps = [job.Step(None, job.NOTE, "stage 1 (find), run now (reads only):"), *fp.steps]
    found = find.run(link, fp, ctx)
    err = found.failure()
    if err is not None:
        raise err
    steps.append(job.Step(None, job.NOTE, "stage 2 (assign):"))
    opts = plan.options
    ap = assign.plan(link, found.survey, next_=opts.next_, interactive=opts.interactive,
                     boot_timeout=opts.boot_timeout, lss_timeout=opts.lss_timeout)
    steps += ap.steps
    later = [(3, f"set-baud of the joints to {format_bitrate(found.survey.target_rate)}"
                 "bit/s (write, verify, save, reset, reopen, verify; rolled back on a "
                 "failure before the reset)"),
             (4, "apply the joints' gains, mode and heartbeat (differences only, each read "
                 "back), then save every joint once"),
             (5, "NMT reset of every joint, the boot-ups, everything read back and "
                 "compared"),
             (6, "faults, history, temperatures and supply voltage of every joint"),
             (7, "the record: JSON, Markdown report and the frame trace")]
    for n, text in later:
        if opts.next_ and n < 7:
            continue
        steps.append(job.Step(None, job.NOTE, f"stage {n} ({NAMES[n]}), planned against the "
                                              f"bus as stage {n - 1} leaves it: {text}"))
    return dataclasses.replace(plan, steps=tuple(steps))


@dataclass
class StageOutcome:
    number: int
    status: str  # done, failed, interrupted, skipped (done in an earlier run), not_run
    summary: str = ""
    started: str | None = None  # UTC
    duration_s: float | None = None
    error: dict[str, Any] | None = None
    attempt: int = 1
    failure: TkError | None = field(default=None, repr=False)

    @property
    def name(self) -> str:
        return NAMES[self.number]


@dataclass
class JointRecord:
    """What the record says about one joint."""

    name: str
    node_id: int
    model: str
    serial: int | None = None
    firmware: int | None = None
    status: str | None = None  # at_id, parked, misplaced; None: not found
    rate: int | None = None
    assigned: str | None = None  # how stage 2 gave it its ID (lss, set-node-id, ...)
    config: NodeConfig | None = None  # read back in stage 5
    faults: NodeFaults | None = None  # stage 6


@dataclass
class CommissionResult:
    plan: CommissionPlan
    started: datetime.datetime
    stages: list[StageOutcome] = field(default_factory=list)
    joints: list[JointRecord] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    devices: dict[str, find.Found] = field(default_factory=dict)
    finished: datetime.datetime | None = None
    duration_s: float = 0.0
    files: dict[str, str] = field(default_factory=dict)
    attempts: list[dict[str, Any]] = field(default_factory=list)
    left: list[str] = field(default_factory=list)  # joints without an actuator (--next)
    assigned: dict[str, str] = field(default_factory=dict)  # joint -> how (stage 2)
    read_back: dict[int, NodeConfig] = field(default_factory=dict)  # stage 5
    health: dict[int, NodeFaults] = field(default_factory=dict)  # stage 6
    interrupted: bool = False

    @property
    def command(self) -> str:
        return "commission"

    def finished_utc_text(self) -> str:
        return utc_text(self.finished or utc_now())

    @property
    def status(self) -> str:
        if self.interrupted:
            return "interrupted"
        if self.failure() is not None:
            return "failed"
        if self.plan.options.next_:
            return "assigning" if self.left else "assigned"
        return "commissioned"

    def failure(self) -> TkError | None:
        """The worst stage's error (DESIGN §6): 130 when interrupted; one failed stage its
        code; several alike that code; 8 or 9 alone; else 7."""
        mine = [s for s in self.stages if s.failure is not None]
        if self.interrupted:
            account = "; ".join(f"stage {s.number} ({s.name}): {s.status}"
                                + (f", {s.summary}" if s.summary else "")
                                for s in self.stages if s.status != NOT_RUN)
            return Interrupted(f"commission interrupted; {account}",
                               hint="`tkcli commission ROBOT --resume RECORD` continues "
                                    "after the last finished stage")
        errors = [s.failure for s in mine if s.failure is not None]
        if not errors:
            return None
        if len(errors) == 1:
            s = mine[0]
            e = errors[0]
            return type(e)(f"stage {s.number} ({s.name}): {e.message}", hint=e.hint,
                           node=e.node, **e.details)
        text = "; ".join(f"stage {s.number} ({s.name}): {s.failure.message}"
                         for s in mine if s.failure is not None)
        codes = {e.exit_code for e in errors}
        if len(codes) == 1 or codes <= {8, 9}:
            first = errors[0]
            return type(first)(text, hint=first.hint, node=first.node)
        return PartialFailure(text, node=errors[0].node)


class _StageResult(Protocol):
    def failure(self) -> TkError | None: ...


class _Runner:
    """Runs the stages in order, timing and recording each."""

    def __init__(self, link: Link, plan: CommissionPlan, ctx: job.JobContext,
                 res: CommissionResult) -> None:
        self.link, self.plan, self.ctx, self.res = link, plan, ctx, res
        self.attempt = 1 + (len(plan.resume.attempts) if plan.resume is not None else 0)

    def stage(self, number: int, body: Callable[[], tuple[_StageResult, str]]) \
            -> _StageResult | None:
        ctx = self.ctx
        ctx.tell("progress", f"stage {number} ({NAMES[number]})", None, phase=NAMES[number],
                 stage=number)
        started = utc_text(utc_now())
        t0 = ctx.clock.now()
        result: _StageResult | None = None
        summary = ""
        try:
            result, summary = body()
            err = result.failure()
        except TkError as exc:
            err = exc
        stop = ctx.stop is not None and ctx.stop.is_set()
        if isinstance(err, Interrupted) or (stop and err is None and number < 7):
            status = INTERRUPTED
            self.res.interrupted = True
        elif err is not None:
            status = FAILED
        else:
            status = DONE
        outcome = StageOutcome(number, status, summary, started,
                               round(ctx.clock.now() - t0, 3),
                               None if err is None else err.as_dict(), self.attempt,
                               err if status == FAILED else None)
        self.res.stages.append(outcome)
        ctx.tell("progress", f"stage {number} ({NAMES[number]}): {status} "
                             f"({outcome.duration_s:.2f} s) {summary}", None,
                 phase=f"{NAMES[number]}-end", stage=number, status=status)
        return result if status == DONE else None

    def skip(self, number: int, why: str, status: str = NOT_RUN) -> None:
        prev = self.plan.resume.stage(number) if self.plan.resume is not None else None
        if status == SKIPPED and prev is not None:
            self.res.stages.append(dataclasses.replace(prev, status=SKIPPED,
                                                       summary=f"{prev.summary} ({why})"))
            return
        self.res.stages.append(StageOutcome(number, status, why, attempt=self.attempt))

    def done_before(self, number: int) -> bool:
        prev = self.plan.resume.stage(number) if self.plan.resume is not None else None
        return prev is not None and prev.status in (DONE, SKIPPED)


def run(link: Link, plan: CommissionPlan, ctx: job.JobContext) -> CommissionResult:
    res = CommissionResult(plan, utc_now())
    if plan.resume is not None:
        res.attempts = list(plan.resume.attempts)
    t0 = ctx.clock.now()
    opts = plan.options
    with Trace.attached(link, plan, res), resets.stop_on_sigint(ctx) as stop:
        c = dataclasses.replace(ctx, stop=stop)
        runner = _Runner(link, plan, c, res)
        survey = _stages(runner, c)
        if survey is not None:
            _joints(res, survey)
        else:
            res.joints = [JointRecord(j.name, j.node_id, j.model)
                          for j in plan.robot.joints_on(plan.robot_bus)]
        res.finished = utc_now()
        res.duration_s = round(ctx.clock.now() - t0, 3)
        res.attempts.append({})
        _attempt(res, runner.attempt)
        if opts.records_dir is not None:
            runner.stage(7, lambda: _record(res))
        else:
            runner.skip(7, "no record directory given")
    _attempt(res, runner.attempt)
    if res.stages and res.stages[-1].number == 7 and res.stages[-1].status == DONE:
        write_record(res)
    return res


def _attempt(res: CommissionResult, attempt: int) -> None:
    """This run in the record's list of runs: what each stage did in it, how it ended."""
    err = res.failure()
    res.attempts[-1] = {
        "attempt": attempt, "mode": res.plan.mode, "resumed": res.plan.resume is not None,
        "started_utc": utc_text(res.started),
        "finished_utc": utc_text(res.finished or utc_now()), "status": res.status,
        "stages": [{"number": s.number, "status": s.status} for s in res.stages
                   if s.attempt == attempt and s.status != SKIPPED],
        "error": None if err is None else err.message}


def _stages(runner: _Runner, ctx: job.JobContext) -> Survey | None:
    link, plan, res = runner.link, runner.plan, runner.res
    opts = plan.options
    known = plan.resume.serials if plan.resume is not None else {}
    found = runner.stage(1, lambda: _find(link, plan, known, ctx))
    if not isinstance(found, find.FindResult):
        _rest(runner, 2)
        return None
    survey = found.survey
    res.warnings = list(survey.warnings)
    res.devices = dict(survey.devices)
    for w in survey.warnings:
        ctx.tell("warning", w)
    if runner.done_before(2) and all(s.status == AT_ID for s in survey.joints.values()):
        runner.skip(2, "done in an earlier run; every joint is at its ID", SKIPPED)
    else:
        got = runner.stage(2, lambda: _assign(link, survey, opts, res, ctx))
        if isinstance(got, assign.AssignResult):
            res.left = got.left
        if got is None:
            _rest(runner, 3)
            return survey
    if opts.next_:
        for n in range(3, 7):
            runner.skip(n, "--next: one joint at a time; run without --next once every "
                           "joint is assigned")
        return survey
    target = survey.target_rate
    if runner.done_before(3) and all(s.found is not None and s.found.rate == target
                                     for s in survey.joints.values()):
        runner.skip(3, "done in an earlier run", SKIPPED)
    elif runner.stage(3, lambda: _bitrate(link, survey, opts, ctx)) is None:
        _rest(runner, 4)
        return survey
    for number, body in ((4, lambda: _configure(link, survey, ctx)),
                         (5, lambda: _verify(link, survey, res, opts, ctx)),
                         (6, lambda: _health(link, survey, res, ctx))):
        if runner.done_before(number):
            runner.skip(number, "done in an earlier run", SKIPPED)
            continue
        got = runner.stage(number, body)
        if got is None and not (number == 5 and not res.interrupted):
            _rest(runner, number + 1)
            return survey
    return survey


def _rest(runner: _Runner, first: int) -> None:
    for n in range(first, 7):
        runner.skip(n, "not run: an earlier stage did not finish")


def _find(link: Link, plan: CommissionPlan, known: dict[int, str], ctx: job.JobContext) \
        -> tuple[find.FindResult, str]:
    fp = find.plan(link, plan.robot, plan.robot_bus, known)
    r = find.run(link, fp, ctx)
    s = r.survey
    placed = sum(1 for j in s.joints.values() if j.placed)
    parts = [f"{placed} of {len(s.joints)} joint(s) at their ID"]
    if s.fresh:
        parts.append(f"{s.fresh_count} factory-fresh on node ID {plan.robot.factory.node_id}")
    if s.lss_unconfigured:
        parts.append("unconfigured TK actuators answer LSS")
    if s.devices:
        parts.append(f"declared device(s) {', '.join(sorted(s.devices))}")
    return r, "; ".join(parts)


def _assign(link: Link, survey: Survey, opts: Options, res: CommissionResult,
            ctx: job.JobContext) -> tuple[assign.AssignResult, str]:
    p = assign.plan(link, survey, next_=opts.next_, interactive=opts.interactive,
                    boot_timeout=opts.boot_timeout, lss_timeout=opts.lss_timeout)
    r = assign.run(link, p, ctx)
    ok = [d for d in r.done if d.ok]
    res.assigned.update({d.move.joint: d.move.kind for d in ok})
    if len(ok) <= 3:
        text = "; ".join(d.move.text() for d in ok) or "nothing to assign"
    else:
        kinds: dict[str, list[str]] = {}
        for d in ok:
            kinds.setdefault(d.move.kind, []).append(d.move.joint)
        text = "; ".join(f"{len(names)} joint(s) by {kind}" for kind, names in kinds.items())
    if r.left:
        text += f"; still without an actuator: {', '.join(r.left)}"
    return r, text


def _bitrate(link: Link, survey: Survey, opts: Options, ctx: job.JobContext) \
        -> tuple[stages.BitrateResult, str]:
    from tkcli.ops import commission_stages as stages

    p = stages.plan_bitrate(link, survey, cut_off_devices=opts.cut_off_devices,
                            allow_enabled=opts.allow_enabled, boot_timeout=opts.boot_timeout)
    r = stages.run_bitrate(link, p, survey, ctx)
    return r, r.summary()


def _configure(link: Link, survey: Survey, ctx: job.JobContext) \
        -> tuple[stages.ConfigureResult, str]:
    from tkcli.ops import commission_stages as stages

    r = stages.run_configure(link, stages.plan_configure(link, survey), ctx)
    return r, r.summary()


def _verify(link: Link, survey: Survey, res: CommissionResult, opts: Options,
            ctx: job.JobContext) -> tuple[stages.VerifyResult, str]:
    from tkcli.ops import commission_stages as stages

    p = stages.plan_verify(link, survey, boot_timeout=opts.boot_timeout,
                           allow_enabled=opts.allow_enabled)
    r = stages.run_verify(link, p, ctx)
    res.read_back = dict(r.read_back)
    return r, r.summary()


def _health(link: Link, survey: Survey, res: CommissionResult, ctx: job.JobContext) \
        -> tuple[stages.HealthResult, str]:
    from tkcli.ops import commission_stages as stages

    r = stages.run_health(link, stages.plan_health(link, survey), ctx)
    res.health = r.by_node()
    return r, r.summary()


def _joints(res: CommissionResult, survey: Survey) -> None:
    """The state of every joint at the end of the run, for the record."""
    prev = res.plan.resume
    out = []
    for s in survey.joints.values():
        f = s.found
        n = s.joint.node_id
        how = res.assigned.get(s.joint.name) or (
            prev.assigned.get(s.joint.name) if prev is not None else None)
        if how is None and s.placed:
            how = "found"  # already at its ID when this robot's commissioning began
        out.append(JointRecord(s.joint.name, n, s.joint.model, f.serial if f else None,
                               f.firmware if f else None, s.status, f.rate if f else None,
                               how, res.read_back.get(n), res.health.get(n)))
    res.joints = out


def _record(res: CommissionResult) -> tuple[_Recorded, str]:
    files = write_record(res)
    return _Recorded(), f"{files['record']} (+ {Path(files['report']).name}" + (
        f", {Path(files['trace']).name})" if "trace" in files else ")")


class _Recorded:
    def failure(self) -> TkError | None:
        return None
