"""info: everything a node tells about itself and its configuration (DESIGN §5).

The identity comes first (pipelined across the nodes). A TK actuator is then read whole
(every named parameter, in SI units for its model); a device of another vendor only its
CiA 301 objects (0x1000, 0x1008, 0x1009, 0x100A, 0x1018), since its 0x2000-0x2040 mean
something else there; a shared ID nothing (two devices' answers cannot be told apart).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel, Param, Value
from tkcli.errors import DeviceRefused, InvalidAnswer, TkError
from tkcli.link import Link
from tkcli.ops import identity, job
from tkcli.ops.identity import Identity, Selection
from tkcli.ops.values import Reading, ambiguous, read_failure, read_per_node, reading

# what CiA 301 defines the same for every device; all a foreign node is asked
CIA301_PARAMS = ("device_type", "device_name", "hardware_version", "software_version",
                 "vendor_id", "product_code", "revision", "serial")
# already known from the identity: not read a second time
FROM_IDENTITY = ("vendor_id", "product_code", "revision", "serial", "device_type")


def params_for(model: DeviceModel, ident: Identity) -> list[Param]:
    """What info shows of a node: all of a TK actuator, the CiA 301 identity of others."""
    if ident.tk:
        return list(model.params.values())
    return [model.param(n) for n in CIA301_PARAMS]


def _known(ident: Identity, name: str) -> Value | None:
    v = {"vendor_id": ident.vendor_id, "product_code": ident.product_code,
         "revision": ident.revision, "serial": ident.serial,
         "device_type": ident.device_type}.get(name)
    return v if name in FROM_IDENTITY else None


@dataclass(frozen=True)
class InfoPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    selection: Selection = field(repr=False)
    nodes: tuple[Identity, ...] = ()
    steps: tuple[job.Step, ...] = ()


def plan(link: Link, nodes: Sequence[int] | None) -> InfoPlan:
    """Identify ``nodes`` (None: every node that answers a probe)."""
    model = link.model
    selection = identity.select(link, nodes)
    idents = tuple(selection.identities[n] for n in sorted(selection.identities))
    steps = [*identity.identify_steps(nodes)]
    for ident in idents:
        if ident.shared or not ident.identified:
            continue
        names = [p.name for p in params_for(model, ident)
                 if _known(ident, p.name) is None]
        what = "every TK parameter" if ident.tk else "CiA 301 objects only (not TK)"
        steps.append(job.reads_step(ident.node_id, ", ".join(names), what))
    return InfoPlan(link.describe(), link.simulated, model, selection, idents, tuple(steps))


@dataclass(frozen=True)
class NodeInfo:
    identity: Identity
    readings: tuple[Reading, ...] = ()
    error: TkError | None = None

    @property
    def node_id(self) -> int:
        return self.identity.node_id

    @property
    def kind(self) -> str:
        return self.identity.kind

    def reading(self, name: str) -> Reading | None:
        return next((r for r in self.readings if r.param.name == name), None)


@dataclass(frozen=True)
class InfoResult:
    plan: InfoPlan
    nodes: tuple[NodeInfo, ...]

    def failure(self) -> TkError | None:
        problems = [(n.node_id, n.error) for n in self.nodes if n.error is not None]
        return read_failure("info", problems, len(self.nodes))


def _node_error(readings: Sequence[Reading]) -> TkError | None:
    """A node failed when it stopped answering or answered nonsense; an object it does not
    have (SDO abort) is its answer, shown with that parameter."""
    for r in readings:
        e = r.error
        if e is not None and (not isinstance(e, DeviceRefused) or isinstance(e, InvalidAnswer)):
            return e
    return None


def run(link: Link, plan: InfoPlan, ctx: job.JobContext) -> InfoResult:
    model = plan.model
    asked = {i.node_id: [p for p in params_for(model, i) if _known(i, p.name) is None]
             for i in plan.nodes if i.identified and not i.shared}
    got = read_per_node(link, asked, ctx.stop)
    out: list[NodeInfo] = []
    for ident in plan.nodes:
        n = ident.node_id
        if ident.shared:
            out.append(NodeInfo(ident, error=ambiguous(ident)))
            continue
        if not ident.identified:
            out.append(NodeInfo(ident, error=ident.error))
            continue
        values = dict(zip((p.name for p in asked[n]), got[n]))
        rs: list[Reading] = []
        for p in params_for(model, ident):
            known = _known(ident, p.name)
            v = known if known is not None else values[p.name]
            rs.append(reading(model, p, v, ident.model))
        out.append(NodeInfo(ident, tuple(rs), _node_error(rs)))
    return InfoResult(plan, tuple(out))
