"""nmt: NMT commands to TK actuators, per node; a reset is confirmed by its boot-up.

Named nodes go through the identity guard (a foreign node or a shared ID is refused before
any frame). ``all`` is every TK actuator found, one frame per node, foreign devices listed
as skipped. The broadcast to node 0, which reaches every device on the bus, only with
``broadcast`` (DESIGN §3.1). For a reset the listening starts before the first frame, and
the job waits for each boot-up.

A STOPPED node answers no SDO, so its identity cannot be read; its heartbeat still tells
that it is there. Such a named node may be sent ``start``, ``preop`` or ``stop`` (which
wake it or keep it stopped), never a reset: the reset waits until its identity is known.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.nodes import format_nodes
from tkcli.errors import NoResponse, TkError, UsageError
from tkcli.link import Link, frames
from tkcli.ops import identity, job, resets, write
from tkcli.ops.identity import Identity, Selection
from tkcli.ops.write import Skip

COMMANDS = tuple(frames.NMT_COMMANDS)
RESETS = frozenset({"reset", "reset-comm"})
BOOT_TIMEOUT = resets.BOOT_TIMEOUT
HEARTBEAT_LISTEN = 1.1  # s: the TK default heartbeat (1000 ms) and a margin
STOPPED = 0x04


@dataclass(frozen=True)
class Target:
    node_id: int
    identity: Identity | None  # None: STOPPED, identity not readable

    @property
    def checked(self) -> bool:
        return self.identity is not None


@dataclass(frozen=True)
class NmtPlan:
    bus: str
    simulated: bool
    command: str
    broadcast: bool
    targets: tuple[Target, ...]  # per node; with broadcast: every node found (boot-ups)
    skipped: tuple[Skip, ...]
    boot_timeout: float
    reads: tuple[job.Step, ...]

    @property
    def reset(self) -> bool:
        return self.command in RESETS

    @property
    def steps(self) -> tuple[job.Step, ...]:
        out = list(self.reads)
        ids = [t.node_id for t in self.targets]
        if self.reset:
            listened = ", ".join(resets.boot_up_frame(n) for n in ids) if ids else \
                "any node"
            out.append(job.Step(None, job.LISTEN, f"listen for the boot-up frames "
                                                  f"({listened}) before the first NMT frame"))
        if self.broadcast:
            out.append(job.nmt_step(0, self.command, "reaches every device on the bus"))
        else:
            out += [job.nmt_step(n, self.command) for n in ids]
        if self.reset:
            out.append(job.Step(None, job.WAIT, f"wait up to {self.boot_timeout:g} s for "
                                                "the boot-ups" + (f" of {format_nodes(ids)}"
                                                                  if ids else "")))
        return tuple(out)


def check(command: str, nodes: Sequence[int] | None, broadcast: bool) -> None:
    """The arguments, before the bus is opened (UsageError, exit 2)."""
    if command not in frames.NMT_COMMANDS:
        raise UsageError(f"unknown NMT command {command!r}; allowed: {', '.join(COMMANDS)}")
    if broadcast and nodes is not None:
        raise UsageError("--broadcast sends one frame to node 0, which reaches every device "
                         "on the bus: give NODES as 'all'")


def plan(link: Link, command: str, nodes: Sequence[int] | None, *, broadcast: bool = False,
         boot_timeout: float = BOOT_TIMEOUT, allow_enabled: bool = False) -> NmtPlan:
    check(command, nodes, broadcast)
    reset = command in RESETS
    action = f"NMT {command} was not sent"
    if broadcast:
        selection = _everything(link)
        checked = selection.targets
        targets = [Target(n, i if i.identified else None)
                   for n, i in sorted(selection.identities.items())]
        skipped: tuple[Skip, ...] = ()
    else:
        selection = identity.select(link, nodes)
        stopped = _stopped(link, selection, command, action)
        checked = selection.require_targets(action)
        targets = sorted([Target(i.node_id, i) for i in checked]
                         + [Target(n, None) for n in stopped], key=lambda t: t.node_id)
        skipped = write.skips_of(selection) if selection.all else ()
    reads = identity.identify_steps(None if nodes is None else list(nodes))
    if reset and checked:
        ids = [i.node_id for i in checked]
        resets.check_not_enabled(resets.drive_states(link, ids), allow_enabled,
                                 f"NMT {command}")
        reads += [job.reads_step(n, "statusword (0x6041)", "is the drive enabled?")
                  for n in ids]
    return NmtPlan(link.describe(), link.simulated, command, broadcast, tuple(targets),
                   skipped, boot_timeout, tuple(reads))


def _everything(link: Link) -> Selection:
    """Who is on the bus, for the broadcast's boot-ups; nobody answering is no refusal (a
    broadcast `start` is how STOPPED nodes, which answer no probe, are woken)."""
    try:
        return identity.select(link, None)
    except NoResponse:
        return Selection(None, {})


def _stopped(link: Link, selection: Selection, command: str, action: str) -> list[int]:
    """Named nodes that answer no SDO but whose heartbeat says STOPPED.

    They are taken out of ``selection`` (so the guard does not refuse them as silent) when
    ``command`` may be sent to a node whose identity is unknown; for a reset the guard's
    refusal says why."""
    if selection.all:
        return []
    silent = [i.node_id for i in selection.unidentified if isinstance(i.error, NoResponse)]
    if not silent:
        return []
    wanted = {frames.HEARTBEAT + n for n in silent}
    with link.capture(lambda cob, data: cob in wanted and data[:1] != b"") as cap:
        deadline = link.clock.now() + HEARTBEAT_LISTEN
        while {f.cob_id - frames.HEARTBEAT for f in cap.snapshot()} < set(silent):
            left = deadline - link.clock.now()
            if left <= 0:
                break
            cap.since(len(cap.snapshot()), min(left, resets.WAIT_SLICE))
        heard = {f.cob_id - frames.HEARTBEAT: f.data[0] & 0x7F for f in cap.snapshot()}
    stopped = sorted(n for n, state in heard.items() if state == STOPPED)
    if not stopped:
        return []
    if command in RESETS:
        n = stopped[0]
        raise NoResponse(
            f"node {n} is STOPPED (its heartbeat says so) and a STOPPED node answers no SDO, "
            f"so tkcli cannot check that it is a TK actuator before resetting it; {action}",
            node=n, hint=f"wake it first with `tkcli nmt preop {n}`, then reset it")
    for n in stopped:
        del selection.identities[n]
    return stopped


# -- running ---------------------------------------------------------------------------------


@dataclass
class NmtOutcome:
    node_id: int
    serial: int | None
    model: str | None
    identity_checked: bool
    sent: bool = False
    boot_up_heard: bool | None = None  # None: not a reset
    error: TkError | None = None
    status: str = "pending"  # sent, failed, interrupted, pending

    @property
    def ok(self) -> bool:
        return self.status == "sent"

    def state_text(self) -> str:
        if not self.sent:
            return "nothing sent"
        if self.boot_up_heard is None:
            return "sent"
        return "reset sent; boot-up heard" if self.boot_up_heard else \
            "reset sent; NO boot-up heard"


@dataclass
class NmtResult:
    plan: NmtPlan
    outcomes: list[NmtOutcome]
    broadcast_sent: bool = False
    boot_ups: list[int] = field(default_factory=list)  # every node whose boot-up was heard
    interrupted: bool = False

    @property
    def command(self) -> str:
        return "nmt"

    def failure(self) -> TkError | None:
        return write.job_failure(f"NMT {self.plan.command}", self.outcomes, self.plan.skipped,
                                 self.interrupted)


def run(link: Link, plan: NmtPlan, ctx: job.JobContext) -> NmtResult:
    outs = [NmtOutcome(t.node_id, t.identity.serial if t.identity else None,
                       t.identity.model_name if t.identity else None, t.checked)
            for t in plan.targets]
    res = NmtResult(plan, outs)
    with resets.stop_on_sigint(ctx) as stop:
        if not plan.reset:
            _send(link, plan, res)
            return res
        with resets.listening(link) as cap:  # before the reset: a fast boot-up is not lost
            _send(link, plan, res)
            ctx.tell("progress", f"waiting up to {plan.boot_timeout:g} s for the boot-ups",
                     None, phase="wait")
            # a broadcast to a bus where nobody answered the probe: listen the whole time
            wanted = {o.node_id for o in outs} or set(range(1, 128))
            complete = resets.wait_boot_ups(cap, wanted, plan.boot_timeout, link.clock, stop)
            heard = resets.booted(cap)
    res.boot_ups = sorted(heard)
    for o in outs:
        o.boot_up_heard = o.node_id in heard
        if o.boot_up_heard:
            o.status = "sent"
        elif not complete:
            o.status = "interrupted"
        else:
            o.status = "failed"
            o.error = NoResponse(
                f"no boot-up from node {o.node_id} within {plan.boot_timeout:g} s after NMT "
                f"{plan.command}", node=o.node_id,
                hint="the node may have another ID or bitrate now (a pending set-node-id or "
                     "set-baud takes effect at a reset); run `tkcli scan`")
    res.interrupted = not complete
    return res


def _send(link: Link, plan: NmtPlan, res: NmtResult) -> None:
    if plan.broadcast:
        link.nmt(0, plan.command)
        res.broadcast_sent = True
        for o in res.outcomes:
            o.sent = True
            o.status = "sent"
        return
    for o in res.outcomes:
        link.nmt(o.node_id, plan.command)
        o.sent = True
        o.status = "sent"
