"""tkcli apply."""

from __future__ import annotations

import click

from tkcli.cli.complete import complete_profile_files
from tkcli.cli.runtime import runtime, save_option, write_options
from tkcli.cli.types import NODES, NodeList


@click.command("apply", epilog="""\b
Examples:
  tkcli -i sim apply bus.yaml --dry-run        # the plan; reads only, writes nothing
  tkcli -i sim apply bus.yaml --yes --save     # write differences, verify, save
  tkcli -i sim apply soft --nodes 1-6 --yes    # a built-in gain profile
  tkcli -i sim apply ~/.local/state/tkcli/backups/FILE.yaml --save   # restore a backup
  tkcli apply robot.yaml --yes --save          # a robot file: its buses in parallel

\b
Every node is identified first: a foreign device or an ID two devices share
refuses the whole apply (exit 9) before the first write; with a gain profile and
--nodes all, foreign devices are listed as skipped. Then only the differences are
written (heartbeat, gains, mode), each read back; with --save each node is backed
up, then saved once. Nodes are done in parallel. A node pinned to another serial
is skipped (exit 7). apply never changes a bitrate: if a node's baud differs from
the file it stops before writing anything and points at `tkcli set-baud`. Several
nodes need --yes off a terminal. A robot file (tkcli-robot: 1) applies its joints'
gains, mode and heartbeat on each of its buses at once (exit code: the worst bus).""")
@click.argument("file", shell_complete=complete_profile_files)
@click.option("--nodes", type=NODES, default=None, metavar="NODES",
              help="Apply only to these nodes of the file; for a gain profile, the nodes "
                   "to apply it to (required; 'all' is every TK actuator found).")
@save_option
@write_options
def apply(file: str, nodes: NodeList | None, save: bool, dry_run: bool, yes: bool) -> None:
    """Bring the devices to a bus file or gain profile: plan, write, verify, save."""
    from tkcli.ops import apply as job
    from tkcli.ops.profiles import BusFile, load_file, specs_for
    from tkcli.render import apply as render_apply

    rt = runtime()
    from tkcli.ops.robot_buses import is_robot_file

    if is_robot_file(file):  # the whole robot, its buses in parallel
        from tkcli.cli import robot_run

        robot_run.apply(rt, file, nodes, save, dry_run, yes)
        return
    source = load_file(file, rt.model)
    ids = nodes.as_list() if nodes is not None else None
    if nodes is None or ids is not None:
        specs_for(source, ids)  # the node choice fits the file: before the bus is opened
    many = nodes.many if nodes is not None else \
        isinstance(source, BusFile) and len(source.nodes) > 1
    rt.gate(many, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, source, ids, save)
        rt.execute(link, "apply", plan, job.run, render_apply, dry_run=dry_run, yes=yes,
                   question=job.question(plan) if many else None)
