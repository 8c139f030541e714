"""tkcli get."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.complete import complete_params
from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NODE
from tkcli.errors import TkError

if TYPE_CHECKING:
    from tkcli.device.model import Param

    # click 8.2+ types ParamType as a generic; 8.1 (still allowed) cannot subscript it
    _ParamTypeBase = click.ParamType[Param, str]
else:
    _ParamTypeBase = click.ParamType


class ParamName(_ParamTypeBase):
    """A named parameter of DESIGN §3 (``kp``, ``serial``, ``statusword`` ...)."""

    name = "param"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> Param:
        from tkcli.device.model import Param

        if isinstance(value, Param):
            return value
        try:
            return runtime().model.param(str(value))
        except TkError as exc:
            self.fail(exc.message, param, ctx)


@click.command(epilog="""\b
Examples:
  tkcli -i sim get 3 kp              # the bare value: 20.0
  tkcli -i sim get 3 control_mode    # impedance (--raw: 32)
  tkcli -i sim get 3 statusword      # 0x0240
  tkcli -i sim get 3 kp kd winding_temp
  kp=$(tkcli -i sim get 3 kp)

\b
Values are in SI units (rad, rad/s, Nm, °C), modes and bitrates by name, codes in
hex, the firmware as MM.mm.pp; --raw gives the value on the wire. TK parameters are
read only on TK actuators (exit 9 elsewhere); CiA 301 objects (serial, device_name,
heartbeat, device_type, ...) on any device.""")
@click.argument("node", type=NODE)
@click.argument("params", nargs=-1, required=True, metavar="PARAM...", type=ParamName(),
                shell_complete=complete_params)
@click.option("--raw", is_flag=True, help="The value on the wire: integers for modes, "
                                          "codes, bitrates, firmware; counts for position.")
@json_option
def get(node: int, params: tuple[Param, ...], raw: bool) -> None:
    """Read named parameters of one node.

    With one parameter the bare value is printed, for $(tkcli get 3 kp).
    """
    from tkcli.ops import get as job
    from tkcli.render import get as render_get

    rt = runtime()
    with rt.link() as link:
        plan = job.plan(link, node, list(params), raw)
        rt.execute(link, "get", plan, job.run, render_get)
