"""faults --clear: the fault reset of DESIGN §7 on every faulted TK actuator, all at once.

Planning identifies the nodes and reads each one's fault state and history (kept before
the reset, since some drives clear them). Only a node whose statusword shows FAULT gets
any write. Per faulted node, one SDO program:

1. read 0x6041 (a drive in FAULT REACTION ACTIVE is polled until it reaches FAULT); a node
   no longer in FAULT gets nothing;
2. 0x6040 = 0x0000 (bit 7 low), a pause of one drive cycle;
3. 0x6040 = 0x009B (bits 7+4+3+1+0: the rising edge of bit 7; bit 2 is clear, a quick-stop
   pattern, so no transition towards enabling follows);
4. poll 0x6041 (and 0x2040) until the fault bit clears, or the timeout;
5. 0x6040 = 0x0000 again, then read back 0x6040 and the final 0x6041.

Once the edge is sent, step 5 goes out even after Ctrl-C (``critical``): a begun reset always
ends with bit 7 low. Ctrl-C before the edge sends no edge (bit 7 is already low). No write
is ever retried (a failed one ends the node's sequence there), and no drive is enabled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.clock import Clock
from tkcli.device import cia402, codec
from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import (
    FaultActive,
    Interrupted,
    NoResponse,
    PartialFailure,
    TkError,
    VerifyError,
)
from tkcli.link import Link, sdo
from tkcli.link.link import decode
from tkcli.ops import faults, identity, job
from tkcli.ops.faults import Live, NodeFaults, fault_text, reason, upload
from tkcli.ops.identity import Identity
from tkcli.ops.write import NOTHING_WRITTEN, Skip, skips_of

RESET_TIMEOUT = 1.0  # s the fault bit may take to clear (canopen-notes §3.5: about 1 s)
RESET_POLL = 0.02  # s between statusword polls
EDGE_PAUSE = 0.02  # s between bit 7 low and the edge: one drive cycle sees the low
REACTION_TIMEOUT = 2.0  # s for FAULT REACTION ACTIVE to become FAULT (it cannot be commanded)
WHY_PARAMS = ("last_fault", "error_code", "winding_temp", "housing_temp", "supply_voltage",
              "position")

# statuses of a node's reset
PENDING, CLEARED, STILL_PRESENT, NOT_FAULTED, FAILED, INTERRUPTED = (
    "pending", "cleared", "still_present", "not_faulted", "failed", "interrupted")


@dataclass(frozen=True)
class NodeReset:
    """One node as planning found it: faulted (it gets the sequence) or not (nothing)."""

    ident: Identity
    before: NodeFaults

    @property
    def node_id(self) -> int:
        return self.ident.node_id

    @property
    def faulted(self) -> bool:
        return self.before.faulted

    def steps(self, model: DeviceModel, timeout: float) -> list[job.Step]:
        n = self.node_id
        if not self.faulted:
            state = cia402.NAMES.get(self.before.drive_state or "unknown", "?")
            return [job.Step(n, job.NOTE, f"node {n}: no fault ({state}): nothing is sent")]
        cw = model.param("controlword")
        ms = f"{RESET_POLL * 1000:g} ms"
        out: list[job.Step] = []
        if self.before.drive_state == "fault_reaction_active":
            out.append(job.Step(n, job.POLL, f"SDO read  node {n} statusword (0x6041) every "
                                             f"{ms} until Fault, at most "
                                             f"{REACTION_TIMEOUT:g} s (Fault Reaction Active "
                                             "ends by itself)"))
        else:
            out.append(job.read_step(n, "statusword (0x6041)", 0x6041, 0,
                                     "still Fault? otherwise nothing is written"))
        out += [
            job.write_step(n, cw, cia402.CW_CLEAR, "0x0000 (bit 7 low)"),
            job.Step(n, job.WAIT, f"wait {EDGE_PAUSE * 1000:g} ms (one drive cycle sees bit "
                                  "7 low)"),
            job.write_step(n, cw, cia402.CW_FAULT_RESET,
                           "0x009B (rising edge of bit 7: fault reset; bit 2 clear, so no "
                           "transition towards enabling)"),
            job.Step(n, job.POLL, f"SDO read  node {n} statusword (0x6041) and last_fault "
                                  f"(0x2040) every {ms} until the fault bit clears, at most "
                                  f"{timeout:g} s"),
            job.write_step(n, cw, cia402.CW_CLEAR,
                           "0x0000 (bit 7 low again; sent even after Ctrl-C)"),
            job.read_step(n, "controlword (0x6040)", 0x6040, 0, "read back, verify 0x0000"),
            job.read_step(n, "statusword (0x6041)", 0x6041, 0,
                          "the final state; the drive is never enabled"),
            job.reads_step(n, "0x2040, 0x603F, 0x2030, 0x2031, 0x2032, 0x6064",
                           "only when the fault stays: why"),
        ]
        return out


@dataclass(frozen=True)
class ClearPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    nodes: tuple[NodeReset, ...]
    skipped: tuple[Skip, ...]
    reads: tuple[job.Step, ...]
    timeout: float = RESET_TIMEOUT

    @property
    def steps(self) -> tuple[job.Step, ...]:
        out = list(self.reads)
        for nr in self.nodes:
            out += nr.steps(self.model, self.timeout)
        return tuple(out)


def plan(link: Link, nodes: Sequence[int] | None, timeout: float = RESET_TIMEOUT) \
        -> ClearPlan:
    """Identity first (named nodes must all be TK actuators, one device each, answering);
    then the fault state and history of each, kept before anything is written."""
    selection = identity.select(link, nodes)
    targets = selection.require_targets(NOTHING_WRITTEN)
    before = faults.read_all(link, targets)
    unreadable = [nf for nf in before.values() if nf.error is not None]
    if unreadable:
        raise _unreadable(unreadable, len(targets))
    reads = [*identity.identify_steps(nodes)]
    reads += [faults.read_step(t.node_id) for t in targets]
    return ClearPlan(link.describe(), link.simulated, link.model,
                     tuple(NodeReset(t, before[t.node_id]) for t in targets),
                     skips_of(selection) if selection.all else (), tuple(reads), timeout)


def _unreadable(failed: list[NodeFaults], total: int) -> TkError:
    first = failed[0].error
    assert first is not None
    if total == 1:
        return type(first)(f"{first.message}; {NOTHING_WRITTEN}", hint=first.hint,
                           node=first.node, **first.details)
    return PartialFailure(
        "could not read " + "; ".join(f"node {nf.node_id}: {nf.error.message}"
                                      for nf in failed if nf.error is not None)
        + "; nothing was written to any node", node=failed[0].node_id,
        failed=[nf.node_id for nf in failed],
        hint="every node must answer before a fault reset; `tkcli scan` lists them")


# -- running ---------------------------------------------------------------------------------


@dataclass
class NodeClear:
    """How far one node's reset got, and what it found."""

    node_id: int
    serial: int | None
    before: NodeFaults
    status: str = PENDING
    code: int = 0  # the fault that was active (or still is)
    sent: list[int] = field(default_factory=list)  # controlwords the node confirmed
    edge_sent: bool = False
    controlword: int | None = None  # read back after the final 0x0000
    statusword: int | None = None  # the final state
    last_fault: int | None = None  # 0x2040 at the last poll (or after)
    polls: int = 0
    elapsed_s: float = 0.0
    live: Live | None = None  # read when the fault stays
    message: str = ""
    error: TkError | None = None

    @property
    def drive_state(self) -> str | None:
        return None if self.statusword is None else cia402.decode_state(self.statusword)

    @property
    def ok(self) -> bool:
        return self.status in (CLEARED, NOT_FAULTED)

    def writes_text(self) -> str:
        if not self.sent:
            return "nothing written" if not self.edge_sent else \
                "0x6040 = 0x009B sent, not confirmed"
        return "0x6040 writes confirmed: " + ", ".join(f"0x{cw:04X}" for cw in self.sent)

    def account(self) -> str:
        """What was done to the node, in words (for the interrupted report)."""
        if self.status == PENDING:
            return "not started, nothing sent"
        state = cia402.NAMES.get(self.drive_state or "unknown", "?")
        return f"{self.status.replace('_', ' ')}; {self.writes_text()}; now {state}"


@dataclass
class ClearResult:
    plan: ClearPlan
    nodes: list[NodeClear]
    interrupted: bool = False

    def failure(self) -> TkError | None:
        return clear_failure(self.plan.model, self.nodes, self.plan.skipped, self.interrupted)


def clear_failure(model: DeviceModel, nodes: Sequence[NodeClear], skipped: Sequence[Skip],
                  interrupted: bool) -> TkError | None:
    """130 when Ctrl-C left a node unfinished; 8 when a fault stays; else 4-7 as failed."""
    if interrupted and any(o.status in (PENDING, INTERRUPTED) for o in nodes):
        return Interrupted("faults --clear interrupted; " + "; ".join(
            f"node {o.node_id}: {o.account()}" for o in nodes),
            nodes={o.node_id: o.status for o in nodes})
    still = [o for o in nodes if o.status == STILL_PRESENT]
    failed = [o for o in nodes if o.status == FAILED]
    bad_skips = [s for s in skipped if s.failed]
    others = [f"node {o.node_id}: {o.message}" for o in failed] + \
        [f"node {s.node_id}: {s.reason}" for s in bad_skips]
    if still:
        ids = [o.node_id for o in still]
        return FaultActive("could not clear: " + "; ".join(
            f"node {o.node_id} {o.message}" for o in still)
            + (f"; also failed: {'; '.join(others)}" if others else ""),
            node=ids[0], nodes=ids, hint="remove the cause, then run --clear again")
    if not others:
        return None
    errors = [o.error for o in failed if o.error is not None]
    if len(nodes) == 1 and errors and not bad_skips:
        return errors[0]
    ids = [o.node_id for o in failed] + [s.node_id for s in bad_skips]
    done = [o.node_id for o in nodes if o.ok]
    text = (f"faults --clear failed on {len(ids)} node(s): " + "; ".join(others)
            + (f"; done on node(s) {', '.join(map(str, done))}" if done else ""))
    if not done and not bad_skips and len({type(e) for e in errors}) == 1:
        return type(errors[0])(text, node=ids[0], failed=ids, hint=errors[0].hint)
    return PartialFailure(text, node=ids[0], failed=ids)


def run(link: Link, plan: ClearPlan, ctx: job.JobContext) -> ClearResult:
    """The reset of every faulted node of ``plan``, all nodes at once."""
    model = link.model
    outcomes = {nr.node_id: NodeClear(nr.node_id, nr.ident.serial, nr.before)
                for nr in plan.nodes}
    programs = {}
    for nr in plan.nodes:
        o = outcomes[nr.node_id]
        if nr.faulted:
            programs[nr.node_id] = reset_program(model, ctx.clock, nr, o, plan.timeout, ctx)
        else:
            o.status, o.message = NOT_FAULTED, "no fault: nothing to clear"
            o.statusword = nr.before.statusword
    done = link.run(programs, ctx.stop)
    for n, res in done.results.items():
        o = outcomes[n]
        if isinstance(res, TkError) and o.status == PENDING:
            o.status = INTERRUPTED if isinstance(res, Interrupted) else FAILED
            o.error = res
            o.message = res.message
    for o in outcomes.values():
        if o.ok:
            ctx.tell("node_done", f"node {o.node_id}: {o.message}", o.node_id)
    return ClearResult(plan, [outcomes[nr.node_id] for nr in plan.nodes], done.interrupted)


def _cw(cw: Param, value: int, critical: bool = False) -> sdo.Download:
    return sdo.Download(cw.index, cw.subindex, codec.encode(cw.dtype, value),
                        critical=critical, label=f"controlword ({cw.object}) = 0x{value:04X}")


def _value(n: int, p: Param, got: bytes | TkError | None) -> Value:
    """The decoded answer, or the error that ended the transfer (raised)."""
    if isinstance(got, TkError):
        raise got
    value = decode(n, p, got or b"")
    if isinstance(value, TkError):
        raise value
    return value


def reset_program(model: DeviceModel, clock: Clock, nr: NodeReset, out: NodeClear,
                  timeout: float, ctx: job.JobContext) -> sdo.Program[None]:
    """One node's fault reset; see the module docstring. Never commands Operation Enabled."""
    n = nr.node_id
    sw_p, lf_p, cw_p = (model.param(x) for x in ("statusword", "last_fault", "controlword"))
    start = clock.now()
    out.code = nr.before.active_code
    out.last_fault = nr.before.last_fault
    try:
        # 1. still FAULT? (FAULT REACTION ACTIVE -> FAULT is automatic: wait for it)
        sw = int(_value(n, sw_p, (yield upload(sw_p))))
        deadline = clock.now() + REACTION_TIMEOUT
        while cia402.decode_state(sw) == "fault_reaction_active" and clock.now() < deadline:
            yield sdo.Pause(RESET_POLL)
            sw = int(_value(n, sw_p, (yield upload(sw_p))))
        out.statusword = sw
        if not sw & cia402.FAULT_BIT:
            out.status, out.message = NOT_FAULTED, "the fault was gone before the reset: " \
                                                   "nothing written"
            return
        if cia402.decode_state(sw) == "fault_reaction_active":
            raise NoResponse(f"node {n} stayed in Fault Reaction Active for "
                             f"{REACTION_TIMEOUT:g} s; nothing written", node=n,
                             hint="the drive's own fault reaction does not end: check it")
        # 2. bit 7 low; the drive sees it for one cycle
        got = yield _cw(cw_p, cia402.CW_CLEAR)
        if isinstance(got, TkError):
            raise got
        out.sent.append(cia402.CW_CLEAR)
        ctx.tell("progress", f"node {n}: 0x6040 = 0x0000", n)
        yield sdo.Pause(EDGE_PAUSE)
    except Interrupted:
        out.status = INTERRUPTED
        out.message = "interrupted before the reset edge" + (
            " (0x6040 = 0x0000 written)" if out.sent else ", nothing written")
        if out.sent:
            # a controlword write is a valid command: a fieldbus-timeout fault may be gone
            # already; the account says the state now, not the one before the write
            try:
                out.statusword = int(_value(n, sw_p, (yield upload(sw_p, critical=True))))
            except TkError:
                out.statusword = None
            if out.statusword is not None and not out.statusword & cia402.FAULT_BIT:
                out.status = CLEARED
                out.message = cleared_text(model, out) + " (interrupted before the reset " \
                                                         "edge: the 0x0000 write cleared it)"
        out.elapsed_s = clock.now() - start
        return
    except TkError as exc:
        _failed(out, exc, clock.now() - start)
        return
    interrupted = False
    try:
        # 3. the rising edge of bit 7
        out.edge_sent = True
        got = yield _cw(cw_p, cia402.CW_FAULT_RESET)
        if isinstance(got, TkError):
            raise got
        out.sent.append(cia402.CW_FAULT_RESET)
        ctx.tell("progress", f"node {n}: 0x6040 = 0x009B (fault reset edge)", n)
        # 4. poll until the fault bit clears (0x2040 keeps the most recent code: it does
        # not decide)
        deadline = clock.now() + timeout
        while True:
            sw = int(_value(n, sw_p, (yield upload(sw_p))))
            out.statusword = sw
            out.last_fault = int(_value(n, lf_p, (yield upload(lf_p))))
            out.polls += 1
            if not sw & cia402.FAULT_BIT or clock.now() >= deadline:
                break
            yield sdo.Pause(RESET_POLL)
    except Interrupted:
        interrupted = True
    except TkError as exc:
        out.error = exc
    # 5. bit 7 low again, whatever happened since the edge went out
    got = yield _cw(cw_p, cia402.CW_CLEAR, critical=True)
    if isinstance(got, TkError):
        _failed(out, got, clock.now() - start, "the final 0x6040 = 0x0000 failed: ")
        return
    out.sent.append(cia402.CW_CLEAR)
    try:
        out.controlword = int(_value(n, cw_p, (yield upload(cw_p, critical=True))))
        out.statusword = int(_value(n, sw_p, (yield upload(sw_p, critical=True))))
    except TkError as exc:
        _failed(out, exc, clock.now() - start)
        return
    out.elapsed_s = clock.now() - start
    if out.controlword != cia402.CW_CLEAR:
        _failed(out, VerifyError(f"node {n}: controlword reads back 0x{out.controlword:04X} "
                                 "after writing 0x0000", node=n), out.elapsed_s)
        return
    if out.error is not None:
        _failed(out, out.error, out.elapsed_s)
        return
    if not out.statusword & cia402.FAULT_BIT:
        out.status = CLEARED
        out.message = cleared_text(model, out)
        return
    if interrupted:
        out.status = INTERRUPTED
        out.message = "interrupted while polling; the fault is still latched (0x6040 " \
                      "ends at 0x0000)"
        return
    # the fault stays: read why, beside the code
    out.status = STILL_PRESENT
    try:
        got_why: dict[str, Value | TkError] = {}
        for name in WHY_PARAMS:
            p = model.param(name)
            raw = yield upload(p)
            if not isinstance(raw, TkError):
                v = decode(n, p, raw or b"")
                if not isinstance(v, TkError):
                    got_why[name] = v
    except Interrupted:
        got_why = {}
    lf = got_why.get("last_fault")
    still = (lf if isinstance(lf, int) else 0) or out.code
    out.code = still
    live = faults.live_of(model, got_why, nr.ident.model) if got_why else None
    out.live = live
    why = reason(model, still, live if live is not None else nr.before.live)
    out.message = f"{fault_text(model, still)} still present: {why}"


def _failed(out: NodeClear, exc: TkError, elapsed: float, prefix: str = "") -> None:
    out.status = FAILED
    out.error = exc
    out.elapsed_s = elapsed
    out.message = prefix + exc.message


def cleared_text(model: DeviceModel, o: NodeClear) -> str:
    text = f"cleared {fault_text(model, o.code)}"
    if o.code == faults.FIELDBUS_TIMEOUT:
        text += (" (the first controlword write is a valid command, which resets this fault "
                 "by itself, as the firmware reference says; the drive is left disabled)")
    if o.last_fault:
        text += f" (0x2040 still reads 0x{o.last_fault:04X}: the most recent code)"
    return text
