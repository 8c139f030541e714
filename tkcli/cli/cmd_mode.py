"""tkcli mode."""

from __future__ import annotations

import click

from tkcli.cli.complete import complete_modes
from tkcli.cli.runtime import runtime, save_option, write_options
from tkcli.cli.types import NODES, NodeList


@click.command("mode", epilog="""\b
Examples:
  tkcli -i sim mode 3                 # read
  tkcli -i sim mode 3 impedance       # set (read back)
  tkcli -i sim mode all position --yes""")
@click.argument("nodes", type=NODES)
@click.argument("mode_name", metavar="[position|velocity|torque|impedance]", required=False,
                shell_complete=complete_modes)
@save_option
@write_options
def mode(nodes: NodeList, mode_name: str | None, save: bool, dry_run: bool,
         yes: bool) -> None:
    """Read or set the control mode (0x2020) of NODES."""
    from tkcli.ops import mode as job
    from tkcli.render import mode as render_mode
    from tkcli.render import writes

    rt = runtime()
    if mode_name is None:
        with rt.link() as link:
            read = job.plan_read(link, nodes.as_list())
            rt.execute(link, "mode", read, job.run_read, render_mode)
        return
    value = job.parse_mode(rt.model, mode_name)
    rt.gate(nodes.many, yes, dry_run)
    with rt.link() as link:
        plan = job.plan(link, nodes.as_list(), value, save)
        rt.execute(link, "mode", plan, job.run, writes, dry_run=dry_run, yes=yes,
                   question=f"set the control mode of {nodes.describe()} to {mode_name}?"
                   if nodes.many else None)
