"""status: NMT state, CiA 402 state, mode, temperatures and fault of every node.

CANopen has no SDO object for the NMT state: a node tells it only in its heartbeat
(0x700 + id, the state byte). Heartbeats are listened for while the nodes are read, for
at most one period of the slowest producer (0x1017) plus a margin, capped by ``listen``;
a node whose heartbeat is off or not heard has NMT state None ("?"). A node that answers
no SDO but whose heartbeat says STOPPED is shown as such: that is its state, not a
failure. A device of another vendor is read for its heartbeat time (0x1017, CiA 301)
and listened to, nothing else; a shared ID is not read (the answers are ambiguous).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device import cia402
from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import TkError
from tkcli.link import Link, frames
from tkcli.ops import identity, job
from tkcli.ops.identity import Identity
from tkcli.ops.values import ambiguous, read_failure, read_per_node

TK_PARAMS = ("statusword", "control_mode", "winding_temp", "housing_temp", "last_fault",
             "heartbeat")
FOREIGN_PARAMS = ("heartbeat",)
# beyond one heartbeat period: the producer's timer and a busy machine may be late
MARGIN_S = 0.1
MARGIN_SHARE = 0.1
SILENT_LISTEN_S = 1.0  # a node that answers no SDO (STOPPED?) and whose period is unknown


@dataclass(frozen=True)
class StatusPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    nodes: tuple[Identity, ...] = ()
    listen: float = 1.5
    steps: tuple[job.Step, ...] = ()


def _names(ident: Identity) -> tuple[str, ...]:
    if ident.shared or not ident.identified:
        return ()
    return TK_PARAMS if ident.tk else FOREIGN_PARAMS


def plan(link: Link, nodes: Sequence[int] | None, listen: float = 1.5) -> StatusPlan:
    """Identify ``nodes`` (None: every node that answers a probe); ``listen`` is the
    longest wait for heartbeats, in seconds."""
    selection = identity.select(link, nodes)
    idents = tuple(selection.identities[n] for n in sorted(selection.identities))
    steps = [*identity.identify_steps(nodes)]
    for ident in idents:
        names = _names(ident)
        if names:
            steps.append(job.reads_step(ident.node_id, ", ".join(names),
                                        "" if ident.tk else "not TK: CiA 301 only"))
    steps.append(job.Step(None, job.LISTEN, "listen for heartbeats (NMT state): one "
                                            f"period of 0x1017 plus a margin, at most "
                                            f"{listen:g} s"))
    return StatusPlan(link.describe(), link.simulated, link.model, idents, listen,
                      tuple(steps))


@dataclass
class NodeStatus:
    identity: Identity
    nmt_state: str | None = None  # from a heartbeat; None = not heard
    nmt_source: str = "none"  # "heartbeat", "boot-up" or "none"
    heartbeat_ms: int | None = None
    statusword: int | None = None
    control_mode: int | None = None
    winding_temp: float | None = None
    housing_temp: float | None = None
    last_fault: int | None = None
    error: TkError | None = None

    @property
    def node_id(self) -> int:
        return self.identity.node_id

    @property
    def kind(self) -> str:
        return self.identity.kind

    @property
    def drive_state(self) -> str | None:
        return None if self.statusword is None else cia402.decode_state(self.statusword)

    @property
    def faulted(self) -> bool | None:
        return None if self.statusword is None else cia402.is_faulted(self.statusword, None)

    @property
    def failed(self) -> bool:
        """Not answering, and not known to be STOPPED (where no SDO is answered)."""
        return self.error is not None and self.nmt_state != "stopped"


@dataclass
class StatusResult:
    plan: StatusPlan
    nodes: list[NodeStatus]

    def failure(self) -> TkError | None:
        problems = [(s.node_id, s.error) for s in self.nodes
                    if s.failed and s.error is not None]
        return read_failure("status", problems, len(self.nodes))


_NOT_ASKED = TkError("not read")  # a value status does not read on this kind of device


def _int(v: Value | TkError) -> int | None:
    return v if isinstance(v, int) else None


def _temp(v: Value | TkError) -> float | None:
    return round(float(v), 2) if isinstance(v, (int, float)) else None


def _fill(s: NodeStatus, named: dict[str, Value | TkError]) -> None:
    errs = [v for v in named.values() if isinstance(v, TkError)]
    if errs and len(errs) == len(named):
        s.error = errs[0]
        return
    s.statusword = _int(named.get("statusword", _NOT_ASKED))
    s.control_mode = _int(named.get("control_mode", _NOT_ASKED))
    s.last_fault = _int(named.get("last_fault", _NOT_ASKED))
    s.heartbeat_ms = _int(named.get("heartbeat", _NOT_ASKED))
    s.winding_temp = _temp(named.get("winding_temp", _NOT_ASKED))
    s.housing_temp = _temp(named.get("housing_temp", _NOT_ASKED))


def _listen_for(out: Sequence[NodeStatus], cap: float) -> float:
    periods = [s.heartbeat_ms / 1000.0 for s in out if s.heartbeat_ms]
    wait = max(periods, default=0.0)
    wait = wait * (1 + MARGIN_SHARE) + MARGIN_S if wait else 0.0
    if any(s.error is not None for s in out):
        wait = max(wait, SILENT_LISTEN_S + MARGIN_S)  # a silent node may be STOPPED
    return min(cap, wait)


def run(link: Link, plan: StatusPlan, ctx: job.JobContext) -> StatusResult:
    model = plan.model
    clock = link.clock
    ids = {i.node_id for i in plan.nodes}

    def heartbeat(cob: int, data: bytes) -> bool:
        return (cob - frames.HEARTBEAT) in ids and len(data) >= 1

    out = {i.node_id: NodeStatus(i) for i in plan.nodes}
    with link.capture(heartbeat) as cap:
        start = clock.now()
        wanted: dict[int, list[Param]] = {i.node_id: [model.param(n) for n in _names(i)]
                                          for i in plan.nodes}
        got = read_per_node(link, wanted, ctx.stop)
        for ident in plan.nodes:
            s = out[ident.node_id]
            if ident.shared:
                s.error = ambiguous(ident)
            elif not ident.identified:
                s.error = ident.error
            else:
                _fill(s, {p.name: v for p, v in zip(wanted[ident.node_id],
                                                     got[ident.node_id])})
        deadline = start + _listen_for(list(out.values()), plan.listen)
        seen = 0
        heard: dict[int, tuple[str, str]] = {}
        while True:
            fresh = cap.since(seen, max(0.0, min(0.05, deadline - clock.now())))
            seen += len(fresh)
            for f in fresh:
                byte = f.data[0] & 0x7F
                src = "boot-up" if byte == 0 else "heartbeat"
                heard[f.cob_id - frames.HEARTBEAT] = (
                    frames.NMT_STATES.get(byte, f"0x{byte:02X}"), src)
            expecting = [s for s in out.values() if s.node_id not in heard
                         and not s.identity.shared and (s.heartbeat_ms or s.error)]
            if not expecting or clock.now() >= deadline:
                break
    for n, (state, src) in heard.items():
        if out[n].identity.shared:
            continue  # whose heartbeat was it?
        out[n].nmt_state = "pre-operational" if src == "boot-up" else state
        out[n].nmt_source = src
    return StatusResult(plan, [out[i.node_id] for i in plan.nodes])
