"""Commissioning stage 2, assign IDs (DESIGN §12).

With LSS (unconfigured TK actuators answered at the factory rate): every one is found by
fastscan with the TK vendor fixed, matched to a joint (its pinned serial, else the next
joint of its model in the file's order), and only when every one has a joint is each
selected by its LSS address, given the joint's ID, stored, and verified at the new ID.

Without LSS, one joint at a time: the one factory-fresh actuator on the factory ID goes to
its pinned joint, else to the next unassigned joint of its model, through the set-node-id
transaction of §5. The joint whose target is the factory ID is assigned last: taken
earlier, it waits at the robot's parking ID (it would block the factory ID for the next
actuator) and moves to the factory ID once every other joint is at its ID. A joint found
at a wrong ID (its serial is known from a pin or an earlier record) is moved to its own.
On a terminal the stage asks for the next actuator and waits for its boot-up or heartbeat
on the factory ID; with ``--next`` it assigns the one actuator present and stops.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import format_bitrate, format_firmware
from tkcli.errors import Interrupted, Mismatch, NoResponse, SharedId, TkError
from tkcli.link import Link, frames
from tkcli.link import lss as wire
from tkcli.link.lss import LssAddress, LssMaster
from tkcli.ops import identity, job, node_id, resets
from tkcli.ops.commission_find import (
    AT_ID,
    MISPLACED,
    PARKED,
    Found,
    JointState,
    Survey,
    at_rate,
    check_joint,
    combine,
)

LSS, SET_NODE_ID, CLAIM, PARK, UNPARK, MOVE = ("lss", "set-node-id", "claim", "park",
                                               "unpark", "move")


@dataclass(frozen=True)
class Move:
    """One joint's assignment: how, from where (None: unconfigured) to where."""

    kind: str
    joint: str
    serial: int | None
    from_id: int | None
    to_id: int
    rate: int
    address: LssAddress | None = None
    source: Found | None = field(default=None, compare=False)  # what stage 1 saw there

    def text(self) -> str:
        src = f"node {self.from_id}" if self.from_id is not None else "unconfigured"
        what = {LSS: "LSS", SET_NODE_ID: "set-node-id", CLAIM: "already at its ID",
                PARK: "set-node-id to the parking ID", UNPARK: "set-node-id from the "
                "parking ID", MOVE: "set-node-id (found at a wrong ID)"}[self.kind]
        return f"joint {self.joint} (serial {self.serial}): {src} -> node {self.to_id} " \
               f"({what})"


@dataclass(frozen=True)
class AssignPlan:
    bus: str
    simulated: bool
    survey: Survey = field(repr=False, compare=False)
    moves: tuple[Move, ...]
    next_: bool
    interactive: bool
    boot_timeout: float
    lss_timeout: float | None = None

    @property
    def steps(self) -> tuple[job.Step, ...]:
        model_steps: list[job.Step] = []
        for m in self.moves:
            model_steps += _move_steps(m, self.survey)
        fid = self.survey.robot.factory.node_id
        left = [s.joint.name for s in self.survey.joints.values()
                if s.status is None and s.joint.name not in {m.joint for m in self.moves}]
        if left and fid is not None:
            if self.interactive:
                model_steps.append(job.Step(fid, job.WAIT, f"ask for the next actuator "
                                            f"({', '.join(left)} left) and wait for its "
                                            f"boot-up or heartbeat on node ID {fid}; then "
                                            "assign it the same way, until every joint is "
                                            "at its ID"))
            elif not self.next_:
                model_steps.append(job.Step(None, job.NOTE, f"joint(s) {', '.join(left)} "
                                            "are not connected: the stage fails (connect "
                                            "them one at a time and run with --next)"))
        return tuple(model_steps)


def _move_steps(m: Move, survey: Survey) -> list[job.Step]:
    head = job.Step(None, job.NOTE, m.text())
    if m.kind == CLAIM:
        return [head]
    if m.kind == LSS:
        assert m.address is not None
        a = m.address
        return [head,
                job.Step(None, job.WRITE, f"LSS switch state selective to serial {a.serial}",
                         wire.switch_selective(a)),
                job.Step(None, job.READ, "LSS inquire node ID",
                         (wire.inquire(wire.INQUIRE_NODE_ID),)),
                job.Step(None, job.WRITE, f"LSS configure node ID {m.to_id}",
                         (wire.configure_node_id(m.to_id),)),
                job.Step(None, job.SAVE, "LSS store configuration", (wire.store(),)),
                job.Step(None, job.WRITE, "LSS switch state global: waiting (it takes its "
                                          "new ID now)", (wire.switch_global(wire.WAITING),)),
                job.Step(m.to_id, job.WAIT, f"the boot-up {resets.boot_up_frame(m.to_id)}"),
                job.read_step(m.to_id, "serial (0x1018:4) and node_id (0x2001)", 0x1018, 4,
                              "verify")]
    assert m.from_id is not None
    n = m.from_id
    return [head,
            job.backup_step(n),
            job.Step(n, job.WRITE, f"SDO write node {n} node_id (0x2001) = {m.to_id}",
                     frames.sdo_download(n, 0x2001, 0, bytes([m.to_id]))),
            job.read_step(n, "node_id (0x2001)", 0x2001, 0, "read back, verify"),
            job.save_step(n),
            job.nmt_step(n, "reset", "to the OLD ID: the new ID takes effect at the reset"),
            job.Step(m.to_id, job.WAIT, f"the boot-up {resets.boot_up_frame(m.to_id)}"),
            job.read_step(m.to_id, "serial (0x1018:4) and node_id (0x2001)", 0x1018, 4,
                          "verify")]


def plan(link: Link, survey: Survey, *, next_: bool = False, interactive: bool = False,
         boot_timeout: float = resets.BOOT_TIMEOUT, lss_timeout: float | None = None) \
        -> AssignPlan:
    """What stage 2 will do with what stage 1 found; raises (nothing written) when an
    actuator fits no joint, a factory batch cannot be told apart, or nothing is there."""
    robot = survey.robot
    moves: list[Move] = []
    working = _copy(survey)
    if survey.lss_unconfigured:
        at_rate(link, survey.factory_rate)
        master = LssMaster(link, lss_timeout)
        with master.session():
            found = master.scan(link.model.vendor_id)
        moves += _lss_moves(working, found)
    moves += [_misplaced_move(working, s) for s in working.joints.values()
              if s.status == MISPLACED]
    fid = robot.factory.node_id
    if len(survey.fresh) == 1 and not survey.fresh[0].ident.shared:
        moves.append(choose(working, survey.fresh[0]))
    elif survey.fresh:
        f = survey.fresh[0]
        serials = ", ".join(map(str, sorted(set(f.ident.serials))))
        raise SharedId(
            f"{survey.fresh_count} factory-fresh actuators answer on the factory ID {fid} "
            f"(serials {serials or '?'}); they cannot be told apart without LSS",
            node=fid, hint="connect them one at a time and run `tkcli commission ROBOT "
                           "--next --yes` after each (or on a terminal without --next)")
    unpark = _unpark_move(working)
    if unpark is not None:
        moves.append(unpark)
    left = [s.joint.name for s in working.joints.values() if not s.placed]
    if left and fid is None:
        raise NoResponse(f"joint(s) {', '.join(left)} were not found and no unconfigured "
                         "TK actuator answered LSS for them", node=None,
                         hint="connect them (the factory batch arrives unconfigured, "
                              "reachable by LSS) and run again")
    if left and not moves and not interactive:
        raise NoResponse(
            f"no factory-fresh actuator on node ID {fid} at "
            f"{format_bitrate(survey.factory_rate)}bit/s; joint(s) {', '.join(left)} "
            "not connected yet", node=fid,
            hint="connect the next actuator (alone) and run `tkcli commission ROBOT --next "
                 "--yes`; on a terminal, run without --next and follow the prompts")
    return AssignPlan(link.describe(), link.simulated, survey, tuple(moves), next_,
                      interactive, boot_timeout, lss_timeout)


def _copy(survey: Survey) -> Survey:
    """A working copy whose joint states the planning may advance."""
    return dataclasses.replace(survey, joints={k: dataclasses.replace(v)
                                               for k, v in survey.joints.items()})


def _lss_moves(survey: Survey, found: Sequence[LssAddress]) -> list[Move]:
    """Each unconfigured TK actuator's joint; every one must have one before any write."""
    moves: list[Move] = []
    unmatched: list[LssAddress] = []
    open_joints = [s for s in survey.joints.values() if s.status is None]
    by_pin = {s.joint.serial: s for s in open_joints if s.joint.serial is not None}
    rest: list[LssAddress] = []
    for a in found:
        state = by_pin.pop(a.serial, None)
        if state is None:
            rest.append(a)
            continue
        moves.append(_lss_move(survey, state, a))
    for a in rest:
        state = next((s for s in open_joints if s.status is None and s.joint.serial is None
                      and s.joint.product_code == a.product_code), None)
        if state is None:
            unmatched.append(a)
            continue
        moves.append(_lss_move(survey, state, a))
    if unmatched:
        left = [f"{s.joint.name} ({s.joint.model})" for s in survey.joints.values()
                if s.status is None]
        raise Mismatch(
            "unconfigured TK actuator(s) that fit no joint: " + "; ".join(
                f"serial {a.serial} (product 0x{a.product_code:08X})" for a in unmatched)
            + (f"; joints left: {', '.join(left)}" if left else "; every joint has one")
            + "; nothing was configured", node=None,
            hint="disconnect the extra actuator(s), or fix the models in the robot file")
    return moves


def _lss_move(survey: Survey, state: JointState, a: LssAddress) -> Move:
    state.status = AT_ID  # planned
    return Move(LSS, state.joint.name, a.serial, None, state.joint.node_id,
                survey.factory_rate, a)


def _misplaced_move(survey: Survey, state: JointState) -> Move:
    f = state.found
    assert f is not None
    state.status = AT_ID
    return Move(MOVE, state.joint.name, f.serial, f.node_id, state.joint.node_id, f.rate)


def choose(survey: Survey, f: Found) -> Move:
    """The joint the one factory-fresh actuator ``f`` goes to (DESIGN §12)."""
    fid = survey.robot.factory.node_id
    assert fid is not None
    open_joints = [s for s in survey.joints.values() if s.status is None]
    pinned = next((s for s in open_joints if s.joint.serial == f.serial), None)
    if pinned is not None:
        state = pinned
    else:
        fits = [s for s in open_joints if s.joint.serial is None
                and s.joint.product_code == f.ident.product_code]
        others = [s for s in fits if s.joint.node_id != fid]
        if not fits:
            model = f.ident.model_name or f"product 0x{f.ident.product_code or 0:08X}"
            left = [f"{s.joint.name} ({s.joint.model}"
                    + (f", serial {s.joint.serial}" if s.joint.serial is not None else "")
                    + ")" for s in open_joints]
            raise Mismatch(
                f"the factory-fresh actuator on node ID {fid} (serial {f.serial}, {model}) "
                "fits no unassigned joint" + (f"; left: {', '.join(left)}" if left else
                                              ": every joint has its actuator")
                + "; nothing was written", node=fid,
                hint="connect an actuator of a model that is still needed, or fix the "
                     "models and pins in the robot file")
        state = others[0] if others else fits[0]
    problem = check_joint(survey, state.joint, f)
    if problem is not None:
        raise problem
    joint = state.joint
    if joint.node_id == fid:
        rest = [s for s in survey.joints.values() if s is not state and not s.placed]
        if rest:
            parking = survey.robot.parking_id(survey.bus)
            if parking is None:
                raise Mismatch(
                    f"the factory-fresh actuator (serial {f.serial}) can only be joint "
                    f"{joint.name}, whose ID {fid} is the factory ID, and the robot leaves no "
                    f"free ID to park it on until {', '.join(s.joint.name for s in rest)} "
                    "have theirs; nothing was written", node=fid,
                    hint="connect the other joints' actuators first")
            state.status, state.found = PARKED, dataclasses.replace(f, node_id=parking)
            return Move(PARK, joint.name, f.serial, fid, parking, f.rate, source=f)
        state.status, state.found = AT_ID, f
        return Move(CLAIM, joint.name, f.serial, fid, fid, f.rate, source=f)
    state.status, state.found = AT_ID, dataclasses.replace(f, node_id=joint.node_id)
    return Move(SET_NODE_ID, joint.name, f.serial, fid, joint.node_id, f.rate, source=f)


def _unpark_move(survey: Survey) -> Move | None:
    """The parked joint goes to the factory ID once every other joint is at its ID."""
    fid = survey.robot.factory.node_id
    parked = next((s for s in survey.joints.values() if s.status == PARKED), None)
    if parked is None or fid is None or parked.found is None:
        return None
    if any(s.status != AT_ID for s in survey.joints.values() if s is not parked):
        return None
    f = parked.found
    parked.status = AT_ID
    return Move(UNPARK, parked.joint.name, f.serial, f.node_id, fid, f.rate)


# -- running ---------------------------------------------------------------------------------


@dataclass
class Done:
    """One move as it went."""

    move: Move
    ok: bool = False
    error: TkError | None = None
    firmware: int | None = None
    detail: object = None  # the NodeIdResult or lss AssignResult

    def text(self) -> str:
        state = "done" if self.ok else f"FAILED: {self.error.message if self.error else '?'}"
        return f"{self.move.text()}: {state}"


@dataclass
class AssignResult:
    plan: AssignPlan
    done: list[Done] = field(default_factory=list)
    problems: list[TkError] = field(default_factory=list)
    interrupted: bool = False

    @property
    def left(self) -> list[str]:
        """Joints without their actuator after this run."""
        placed = {d.move.joint for d in self.done if d.ok}
        return [s.joint.name for s in self.plan.survey.joints.values()
                if not s.placed and s.joint.name not in placed]

    def failure(self) -> TkError | None:
        errors = [d.error for d in self.done if d.error is not None] + self.problems
        if self.interrupted:
            done = "; ".join(d.text() for d in self.done) or "nothing was assigned"
            return Interrupted(f"stage 2 (assign) interrupted; {done}")
        left = self.left
        if left and not errors and not self.plan.next_:
            fid = self.plan.survey.robot.factory.node_id
            errors.append(NoResponse(
                f"joint(s) {', '.join(left)} have no actuator yet", node=fid,
                hint="connect the next actuator (alone) and run `tkcli commission ROBOT "
                     "--next --yes`, once per joint"))
        return combine(errors)


def run(link: Link, plan: AssignPlan, ctx: job.JobContext) -> AssignResult:
    res = AssignResult(plan)
    survey = plan.survey
    with resets.stop_on_sigint(ctx) as stop:
        lss_moves = [m for m in plan.moves if m.kind == LSS]
        if lss_moves:
            _run_lss(link, plan, lss_moves, res, ctx, stop)
        for m in plan.moves:
            if m.kind == LSS:
                continue
            if stop.is_set():
                break
            res.done.append(_run_move(link, plan, m, ctx, stop))
            if not res.done[-1].ok:
                break
        else:
            if plan.interactive and not stop.is_set():
                _interactive(link, plan, res, ctx, stop)
        # interrupted: stopped with work left (an LSS node once begun is finished)
        unfinished = len([d for d in res.done if d.ok]) < len(plan.moves) or plan.interactive
        res.interrupted = stop.is_set() and unfinished
    _update(survey, res)
    return res


def _run_lss(link: Link, plan: AssignPlan, moves: list[Move], res: AssignResult,
             ctx: job.JobContext, stop: threading.Event) -> None:
    from tkcli.ops import lss as lss_job

    at_rate(link, plan.survey.factory_rate)
    master = LssMaster(link, plan.lss_timeout)
    with master.session():
        for m in moves:
            if stop.is_set():
                return
            assert m.address is not None
            ctx.tell("progress", f"stage 2: LSS: serial {m.serial} -> node {m.to_id} "
                                 f"(joint {m.joint})", m.to_id, phase="assign-joint",
                     joint=m.joint)
            detail = lss_job.AssignResult(lss_job.AssignPlan(
                plan.bus, plan.simulated, link.model, m.address, m.to_id, True,
                master.timeout, plan.boot_timeout, ()))
            d = Done(m, detail=detail)
            try:
                lss_job.assign(link, master, m.address, m.to_id, True, plan.boot_timeout,
                               stop, detail)
                d.ok = detail.verified
                if not d.ok and not stop.is_set():
                    d.error = NoResponse(f"joint {m.joint}: serial {m.serial} did not boot "
                                         f"at node {m.to_id}", node=m.to_id)
            except TkError as exc:
                d.error = type(exc)(f"joint {m.joint}: {exc.message}", hint=exc.hint,
                                    node=exc.node)
            res.done.append(d)
            if d.ok:
                ctx.tell("node_done", f"joint {m.joint}: node {m.to_id}", m.to_id)
    _check_firmware(link, plan, [d for d in res.done if d.ok and d.move.kind == LSS], res)


def _check_firmware(link: Link, plan: AssignPlan, done: list[Done], res: AssignResult) \
        -> None:
    """LSS gives no firmware version: read it at the new IDs and hold it to the range."""
    if not done:
        return
    values = link.read_many([d.move.to_id for d in done],
                            [link.model.param("firmware_version")])
    for d in done:
        v = values[d.move.to_id][0]
        d.firmware = v if isinstance(v, int) else None
        joint = plan.survey.robot.joint(d.move.joint)
        fw = joint.settings.firmware
        if d.firmware is not None and fw is not None and not fw.allows(d.firmware):
            res.problems.append(Mismatch(
                f"joint {joint.name}: firmware {format_firmware(d.firmware)} of serial "
                f"{d.move.serial} (node {d.move.to_id}) is outside the allowed range "
                f"{fw.text}", node=d.move.to_id,
                hint="update the actuator's firmware, or widen 'firmware' in the robot file"))


def _run_move(link: Link, plan: AssignPlan, m: Move, ctx: job.JobContext,
              stop: threading.Event) -> Done:
    d = Done(m)
    if m.kind == CLAIM:
        d.ok = True
        return d
    assert m.from_id is not None
    at_rate(link, m.rate)
    ctx.tell("progress", f"stage 2: {m.text()}", m.from_id, phase="assign-joint",
             joint=m.joint)
    try:
        p = node_id.plan(link, m.from_id, m.to_id, boot_timeout=plan.boot_timeout,
                         checked_free=True)
        if m.serial is not None and p.ident.serial != m.serial:
            raise Mismatch(f"node {m.from_id} is now serial {p.ident.serial}, not "
                           f"{m.serial}: the bus changed since stage 1", node=m.from_id,
                           hint="run the same command again")
        r = node_id.run(link, p, dataclasses.replace(ctx, stop=stop))
    except TkError as exc:
        d.error = type(exc)(f"joint {m.joint}: {exc.message}", hint=exc.hint, node=exc.node)
        return d
    d.detail = r
    err = r.failure()
    if err is not None and not isinstance(err, Interrupted):
        d.error = type(err)(f"joint {m.joint}: {err.message}", hint=err.hint, node=err.node)
    d.ok = r.verified
    if d.ok:
        ctx.tell("node_done", f"joint {m.joint}: node {m.to_id}", m.to_id)
    return d


def _interactive(link: Link, plan: AssignPlan, res: AssignResult, ctx: job.JobContext,
                 stop: threading.Event) -> None:
    """Ask for each missing joint's actuator and wait for it on the factory ID."""
    survey = _copy(plan.survey)
    _update(survey, res)
    fid = survey.robot.factory.node_id
    if fid is None:
        return
    at_rate(link, survey.factory_rate)
    while not stop.is_set():
        unpark = _unpark_move(survey)
        if unpark is not None:
            res.done.append(_run_move(link, plan, unpark, ctx, stop))
            _update(survey, res)
            if not res.done[-1].ok:
                return
        left = [s for s in survey.joints.values() if not s.placed]
        if not left:
            return
        names = ", ".join(f"{s.joint.name} ({s.joint.model})" for s in left)
        ctx.tell("prompt", f"connect the next actuator and switch it on (still needed: "
                           f"{names}); waiting for its boot-up or heartbeat on node ID {fid} "
                           f"at {format_bitrate(survey.factory_rate)}bit/s; Ctrl-C stops",
                 fid, phase="connect")
        if not _wait_for(link, fid, stop):
            return
        found = _fresh(link, survey, fid)
        if found is None:
            continue
        try:
            move = choose(survey, found)
        except TkError as exc:
            res.problems.append(exc)
            ctx.tell("warning", f"{exc.message}; disconnect it ({exc.hint})", fid)
            _wait_gone(link, fid, stop)
            res.problems.pop()
            continue
        res.done.append(_run_move(link, plan, move, ctx, stop))
        _update(survey, res)
        if not res.done[-1].ok:
            return


def _wait_for(link: Link, fid: int, stop: threading.Event) -> bool:
    """A boot-up or heartbeat on 0x700 + fid; False when stopped."""
    cob = frames.HEARTBEAT + fid
    with link.capture(lambda c, data: c == cob) as cap:
        if link.collect([fid], 0x1000, 0, window=0.0, until_all=True):
            return True  # already there (switched on before the prompt)
        while not stop.is_set():
            if cap.since(0, resets.WAIT_SLICE):
                return True
    return False


def _wait_gone(link: Link, fid: int, stop: threading.Event) -> None:
    """After a refused actuator: until nothing answers on the factory ID."""
    while not stop.is_set():
        if not link.collect([fid], 0x1000, 0, window=0.0, until_all=True):
            return
        stop.wait(resets.WAIT_SLICE * 4)


def _fresh(link: Link, survey: Survey, fid: int) -> Found | None:
    ident = identity.identify(link, [fid])[fid]
    if ident.kind != "tk":
        return None
    fw = link.read_many([fid], [link.model.param("firmware_version")])[fid][0]
    return Found(fid, survey.factory_rate, ident, fw if isinstance(fw, int) else None)


def _update(survey: Survey, res: AssignResult) -> None:
    """The survey as the moves left the bus (later stages work from it)."""
    for d in res.done:
        if not d.ok:
            continue
        m = d.move
        state = survey.joints[m.joint]
        base = state.found or m.source
        if base is None:
            ident = identity.Identity(m.to_id, vendor_id=m.address.vendor_id if m.address
                                      else None,
                                      product_code=m.address.product_code if m.address
                                      else state.joint.product_code,
                                      revision=m.address.revision if m.address else None,
                                      serial=m.serial, serials=(m.serial,)
                                      if m.serial is not None else (), answers=1, tk=True)
            base = Found(m.to_id, m.rate, ident, d.firmware)
        state.found = dataclasses.replace(base, node_id=m.to_id,
                                          firmware=d.firmware or base.firmware)
        state.status = PARKED if m.kind == PARK else AT_ID
