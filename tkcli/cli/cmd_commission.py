"""tkcli commission ROBOT.yaml."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from tkcli.cli.runtime import allow_enabled_option, boot_timeout_option, runtime, write_options
from tkcli.cli.types import Finite

if TYPE_CHECKING:
    from tkcli.cli.runtime import Runtime
    from tkcli.ops.robot import Robot


@click.command("commission", epilog="""\b
Examples:
  tkcli sim init --factory 6 --unplugged
  tkcli sim plug --next && tkcli -i sim commission arm.yaml --next --yes   # once per joint
  tkcli -i sim commission arm.yaml --yes        # then: bitrate, configure, verify, record
  tkcli -i sim commission arm.yaml              # on a terminal: asks for each joint
  tkcli -i sim commission arm.yaml --resume records/arm-01-20250101T120000Z.json --yes
  tkcli sim init --bus arm:factory=3 --bus hand:factory=2 --lss
  tkcli -i sim commission biped.yaml --yes      # joints on two buses: side by side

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
bitrates come from the file. Joints on several buses (buses:, a joint's bus:): every
bus is opened, each bus's stages run on it, the buses side by side; one record (each
joint's bus, per bus its stages and trace), the report per bus. Nothing enables a drive.
The robot file (tkcli-robot: 1) and the rules: README, "Commission a robot".""")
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
    if rt.bitrate is not None:
        raise UsageError("commission takes its bitrates from the robot file (bus.bitrate "
                         "and factory.bitrate): leave out -b")
    if sum(1 for b in robot.buses if robot.joints_on(b)) > 1:
        _several_buses(rt, robot, resume, next_=next_, records_dir=records_dir,
                       cut_off_devices=cut_off_devices, lss_timeout=lss_timeout,
                       boot_timeout=boot_timeout, allow_enabled=allow_enabled,
                       dry_run=dry_run, yes=yes)
        return
    previous = load_record(resume) if resume is not None else None
    bus_name = next((b for b in robot.buses if robot.joints_on(b)), next(iter(robot.buses)))
    bus = robot.buses[bus_name]
    if rt.interface is None and bus.interface is not None:
        rt.interface, rt.channel = bus.interface, rt.channel or bus.channel
    interactive = rt.interactive and not next_
    rt.gate(True, yes, dry_run)
    options = job.Options(next_=next_, interactive=interactive,
                          cut_off_devices=cut_off_devices, allow_enabled=allow_enabled,
                          boot_timeout=boot_timeout, lss_timeout=lss_timeout,
                          records_dir=None if dry_run else records_dir)
    with rt.link(bus.bitrate) as link:
        plan = job.plan(link, robot, options, resume=previous, bus=bus_name)
        if dry_run:
            rt.show_plan("commission", job.dry_run(link, plan, rt.job_context()))
            return
        what = "assign the next joint's node ID" if next_ else \
            "assign node IDs, set the bitrate, configure, save and reset every joint"
        rt.confirm(f"commission {robot.name} on {link.describe()}: {what}?", yes)
        rt.finish(job.run(link, plan, rt.job_context()), render)


def _several_buses(rt: Runtime, robot: Robot, resume: Path | None, *, next_: bool,
                   records_dir: Path, cut_off_devices: bool, lss_timeout: float | None,
                   boot_timeout: float, allow_enabled: bool, dry_run: bool,
                   yes: bool) -> None:
    """A robot whose joints are on several buses: every bus opened at once (at the robot's
    rate of each), each bus's stages side by side, one record (ops.commission_buses)."""
    from tkcli.cli import buses as cli_buses
    from tkcli.errors import TkError, UsageError
    from tkcli.ops import commission as one
    from tkcli.ops import commission_buses as job
    from tkcli.ops.commission_record import load_record
    from tkcli.render import commission as render

    previous = None
    if resume is not None:
        previous = job.load_buses_record(resume, load_record(resume))
        if previous is None:
            raise UsageError(f"{resume} is the record of a one-bus run; {robot.source} has "
                             f"the buses {', '.join(robot.buses)}",
                             hint="give the record of this robot's several-bus run")
    interactive = rt.interactive and not next_
    rt.gate(True, yes, dry_run)
    options = one.Options(next_=next_, interactive=interactive,
                          cut_off_devices=cut_off_devices, allow_enabled=allow_enabled,
                          boot_timeout=boot_timeout, lss_timeout=lss_timeout,
                          records_dir=None if dry_run else records_dir)
    named = [b for b in cli_buses.of_robot(rt, robot) if robot.joints_on(b.name)]
    with cli_buses.open_many(rt, named) as opened:
        failed = {n: e for n, e in opened.items() if isinstance(e, TkError)}
        if failed:  # nothing is commissioned on part of a robot whose bus is missing
            name, err = next(iter(failed.items()))
            raise type(err)(f"bus {name}: {err.message}; nothing was commissioned",
                            hint=err.hint)
        links = {n: link for n, link in opened.items() if not isinstance(link, TkError)}
        plan = job.plan(links, robot, options, resume=previous)
        if dry_run:
            rt.show_plan("commission", job.dry_run(links, plan, rt.job_context()))
            return
        what = "assign each bus's next joint's node ID" if next_ else \
            "assign node IDs, set the bitrates, configure, save and reset every joint"
        where = ", ".join(f"{n} ({link.describe()})" for n, link in links.items())
        rt.confirm(f"commission {robot.name} on {len(links)} buses, {where}: {what}?", yes)
        rt.finish(job.run(links, plan, rt.job_context()), render)
