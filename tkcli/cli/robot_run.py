"""``apply``, ``diff`` and ``dump`` of ``ROBOT.yaml``: the whole robot at once, its buses in
parallel (DESIGN §12, §15). Each bus gets the bus file of its joints
(:func:`tkcli.ops.robot_buses.bus_files`) and the command's own job (plan + run) on its own
Link, in a thread of its own; the result is one ``tkcli.buses/1`` document (each bus's
own document inside) or a table with a bus column, and the worst exit code (§6).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.types import NodesType
from tkcli.errors import TkError, UsageError

if TYPE_CHECKING:
    from tkcli.cli.fanout import Part
    from tkcli.cli.runtime import Runtime
    from tkcli.link import Link
    from tkcli.ops.profiles import BusFile


def _robot(rt: Runtime, file: str, nodes: object) -> tuple[Any, dict[str, BusFile]]:
    from tkcli.ops.robot import load_robot
    from tkcli.ops.robot_buses import bus_files

    if nodes is not None:
        raise UsageError("--nodes with a robot file: the robot's joints are the nodes; "
                         "edit the robot file, or dump/apply a bus file for a subset")
    robot = load_robot(file, rt.model)
    return robot, bus_files(robot)


def apply(rt: Runtime, file: str, nodes: object, save: bool, dry_run: bool,
          yes: bool) -> None:
    """Plan every bus (in parallel), confirm once, run every bus (in parallel)."""
    from tkcli import buses
    from tkcli.cli import buses as cli_buses
    from tkcli.ops import apply as job
    from tkcli.render import apply as render_apply
    from tkcli.render import plan as render_plan

    robot, files = _robot(rt, file, nodes)
    rt.gate(len(robot.joints) > 1, yes, dry_run)
    with cli_buses.open_many(rt, cli_buses.of_robot(rt, robot)) as links:
        plans = buses.on_each(links, lambda name, link: job.plan(link, files[name], None,
                                                                  save))
        if rt.dry(dry_run):
            if not rt.json:
                out = rt.out()
                for name, p in plans.items():
                    out.line(f"bus {name}:")
                    if not isinstance(p, TkError):
                        render_plan.human(p, out, getattr(p, "skipped", ()))
            _report(rt, [_part(name, plan, lambda p: render_plan.document(
                "apply", p, getattr(p, "skipped", ()))) for name, plan in plans.items()],
                human=rt.json)
            return
        ready = {n: links[n] for n, p in plans.items() if not isinstance(p, TkError)}
        if ready:
            questions = [f"bus {n}: {job.question(p)}" for n, p in plans.items()
                         if not isinstance(p, TkError)]
            rt.confirm("; ".join(questions), yes)
        results = buses.on_each(ready, lambda name, link: job.run(
            link, plans[name], rt.job_context()))  # type: ignore[arg-type]
    done: dict[str, Any] = {**{n: p for n, p in plans.items() if isinstance(p, TkError)},
                            **results}
    _report(rt, [_part(n, done[n], render_apply.document) for n in plans])


def diff(rt: Runtime, file: str, nodes: object) -> None:
    from tkcli import buses
    from tkcli.cli import buses as cli_buses
    from tkcli.ops import diff as job
    from tkcli.render import diff as render_diff

    robot, files = _robot(rt, file, nodes)

    def one(name: str, link: Link) -> Any:
        return job.run(link, job.plan(link, files[name], None), rt.job_context())

    with cli_buses.open_many(rt, cli_buses.of_robot(rt, robot)) as links:
        results = buses.on_each(links, one)
    _report(rt, [_part(n, r, render_diff.document) for n, r in results.items()])


def _part(name: str, outcome: Any, document: Callable[[Any], dict[str, Any]]) -> Part:
    """One bus's Part: its document, or the error (with the document inside)."""
    from tkcli.cli.fanout import Part, error_doc

    part = Part(name)
    if isinstance(outcome, TkError):
        part.code = outcome.exit_code
        part.docs.append(error_doc(outcome))
        return part
    doc = document(outcome)
    failure = outcome.failure() if hasattr(outcome, "failure") else None
    if failure is None:
        part.docs.append(doc)
        return part
    part.code = failure.exit_code
    err = error_doc(failure)
    err["error"]["result"] = doc
    part.docs.append(err)
    return part


def _report(rt: Runtime, parts: list[Part], human: bool = True) -> None:
    from tkcli.cli.fanout import report

    report(rt, parts, human=human)


class NodesOrRobot(NodesType):
    """NODES, or a robot file (``dump ROBOT.yaml``: the robot's joints on each bus)."""

    name = "nodes"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Any:
        from tkcli.ops.robot_buses import is_robot_file

        if isinstance(value, str) and is_robot_file(value):
            return RobotFile(value)
        return super().convert(value, param, ctx)


@dataclass(frozen=True)
class RobotFile:
    path: str


def dump(rt: Runtime, file: str, output: Path | None) -> None:
    """The robot's joints on each bus, read in parallel: one bus file per bus (``-o`` with
    ``{bus}`` in the path), or on stdout each bus's bus file after a ``# bus NAME`` line."""
    from tkcli import buses
    from tkcli.cli import buses as cli_buses
    from tkcli.ops import dump as job
    from tkcli.ops.robot import load_robot
    from tkcli.render import dump as render_dump

    if output is not None and "{bus}" not in str(output):
        raise UsageError(f"dump -o {output} of a robot on several buses: one file per bus "
                         "needs {bus} in the path, e.g. -o dump-{bus}.yaml")
    robot = load_robot(file, rt.model)

    def one(name: str, link: Link) -> Any:
        ids = sorted(j.node_id for j in robot.joints_on(name))
        where = None if output is None else Path(str(output).replace("{bus}", name))
        return job.run(link, job.plan(link, ids, where), rt.job_context())

    with cli_buses.open_many(rt, cli_buses.of_robot(rt, robot)) as links:
        results = buses.on_each(links, one)
    if output is None and not rt.json:
        out = rt.out()
        for name, r in results.items():
            if not isinstance(r, TkError):
                out.line(f"# bus {name}")
                render_dump.human(r, out)
        _report(rt, [_part(n, r, render_dump.document) for n, r in results.items()],
                human=False)
        return
    _report(rt, [_part(n, r, render_dump.document) for n, r in results.items()])
