"""tkcli diff."""

from __future__ import annotations

import click

from tkcli.cli.complete import complete_profile_files
from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODES, NodeList


@click.command("diff", epilog="""\b
Examples:
  tkcli -i sim diff bus.yaml            # exit 0: the bus matches; 9: differences
  tkcli -i sim diff bus.yaml --nodes 3
  tkcli -i sim diff soft --nodes 1-6    # a gain profile against nodes 1-6
  tkcli diff robot.yaml                 # a robot file: every bus, in parallel

REAL32 values (gains) are equal within float32 precision (relative 1e-6), the
comparison apply uses, so diff finds nothing exactly where apply would write
nothing. Exit 9 names each node, parameter, device value and file value; a node
that does not answer, is not a TK actuator, is shared by two devices or holds
another serial than its pin is a difference too. Exit 4 when no node answered.""")
@click.argument("file", shell_complete=complete_profile_files)
@click.option("--nodes", type=NODES, default=None, metavar="NODES",
              help="Compare only these nodes of the file (needed for a gain profile; "
                   "'all' is every TK actuator found).")
@json_option
def diff(file: str, nodes: NodeList | None) -> None:
    """Compare a bus file (or gain profile) with the devices: exit 9 on any difference."""
    from tkcli.ops import diff as job
    from tkcli.ops.profiles import load_file, specs_for
    from tkcli.render import diff as render_diff

    rt = runtime()
    from tkcli.ops.robot_buses import is_robot_file

    if is_robot_file(file):  # the whole robot, its buses in parallel
        from tkcli.cli import robot_run

        robot_run.diff(rt, file, nodes)
        return
    source = load_file(file, rt.model)
    ids = nodes.as_list() if nodes is not None else None
    if nodes is None or ids is not None:
        specs_for(source, ids)  # the node choice fits the file: before the bus is opened
    with rt.link() as link:
        plan = job.plan(link, source, ids)
        rt.execute(link, "diff", plan, job.run, render_diff)
