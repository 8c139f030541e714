"""tkcli dump."""

from __future__ import annotations

from pathlib import Path

import click

from tkcli.cli.robot_run import NodesOrRobot, RobotFile
from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NodeList


@click.command("dump", epilog="""\b
Examples:
  tkcli -i sim dump all -o bus.yaml     # the whole bus, to a file (written atomically)
  tkcli -i sim dump 3                   # one node, YAML on stdout
  tkcli -i sim dump 1-6 --json
  tkcli dump robot.yaml -o dump-{bus}.yaml   # a robot file: its joints, every bus

The file is a bus file (format: tkcli-bus): per node its serial (a pin: apply skips
a node with another serial), baud, mode, heartbeat and impedance gains. `tkcli diff
FILE` compares it with the bus; `tkcli apply FILE` brings a bus to it. Only TK
actuators are dumped: a foreign device named by ID is refused (exit 9), `all` lists
the foreign devices it skips. Nodes that cannot be read are listed and left out of
the file (exit 7).""")
@click.argument("nodes", type=NodesOrRobot())
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              metavar="FILE", help="Write the bus file here (atomically) instead of stdout.")
@json_option
def dump(nodes: NodeList | RobotFile, output: Path | None) -> None:
    """Write a bus file of NODES from the live devices.

    NODES is 3, 1-6, 1,3,5-7 or all (every TK actuator a scan finds), or a robot file
    (its joints on each of its buses, read in parallel).
    """
    from tkcli.ops import dump as job
    from tkcli.render import dump as render_dump

    rt = runtime()
    if isinstance(nodes, RobotFile):  # the robot's joints, its buses in parallel
        from tkcli.cli import robot_run

        robot_run.dump(rt, nodes.path, output)
        return
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), output)
        rt.execute(link, "dump", plan, job.run, render_dump)
