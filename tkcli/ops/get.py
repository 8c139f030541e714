"""get: named parameters of one node, as a script wants them (DESIGN §5, §6).

The identity is read first. A TK parameter (0x2000 and up: the TK objects and CiA 402)
is read only on a TK actuator: on another vendor's device it is refused (exit 9) before
anything of it is read. The CiA 301 objects (serial, device_name, heartbeat, ...) are the
same on every device and are read anywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from tkcli.device.model import DeviceModel, Param
from tkcli.errors import PartialFailure, TkError, UsageError
from tkcli.link import Link
from tkcli.ops import identity, job
from tkcli.ops.identity import Identity
from tkcli.ops.values import Reading, ambiguous, read_per_node, readings

CIA301_END = 0x2000  # objects below are the communication profile (CiA 301)


def tk_only(param: Param) -> bool:
    return param.index >= CIA301_END


@dataclass(frozen=True)
class GetPlan:
    bus: str
    simulated: bool
    model: DeviceModel = field(repr=False, compare=False)
    identity: Identity = field(repr=False)
    params: tuple[Param, ...] = ()
    raw: bool = False
    steps: tuple[job.Step, ...] = ()

    @property
    def node_id(self) -> int:
        return self.identity.node_id


def plan(link: Link, node_id: int, params: Sequence[Param], raw: bool = False) -> GetPlan:
    """Identify the node; refuse TK parameters on other devices and shared IDs."""
    ps = tuple(dict.fromkeys(params))  # each once, in the order given
    if not ps:
        raise UsageError("name at least one parameter")
    ident = identity.select(link, [node_id]).identities[node_id]
    if ident.shared:
        raise ambiguous(ident)
    if not ident.identified:
        assert ident.error is not None
        raise ident.error
    foreign = [p for p in ps if tk_only(p)] if not ident.tk else []
    if foreign:
        names = ", ".join(f"{p.name} ({p.object})" for p in foreign)
        raise identity.not_tk_error(
            ident, f"{names} {'is' if len(foreign) == 1 else 'are'} read only on TK "
                   "actuators (CiA 301 objects such as serial, device_name, heartbeat are "
                   "read on any device)")
    steps = [*identity.identify_steps([node_id])]
    steps += [job.read_step(node_id, f"{p.name} ({p.object})", p.index, p.subindex)
              for p in ps]
    return GetPlan(link.describe(), link.simulated, link.model, ident, ps, raw, tuple(steps))


@dataclass(frozen=True)
class GetResult:
    plan: GetPlan
    readings: tuple[Reading, ...]

    def failure(self) -> TkError | None:
        errors = [r.error for r in self.readings if r.error is not None]
        if not errors:
            return None
        if len(errors) == len(self.readings):
            return errors[0]
        return PartialFailure(
            f"{len(errors)} of {len(self.readings)} parameters of node {self.plan.node_id} "
            "could not be read: " + "; ".join(e.message for e in errors),
            node=self.plan.node_id,
            failed=[r.param.name for r in self.readings if r.error is not None])


def run(link: Link, plan: GetPlan, ctx: job.JobContext) -> GetResult:
    n = plan.node_id
    got = read_per_node(link, {n: list(plan.params)}, ctx.stop)[n]
    return GetResult(plan, tuple(readings(plan.model, plan.params, got,
                                          plan.identity.model)))
