"""A job's Plan as a dry run shows it: the same steps ``run`` sends, nothing sent."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from tkcli.ops.job import Step
from tkcli.render.common import bus_line, schema
from tkcli.render.output import Out


class HasSteps(Protocol):
    @property
    def steps(self) -> tuple[Step, ...]: ...

    @property
    def bus(self) -> str: ...

    @property
    def simulated(self) -> bool: ...


def step_text(s: Step) -> str:
    if not s.frames:
        return s.text
    shown = ", ".join(f.text for f in s.frames)
    return f"{s.text}: frame{'s' if len(s.frames) > 1 else ''} {shown}"


def document(command: str, plan: HasSteps, skipped: Sequence[Any] = ()) -> dict[str, Any]:
    return {"schema": schema("plan"), "command": command, "dry_run": True, "bus": plan.bus,
            "simulated": plan.simulated, "steps": [s.as_dict() for s in plan.steps],
            "skipped": [{"node_id": k.node_id, "reason": k.reason} for k in skipped]}


def human(plan: HasSteps, out: Out, skipped: Sequence[Any] = ()) -> None:
    out.line(bus_line(plan.bus, plan.simulated))
    out.line("dry run: nothing is sent. The sequence would be:")
    for i, s in enumerate(plan.steps, 1):
        out.line(f"  {i}. {step_text(s)}")
    if not plan.steps:
        out.line("  (nothing to send)")
    for k in skipped:
        out.line(f"  skipped: node {k.node_id}: {k.reason}")
