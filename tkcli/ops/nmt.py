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

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import format_bitrate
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
    boots_as: int | None = None  # a reset: the ID its boot-up comes from (a pending 0x2001)
    boots_at_rate: int | None = None  # a reset to a pending 0x2002: not heard on this bus

    @property
    def boot_id(self) -> int:
        return self.node_id if self.boots_as is None else self.boots_as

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
        heard = sorted(self.listened_for)
        if self.reset:
            listened = ", ".join(resets.boot_up_frame(n) for n in heard) if heard else \
                "any node"
            out.append(job.Step(None, job.LISTEN, f"listen for the boot-up frames "
                                                  f"({listened}) before the first NMT frame"))
        if self.broadcast:
            out.append(job.nmt_step(0, self.command, "reaches every device on the bus"))
        else:
            out += [job.nmt_step(n, self.command) for n in ids]
        if self.reset:
            out += [job.Step(t.node_id, job.NOTE, _moves(t)) for t in self.targets
                    if t.boots_as is not None or t.boots_at_rate is not None]
            out.append(job.Step(None, job.WAIT, f"wait up to {self.boot_timeout:g} s for "
                                                "the boot-ups" + (f" of {format_nodes(heard)}"
                                                                  if heard else "")))
        return tuple(out)

    @property
    def listened_for(self) -> set[int]:
        """The IDs whose boot-up a reset waits for (on this bus's bitrate)."""
        return {t.boot_id for t in self.targets if t.boots_at_rate is None}


def _moves(t: Target) -> str:
    parts = []
    if t.boots_as is not None:
        parts.append(f"boots as node {t.boots_as} (its pending 0x2001)")
    if t.boots_at_rate is not None:
        parts.append(f"boots at {format_bitrate(t.boots_at_rate)}bit/s (its pending 0x2002), "
                     "so its boot-up is not heard on this bus")
    return f"node {t.node_id} " + " and ".join(parts)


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
        selection = _select(link, nodes)
        stopped = _stopped(link, selection, command, action)
        checked = selection.require_targets(action)
        targets = sorted([Target(i.node_id, i) for i in checked]
                         + [Target(n, None) for n in stopped], key=lambda t: t.node_id)
        skipped = write.skips_of(selection) if selection.all else ()
    reads = identity.identify_steps(None if nodes is None else list(nodes))
    if reset and checked:
        ids = [i.node_id for i in checked]
        targets = _pending(link, targets, ids, command, allow_enabled)
        reads += [job.reads_step(n, "statusword (0x6041), node_id (0x2001), baud (0x2002)",
                                 "is the drive enabled? where does it boot?") for n in ids]
    return NmtPlan(link.describe(), link.simulated, command, broadcast, tuple(targets),
                   skipped, boot_timeout, tuple(reads))


def _pending(link: Link, targets: list[Target], ids: list[int], command: str,
             allow_enabled: bool) -> list[Target]:
    """The drive states (an enabled drive is not reset) and where each TK actuator boots:
    a written 0x2001 or 0x2002 takes effect at the reset."""
    from tkcli.device.cia402 import decode_state

    model = link.model
    values = link.read_many(ids, [model.param(k) for k in ("statusword", "node_id", "baud")])
    states = {n: decode_state(v[0]) if isinstance(v[0], int) else None
              for n, v in values.items()}
    resets.check_not_enabled(states, allow_enabled, f"NMT {command}")
    out = []
    for t in targets:
        got = values.get(t.node_id)
        if got is None:
            out.append(t)
            continue
        node_id, baud = got[1], got[2]
        rate = model.baud_table.get(baud) if isinstance(baud, int) else None
        boots_as = node_id if isinstance(node_id, int) and node_id != t.node_id else None
        other_rate = rate is not None and link.bitrate is not None and rate != link.bitrate
        out.append(dataclasses.replace(t, boots_as=boots_as,
                                       boots_at_rate=rate if other_rate else None))
    return out


def _select(link: Link, nodes: Sequence[int] | None) -> Selection:
    try:
        return identity.select(link, nodes)
    except NoResponse as exc:
        if nodes is not None:
            raise
        raise NoResponse(exc.message, hint=f"{exc.hint}; STOPPED nodes answer no probe: "
                                           "`tkcli nmt start all --broadcast --yes` wakes "
                                           "every device, or name the nodes") from None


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
    target: Target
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
        t = self.target
        if t.boots_at_rate is not None:
            return f"reset sent; {_moves(t)}"
        where = f" from node {t.boots_as} (its pending 0x2001)" if t.boots_as else ""
        return f"reset sent; boot-up heard{where}" if self.boot_up_heard else \
            f"reset sent; NO boot-up heard{where}"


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
                       t.identity.model_name if t.identity else None, t.checked, t)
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
            wanted = plan.listened_for if outs else set(range(1, 128))
            complete = resets.wait_boot_ups(cap, wanted, plan.boot_timeout, link.clock, stop)
            heard = resets.booted(cap)
    res.boot_ups = sorted(heard)
    for o in outs:
        t = o.target
        o.boot_up_heard = t.boot_id in heard and t.boots_at_rate is None
        if o.boot_up_heard or t.boots_at_rate is not None:
            o.status = "sent"
        elif not complete:
            o.status = "interrupted"
        else:
            o.status = "failed"
            o.error = NoResponse(
                f"no boot-up from node {t.boot_id} within {plan.boot_timeout:g} s after NMT "
                f"{plan.command} to node {o.node_id}", node=o.node_id,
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
