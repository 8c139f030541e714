"""set-node-id: the node-ID change of DESIGN §5 as one verified transaction.

Plan: the identity guard (one TK actuator at NODE), the configuration for the backup, and
NEW_ID free: an SDO probe with the full SDO timeout, plus one heartbeat period of listening
(a STOPPED node answers no SDO, but its heartbeat is heard). Run: backup, write 0x2001,
read back, save (the write pipeline's program); then, listening first, NMT reset node to
the OLD ID (a written ID is only pending until a reset, canopen-notes §2.3), the boot-up on
0x700+NEW_ID, and serial and 0x2001 verified there. A failure or Ctrl-C before the reset
puts the old ID back; a node that does not reappear is searched for by its serial.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device.model import DeviceModel
from tkcli.errors import Interrupted, NoResponse, TkError, UsageError, VerifyError
from tkcli.link import Capture, Link, frames, sdo
from tkcli.link.link import decode
from tkcli.ops import identity, job, resets, write
from tkcli.ops.backup import NodeConfig
from tkcli.ops.identity import Identity
from tkcli.ops.write import NodeOutcome, NodeWrites, WritePlan

MAX_NODE_ID = 63  # 0x2001 range of the TK firmware
BOOT_TIMEOUT = resets.BOOT_TIMEOUT
LISTEN_CAP = 5.0  # s: the longest heartbeat period listened for


def check_ids(node_id: int, new_id: int) -> None:
    """NEW_ID as the TK firmware accepts it (1-63) and not NODE; UsageError (exit 2)."""
    if not 1 <= new_id <= MAX_NODE_ID:
        raise UsageError(f"node ID {new_id} is out of range; allowed: 1-{MAX_NODE_ID}")
    if new_id == node_id:
        raise UsageError(f"node {node_id} already has ID {new_id}; nothing to do")


def listen_window(config: NodeConfig | None) -> float:
    """One heartbeat period (the node's own 0x1017, the bus's usual one) plus 10%."""
    if config is None or config.heartbeat <= 0:
        return 0.0
    return min(config.heartbeat * 1.1 / 1000.0, LISTEN_CAP)


@dataclass(frozen=True)
class NodeIdPlan:
    bus: str
    simulated: bool
    writes: WritePlan = field(repr=False)  # one node: write 0x2001, read back, save
    new_id: int
    boot_timeout: float
    reads: tuple[job.Step, ...]  # what planning read and listened to

    @property
    def node(self) -> NodeWrites:
        return self.writes.nodes[0]

    @property
    def ident(self) -> Identity:
        return self.node.ident

    @property
    def old_id(self) -> int:
        return self.node.node_id

    @property
    def model(self) -> DeviceModel:
        return self.writes.model

    @property
    def steps(self) -> tuple[job.Step, ...]:
        old, new = self.old_id, self.new_id
        boot = resets.boot_up_frame(new)
        serial = self.ident.serial
        return (
            *self.reads,
            *self.node.steps(self.model),
            job.Step(old, job.NOTE, f"on a failure or Ctrl-C before the reset: write 0x2001 "
                                    f"= {old} back, read it back, and save again where the new "
                                    "ID may be stored"),
            job.Step(new, job.LISTEN, f"listen for the boot-up {boot} (before the reset)"),
            job.nmt_step(old, "reset", "to the OLD ID: the new ID takes effect at the reset"),
            job.Step(new, job.WAIT, f"wait up to {self.boot_timeout:g} s for the boot-up "
                                    f"{boot}"),
            job.read_step(new, "serial (0x1018:4)", 0x1018, 4, f"verify: {serial}"),
            job.read_step(new, "node_id (0x2001)", 0x2001, 0, f"verify: {new}"),
            job.Step(new, job.NOTE, f"if node {new} does not answer: probe IDs 1-127 and read "
                                    f"0x1018:4 to find serial {serial}, and say where it is"),
        )


def plan(link: Link, node_id: int, new_id: int, *, boot_timeout: float = BOOT_TIMEOUT,
         allow_enabled: bool = False, checked_free: bool = False) -> NodeIdPlan:
    """The node at ``node_id`` (one TK actuator, identified) and ``new_id`` free.

    ``checked_free``: the caller has just probed every ID at this bitrate (commission's
    stage 1), so the probe and the heartbeat listening for ``new_id`` are not repeated."""
    check_ids(node_id, new_id)
    model = link.model
    p = model.param("node_id")
    clock = link.clock
    with watching(link, new_id) as heard:
        start = clock.now()
        selection = identity.select(link, [node_id])
        wp = write.plan_writes(link, selection, "set-node-id", lambda ident: [(p, new_id)],
                               True)
        nw = wp.nodes[0]
        resets.check_not_enabled({node_id: nw.drive_state}, allow_enabled,
                                 f"set-node-id {node_id} {new_id}")
        window = 0.0 if checked_free else listen_window(nw.config)
        _ensure_free(link, node_id, new_id, heard, start + window, probe=not checked_free)
    reads = [*wp.reads, *([] if checked_free else free_steps(node_id, new_id, window))]
    return NodeIdPlan(link.describe(), link.simulated, wp, new_id, boot_timeout, tuple(reads))


def watching(link: Link, new_id: int) -> contextlib.AbstractContextManager[Capture]:
    """Every frame of node ID ``new_id`` (SDO answers, heartbeats, EMCY) from now on."""
    watched = {frames.SDO_TX + new_id, frames.HEARTBEAT + new_id, frames.EMCY + new_id}
    return link.capture(lambda cob, data: cob in watched)


def ensure_free(link: Link, node_id: int, new_id: int, window: float) -> None:
    """``new_id`` answers no SDO probe within the full SDO timeout and sends nothing for
    ``window`` s (a heartbeat period: a STOPPED node answers no SDO); else UsageError
    (exit 2) naming who holds it, before anything is written to ``node_id``."""
    with watching(link, new_id) as heard:
        _ensure_free(link, node_id, new_id, heard, link.clock.now() + window)


def _ensure_free(link: Link, node_id: int, new_id: int, heard: Capture, until: float,
                 probe: bool = True) -> None:
    answers = link.collect([new_id], 0x1000, 0, window=0.0, until_all=True) if probe else {}
    left = until - link.clock.now()
    if not answers and not heard.snapshot() and left > 0:
        heard.wait_for(lambda f: True, left)
    if answers or heard.snapshot():
        raise _in_use(link, node_id, new_id, heard)


def free_steps(node_id: int, new_id: int, window: float) -> list[job.Step]:
    """The probe and the listening of :func:`ensure_free`, as a dry run lists them."""
    steps = [job.read_step(new_id, "0x1000", 0x1000, 0,
                           "SDO probe: the new ID must not answer within the SDO timeout")]
    if window:
        steps.append(job.Step(new_id, job.LISTEN,
                              f"listen {window:.3g} s (one heartbeat period of node "
                              f"{node_id}) for any frame of node ID {new_id}: a STOPPED "
                              "node answers no SDO, but its heartbeat is heard"))
    return steps


def _in_use(link: Link, node_id: int, new_id: int, heard: Capture) -> UsageError:
    holder = ""
    try:
        ident = identity.identify(link, [new_id])[new_id]
        serials = sorted(set(ident.serials))
        if serials:
            holder = f" (serial {', '.join(map(str, serials))})"
    except TkError:
        pass
    if not holder:
        states = [f.data[0] for f in heard.snapshot()
                  if f.cob_id == frames.HEARTBEAT + new_id and f.data]
        if states:
            name = frames.NMT_STATES.get(states[-1] & 0x7F, f"state 0x{states[-1]:02X}")
            holder = f" (its heartbeat says {name})"
    return UsageError(f"node ID {new_id} is already in use on {link.describe()}{holder}; "
                      f"nothing was written to node {node_id}", node=new_id,
                      hint="pick a free ID; `tkcli scan` lists the IDs in use")


# -- running ---------------------------------------------------------------------------------


@dataclass
class NodeIdResult:
    plan: NodeIdPlan
    write: NodeOutcome  # 0x2001 written, read back, saved
    rollback: resets.Rollback | None = None
    reset_sent: bool = False
    boot_up_heard: bool = False
    booted_elsewhere: list[int] = field(default_factory=list)
    serial_read: int | None = None
    node_id_read: int | None = None
    verified: bool = False
    found_at: list[int] = field(default_factory=list)
    error: TkError | None = None  # after the reset: where the node is, if not verified
    interrupted: bool = False
    done: list[str] = field(default_factory=list)  # what was done, in order

    @property
    def command(self) -> str:
        return "set-node-id"

    @property
    def backup(self) -> Path | None:
        return self.write.backup

    def state_text(self) -> str:
        """Where the node is now, in words."""
        old, new = self.plan.old_id, self.plan.new_id
        if self.verified:
            return f"node {old} is now node {new} (serial and 0x2001 verified there)"
        rb = self.rollback
        if rb is not None:
            if rb.done:
                return (f"0x2001 = {old} was written back" + (" and saved" if rb.resave else "")
                        + f": node {old} keeps its ID")
            why = rb.error.message if rb.error is not None else "?"
            return (f"putting 0x2001 = {old} back failed too ({why}); the node may move to "
                    f"{new} at its next reset: check with `tkcli info {old}`")
        if not self.reset_sent:
            if resets.touched(self.write):
                return self.write.state_text()
            return f"nothing was written: node {old} keeps its ID"
        if self.interrupted:
            return (f"the reset was sent: the node should now be node {new}, not verified; "
                    "check with `tkcli scan`")
        return _where(self)

    def failure(self) -> TkError | None:
        old = self.plan.old_id
        if self.interrupted:
            return Interrupted(f"set-node-id interrupted; {self.state_text()}", node=old,
                               reset_sent=self.reset_sent)
        if not self.reset_sent:
            err = self.write.error
            if err is None:
                err = TkError(f"node {old}: {self.write.status}", node=old)
            return write.annotate(err, self.state_text())
        if not self.verified:
            return self.error
        return None


def run(link: Link, plan: NodeIdPlan, ctx: job.JobContext) -> NodeIdResult:
    old, new = plan.old_id, plan.new_id
    nw = plan.node
    out = write.outcomes_for(plan.writes)[old]
    res = NodeIdResult(plan, out)
    with resets.stop_on_sigint(ctx) as stop:
        if old not in write.backups(plan.writes, {old: out}, ctx):
            return res
        ctx.tell("progress", f"node {old}: writing 0x2001 = {new} and reading it back", old,
                 phase="write")
        program = write.node_program(plan.model, dataclasses.replace(nw, save=False), out)
        resets.settle({old: out}, resets.run_programs(link, {old: program}, stop))
        if out.ok and not stop.is_set():
            _save(link, res, ctx, stop)
        if out.ok and not stop.is_set():
            res.done.append(f"wrote 0x2001 = {new} on node {old}, read it back, saved it "
                            "(0x1010:1)")
            _reset_and_verify(link, res, ctx, stop)
        else:
            _roll_back(link, res, stop)
        res.interrupted = res.interrupted or (stop.is_set() and not res.verified)
    return res


def _save(link: Link, res: NodeIdResult, ctx: job.JobContext, stop: threading.Event) -> None:
    """The save (0x1010), once, after the read-back said the node holds the new ID."""
    out, old = res.write, res.plan.old_id
    ctx.tell("progress", f"node {old}: saving to EEPROM (0x1010)", old, phase="save")
    saving = NodeOutcome(old, out.serial, [], True)
    program = write.node_program(res.plan.model,
                                 dataclasses.replace(res.plan.node, writes=()), saving)
    resets.settle({old: saving}, resets.run_programs(link, {old: program}, stop))
    out.save_attempted, out.saved = saving.save_attempted, saving.saved
    if not saving.ok:
        out.status, out.error = saving.status, saving.error


def _roll_back(link: Link, res: NodeIdResult, stop: threading.Event) -> None:
    """Before the reset nothing is final: the old ID goes back (firmware that saves 0x2001
    on write would otherwise move at its next power-up)."""
    out, old = res.write, res.plan.old_id
    if not resets.touched(out):
        return
    rb = resets.Rollback(resets.resave_needed(out))
    program = resets.put_back_program(old, link.model.param("node_id"), old, rb.resave)
    rb.error = resets.run_programs(link, {old: program}, stop)[old]
    rb.done = rb.error is None
    res.rollback = rb
    if rb.done:
        res.done.append(f"wrote 0x2001 = {old} back" + (" and saved it" if rb.resave else ""))


def _reset_and_verify(link: Link, res: NodeIdResult, ctx: job.JobContext,
                      stop: threading.Event) -> None:
    plan = res.plan
    old, new = plan.old_id, plan.new_id
    ctx.tell("progress", f"node {old}: NMT reset; waiting for the boot-up on node ID {new}",
             old, phase="reset")
    with resets.listening(link) as cap:  # before the reset: a fast boot-up is not lost
        link.nmt(old, "reset")
        res.reset_sent = True
        res.done.append(f"sent NMT reset node to {old}")
        complete = resets.wait_boot_ups(cap, {new}, plan.boot_timeout, link.clock, stop)
        heard = resets.booted(cap)
    res.boot_up_heard = new in heard
    res.booted_elsewhere = sorted(heard - {new})
    if res.boot_up_heard:
        res.done.append(f"boot-up heard on 0x{frames.HEARTBEAT + new:03X}")
    if not complete:
        return
    ctx.tell("progress", f"node {new}: verifying serial and 0x2001", new, phase="verify")
    err = resets.run_programs(link, {new: _verify_program(link, res)}, stop)[new]
    if res.verified:
        res.done.append(f"verified on node {new}: serial {res.serial_read}, 0x2001 = "
                        f"{res.node_id_read}")
        return
    if isinstance(err, Interrupted) or stop.is_set():
        return
    if not isinstance(err, NoResponse):
        res.error = err if isinstance(err, VerifyError) else VerifyError(
            err.message if err is not None else f"node {new} was not verified", node=new,
            hint=err.hint if err is not None else None)
        return
    # it did not come back where it should: look for its serial everywhere
    ctx.tell("progress", f"searching IDs 1-127 for serial {plan.ident.serial}", None,
             phase="search")
    try:
        res.found_at = resets.locate(link, plan.ident.serial)
    except Interrupted:
        stop.set()
        return
    res.error = VerifyError(
        f"node {old} (serial {plan.ident.serial}) did not reappear at node ID {new} after the "
        f"reset; {_where(res)}", node=old, serial=plan.ident.serial, found_at=res.found_at,
        hint=_hint(res))


def _verify_program(link: Link, res: NodeIdResult) -> sdo.Program[None]:
    """Serial first: 0x2001 is read only once the node at NEW_ID is known to be ours."""
    model = link.model
    new, want = res.plan.new_id, res.plan.ident.serial
    serial_p, id_p = model.param("serial"), model.param("node_id")
    got = yield sdo.Upload(serial_p.index, serial_p.subindex, label="serial (0x1018:4)")
    if isinstance(got, TkError):
        raise got
    serial = decode(new, serial_p, got or b"")
    if isinstance(serial, TkError):
        raise serial
    res.serial_read = int(serial) if isinstance(serial, int) else None
    if serial != want:
        raise VerifyError(f"node ID {new} now answers with serial {serial!s}, expected {want}: "
                          "another device has that ID", node=new,
                          hint="run `tkcli scan` to see which device is where")
    got = yield sdo.Upload(id_p.index, id_p.subindex, label="node_id (0x2001)")
    if isinstance(got, TkError):
        raise got
    value = decode(new, id_p, got or b"")
    if isinstance(value, TkError):
        raise value
    res.node_id_read = int(value) if isinstance(value, int) else None
    if value != new:
        raise VerifyError(f"node {new} (serial {want}) reads 0x2001 = {value!s}, expected {new}",
                          node=new, hint="run `tkcli info` on it and the same set-node-id "
                                         "again")
    res.verified = True


def _where(res: NodeIdResult) -> str:
    old, new = res.plan.old_id, res.plan.new_id
    if res.found_at:
        where = f"it answers at node ID {', '.join(map(str, res.found_at))} now"
        if res.found_at == [old]:
            where += (f" (the reset did not take effect; 0x2001 = {new} is saved, so it moves "
                      f"to {new} at its next reset or power-cycle)")
        return where
    extra = ""
    if res.booted_elsewhere:
        extra = f" (boot-up heard from {', '.join(map(str, res.booted_elsewhere))})"
    return (f"it was last seen at node ID {old} before the reset and does not answer at any "
            f"ID 1-127 at this bitrate{extra}")


def _hint(res: NodeIdResult) -> str:
    old, new = res.plan.old_id, res.plan.new_id
    if res.found_at == [old]:
        return f"`tkcli nmt reset {old}` completes the move to {new}; then `tkcli scan`"
    return ("the new ID was written and saved before the reset; power-cycle the actuator, "
            "then `tkcli scan` (and `tkcli -b auto scan` if it may be at another bitrate)")
