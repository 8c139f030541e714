"""tkcli sdo read | write."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.runtime import json_option, runtime, write_options
from tkcli.cli.types import NODE, Choice, Group
from tkcli.errors import TkError

if TYPE_CHECKING:
    from tkcli.device.eds import EdsObject
    from tkcli.ops.sdo_access import ObjectSpec

    # click 8.2+ types ParamType as a generic; 8.1 (still allowed) cannot subscript it
    _ParamTypeBase = click.ParamType[ObjectSpec, str]
else:
    _ParamTypeBase = click.ParamType

TYPES = ("u8", "u16", "u32", "u64", "i8", "i16", "i32", "i64", "f32", "f64", "str", "hex")


class ObjectType(_ParamTypeBase):
    """OBJECT: ``0x2010``, ``0x1018:4``, ``2010sub4`` or a TK parameter name."""

    name = "object"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> ObjectSpec:
        from tkcli.ops.sdo_access import ObjectSpec, parse_object

        if isinstance(value, ObjectSpec):
            return value
        try:
            return parse_object(runtime().model, str(value))
        except TkError as exc:
            self.fail(exc.message, param, ctx)


OBJECT = ObjectType()


def type_options(f: Any) -> Any:
    f = click.option("--eds", "eds_path", type=click.Path(path_type=Path), metavar="FILE",
                     help="The EDS of this node's device: the object's type comes from "
                          "it.")(f)
    return click.option("-t", "--type", "type_name", type=Choice(TYPES),
                        help="The object's type (else from --eds, the TK EDS for a TK "
                             "actuator, or shown as hex).")(f)


def _eds(path: Path | None) -> dict[int, EdsObject] | None:
    from tkcli.device.eds import read_eds_file

    return None if path is None else read_eds_file(path)


def _gate_enable(node: int, value: str, yes: bool, dry_run: bool) -> None:
    """A controlword that enables the drive is asked for: off a terminal, --yes (before
    anything is written)."""
    from tkcli.errors import UsageError

    rt = runtime()
    if rt.confirmed(yes) or rt.dry(dry_run) or rt.interactive:
        return
    raise UsageError(f"controlword {value} would ENABLE the drive of node {node} (CiA 402 "
                     "Operation Enabled): this asks for confirmation and this is not a "
                     "terminal; pass --yes to confirm it (nothing was written)", node=node)


@click.group(cls=Group, epilog="""\b
Examples:
  tkcli -i sim sdo read 3 0x1018:4
  tkcli -i sim sdo read 3 kp
  tkcli -i sim sdo read 18 0x2010 --type u32
  tkcli -i sim sdo write 3 0x1017 500

\b
The type of OBJECT comes from --type, else from --eds FILE, else from the TK EDS
when the node is a TK actuator (CiA 301 objects 0x1000-0x1FFF: on any node), else
the bytes are shown as hex. An object the device does not have is still sent: its
abort (0x06020000) is the answer (exit 5).""")
def sdo() -> None:
    """Raw SDO access to any object of any node."""


@sdo.command("read", epilog="""\b
Examples:
  tkcli -i sim sdo read 3 0x1018:4
  tkcli -i sim sdo read 3 statusword --json
  tkcli -i sim sdo read 18 0x2000 --eds gripper.eds""")
@click.argument("node", type=NODE)
@click.argument("obj", metavar="OBJECT", type=OBJECT)
@type_options
@json_option
def sdo_read(node: int, obj: ObjectSpec, type_name: str | None,
             eds_path: Path | None) -> None:
    """Read one object of NODE (OBJECT: 0x2010, 0x1018:4, 2010sub4 or a name)."""
    from tkcli.ops import sdo_access as job
    from tkcli.render import sdo as render_sdo

    rt = runtime()
    eds = _eds(eds_path)
    with rt.link() as link:
        plan = job.plan_read(link, node, obj, type_name, eds)
        rt.execute(link, "sdo read", plan, job.run_read, render_sdo.read)


# a negative VALUE (-1.5) is a value, not an unknown option
@sdo.command("write", context_settings={"ignore_unknown_options": True}, epilog="""\b
Examples:
  tkcli -i sim sdo write 3 0x1017 500
  tkcli -i sim sdo write 3 0x1010:1 save     # store to EEPROM (backup first)
  tkcli -i sim sdo write 18 0x2050 "right jaw" --type str
  tkcli -i sim sdo write 3 theta_ref -0.5
  tkcli -i sim sdo write 3 0x1017 500 --dry-run

\b
The value is read back and compared (not 0x1010/0x1011 or write-only objects).
A controlword (0x6040) that would enable the drive asks for confirmation (--yes
off a terminal). Refused on an ID that two devices share (exit 9).""")
@click.argument("node", type=NODE)
@click.argument("obj", metavar="OBJECT", type=OBJECT)
@click.argument("value")
@type_options
@write_options
def sdo_write(node: int, obj: ObjectSpec, value: str, type_name: str | None,
              eds_path: Path | None, dry_run: bool, yes: bool) -> None:
    """Write VALUE to one object of NODE, then read it back."""
    from tkcli.ops import sdo_access as job
    from tkcli.render import sdo as render_sdo

    rt = runtime()
    eds = _eds(eds_path)
    job.check_offline(rt.model, obj, value, type_name, eds)
    if job.may_enable(value, obj):
        _gate_enable(node, value, yes, dry_run)
    with rt.link() as link:
        plan = job.plan_write(link, node, obj, value, type_name, eds)
        if plan.enables is not None:
            _gate_enable(node, value, yes, dry_run)
        rt.execute(link, "sdo write", plan, job.run_write, render_sdo.write,
                   dry_run=dry_run, yes=yes, question=plan.question)
