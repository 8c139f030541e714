"""mode: read or set the control mode (0x2020) of one or many nodes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from tkcli.device.model import DeviceModel, Value
from tkcli.errors import NoResponse, PartialFailure, TkError
from tkcli.link import Link
from tkcli.ops import identity, job, write
from tkcli.ops.identity import Identity, Selection
from tkcli.ops.read_guard import readable

run = write.run


def parse_mode(model: DeviceModel, text: str) -> int:
    """``impedance`` or ``32`` -> 32; UsageError naming the modes (and the one a typo
    probably meant) otherwise."""
    return model.parse_mode(text)


def plan(link: Link, nodes: Sequence[int] | None, value: int, save: bool) -> write.WritePlan:
    pairs = [(link.model.param("control_mode"), value)]
    selection = identity.select(link, nodes)
    return write.plan_writes(link, selection, "mode", lambda ident: pairs, save)


@dataclass(frozen=True)
class ReadPlan:
    bus: str
    simulated: bool
    selection: Selection
    targets: tuple[Identity, ...]
    steps: tuple[job.Step, ...]
    unidentified: tuple[Identity, ...] = ()  # answered, but not identified: listed, exit 7
    skipped: tuple[write.Skip, ...] = ()  # 'all': other vendors' devices (not a failure)


@dataclass(frozen=True)
class ModeReading:
    node_id: int
    value: Value | None
    name: str | None
    error: TkError | None = None


@dataclass(frozen=True)
class ReadResult:
    plan: ReadPlan
    readings: tuple[ModeReading, ...]

    def failure(self) -> TkError | None:
        errors = [r.error for r in self.readings if r.error is not None]
        if not errors:
            return None
        if len(errors) == len(self.readings):
            return errors[0] if len(errors) == 1 else NoResponse(
                "no node answered the read of 0x2020: " + errors[0].message,
                node=self.readings[0].node_id)
        failed = [r.node_id for r in self.readings if r.error]
        return PartialFailure(f"{len(errors)} of {len(self.readings)} nodes could not be "
                              "read: " + "; ".join(f"node {r.node_id}: {r.error.message}"
                                                   for r in self.readings if r.error),
                              node=failed[0], failed=failed)


def plan_read(link: Link, nodes: Sequence[int] | None) -> ReadPlan:
    """The TK actuators to read; with 'all', the nodes that answered but could not be
    identified are kept to be listed (DESIGN §6: exit 7), other vendors' are skipped."""
    selection = identity.select(link, nodes)
    if nodes is None:
        ok = readable(selection, READ_ONLY)
        targets, silent, skipped = list(ok.targets), ok.unidentified, ok.skipped
    else:
        targets, silent, skipped = selection.require_targets(READ_ONLY), (), ()
    steps = [*identity.identify_steps(nodes)]
    p = link.model.param("control_mode")
    steps += [job.read_step(t.node_id, f"{p.name} ({p.object})", p.index, p.subindex)
              for t in targets]
    return ReadPlan(link.describe(), link.simulated, selection, tuple(targets), tuple(steps),
                    silent, skipped)


READ_ONLY = "0x2020 is read only on TK actuators"


def run_read(link: Link, plan: ReadPlan, ctx: job.JobContext) -> ReadResult:
    model = link.model
    p = model.param("control_mode")
    ids = [t.node_id for t in plan.targets]
    values = link.read_many(ids, [p])
    out = []
    for n in ids:
        v = values[n][0]
        if isinstance(v, TkError):
            out.append(ModeReading(n, None, None, v))
        else:
            out.append(ModeReading(n, v, model.mode_names.get(int(v), "unknown")
                                   if isinstance(v, int) else None))
    for ident in plan.unidentified:
        err = ident.error or NoResponse(f"node {ident.node_id} could not be identified",
                                        node=ident.node_id)
        out.append(ModeReading(ident.node_id, None, None, err))
    return ReadResult(plan, tuple(sorted(out, key=lambda r: r.node_id)))
