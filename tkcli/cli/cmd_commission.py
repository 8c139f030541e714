"""tkcli commission ROBOT.yaml."""

from __future__ import annotations

from pathlib import Path

import click

from tkcli.cli.runtime import allow_enabled_option, boot_timeout_option, runtime, write_options
from tkcli.cli.types import Finite


@click.command("commission", epilog="""\b
Examples:
  tkcli sim init --factory 6 --unplugged
  tkcli sim plug --next && tkcli -i sim commission arm.yaml --next --yes   # once per joint
  tkcli -i sim commission arm.yaml --yes        # then: bitrate, configure, verify, record
  tkcli -i sim commission arm.yaml              # on a terminal: asks for each joint
  tkcli -i sim commission arm.yaml --resume records/arm-01-20250101T120000Z.json --yes

\b
Stages: 1 find (both bitrates, every node identified; undeclared foreign devices, wrong
models, firmware outside the range and duplicates stop here, nothing written), 2 assign
IDs (LSS fastscan for unconfigured TK actuators, else one joint at a time: the one
factory-fresh actuator goes to its pinned joint or the next joint of its model; the
joint on the factory ID comes last, and its actuator waits at the parking ID, the
highest ID 1-63 the robot does not use, if it comes earlier), 3 bitrate (set-baud),
4 configure (apply + save), 5 verify (reset, read back, compare), 6 health (faults),
7 record (records/ROBOT-UTC .json, .md, the candump trace .log, and .bus.yaml, the
configuration read back, for diff and apply). -i/-c override the robot file's bus; its
bitrates come from the file. Nothing enables a drive. The robot file (tkcli-robot: 1)
and the rules: README, "Commission a robot".""")
@click.argument("robot_file", metavar="ROBOT.yaml")
@click.option("--next", "next_", is_flag=True,
              help="Assign the one factory-fresh actuator present to the next joint and "
                   "stop (for scripts: plug one in, run, repeat).")
@click.option("--resume", "resume", metavar="RECORD", type=click.Path(path_type=Path),
              help="Continue the run of this record after its last finished stage.")
@click.option("--records", "records_dir", metavar="DIR", type=click.Path(path_type=Path),
              default=Path("records"), show_default=True,
              help="Where the record, report and trace go.")
@click.option("--cut-off-devices", is_flag=True,
              help="Change the bitrate although declared devices stay at the old one.")
@click.option("--lss-timeout", type=Finite(0.0005, 5, unit="s"), metavar="S",
              help="Wait this long for each LSS answer (default: from the bitrate).")
@boot_timeout_option
@allow_enabled_option
@write_options
def commission(robot_file: str, next_: bool, resume: Path | None, records_dir: Path,
               cut_off_devices: bool, lss_timeout: float | None, boot_timeout: float,
               allow_enabled: bool, dry_run: bool, yes: bool) -> None:
    """Bring up a robot from factory-fresh actuators: IDs, bitrate, gains, verified,
    recorded (DESIGN §12)."""
    from tkcli.errors import UsageError
    from tkcli.ops import commission as job
    from tkcli.ops.commission_record import load_record
    from tkcli.ops.robot import load_robot
    from tkcli.render import commission as render

    rt = runtime()
    robot = load_robot(robot_file, rt.model)
    previous = load_record(resume) if resume is not None else None
    if rt.bitrate is not None:
        raise UsageError("commission takes its bitrates from the robot file (bus.bitrate "
                         "and factory.bitrate): leave out -b")
    bus = next(iter(robot.buses.values()))
    if rt.interface is None and bus.interface is not None:
        rt.interface, rt.channel = bus.interface, rt.channel or bus.channel
    interactive = rt.interactive and not next_
    rt.gate(True, yes, dry_run)
    options = job.Options(next_=next_, interactive=interactive,
                          cut_off_devices=cut_off_devices, allow_enabled=allow_enabled,
                          boot_timeout=boot_timeout, lss_timeout=lss_timeout,
                          records_dir=None if dry_run else records_dir)
    with rt.link(bus.bitrate) as link:
        plan = job.plan(link, robot, options, resume=previous)
        if dry_run:
            rt.show_plan("commission", job.dry_run(link, plan, rt.job_context()))
            return
        what = "assign the next joint's node ID" if next_ else \
            "assign node IDs, set the bitrate, configure, save and reset every joint"
        rt.confirm(f"commission {robot.name} on {link.describe()}: {what}?", yes)
        rt.finish(job.run(link, plan, rt.job_context()), render)
