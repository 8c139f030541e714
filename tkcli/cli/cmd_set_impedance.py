"""tkcli set-impedance."""

from __future__ import annotations

import click

from tkcli.cli.complete import complete_gain_profiles
from tkcli.cli.runtime import runtime, save_option, write_options
from tkcli.cli.types import NODES, NodeList
from tkcli.errors import UsageError


@click.command("set-impedance", epilog="""\b
Examples:
  tkcli -i sim set-impedance 3 --kp 35 --kd 2 --save
  tkcli -i sim set-impedance 1-6 --profile soft --yes
  tkcli -i sim set-impedance 3 --tau-sat 30 --dry-run

Ranges: kp 0-500 Nm/rad, kd 0-50 Nm·s/rad, theta_ref -pi..+pi rad, tau_sat 0 to the
rated torque of the node's model (an unknown model's own range check decides). A value
may carry its unit: --theta-ref 45deg, --kp 35Nm/rad, --tau-sat 30Nm.""")
@click.argument("nodes", type=NODES)
@click.option("--kp", metavar="NM_PER_RAD", help="Stiffness Kp, 0-500 Nm/rad.")
@click.option("--kd", metavar="NMS_PER_RAD", help="Damping Kd, 0-50 Nm·s/rad.")
@click.option("--theta-ref", metavar="RAD", help="Reference angle, -pi to +pi rad.")
@click.option("--tau-sat", metavar="NM", help="Torque saturation, 0 to the rated torque.")
@click.option("--profile", metavar="NAME|FILE", shell_complete=complete_gain_profiles,
              help="A gain profile: soft, default, stiff, or a tkcli-gains YAML file; "
                   "options given beside it win.")
@save_option
@write_options
def set_impedance(nodes: NodeList, kp: str | None, kd: str | None, theta_ref: str | None,
                  tau_sat: str | None, profile: str | None, save: bool, dry_run: bool,
                  yes: bool) -> None:
    """Tune the impedance gains: validate, write, read back, show before -> after."""
    from tkcli.ops import impedance
    from tkcli.ops.profiles import load_gain_profile
    from tkcli.render import writes

    rt = runtime()
    prof = load_gain_profile(profile, rt.model) if profile is not None else None
    try:
        values = impedance.gains(rt.model, {"kp": kp, "kd": kd, "theta_ref": theta_ref,
                                            "tau_sat": tau_sat}, prof)
    except UsageError as exc:  # a bad option value: click's usage error names this help
        raise click.UsageError(exc.message) from None
    rt.gate(nodes.many, yes, dry_run)
    with rt.link() as link:
        plan = impedance.plan(link, nodes.as_list(), values, save,
                              prof.name if prof else None)
        rt.execute(link, "set-impedance", plan, impedance.run, writes, dry_run=dry_run,
                   yes=yes, question=f"set {', '.join(values)} on {nodes.describe()}?"
                   if nodes.many else None)
