"""tkcli dump, diff, apply: configuration as files (DESIGN §5, §9)."""

from __future__ import annotations

import datetime
from pathlib import Path
from typing import Any

import click

from tkcli.cli.runtime import Runtime, bus_line, json_option, runtime, yes_option
from tkcli.device.nodes import format_nodes
from tkcli.errors import (
    Interrupted,
    Mismatch,
    PartialFailure,
    TkError,
    UsageError,
)

# -- dump ------------------------------------------------------------------------------------


@click.command(epilog="""\b
Examples:
  tkcli -i sim dump all -o bus.yaml     # the whole bus, to a file (written atomically)
  tkcli -i sim dump 3                   # one node, YAML on stdout
  tkcli -i sim dump 1-6 --json

The file is a bus file (format: tkcli-bus): per node its serial (a pin: apply skips
a node with another serial), baud, mode, heartbeat and impedance gains. `tkcli diff
FILE` compares it with the bus; `tkcli apply FILE` brings a bus to it.""")
@click.argument("nodes")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              metavar="FILE", help="Write the bus file here (atomically) instead of stdout.")
@json_option
def dump(nodes: str, output: Path | None) -> None:
    """Write a bus file of NODES from the live devices.

    NODES is 3, 1-6, 1,3,5-7 or all (every TK actuator a scan finds).
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import nodes as node_ops
    from tkcli.ops.apply import tidy_config
    from tkcli.ops.backup import NodeConfig, bus_document, read_configs
    from tkcli.ops.profiles import to_yaml

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        configs = read_configs(link, ids)
        bus, simulated = link.describe(), link.simulated
    good = [tidy_config(c) for c in configs.values() if isinstance(c, NodeConfig)]
    failed = {n: c for n, c in configs.items() if isinstance(c, TkError)}
    if not good:
        raise next(iter(failed.values()))
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    comment = f"tkcli dump of node(s) {format_nodes([c.node_id for c in good])} on {bus}, {now}"
    doc = bus_document(model, good, comment)
    text = to_yaml(doc)
    if output is not None:
        from tkcli.files import write_atomic

        try:
            write_atomic(output, text)
        except OSError as exc:
            raise UsageError(f"cannot write {output}: {exc}") from None
    out = {"bus": bus, "simulated": simulated, "file": str(output) if output else None,
           "nodes": [c.node_id for c in good], "failed": sorted(failed), "document": doc}

    def human() -> None:
        if output is None:
            click.echo(text, nl=False)
            return
        click.echo(bus_line(bus, simulated))
        click.echo(f"wrote {output}: {len(good)} node(s) "
                   f"({format_nodes([c.node_id for c in good])})")

    rt.emit(out, human)
    if failed:
        raise PartialFailure(
            "node(s) " + ", ".join(f"{n} ({e.message})" for n, e in failed.items())
            + " could not be read and are not in the file", failed=sorted(failed))


# -- shared: load first, then the bus --------------------------------------------------------


def _load(rt: Runtime, file: str, nodes_opt: str | None) -> tuple[Any, list[int] | None]:
    """The file, validated whole, and the --nodes selection; all before the first frame."""
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops.profiles import GainProfile, load_file

    source = load_file(file, rt.model)
    ids = parse_nodes(nodes_opt) if nodes_opt else None
    if isinstance(source, GainProfile) and not nodes_opt:
        raise UsageError(f"{source.source} is a gain profile ({source.name}): name the nodes "
                         "with --nodes, e.g. --nodes 1-6 or --nodes all")
    return source, ids


def _resolve(link: Any, source: Any, ids: list[int] | None) -> list[int] | None:
    from tkcli.ops import nodes as node_ops
    from tkcli.ops.profiles import GainProfile

    if isinstance(source, GainProfile) and ids is None:
        return node_ops.resolve(link, None, tk_only=True)
    return ids


def _value_doc(model: Any, name: str, value: Any) -> Any:
    from tkcli.ops.profiles import real32

    if isinstance(value, float):
        return real32(value)
    return value


# -- diff ------------------------------------------------------------------------------------


@click.command(epilog="""\b
Examples:
  tkcli -i sim diff bus.yaml            # exit 0: the bus matches; 9: differences
  tkcli -i sim diff bus.yaml --nodes 3
  tkcli -i sim diff soft --nodes 1-6    # a gain profile against nodes 1-6

REAL32 values (gains) are equal within float32 precision (relative 1e-6).
Exit 9 names each node, parameter, device value and file value; a node that does
not answer or has another serial than its pin is a difference too.""")
@click.argument("file")
@click.option("--nodes", "nodes_opt", metavar="NODES",
              help="Compare only these nodes of the file (needed for a gain profile).")
@json_option
def diff(file: str, nodes_opt: str | None) -> None:
    """Compare a bus file (or gain profile) with the devices: exit 9 on any difference."""
    from tkcli.ops.apply import all_silent, differences, file_key, read_nodes, show, targets

    rt = runtime()
    model = rt.model
    source, ids = _load(rt, file, nodes_opt)
    with rt.link() as link:
        ids = _resolve(link, source, ids)
        specs = targets(source, ids)
        plans = read_nodes(link, specs, source.source)
        bus, simulated = link.describe(), link.simulated
    silent = all_silent(plans)
    if silent is not None:
        raise silent
    diffs = differences(model, plans)
    by_node: dict[int, list[Any]] = {}
    for d in diffs:
        by_node.setdefault(d.node_id, []).append(d)
    doc = {
        "bus": bus, "simulated": simulated, "file": source.source,
        "equal": not diffs, "differences": len(diffs),
        "nodes": [{
            "node_id": p.node_id, "serial": p.serial, "equal": p.node_id not in by_node,
            "differences": [{"param": file_key(d.param), "device": _value_doc(model, d.param,
                                                                              d.device),
                             "file": _value_doc(model, d.param, d.file),
                             "device_display": show(model, d.param, d.device),
                             "file_display": show(model, d.param, d.file),
                             "note": d.note or None}
                            for d in by_node.get(p.node_id, [])],
        } for p in plans],
    }

    def line(d: Any) -> str:
        if d.param == "node":
            return f"node {d.node_id}: {d.note}"
        if d.param == "serial" and d.note:
            return f"node {d.node_id}: serial: device {d.device}, file {d.file} ({d.note})"
        return (f"node {d.node_id}: {file_key(d.param)}: device "
                f"{show(model, d.param, d.device)}, file {show(model, d.param, d.file)}")

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        click.echo(f"compared with {source.source}: node(s) "
                   f"{format_nodes([p.node_id for p in plans])}")
        for d in diffs:
            click.echo(line(d))
        if not diffs:
            click.echo("no differences")
        else:
            click.echo(f"{len(diffs)} difference(s) on node(s) {format_nodes(sorted(by_node))}")

    rt.emit(doc, human)
    if diffs:
        raise Mismatch(f"{len(diffs)} difference(s) from {source.source}: "
                       + "; ".join(line(d) for d in diffs[:5])
                       + ("; ..." if len(diffs) > 5 else ""),
                       node=diffs[0].node_id, differences=len(diffs))


# -- apply -----------------------------------------------------------------------------------


@click.command(epilog="""\b
Examples:
  tkcli -i sim apply bus.yaml --dry-run        # the plan; reads only, writes nothing
  tkcli -i sim apply bus.yaml --yes --save     # write differences, verify, save
  tkcli -i sim apply soft --nodes 1-6 --yes    # a built-in gain profile
  tkcli -i sim apply ~/.local/state/tkcli/backups/FILE.yaml --save   # restore a backup

\b
First the plan (per node: parameter, current -> target), then only the differences
are written, each read back; with --save each node is backed up, then saved once.
Nodes are done in parallel. A node pinned to another serial is skipped. apply never
changes a bitrate: if a node's baud differs from the file it stops before writing
anything and points at `tkcli set-baud`. Several nodes need --yes off a terminal.
Exit 7 when some nodes failed or were skipped (each listed with the state it was
left in).""")
@click.argument("file")
@click.option("--nodes", "nodes_opt", metavar="NODES",
              help="Apply only to these nodes of the file; for a gain profile, the nodes "
                   "to apply it to (required).")
@click.option("-n", "--dry-run", is_flag=True,
              help="Read the nodes, print the plan and the exact SDO sequence; write nothing.")
@click.option("--save", is_flag=True, help="Back up, then store each node to EEPROM once.")
@yes_option
@json_option
def apply(file: str, nodes_opt: str | None, dry_run: bool, save: bool, yes: bool) -> None:
    """Bring the devices to a bus file or gain profile: plan, write, verify, save."""
    from tkcli.cli.backups import backup_dir
    from tkcli.ops.apply import baud_refusal, dry_run_steps, execute, make_plan
    from tkcli.ops.profiles import GainProfile

    rt = runtime()
    model = rt.model
    source, ids = _load(rt, file, nodes_opt)
    count = (len(ids) if ids is not None else len(source.nodes)
             if not isinstance(source, GainProfile) else 2)
    question = f"apply {source.source} to {count} nodes" + (" and save" if save else "") + "?"
    if count > 1 and not dry_run and not rt.interactive:
        rt.confirm(question, yes)  # off a terminal: --yes, or exit 2 before the first frame
    with rt.link() as link:
        ids = _resolve(link, source, ids)
        plan = make_plan(link, source, ids, save)
        bus, simulated = link.describe(), link.simulated
        if not rt.json:
            click.echo(bus_line(bus, simulated))
            _print_plan(model, plan)
        if dry_run:
            steps = dry_run_steps(model, plan)
            doc = _apply_doc(model, bus, simulated, plan, None, dry_run=True)
            doc["steps"] = steps

            def human() -> None:
                click.echo("dry run: nothing is written. The sequence would be:")
                for i, s in enumerate(steps, 1):
                    click.echo(f"  {i}. {s}")
                if not steps:
                    click.echo("  (nothing to write)")

            rt.emit(doc, human)
            if plan.blocked:
                raise baud_refusal(model, plan)
            return
        if plan.blocked:
            raise baud_refusal(model, plan)
        if len(plan.nodes) > 1 and rt.interactive:
            rt.confirm(question, yes)
        results, interrupted = execute(
            link, plan, backup_dir=backup_dir() if save else None,
            reason=f"apply {Path(source.source).name}",
            on_done=lambda r: rt.progress(f"node {r.node_id}: {r.status}"))
    doc = _apply_doc(model, bus, simulated, plan, results, dry_run=False)

    def report() -> None:
        for r in results:
            click.echo(_result_line(model, r))
        applied = [r.node_id for r in results if r.status in ("applied", "unchanged")]
        click.echo(f"done: {len(applied)} of {len(results)} node(s) hold {source.source}"
                   + (" (saved)" if save and applied else ""))

    rt.emit(doc, report)
    if not rt.json:
        for r in results:
            if r.backup is not None:
                click.echo(f"backup of node {r.node_id}: {r.backup}", err=True)
    _raise_outcome(results, interrupted)


def _print_plan(model: Any, plan: Any) -> None:
    from tkcli.ops.apply import file_key, show

    what = "write, verify, then save each node once" if plan.save else "write and verify"
    click.echo(f"plan for {plan.source} ({what}):")
    for p in plan.nodes:
        head = f"  node {p.node_id}" + (f" (serial {p.serial})" if p.serial is not None else "")
        if p.error is not None:
            click.echo(f"{head}: cannot read it: {p.error.message}")
            continue
        if p.skip is not None:
            click.echo(f"{head}: SKIP: {p.skip}")
            continue
        if not p.changes:
            click.echo(f"{head}: no changes" + ("; will save" if plan.save else ""))
            continue
        if p.enabled:
            head += " [drive ENABLED: the changes act on the joint at once]"
        parts = []
        for c in p.changes:
            note = "  REFUSED: use `tkcli set-baud`" if c.param == "baud" else ""
            parts.append(f"{file_key(c.param)} {show(model, c.param, c.current)} -> "
                         f"{show(model, c.param, c.target)}{note}")
        click.echo(f"{head}: " + ", ".join(parts))


def _result_line(model: Any, r: Any) -> str:
    from tkcli.ops.apply import file_key, show

    changes = ", ".join(f"{file_key(c.param)} {show(model, c.param, c.current)} -> "
                        f"{show(model, c.param, c.target)}" for c in r.changes if c.verified)
    if r.status == "skipped":
        return f"node {r.node_id}: SKIPPED: {r.skip}"
    if r.status == "unchanged":
        return f"node {r.node_id}: unchanged" + ("; saved" if r.saved else "")
    if r.status == "applied":
        return (f"node {r.node_id}: applied {changes} (verified)"
                + ("; saved" if r.saved else ""))
    what = "FAILED" if r.status == "failed" else "INTERRUPTED"
    err = f": {r.error.message}" if r.error is not None else ""
    return f"node {r.node_id}: {what}{err}; left: {r.left_in()}"


def _apply_doc(model: Any, bus: str, simulated: bool, plan: Any, results: Any, *,
               dry_run: bool) -> dict[str, Any]:
    from tkcli.ops.apply import file_key, show

    by_id = {r.node_id: r for r in results} if results is not None else {}
    nodes = []
    for p in plan.nodes:
        r = by_id.get(p.node_id)
        changes = r.changes if r is not None and r.changes else p.changes
        entry: dict[str, Any] = {
            "node_id": p.node_id, "serial": p.serial, "drive_state": p.drive_state,
            "changes": [{"param": file_key(c.param),
                         "current": _value_doc(model, c.param, c.current),
                         "target": _value_doc(model, c.param, c.target),
                         "current_display": show(model, c.param, c.current),
                         "target_display": show(model, c.param, c.target),
                         "written": c.written, "verified": c.verified} for c in changes],
            "unchanged": [file_key(n) for n in p.equal],
            "skip": p.skip,
            "error": p.error.as_dict() if p.error is not None else None,
        }
        if r is not None:
            entry.update(status=r.status, saved=r.saved,
                         backup=str(r.backup) if r.backup else None,
                         error=r.error.as_dict() if r.error is not None else None,
                         left_in=None if r.status in ("applied", "unchanged", "skipped")
                         else r.left_in())
        nodes.append(entry)
    return {"bus": bus, "simulated": simulated, "file": plan.source, "dry_run": dry_run,
            "save": plan.save, "nodes": nodes}


def _raise_outcome(results: Any, interrupted: bool) -> None:
    failed = [r for r in results if r.status in ("failed", "interrupted")]
    skipped = [r for r in results if r.status == "skipped"]
    ok = [r for r in results if r.status in ("applied", "unchanged")]
    listing = "; ".join(
        [f"node {r.node_id} {r.status}"
         + (f" ({r.error.message})" if r.error is not None else "")
         + f", left: {r.left_in()}" for r in failed]
        + [f"node {r.node_id} skipped ({r.skip})" for r in skipped])
    if interrupted:
        raise Interrupted(f"interrupted; {listing or 'every node finished'}")
    if not failed and not skipped:
        return
    if ok:
        raise PartialFailure(f"{len(ok)} of {len(results)} node(s) applied; {listing}",
                             failed=[r.node_id for r in failed],
                             skipped=[r.node_id for r in skipped])
    if len(results) == 1 and failed and failed[0].error is not None:
        err = failed[0].error
        err.message = f"{err.message}; node {failed[0].node_id} left: {failed[0].left_in()}"
        raise err
    if failed:
        raise PartialFailure(f"no node applied: {listing}",
                             failed=[r.node_id for r in failed],
                             skipped=[r.node_id for r in skipped])
    raise Mismatch(f"no node applied: {listing}", skipped=[r.node_id for r in skipped],
                   hint="the file's serial pins name other actuators; check the wiring, or "
                        "remove the serial lines to apply by node ID")
