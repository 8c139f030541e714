"""tkcli export ros2-canopen ROBOT.yaml -o DIR."""

from __future__ import annotations

from pathlib import Path

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import Group


@click.group(cls=Group, epilog="""\b
Examples:
  tkcli export ros2-canopen arm.yaml -o arm_config/config

Exports read a robot file (tkcli-robot: 1) and open no bus.""")
def export() -> None:
    """Hand a robot over to another tool: ros2-canopen (bus.yml and DCFs)."""


@export.command("ros2-canopen", epilog="""\b
Examples:
  tkcli export ros2-canopen arm.yaml -o my_robot_config/config
  tkcli export ros2-canopen arm.yaml -o out --master-id 100 --json
  tkcli export ros2-canopen arm.yaml -o out --record records/arm-01-20250101T120000Z.json

\b
Writes, for ros2_canopen's configuration package (config/{bus_config_name}/...):
  DIR/<bus>/bus.yml                 one per bus (ros2_canopen runs one master per bus):
                                    options, master, defaults, one node per joint
  DIR/<bus>/<joint>-node-<N>.dcf    the joint's CiA 306 DCF (node ID, bitrate, gains,
                                    mode, heartbeat as the robot file sets them)
  DIR/joints.md                     joint -> bus -> node ID -> /tk_joint_N/ namespace
<bus> is the bus's name under buses:, or the robot's name for a single bus:. The joints
get ros2_canopen::Cia402Driver (the TK is a CiA 402 drive); bus.yml has only keys that
ros2_canopen documents (README, "Hand-off to ROS 2"). The robot file is validated whole
first (exit 2 with file, line and key); the files are written all or none; no bus is
opened.""")
@click.argument("robot_file", metavar="ROBOT.yaml")
@click.option("-o", "--output", "directory", type=click.Path(path_type=Path), required=True,
              metavar="DIR", help="The directory to write into (created if missing).")
@click.option("--record", type=click.Path(path_type=Path), metavar="RECORD",
              help="A commissioning record (records/ROBOT-UTC.json): each joint's serial "
                   "from it (bus.yml serial_number, the DCF's LSS_SerialNumber).")
@click.option("--master-id", type=click.IntRange(1, 127), metavar="N",
              help="The ros2_canopen master's node ID on every bus (default: the highest "
                   "ID 1-127 no joint or device uses).")
@json_option
def ros2_canopen(robot_file: str, directory: Path, record: Path | None,
                 master_id: int | None) -> None:
    """Write ros2_canopen's bus.yml per bus, a DCF per joint and the namespace table."""
    from tkcli.ops import export_ros2 as job
    from tkcli.ops.robot import load_robot
    from tkcli.render import export_ros2 as render

    rt = runtime()
    robot = load_robot(robot_file, rt.model)
    if record is not None:
        from tkcli.errors import UsageError
        from tkcli.ops.commission_record import load_record

        done = load_record(record)
        if done.robot != robot.name:
            raise UsageError(f"{record} is a record of robot {done.robot!r}, not "
                             f"{robot.name!r}", hint="give the record of this robot")
        robot = job.with_serials(robot, done.serials, str(record))
    plan = job.plan(robot, directory, rt.model, master=master_id)
    rt.finish(job.run(plan), render)
