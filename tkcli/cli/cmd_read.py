"""tkcli info, get, sdo read|write, nmt."""

from __future__ import annotations

import click

from tkcli.cli.runtime import (
    boot_timeout_option,
    bus_line,
    dry_run_option,
    json_option,
    runtime,
    yes_option,
)
from tkcli.errors import NoResponse, PartialFailure, TkError


@click.command(epilog="""\b
Examples:
  tkcli -i sim info 3
  tkcli -i sim info all --json""")
@click.argument("nodes")
@json_option
def info(nodes: str) -> None:
    """Everything a node tells about itself and its configuration.

    NODES is 3, 1-6, 1,3,5-7 or all.
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import nodes as node_ops
    from tkcli.ops.identity import Identity, fill_identity
    from tkcli.ops.values import read_params

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    params = list(model.params.values())
    with rt.link() as link:
        ids = node_ops.resolve(link, spec)
        readings = read_params(link, ids, params)
        bus, simulated = link.describe(), link.simulated
    docs = []
    failed = []
    for n in ids:
        rs = readings[n]
        ok = [r for r in rs if r.error is None]
        if not ok:
            failed.append(n)
        ident = Identity(n)
        fill_identity(model, ident, {r.param.name: r.value for r in ok})
        docs.append({"node_id": n, "tk": ident.is_tk(model), "identity": ident.as_dict(),
                     "params": {r.param.name: r.as_dict() for r in rs}})
    doc = {"bus": bus, "simulated": simulated, "nodes": docs}

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        for n, d in zip(ids, docs):
            ident = d["identity"]
            assert isinstance(ident, dict)
            name = ident.get("model") or ("not a TK actuator" if not d["tk"] else "TK")
            click.echo(f"\nnode {n}: {name}, serial {ident.get('serial')}, "
                       f"firmware {ident.get('firmware_version')}")
            from tkcli.render.output import table

            rows = []
            for r in readings[n]:
                if r.error is not None and not d["tk"] and r.param.index >= 0x2000:
                    continue
                unit = r.param.unit if r.error is None else ""
                rows.append([r.param.name, f"{r.display} {unit}".strip(), r.param.object,
                             r.param.access])
            table(["parameter", "value", "object", "access"], rows, rich=rt.fancy)

    rt.emit(doc, human)
    if failed and len(failed) == len(ids):
        raise NoResponse(f"node(s) {', '.join(map(str, failed))} did not answer",
                         node=failed[0], hint="`tkcli scan` lists the nodes that answer")
    if failed:
        raise PartialFailure(f"node(s) {', '.join(map(str, failed))} did not answer; "
                             "the others are shown", failed=failed)


@click.command(epilog="""\b
Examples:
  tkcli -i sim get 3 kp            # prints the bare value: 20.0
  tkcli -i sim get 3 kp kd winding_temp
  kp=$(tkcli -i sim get 3 kp)""")
@click.argument("node")
@click.argument("params", nargs=-1, required=True)
@json_option
def get(node: str, params: tuple[str, ...]) -> None:
    """Read named parameters of one node.

    With one parameter the bare value is printed, for $(tkcli get 3 kp).
    """
    from tkcli.device.nodes import parse_node
    from tkcli.ops.values import read_params

    rt = runtime()
    nid = parse_node(node)
    model = rt.model
    plist = [model.param(p) for p in params]
    # SI scaling needs the actuator model: its identity comes in the same batch read
    extra = [model.param(n) for n in ("vendor_id", "product_code")
             if any(p.scale for p in plist) and model.param(n) not in plist]
    with rt.link() as link:
        readings = read_params(link, [nid], plist + extra)[nid][:len(plist)]
        bus, simulated = link.describe(), link.simulated
    errors = [r.error for r in readings if r.error is not None]
    doc = {"bus": bus, "simulated": simulated, "node_id": nid,
           "params": {r.param.name: r.as_dict() for r in readings}}

    def human() -> None:
        if len(readings) == 1 and not errors:
            r = readings[0]
            value = r.value
            click.echo(r.display if r.param.enum or isinstance(value, str) else str(value))
            return
        click.echo(bus_line(bus, simulated))
        for r in readings:
            unit = f" {r.param.unit}" if r.param.unit and r.error is None else ""
            click.echo(f"{r.param.name} = {r.display}{unit}")

    if errors and len(errors) == len(readings):
        raise errors[0]
    rt.emit(doc, human)
    if errors:
        raise PartialFailure(f"{len(errors)} of {len(readings)} parameters could not be read: "
                             + "; ".join(e.message for e in errors))


@click.group(epilog="""\b
Examples:
  tkcli -i sim sdo read 3 0x1018:4
  tkcli -i sim sdo read 3 kp
  tkcli -i sim sdo write 3 0x1017 500""")
def sdo() -> None:
    """Raw SDO access: OBJECT is 0x2010, 0x1018:4 or a parameter name."""


@sdo.command("read", epilog="""\b
Example:
  tkcli -i sim sdo read 3 0x1018:4""")
@click.argument("node")
@click.argument("obj", metavar="OBJECT")
@json_option
def sdo_read(node: str, obj: str) -> None:
    """Read one object (type from the EDS)."""
    from tkcli.device.nodes import parse_node
    from tkcli.ops.raw import sdo_read as do_read

    rt = runtime()
    nid = parse_node(node)
    ref = rt.model.resolve(obj)
    with rt.link() as link:
        res = do_read(link, nid, ref)
    rt.emit(_raw_doc(res), lambda: click.echo(_raw_text(res)))


@sdo.command("write", epilog="""\b
Examples:
  tkcli -i sim sdo write 3 0x2010 35.0
  tkcli -i sim sdo write 3 0x1010:1 save     # store to EEPROM""")
@click.argument("node")
@click.argument("obj", metavar="OBJECT")
@click.argument("value")
@dry_run_option
@yes_option
@json_option
def sdo_write(node: str, obj: str, value: str, dry_run: bool, yes: bool) -> None:
    """Write one object, then read it back (store/restore excepted)."""
    from tkcli.device import codec
    from tkcli.device.nodes import parse_node
    from tkcli.ops.raw import NOT_READ_BACK, parse_raw_value
    from tkcli.ops.raw import sdo_write as do_write

    rt = runtime()
    nid = parse_node(node)
    ref = rt.model.resolve(obj)
    if ref.access in ("ro", "const"):
        from tkcli.errors import UsageError

        raise UsageError(f"object {ref.text} ({ref.name}) is read-only")
    v = parse_raw_value(rt.model, ref, value)
    data = codec.encode(ref.dtype, v)
    steps = [f"SDO write node {nid} {ref.text} ({ref.name}) = {v!r}: "
             f"frame {0x600 + nid:03X}#{_download_frame(ref.index, ref.subindex, data)}"]
    if ref.index not in NOT_READ_BACK:
        steps.append(f"SDO read  node {nid} {ref.text} (verify)")
    if dry_run:
        rt.print_plan(steps)
        return
    with rt.link() as link:
        if ref.index == 0x1010:
            from tkcli.cli.backups import backup

            backup(rt, link, nid, "sdo write 0x1010 (save)")
        res = do_write(link, nid, ref, v)
    rt.emit(_raw_doc(res), lambda: click.echo(_raw_text(res)))


def _download_frame(index: int, sub: int, data: bytes) -> str:
    if len(data) <= 4:
        cmd = 0x23 | ((4 - len(data)) << 2)
        frame = bytes([cmd, index & 0xFF, index >> 8, sub]) + data + b"\0" * (4 - len(data))
        return frame.hex().upper()
    return f"(segmented, {len(data)} bytes)"


def _raw_doc(res: object) -> dict[str, object]:
    from tkcli.ops.raw import RawResult

    assert isinstance(res, RawResult)
    d: dict[str, object] = {"node_id": res.node_id, "object": res.ref.text,
                            "name": res.ref.name, "type": res.ref.dtype, "value": res.value,
                            "raw_hex": res.raw.hex()}
    if isinstance(res.value, int):
        d["hex"] = f"0x{res.value:X}"
    if res.verified is not None:
        d["verified"] = res.verified
    return d


def _raw_text(res: object) -> str:
    from tkcli.ops.raw import RawResult

    assert isinstance(res, RawResult)
    if isinstance(res.value, int):
        return f"{res.value} (0x{res.value:X})"
    return str(res.value)


@click.command(epilog="""\b
Examples:
  tkcli -i sim nmt start 1-6 --yes
  tkcli -i sim nmt reset 3
  tkcli -i sim nmt preop all --yes""")
@click.argument("command", type=click.Choice(["start", "stop", "preop", "reset",
                                              "reset-comm"]))
@click.argument("nodes")
@boot_timeout_option
@dry_run_option
@yes_option
@json_option
def nmt(command: str, nodes: str, boot_timeout: float, dry_run: bool, yes: bool) -> None:
    """Send an NMT command to NODES (all = one broadcast frame).

    A reset waits for the boot-up of each node and reports it.
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import nmt as nmt_ops

    rt = runtime()
    spec = parse_nodes(nodes)
    steps = nmt_ops.plan(command, spec)
    if dry_run:
        rt.print_plan(steps)
        return
    if spec is None or len(spec) > 1:
        rt.confirm(f"send NMT {command} to {'all nodes' if spec is None else nodes}?", yes)
    with rt.link() as link:
        results = nmt_ops.send(link, command, spec, boot_timeout)
        bus = link.describe()
    doc = {"bus": bus, "command": command,
           "nodes": [{"node_id": r.node_id, "booted": r.booted} for r in results]}
    missing = [r.node_id for r in results if r.booted == [] and r.node_id != 0]

    def human() -> None:
        click.echo(f"bus: {bus}")
        for r in results:
            target = "all nodes" if r.node_id == 0 else f"node {r.node_id}"
            if r.booted is None:
                click.echo(f"{target}: NMT {command} sent")
            elif r.booted:
                click.echo(f"{target}: NMT {command} sent; boot-up from "
                           f"{', '.join(map(str, r.booted))}")
            else:
                click.echo(f"{target}: NMT {command} sent; NO boot-up heard")

    rt.emit(doc, human)
    if missing:
        err: TkError = NoResponse(f"no boot-up from node(s) {', '.join(map(str, missing))} "
                                  f"after NMT {command}", node=missing[0],
                                  hint="the node may have another ID or bitrate now; "
                                       "run `tkcli scan`")
        raise err
