"""apply: bring the devices to a bus file or gain profile, on the one write pipeline (§9).

``plan`` identifies the nodes first (a foreign device or a shared ID named by the file or
``--nodes`` refuses the whole apply before any download), skips a node whose serial is not
the file's pin, reads the present values of the others in one pipelined batch, and keeps
only the differences, in the order heartbeat, gains, mode. ``run`` is the write pipeline's
(backups inside it, every write read back, one save per node, every node at once).

Bitrates are never changed here: a node whose baud differs from the file's stops the whole
apply before any write, pointing at ``tkcli set-baud`` (a node whose bitrate changes alone
vanishes from the bus at its next reset).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel
from tkcli.device.nodes import format_nodes
from tkcli.errors import Mismatch, PartialFailure, TkError, UsageError
from tkcli.link import Link
from tkcli.ops import bus_time, compare, identity, job, write
from tkcli.ops.bus_time import BusTime
from tkcli.ops.compare import Delta, Present, as_in_file, file_key
from tkcli.ops.identity import Identity
from tkcli.ops.profiles import BusFile, GainProfile, NodeSpec, specs_for
from tkcli.ops.write import NOTHING_WRITTEN, NodeWrites, Skip, Write, WritePlan, WriteResult


@dataclass(frozen=True)
class ApplyPlan(WritePlan):
    """The write plan of the differences, with what the file said and what already held."""

    source: str = ""
    equal: Mapping[int, tuple[str, ...]] = field(default_factory=dict)
    pinned_out: tuple[int, ...] = ()  # skipped: another actuator than the file's pin

    @property
    def steps(self) -> tuple[job.Step, ...]:
        out = list(self.reads)
        for nw in self.nodes:
            out.append(job.Step(nw.node_id, job.NOTE, node_summary(self.model, nw)))
            out += nw.steps(self.model)
        return tuple(out)


def node_summary(model: DeviceModel, nw: NodeWrites) -> str:
    """``node 3 (serial 24110005, TK-A80): kp 42 -> 20, mode position -> impedance``."""
    ident = nw.ident
    who = ", ".join(x for x in (f"serial {ident.serial}" if ident.serial is not None else "",
                                ident.model_name or "") if x)
    head = f"node {nw.node_id}" + (f" ({who})" if who else "")
    if not nw.writes:
        return f"{head}: no changes"
    text = f"{head}: " + ", ".join(
        f"{file_key(w.param.name)} {as_in_file(model, w.param, w.before)} -> "
        f"{as_in_file(model, w.param, w.value)}" for w in nw.writes)
    if nw.enabled:
        text += " [drive ENABLED: the new values act on the joint at once]"
    return text


@dataclass
class ApplyResult(WriteResult):
    """The write pipeline's result; a file whose every pin names another actuator is a
    mismatch (exit 9), not a partial failure."""

    bus: BusTime | None = None  # the whole job's bus time (plan's reads included)

    def failure(self) -> TkError | None:
        err = super().failure()
        p = self.plan
        if err is None or self.interrupted or self.outcomes or not isinstance(p, ApplyPlan):
            return err
        if all(s.node_id in p.pinned_out for s in p.skipped if s.failed):
            return Mismatch(
                "no node applied: " + "; ".join(f"node {s.node_id}: {s.reason}"
                                                for s in p.skipped if s.failed),
                node=p.pinned_out[0], skipped=list(p.pinned_out),
                hint="the file's serial pins name other actuators; check the wiring, or "
                     "remove the serial lines to apply by node ID")
        return err


def run(link: Link, plan: WritePlan, ctx: job.JobContext) -> ApplyResult:
    """The write pipeline's run (backups, write + read back, one save per node)."""
    done = write.run(link, plan, ctx)
    return ApplyResult(done.plan, done.outcomes, done.interrupted, bus_time.of(link))


def plan(link: Link, source: BusFile | GainProfile, nodes: Sequence[int] | None,
         save: bool) -> ApplyPlan:
    """Identity, pins, rated torque, present values, the differences: the plan.

    ``nodes`` picks nodes of a bus file; for a gain profile it names the nodes (None: every
    TK actuator found, foreign devices listed as skipped). Raises before any write."""
    model = link.model
    gains = isinstance(source, GainProfile)
    named = specs_for(source, nodes) if not (gains and nodes is None) else None
    selection = identity.select(link, list(named) if named is not None else None)
    targets = selection.require_targets(NOTHING_WRITTEN)
    specs = named if named is not None else specs_for(source, [t.node_id for t in targets])
    pinned = [Skip(t.node_id, reason, True, t) for t in targets
              if (reason := compare.pin_mismatch(specs[t.node_id], t)) is not None]
    out = {s.node_id for s in pinned}
    work = [t for t in targets if t.node_id not in out]
    for t in work:
        _check_rated_torque(source, specs[t.node_id], t)
    present = _readable(compare.read_present(link, work, statusword=True))
    nodes_out: list[NodeWrites] = []
    equal: dict[int, tuple[str, ...]] = {}
    bauds: list[tuple[int, Delta]] = []
    for t in work:
        now = present[t.node_id]
        deltas, same = compare.compare(model, specs[t.node_id], now)
        bauds += [(t.node_id, d) for d in deltas if d.param.name == "baud"]
        writes = tuple(Write(d.param, d.target, d.current) for d in deltas
                       if d.param.name != "baud")
        equal[t.node_id] = tuple(same)
        nodes_out.append(NodeWrites(t, writes, save, now.config, now.drive_state))
    if bauds:
        raise baud_refusal(model, bauds)
    reads = [*identity.identify_steps(selection.requested)]
    reads += [compare.read_step(t.node_id, True, "present values" +
                                (", backup" if save else "")) for t in work]
    skipped = sorted([*pinned, *(write.skips_of(selection) if selection.all else ())],
                     key=lambda s: s.node_id)
    profile = source.name if isinstance(source, GainProfile) else None
    return ApplyPlan(
        "apply", link.describe(), link.simulated, model, tuple(nodes_out), save,
        tuple(skipped), tuple(reads), {"file": source.source, "profile": profile},
        source=source.source, equal=equal, pinned_out=tuple(sorted(out)))


def _check_rated_torque(source: BusFile | GainProfile, spec: NodeSpec, ident: Identity) \
        -> None:
    """τ_sat above the node's rated torque: exit 2 naming the file's line and key."""
    if isinstance(source, GainProfile):
        source.check_rated_torque(ident.rated_torque_nm, node=ident.node_id)
    else:
        spec.check_rated_torque(ident.rated_torque_nm, source.source)


def _readable(present: Mapping[int, Present | TkError]) -> dict[int, Present]:
    """Every node's present values, or the refusal: all must answer before any write."""
    failed = [(n, p) for n, p in present.items() if isinstance(p, TkError)]
    if not failed:
        return {n: p for n, p in present.items() if isinstance(p, Present)}
    if len(present) == 1:
        raise write.annotate(failed[0][1], NOTHING_WRITTEN)
    raise PartialFailure(
        "could not read " + "; ".join(f"node {n}: {e.message}" for n, e in failed)
        + "; nothing was written to any node", node=failed[0][0],
        failed=[n for n, _ in failed],
        hint="every node must answer before the change; `--nodes` applies the file to "
             "the others, `tkcli scan` lists what answers")


def baud_refusal(model: DeviceModel, bauds: Sequence[tuple[int, Delta]]) -> UsageError:
    """apply never changes a bitrate: the whole apply stops, pointing at set-baud."""
    parts = [f"node {n} is at {as_in_file(model, d.param, d.current)}, the file says "
             f"{as_in_file(model, d.param, d.target)}" for n, d in bauds]
    first, delta = bauds[0]
    target = as_in_file(model, delta.param, delta.target)
    ids = [n for n, d in bauds if d.target == delta.target]
    return UsageError(
        "apply does not change bitrates (a node would vanish from this bus at its next "
        f"reset): {'; '.join(parts)}; {NOTHING_WRITTEN}", node=first,
        hint=f"change the bitrate first with `tkcli set-baud {format_nodes(ids)} {target}`, "
             "or remove baud from the file")


def question(plan: ApplyPlan) -> str:
    """The confirmation on a terminal: what will change, on which nodes."""
    changing = [nw.node_id for nw in plan.nodes if nw.writes]
    what = (f"write the differences on node(s) {format_nodes(changing)}" if changing
            else "write nothing (every node holds the file)")
    save = f"; save node(s) {format_nodes([nw.node_id for nw in plan.nodes])}" \
        if plan.save and plan.nodes else ""
    return f"apply {plan.source}: {what}{save}?"
