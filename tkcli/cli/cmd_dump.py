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
  tkcli -i sim dump all --format dcf -o dcf/   # a CiA 306 DCF per node, into dcf/

The file is a bus file (format: tkcli-bus): per node its serial (a pin: apply skips
a node with another serial), baud, mode, heartbeat and impedance gains. `tkcli diff
FILE` compares it with the bus; `tkcli apply FILE` brings a bus to it. Only TK
actuators are dumped: a foreign device named by ID is refused (exit 9), `all` lists
the foreign devices it skips. Nodes that cannot be read are listed and left out of
the file (exit 7).

--format dcf writes a CiA 306 DCF per node into the directory -o DIR (created if
missing; all files or none): the TK EDS with [DeviceComissioning] NodeID, NodeName,
Baudrate (kbit/s) and every configured value (node ID, bitrate index, mode, heartbeat,
gains) as ParameterValue. `canopen.import_od(path)` reads them back. On several buses
(--bus a,b or all) give each bus its directory: -o dcf-{bus}.""")
@click.argument("nodes", type=NodesOrRobot())
@click.option("-o", "--output", type=click.Path(path_type=Path), metavar="FILE|DIR",
              help="Write the bus file here (atomically) instead of stdout; with --format "
                   "dcf the directory for the DCFs.")
@click.option("--format", "fmt", type=click.Choice(["yaml", "dcf"]), default="yaml",
              show_default=True,
              help="yaml: the bus file; dcf: a CiA 306 DCF per node into -o DIR.")
@json_option
def dump(nodes: NodeList | RobotFile, output: Path | None, fmt: str) -> None:
    """Write a bus file of NODES from the live devices.

    NODES is 3, 1-6, 1,3,5-7 or all (every TK actuator a scan finds), or a robot file
    (its joints on each of its buses, read in parallel).
    """
    from tkcli.ops import dump as job
    from tkcli.render import dump as render_dump

    rt = runtime()
    if isinstance(nodes, RobotFile):  # the robot's joints, its buses in parallel
        if fmt == "dcf":
            from tkcli.errors import UsageError

            raise UsageError("dump --format dcf takes node IDs, not a robot file",
                             hint="the DCFs of a robot file's joints: `tkcli export "
                                  "ros2-canopen ROBOT.yaml -o DIR`; of the live nodes of "
                                  "every bus: `tkcli --bus all dump all --format dcf -o "
                                  "dcf-{bus}`")
        from tkcli.cli import robot_run

        robot_run.dump(rt, nodes.path, output)
        return
    dcf_dir = None
    if fmt == "dcf":
        if output is None:
            from tkcli.errors import UsageError

            raise UsageError("--format dcf writes one file per node: give the directory "
                             "with -o DIR (e.g. -o dcf/)")
        job.check_dcf_dir(output)
        output, dcf_dir = None, output
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), output, dcf_dir=dcf_dir)
        rt.execute(link, "dump", plan, job.run, render_dump)
