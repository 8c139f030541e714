"""set-baud: one coordinated bitrate change of one or many nodes (DESIGN §5, §7).

Write 0x2002 on all (each read back), then save all, then reset all, reopen the bus at the
new rate, verify all (serial and 0x2002, polled while the nodes boot). Until the reset
nothing is final: any failure or Ctrl-C before it puts the old index back on every node
that was touched (and saves it again where the new one may be stored), so no node is left
to switch to a rate the others do not use. ``all`` means every TK actuator found, and a bus
with another device is refused: that device could not follow and would be cut off.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass, field
from pathlib import Path

from tkcli.device.model import DeviceModel, format_bitrate
from tkcli.device.nodes import format_nodes
from tkcli.errors import (
    Interrupted,
    NoResponse,
    NotTkActuator,
    PartialFailure,
    TkError,
    VerifyError,
)
from tkcli.link import Link, frames, sdo
from tkcli.link.link import decode
from tkcli.ops import identity, job, resets, write
from tkcli.ops.identity import Selection, silent_error
from tkcli.ops.write import NodeOutcome, NodeWrites, WritePlan

# interfaces whose bitrate python-can cannot set: the operating system configures it
OS_CONFIGURED = frozenset({"socketcan"})
POLL = 0.05  # s between two verification reads of a node that is still booting
BOOT_TIMEOUT = resets.BOOT_TIMEOUT
NOTHING = "nothing was written"


def os_commands(channel: str | None, rate: int) -> list[str]:
    """The exact commands that set a socketcan interface to ``rate`` (root needed)."""
    ch = channel or "can0"
    return [f"ip link set {ch} down", f"ip link set {ch} type can bitrate {rate}",
            f"ip link set {ch} up"]


def _rate(model: DeviceModel, index: int) -> str:
    return f"{format_bitrate(model.baud_table.get(index))}bit/s"


@dataclass(frozen=True)
class BaudPlan:
    bus: str
    simulated: bool
    writes: WritePlan = field(repr=False)  # baud = index on every node, with the backups
    index: int
    rate: int
    old_rate: int | None  # the bus's rate now
    named: bool  # named nodes: the nodes not named keep the bus's rate
    os_commands: tuple[str, ...]  # set: the OS sets the interface's rate, tkcli cannot
    boot_timeout: float
    nothing_to_do: bool

    @property
    def model(self) -> DeviceModel:
        return self.writes.model

    @property
    def nodes(self) -> tuple[NodeWrites, ...]:
        return self.writes.nodes

    @property
    def skipped(self) -> tuple[write.Skip, ...]:
        return self.writes.skipped

    @property
    def rate_text(self) -> str:
        return format_bitrate(self.rate)

    @property
    def steps(self) -> tuple[job.Step, ...]:
        out = list(self.writes.reads)
        if self.nothing_to_do:
            out.append(job.Step(None, job.NOTE, f"every node is already at {self.rate_text}"
                                                "bit/s: nothing to send"))
            return tuple(out)
        model, rate = self.model, self.rate_text
        out += [job.backup_step(nw.node_id) for nw in self.nodes]
        for nw in self.nodes:
            out += dataclasses.replace(nw, save=False).steps(model)
        out += [job.save_step(nw.node_id) for nw in self.nodes]
        out.append(job.Step(None, job.NOTE, "on a failure or Ctrl-C so far: write the old "
                                            "index back on every node written, read it "
                                            "back, save it again where the new one may be "
                                            "stored, and send no reset"))
        out += [job.nmt_step(nw.node_id, "reset", f"the node talks at {rate}bit/s after it")
                for nw in self.nodes]
        if self.os_commands:
            out.append(job.Step(None, job.NOTE, "the interface's bitrate is the operating "
                                                "system's: run " + "; ".join(self.os_commands)
                                + f", then verify with `tkcli -b {rate} scan`"))
            return tuple(out)
        out.append(job.Step(None, job.REOPEN, f"close the bus and reopen it at {rate}bit/s"))
        serial = model.param("serial")
        baud = model.param("baud")
        for nw in self.nodes:
            n = nw.node_id
            out.append(job.Step(
                n, job.POLL, f"SDO read  node {n} serial (0x1018:4) and baud (0x2002) at "
                             f"{rate}bit/s, every {POLL:g} s for up to {self.boot_timeout:g} s "
                             f"while it boots (verify: serial {nw.ident.serial}, index "
                             f"{self.index})",
                (frames.sdo_upload(n, serial.index, serial.subindex),
                 frames.sdo_upload(n, baud.index, baud.subindex))))
        if self.old_rate is not None and self.old_rate != self.rate:
            out.append(job.Step(None, job.NOTE, "for a node that does not answer at "
                                                f"{rate}bit/s: reopen at "
                                                f"{format_bitrate(self.old_rate)}bit/s, look "
                                                "for it there, and say where it is"))
        return tuple(out)


def plan(link: Link, nodes: list[int] | None, index: int, *,
         boot_timeout: float = BOOT_TIMEOUT, allow_enabled: bool = False) -> BaudPlan:
    """Identified TK actuators, their configuration (backup) and drive state: the plan."""
    model = link.model
    rate = model.baud_table[index]
    selection = identity.select(link, nodes)
    if selection.all:
        _refuse_cut_off(selection, rate)
    p = model.param("baud")
    wp = write.plan_writes(link, selection, "set-baud", lambda ident: [(p, index)], True)
    resets.check_not_enabled({nw.node_id: nw.drive_state for nw in wp.nodes}, allow_enabled,
                             f"set-baud to {format_bitrate(rate)}")
    old_rate = link.bitrate
    if old_rate is None:  # the adapter's own rate: the nodes answer, so it is theirs
        olds = {nw.config.baud for nw in wp.nodes if nw.config is not None}
        old_rate = model.baud_table.get(olds.pop()) if len(olds) == 1 else None
    same = all(nw.config is not None and nw.config.baud == index for nw in wp.nodes)
    cfg = link.config
    os_cmds = os_commands(cfg.channel, rate) \
        if cfg.interface in OS_CONFIGURED and not link.simulated else []
    return BaudPlan(link.describe(), link.simulated, wp, index, rate, old_rate,
                    not selection.all, tuple(os_cmds), boot_timeout,
                    same and old_rate == rate)


def _refuse_cut_off(selection: Selection, rate: int) -> None:
    """``all`` moves the whole bus: a device tkcli cannot move would be cut off."""
    cut = f"set-baud all to {format_bitrate(rate)} would cut it off"
    shared = selection.shared
    if shared:
        raise identity.shared_error(shared[0], NOTHING)
    foreign = selection.foreign
    if foreign:
        listed = "; ".join(f"node {i.node_id} is not a TK actuator: {i.describe()}"
                           for i in foreign)
        raise NotTkActuator(
            f"{listed}; {cut} (tkcli cannot change its bitrate, and it would stop hearing "
            f"the others); {NOTHING}", node=foreign[0].node_id,
            foreign=[i.node_id for i in foreign],
            hint="change that device with its own tool in the same maintenance window, and "
                 "name the TK nodes explicitly (e.g. set-baud 1-6 500k)")
    silent = selection.unidentified
    if silent:
        raise silent_error(silent, len(selection.identities),
                           f"{cut} (it may not be a TK actuator); {NOTHING}")


# -- running ---------------------------------------------------------------------------------


@dataclass
class BaudNode:
    """How far one node got through the change."""

    node_id: int
    serial: int | None
    old_index: int
    write: NodeOutcome  # 0x2002 written, read back
    save: NodeOutcome  # 0x1010 'save'
    rollback: resets.Rollback | None = None
    reset_sent: bool = False
    verified: bool = False
    seen_at: str | None = None  # where a node missing after the reset was found
    error: TkError | None = None  # before the reset: the backup, write or save failure

    def state_text(self, model: DeviceModel, new_index: int) -> str:
        old = _rate(model, self.old_index)
        if self.verified:
            return f"verified at {_rate(model, new_index)}"
        rb = self.rollback
        if rb is not None and rb.done:
            return f"rolled back: still {old} (index {self.old_index})"
        if rb is not None:
            why = rb.error.message if rb.error else "?"
            return (f"ROLLBACK FAILED ({why}): holds index {new_index} and switches to "
                    f"{_rate(model, new_index)} at its next reset")
        if self.reset_sent:
            return "reset sent; " + (self.seen_at or "not verified")
        if self.error is not None:
            return f"failed: {self.error.message}; unchanged: {old} (index {self.old_index})"
        return f"unchanged: {old} (index {self.old_index})"


@dataclass
class BaudResult:
    plan: BaudPlan
    nodes: list[BaudNode]
    reopened: bool = False
    interrupted: bool = False

    @property
    def command(self) -> str:
        return "set-baud"

    @property
    def reset_sent(self) -> bool:
        return any(n.reset_sent for n in self.nodes)

    @property
    def backups(self) -> list[Path]:
        return [n.save.backup for n in self.nodes if n.save.backup is not None]

    @property
    def use_bitrate(self) -> str | None:
        """The -b to use from now on, once the nodes were reset to the new rate."""
        if self.plan.nothing_to_do or not self.reset_sent:
            return None
        return self.plan.rate_text

    def failure(self) -> TkError | None:
        p = self.plan
        rate = p.rate_text
        account = "; ".join(f"node {n.node_id}: {n.state_text(p.model, p.index)}"
                            for n in self.nodes)
        if self.interrupted and not all(n.verified for n in self.nodes):
            when = "after" if self.reset_sent else "before"
            return Interrupted(f"set-baud {rate} interrupted {when} the reset; {account}",
                               nodes={n.node_id: n.state_text(p.model, p.index)
                                      for n in self.nodes})
        if not self.reset_sent:
            return self._before_reset()
        missing = [n for n in self.nodes if not n.verified]
        if not missing:
            return None
        return VerifyError(
            f"after the change to {rate}bit/s, node(s) "
            f"{format_nodes([n.node_id for n in missing])} did not answer at the new rate: "
            + "; ".join(f"node {n.node_id}: {n.seen_at}" for n in missing),
            node=missing[0].node_id, missing=[n.node_id for n in missing],
            hint=f"power-cycle the missing node(s) and run `tkcli -b {rate} scan`")

    def _before_reset(self) -> TkError | None:
        p = self.plan
        failed = [n for n in self.nodes if n.error is not None]
        if not failed:
            return None
        rate = p.rate_text
        stuck = [n for n in self.nodes if n.rollback is not None and not n.rollback.done]
        what = "; ".join(f"node {n.node_id}: {n.error.message}" for n in failed if n.error)
        if stuck:
            ids = format_nodes([n.node_id for n in stuck])
            return PartialFailure(
                f"set-baud {rate} failed before the reset ({what}) and the rollback failed on "
                f"node(s) {ids}: they hold the new index and switch at their next reset",
                node=stuck[0].node_id, failed=[n.node_id for n in failed],
                rollback_failed=[n.node_id for n in stuck],
                hint=f"fix the bus, then run the same set-baud again or `tkcli set-baud {ids} "
                     f"{format_bitrate(p.old_rate)}`")
        if len(self.nodes) == 1:
            n = failed[0]
            assert n.error is not None
            return write.annotate(n.error, n.state_text(p.model, p.index))
        return PartialFailure(
            f"set-baud {rate} stopped before any reset ({what}); every node that was written "
            "has its old index back: nothing was changed", node=failed[0].node_id,
            failed=[n.node_id for n in failed],
            hint="fix the failing node(s), then run the same command again")


def run(link: Link, plan: BaudPlan, ctx: job.JobContext) -> BaudResult:
    nodes: list[BaudNode] = []
    for nw in plan.nodes:
        nid, serial = nw.node_id, nw.ident.serial
        changes = [write.Change(w.param, w.value, w.before) for w in nw.writes]
        old = nw.config.baud if nw.config is not None else plan.index
        nodes.append(BaudNode(nid, serial, old, NodeOutcome(nid, serial, changes, False),
                              NodeOutcome(nid, serial, [], True)))
    res = BaudResult(plan, nodes)
    if plan.nothing_to_do:
        return res
    by_id = {n.node_id: n for n in nodes}
    with resets.stop_on_sigint(ctx) as stop:
        runnable = write.backups(plan.writes, {n.node_id: n.save for n in nodes}, ctx)
        for n in nodes:
            if n.node_id not in runnable:
                n.error = n.save.error
        if len(runnable) == len(nodes):
            _before_reset(link, plan, by_id, ctx, stop)
        if any(n.error is not None for n in nodes) or stop.is_set():
            _roll_back(link, plan, nodes, ctx, stop)
            res.interrupted = stop.is_set()
            return res
        # the point of no return: every node has the new index, saved
        ctx.tell("progress", f"resetting {len(nodes)} node(s)", None, phase="reset")
        for n in nodes:
            link.nmt(n.node_id, "reset")
            n.reset_sent = True
        if plan.os_commands or stop.is_set():
            res.interrupted = stop.is_set()
            return res
        ctx.tell("progress", f"reopening the bus at {plan.rate_text}bit/s and verifying",
                 None, phase="reopen")
        link.reopen(plan.rate)
        res.reopened = True
        _verify(link, plan, nodes, stop)
        missing = [n for n in nodes if not n.verified]
        if missing and not stop.is_set() and plan.old_rate not in (None, plan.rate):
            _look_at_old_rate(link, plan, missing, stop)
        res.interrupted = stop.is_set()
    for n in nodes:
        if n.verified:
            ctx.tell("node_done", f"node {n.node_id}: verified at {plan.rate_text}bit/s",
                     n.node_id)
    return res


def _before_reset(link: Link, plan: BaudPlan, nodes: dict[int, BaudNode],
                  ctx: job.JobContext, stop: threading.Event) -> None:
    """Write and verify all, then save all: one engine run each, every node at once."""
    model = plan.model
    ctx.tell("progress", f"writing 0x2002 = {plan.index} on {len(nodes)} node(s) and reading "
                         "it back", None, phase="write")
    programs = {nw.node_id: write.node_program(model, dataclasses.replace(nw, save=False),
                                               nodes[nw.node_id].write)
                for nw in plan.nodes}
    resets.settle({n: b.write for n, b in nodes.items()},
                  resets.run_programs(link, programs, stop))
    for b in nodes.values():
        if b.write.status == "failed":
            b.error = b.write.error
    if any(b.error is not None for b in nodes.values()) or stop.is_set():
        return
    ctx.tell("progress", f"saving on {len(nodes)} node(s)", None, phase="save")
    programs = {nw.node_id: write.node_program(
        model, dataclasses.replace(nw, writes=(), save=True), nodes[nw.node_id].save)
        for nw in plan.nodes}
    resets.settle({n: b.save for n, b in nodes.items()},
                  resets.run_programs(link, programs, stop))
    for b in nodes.values():
        if b.save.status == "failed":
            b.error = b.save.error


def _roll_back(link: Link, plan: BaudPlan, nodes: list[BaudNode], ctx: job.JobContext,
               stop: threading.Event) -> None:
    todo = [n for n in nodes if resets.touched(n.write)]
    if not todo:
        return
    ctx.tell("progress", f"rolling back {len(todo)} node(s) to their old index", None,
             phase="rollback")
    p = plan.model.param("baud")
    rollbacks = {n.node_id: resets.Rollback(resets.resave_needed(n.save)) for n in todo}
    programs = {n.node_id: resets.put_back_program(n.node_id, p, n.old_index,
                                                   rollbacks[n.node_id].resave)
                for n in todo}
    results = resets.run_programs(link, programs, stop)
    for n in todo:
        rb = rollbacks[n.node_id]
        rb.error = results.get(n.node_id)
        rb.done = rb.error is None
        n.rollback = rb


def _verify(link: Link, plan: BaudPlan, nodes: list[BaudNode], stop: threading.Event) \
        -> None:
    deadline = link.clock.now() + plan.boot_timeout
    programs = {n.node_id: _verify_program(link, plan, n, deadline) for n in nodes}
    results = resets.run_programs(link, programs, stop)
    for n in nodes:
        err = results.get(n.node_id)
        if n.verified or err is None:
            continue
        if isinstance(err, NoResponse):
            n.seen_at = "not answering at the new rate"
        elif isinstance(err, Interrupted):
            n.seen_at = "not verified (interrupted)"
        else:
            n.seen_at = err.message


def _verify_program(link: Link, plan: BaudPlan, n: BaudNode, deadline: float) \
        -> sdo.Program[None]:
    """Serial, then 0x2002, polled (with a pause) while the node boots."""
    model = link.model
    serial_p, baud_p = model.param("serial"), model.param("baud")
    got = yield sdo.Upload(serial_p.index, serial_p.subindex, label="serial (0x1018:4)")
    while isinstance(got, NoResponse) and link.clock.now() < deadline:
        yield sdo.Pause(POLL)
        got = yield sdo.Upload(serial_p.index, serial_p.subindex, label="serial (0x1018:4)")
    if isinstance(got, TkError):
        raise got
    serial = decode(n.node_id, serial_p, got or b"")
    if isinstance(serial, TkError):
        raise serial
    if serial != n.serial:
        raise VerifyError(f"another device (serial {serial!s}) answers at node ID {n.node_id} "
                          f"instead of serial {n.serial}", node=n.node_id)
    got = yield sdo.Upload(baud_p.index, baud_p.subindex, label="baud (0x2002)")
    if isinstance(got, TkError):
        raise got
    index = decode(n.node_id, baud_p, got or b"")
    if isinstance(index, TkError):
        raise index
    if index != plan.index:
        raise VerifyError(f"answers, but 0x2002 reads {index!s} instead of {plan.index}",
                          node=n.node_id)
    n.verified = True


def _look_at_old_rate(link: Link, plan: BaudPlan, missing: list[BaudNode],
                      stop: threading.Event) -> None:
    """Where the missing nodes are: at the old rate, or nowhere this tool can see."""
    assert plan.old_rate is not None
    old = format_bitrate(plan.old_rate)
    link.reopen(plan.old_rate)
    try:
        values = link.read_many([n.node_id for n in missing], [plan.model.param("serial")])
    except Interrupted:
        stop.set()
        values = {}
    finally:
        link.reopen(plan.rate)
    for n in missing:
        v = values.get(n.node_id, [None])[0]
        if v == n.serial:
            n.seen_at = (f"still answers at {old}bit/s (old rate): the reset did not reach it "
                         "or it kept its rate")
        elif n.seen_at is None or n.seen_at.startswith("not answering"):
            n.seen_at = (f"not answering at the new rate nor at {old}bit/s; last seen at node "
                         f"ID {n.node_id}, {old}bit/s before the reset")
