"""diff: a bus file or gain profile against the live devices; exit 9 on any difference (§9).

Every node the file names is identified first. A foreign device, an ID two devices share,
a node that does not answer and a node holding another actuator than its serial pin are
differences in themselves (no 0x2000-0x2040 object is read there); the TK actuators are
read at once and compared with the one comparison of the write pipeline, so ``diff`` finds
nothing exactly where ``apply`` would write nothing.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel, Param, Value
from tkcli.device.nodes import format_nodes
from tkcli.errors import Mismatch, NoResponse, PartialFailure, TkError
from tkcli.link import Link
from tkcli.ops import compare, identity, job, write
from tkcli.ops.compare import Present, as_in_file, file_key
from tkcli.ops.identity import Identity
from tkcli.ops.profiles import BusFile, GainProfile, NodeSpec, specs_for
from tkcli.ops.write import Skip

# kinds of difference
VALUE, SERIAL, NOT_TK, SHARED, UNREACHABLE = ("value", "serial", "not_tk", "shared",
                                              "unreachable")


@dataclass(frozen=True)
class Difference:
    node_id: int
    kind: str
    param: Param | None = None
    device: Value | None = None
    file: Value | None = None
    note: str = ""
    error: TkError | None = field(default=None, compare=False)

    def text(self, model: DeviceModel) -> str:
        """One line: ``node 3: kp: device 42, file 20``."""
        if self.kind == VALUE and self.param is not None:
            return (f"node {self.node_id}: {file_key(self.param.name)}: device "
                    f"{as_in_file(model, self.param, self.device)}, file "
                    f"{as_in_file(model, self.param, self.file)}")
        if self.kind == SERIAL:
            return f"node {self.node_id}: serial: {self.note}"
        return f"node {self.node_id}: {self.note}"


@dataclass(frozen=True)
class DiffPlan:
    bus: str
    simulated: bool
    source: str
    specs: Mapping[int, NodeSpec]
    identities: Mapping[int, Identity]
    targets: tuple[Identity, ...]  # TK actuators, one device each, pin matched: to read
    found: tuple[Difference, ...]  # what the identities already told
    skipped: tuple[Skip, ...]
    steps: tuple[job.Step, ...]


def plan(link: Link, source: BusFile | GainProfile, nodes: Sequence[int] | None) -> DiffPlan:
    """Identify every node the comparison names; ``nodes`` None with a gain profile is
    every TK actuator found (foreign devices listed as skipped)."""
    gains = isinstance(source, GainProfile)
    named = specs_for(source, nodes) if not (gains and nodes is None) else None
    selection = identity.select(link, list(named) if named is not None else None)
    if named is None:
        found_tk = [i for i in selection.identities.values() if i.tk or i.shared]
        if not found_tk:
            raise NoResponse("no TK actuator answered",
                             hint="check power, wiring, termination and the bitrate (-b); "
                                  "`tkcli scan` lists what answers")
    specs = named if named is not None else specs_for(
        source, sorted(i.node_id for i in selection.identities.values() if i.tk or i.shared))
    found: list[Difference] = []
    targets: list[Identity] = []
    for n in specs:
        ident = selection.identities[n]
        if ident.shared:
            serials = ", ".join(map(str, sorted(set(ident.serials))))
            found.append(Difference(n, SHARED, note=f"answered by {max(ident.answers, 2)} "
                                                    f"devices (serials {serials or '?'})"))
        elif not ident.identified:
            err = ident.error
            found.append(Difference(n, UNREACHABLE, note="no answer: " + (
                err.message if err else "no identity"), error=err))
        elif not ident.tk:
            found.append(Difference(n, NOT_TK, note=f"not a TK actuator ({ident.describe()})"))
        elif (reason := compare.pin_mismatch(specs[n], ident)) is not None:
            found.append(Difference(n, SERIAL, device=ident.serial, file=specs[n].serial,
                                    note=reason))
        else:
            targets.append(ident)
    silent = [d for d in found if d.kind == UNREACHABLE]
    if named is not None and len(silent) == len(specs) and \
            all(isinstance(d.error, NoResponse) for d in silent):
        first = silent[0].error
        raise NoResponse(f"none of the node(s) {format_nodes(list(specs))} answered: "
                         f"{first.message if first else '?'}",
                         hint=first.hint if first else None, node=silent[0].node_id)
    steps = [*identity.identify_steps(selection.requested)]
    steps += [compare.read_step(t.node_id, False, "compare with the file") for t in targets]
    skipped = write.skips_of(selection) if named is None else ()
    return DiffPlan(link.describe(), link.simulated, source.source, specs,
                    selection.identities, tuple(targets), tuple(found),
                    tuple(s for s in skipped if s.node_id not in specs), tuple(steps))


@dataclass(frozen=True)
class NodeDiff:
    node_id: int
    identity: Identity
    differences: tuple[Difference, ...]
    equal: tuple[str, ...]  # parameters that match the file

    @property
    def same(self) -> bool:
        return not self.differences


@dataclass(frozen=True)
class DiffResult:
    plan: DiffPlan
    model: DeviceModel = field(repr=False, compare=False)
    nodes: tuple[NodeDiff, ...] = ()

    @property
    def differences(self) -> list[Difference]:
        return [d for n in self.nodes for d in n.differences]

    def failure(self) -> TkError | None:
        bad = [s for s in self.plan.skipped if s.failed]
        diffs = self.differences
        if bad:
            return PartialFailure(
                f"{len(bad)} node(s) could not be identified and were not compared: "
                + "; ".join(f"node {s.node_id}: {s.reason}" for s in bad)
                + (f"; {len(diffs)} difference(s) on the others" if diffs else ""),
                node=bad[0].node_id, failed=[s.node_id for s in bad])
        if not diffs:
            return None
        lines = [d.text(self.model) for d in diffs]
        return Mismatch(f"{len(diffs)} difference(s) from {self.plan.source}: "
                        + "; ".join(lines[:5]) + ("; ..." if len(lines) > 5 else ""),
                        node=diffs[0].node_id, differences=len(diffs),
                        hint="`tkcli apply` of the same file with --dry-run shows what it "
                             "would write")


def run(link: Link, plan: DiffPlan, ctx: job.JobContext) -> DiffResult:
    """Read the TK actuators at once and compare each with the file."""
    model = link.model
    present = compare.read_present(link, list(plan.targets))
    by_node: dict[int, list[Difference]] = {}
    equal: dict[int, tuple[str, ...]] = {}
    for d in plan.found:
        by_node.setdefault(d.node_id, []).append(d)
    for t in plan.targets:
        now = present[t.node_id]
        if not isinstance(now, Present):
            by_node.setdefault(t.node_id, []).append(Difference(
                t.node_id, UNREACHABLE, note=f"cannot read it: {now.message}", error=now))
            continue
        deltas, same = compare.compare(model, plan.specs[t.node_id], now)
        equal[t.node_id] = tuple(same)
        by_node[t.node_id] = [Difference(t.node_id, VALUE, d.param, d.current, d.target)
                              for d in deltas]
    nodes = tuple(NodeDiff(n, plan.identities[n], tuple(by_node.get(n, ())),
                           equal.get(n, ())) for n in plan.specs)
    return DiffResult(plan, model, nodes)
