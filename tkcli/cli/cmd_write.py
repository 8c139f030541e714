"""tkcli set, set-node-id, set-baud, set-impedance, mode, save, restore-defaults.

Every command validates all of its input before the first frame, supports --dry-run (the
exact SDO/NMT sequence, nothing sent) and --yes, reads back every write, and writes a
backup of each node before a persistent change.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.runtime import (
    Runtime,
    boot_timeout_option,
    bus_line,
    dry_run_option,
    json_option,
    runtime,
    yes_option,
)
from tkcli.errors import TkError

if TYPE_CHECKING:
    from tkcli.link import Link
    from tkcli.ops.backup import NodeConfig
    from tkcli.ops.configure import NodeResult


def _save_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--save", is_flag=True,
                        help="Store to EEPROM (0x1010 'save', once) after the verified "
                             "writes; a backup is written first.")(f)


def _finish(rt: Runtime, doc: dict[str, Any], human: Callable[[], None],
            error: TkError | None) -> None:
    """Print the result; on failure the one JSON document is the error, results inside."""
    if error is None:
        rt.emit(doc, human)
        return
    if not rt.json:
        human()
    error.details.setdefault("result", doc)
    raise error


def _multi(spec: list[int] | None) -> bool:
    return spec is None or len(spec) > 1


def _targets(spec: list[int] | None, text: str) -> str:
    return "all nodes" if spec is None else f"node {text}" if len(spec) == 1 else f"nodes {text}"


def _configs(rt: Runtime, link: Link, nodes: list[int]) -> dict[int, NodeConfig]:
    """The configuration of every node at once; the first node that fails ends the job."""
    from tkcli.ops.backup import read_configs

    out: dict[int, NodeConfig] = {}
    failed: list[tuple[int, TkError]] = []
    for n, cfg in read_configs(link, nodes).items():
        if isinstance(cfg, TkError):
            failed.append((n, cfg))
        else:
            out[n] = cfg
    if failed:
        if len(nodes) == 1:
            raise failed[0][1]
        from tkcli.errors import PartialFailure

        raise PartialFailure(
            "could not read the configuration of "
            + "; ".join(f"node {n}: {e.message}" for n, e in failed)
            + "; nothing was written to any node", node=failed[0][0],
            failed=[n for n, _ in failed],
            hint="all nodes must answer before a coordinated change; `tkcli scan` lists them")
    return out


def _backups(rt: Runtime, configs: Sequence[NodeConfig], reason: str) -> dict[int, str]:
    """One backup file per node (DESIGN §7), from configurations already read."""
    from tkcli.cli.backups import backup_dir
    from tkcli.ops.backup import save_backup

    paths = {}
    for cfg in configs:
        path = save_backup(rt.model, cfg, backup_dir(), reason)
        paths[cfg.node_id] = str(path)
        if not rt.json:
            click.echo(f"backup of node {cfg.node_id}: {path}", err=True)
    return paths


def _changes_human(rt: Runtime, bus: str, simulated: bool,
                   results: Sequence[NodeResult]) -> Callable[[], None]:
    from tkcli.ops.configure import text
    from tkcli.render.output import table

    model = rt.model

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        rows = []
        for r in results:
            for c in r.changes:
                after = text(model, c.param, c.read_back) if c.written else "-"
                unit = c.param.unit if c.param.unit else ""
                rows.append([r.node_id, c.param.name, text(model, c.param, c.before), "->",
                             after, unit, "verified" if c.written else "not written"])
        table(["node", "param", "before", "", "after", "unit", "status"], rows,
              rich=rt.fancy)
        from tkcli.device.nodes import format_nodes

        saved = [r.node_id for r in results if r.saved]
        unsaved = [r.node_id for r in results if r.save and not r.saved]
        ram = [r.node_id for r in results if not r.save and any(c.written for c in r.changes)]
        if saved:
            click.echo(f"saved to EEPROM (0x1010): node(s) {format_nodes(saved)}")
        if unsaved:
            click.echo(f"NOT saved to EEPROM: node(s) {format_nodes(unsaved)}")
        if ram:
            click.echo(f"not saved: node(s) {format_nodes(ram)} hold the new values in RAM "
                       "only, until the next reset or power-cycle (--save keeps them)")

    return human


def _results_doc(rt: Runtime, bus: str, simulated: bool,
                 results: Sequence[NodeResult]) -> dict[str, Any]:
    return {"bus": bus, "simulated": simulated,
            "nodes": [r.as_dict(rt.model) for r in results]}


# -- set -------------------------------------------------------------------------------------


@click.command("set", epilog="""\b
Examples:
  tkcli -i sim set 3 kp=35 kd=2
  tkcli -i sim set 3 control_mode=impedance heartbeat=500 --save
  tkcli -i sim set 3 kp=35 --dry-run

Node ID and bitrate have their own transactions: set-node-id, set-baud.""")
@click.argument("node")
@click.argument("assignments", nargs=-1, required=True, metavar="PARAM=VALUE...")
@_save_option
@dry_run_option
@yes_option
@json_option
def set_(node: str, assignments: tuple[str, ...], save: bool, dry_run: bool,
         yes: bool) -> None:
    """Write named parameters of one node; each is read back (optional --save).

    Every value is checked against the device model before the first frame.
    """
    from tkcli.device.nodes import parse_node
    from tkcli.ops import configure

    rt = runtime()
    nid = parse_node(node)
    model = rt.model
    items = configure.parse_assignments(model, assignments)
    tau = next((v for p, v in items if p.name == "tau_sat"), None)
    if dry_run:
        steps = [configure.plan_read(nid, p, "before") for p, _ in items]
        if tau is not None:
            steps.append(f"SDO read  node {nid} vendor_id, product_code (tau_sat must not "
                         "exceed the rated torque of the model)")
        if save:
            steps.append(configure.plan_backup(nid))
        for p, v in items:
            steps.extend(configure.plan_write(model, nid, p, v))
        if save:
            steps.append(configure.plan_save(nid))
        rt.print_plan(steps)
        return
    with rt.link() as link:
        result = configure.NodeResult(nid, save=save)
        params = [p for p, _ in items]
        ident = [model.param("vendor_id"), model.param("product_code")] if tau is not None \
            else []
        values = link.read_many([nid], params + ident)[nid]
        err = next((v for v in values if isinstance(v, TkError)), None)
        if err is not None:
            raise configure.annotate(err, "nothing was written")
        for (p, v), before in zip(items, values):
            assert not isinstance(before, TkError)
            result.changes.append(configure.Change(p, v, before))
        if tau is not None:
            vendor, product = values[len(params):]
            am = model.model_for(product if isinstance(product, int) else None) \
                if vendor == model.vendor_id else None
            configure.check_tau_sat(float(tau), am.rated_torque_nm if am else None, nid,
                                    am.name if am else None)
        if save:
            result.backup = str(_backups(rt, list(_configs(rt, link, [nid]).values()),
                                         "set --save")[nid])
        configure.write_node(link, result)
        bus, simulated = link.describe(), link.simulated
    _finish(rt, _results_doc(rt, bus, simulated, [result]),
            _changes_human(rt, bus, simulated, [result]), configure.failure([result], "set"))


# -- set-impedance ---------------------------------------------------------------------------


@click.command("set-impedance", epilog="""\b
Examples:
  tkcli -i sim set-impedance 3 --kp 35 --kd 2 --save
  tkcli -i sim set-impedance 1-6 --profile soft --yes
  tkcli -i sim set-impedance 3 --tau-sat 30 --dry-run

Ranges: kp 0-500 Nm/rad, kd 0-50 Nm·s/rad, theta_ref -pi..+pi rad, tau_sat 0 to the
rated torque of the node's model (an unknown model's own range check decides).""")
@click.argument("nodes")
@click.option("--kp", metavar="NM_PER_RAD", help="Stiffness Kp, 0-500 Nm/rad.")
@click.option("--kd", metavar="NMS_PER_RAD", help="Damping Kd, 0-50 Nm·s/rad.")
@click.option("--theta-ref", metavar="RAD", help="Reference angle, -pi to +pi rad.")
@click.option("--tau-sat", metavar="NM", help="Torque saturation, 0 to the rated torque.")
@click.option("--profile", metavar="NAME|FILE",
              help="A gain profile: soft, default, stiff, or a tkcli-gains YAML file; "
                   "options given beside it win.")
@_save_option
@dry_run_option
@yes_option
@json_option
def set_impedance(nodes: str, kp: str | None, kd: str | None, theta_ref: str | None,
                  tau_sat: str | None, profile: str | None, save: bool, dry_run: bool,
                  yes: bool) -> None:
    """Tune the impedance gains: validate, write, read back, show before -> after."""
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import configure, impedance
    from tkcli.ops import nodes as node_ops

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    prof_values: dict[str, float] | None = None
    prof_name = None
    if profile is not None:
        from tkcli.ops.profiles import load_gain_profile

        prof = load_gain_profile(profile, model)
        prof_values, prof_name = dict(prof.values), prof.name
    values = impedance.parse_gains(model, {"kp": kp, "kd": kd, "theta_ref": theta_ref,
                                           "tau_sat": tau_sat}, prof_values)
    if dry_run:
        steps: list[str] = []
        if spec is None:
            steps.append("SDO probe nodes 1-127 (0x1000) to find every node ('all')")
            steps.append("on each node N found: read vendor_id, product_code, statusword and "
                         "the gains (before), " + ("back up, " if save else "")
                         + ", ".join(f"write {k}={v:g} and read it back"
                                     for k, v in values.items())
                         + (", then 0x1010:1 'save'" if save else ""))
        for n in spec or []:
            steps.append(f"SDO read  node {n} vendor_id, product_code, statusword, kp, kd, "
                         "theta_ref, tau_sat (before; tau_sat against the rated torque)")
            if save:
                steps.append(configure.plan_backup(n))
            for k, v in values.items():
                steps.extend(configure.plan_write(model, n, model.param(k), v))
            if save:
                steps.append(configure.plan_save(n))
        rt.print_plan(steps)
        return
    if _multi(spec):
        rt.confirm(f"set {', '.join(values)} on {_targets(spec, nodes)}?", yes)
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        found = impedance.read_targets(link, ids)
        bad = {n: t for n, t in found.items() if isinstance(t, TkError)}
        if bad:
            n, e = next(iter(bad.items()))
            assert isinstance(e, TkError)
            if len(ids) == 1:
                raise configure.annotate(e, "nothing was written")
            from tkcli.errors import PartialFailure

            raise PartialFailure("could not read "
                                 + "; ".join(f"node {k}: {v.message}" for k, v in bad.items()
                                             if isinstance(v, TkError))
                                 + "; nothing was written to any node", node=n,
                                 failed=sorted(bad))
        targets = [t for t in found.values() if isinstance(t, impedance.Target)]
        impedance.check_targets(targets, values)
        live = [t.node_id for t in targets if t.enabled]
        if live and not rt.json:
            click.echo(f"warning: the drive of node(s) {', '.join(map(str, live))} is enabled: "
                       "the new gains act at once", err=True)
        backups: dict[int, str] = {}
        if save:
            backups = _backups(rt, list(_configs(rt, link, ids).values()),
                               "set-impedance --save")
        results = impedance.apply(link, targets, values, save)
        for r in results:
            r.backup = backups.get(r.node_id)
        bus, simulated = link.describe(), link.simulated
    doc = _results_doc(rt, bus, simulated, results)
    doc["profile"] = prof_name
    _finish(rt, doc, _changes_human(rt, bus, simulated, results),
            configure.failure(results, "set-impedance"))


# -- mode ------------------------------------------------------------------------------------


@click.command("mode", epilog="""\b
Examples:
  tkcli -i sim mode 3                 # read
  tkcli -i sim mode 3 impedance       # set (read back)
  tkcli -i sim mode all position --yes""")
@click.argument("nodes")
@click.argument("mode_name", metavar="[position|velocity|torque|impedance]", required=False)
@_save_option
@dry_run_option
@yes_option
@json_option
def mode(nodes: str, mode_name: str | None, save: bool, dry_run: bool, yes: bool) -> None:
    """Read or set the control mode (0x2020) of NODES."""
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import configure
    from tkcli.ops import nodes as node_ops

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    p = model.param("control_mode")
    value = None if mode_name is None else _parse_mode(rt, mode_name)
    if dry_run:
        steps: list[str] = []
        if spec is None:
            steps.append("SDO probe nodes 1-127 (0x1000) to find every node ('all')")
            steps.append("on each node N: read 0x2020" + ("" if value is None else
                         f" (before), write 0x2020 = {value!r}, read it back"
                         + (", back up and 0x1010:1 'save'" if save else "")))
        for n in spec or []:
            if value is None:
                steps.append(configure.plan_read(n, p))
                continue
            steps.append(configure.plan_read(n, p, "before"))
            if save:
                steps.append(configure.plan_backup(n))
            steps.extend(configure.plan_write(model, n, p, value))
            if save:
                steps.append(configure.plan_save(n))
        rt.print_plan(steps)
        return
    if value is not None and _multi(spec):
        rt.confirm(f"set the control mode of {_targets(spec, nodes)} to "
                   f"{model.display(p, value)}?", yes)
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        before = link.read_many(ids, [p])
        bus, simulated = link.describe(), link.simulated
        if value is None:
            _mode_report(rt, bus, simulated, ids, before)
            return
        bad = {n: v[0] for n, v in before.items() if isinstance(v[0], TkError)}
        if bad:
            from tkcli.errors import PartialFailure

            n, e = next(iter(bad.items()))
            assert isinstance(e, TkError)
            if len(ids) == 1:
                raise configure.annotate(e, "nothing was written")
            raise PartialFailure("could not read " + "; ".join(
                f"node {k}: {v.message}" for k, v in bad.items() if isinstance(v, TkError))
                + "; nothing was written to any node", node=n, failed=sorted(bad))
        jobs = []
        for n in ids:
            r = configure.NodeResult(n, save=save)
            b = before[n][0]
            assert not isinstance(b, TkError)
            r.changes.append(configure.Change(p, value, b))
            jobs.append(r)
        backups: dict[int, str] = {}
        if save:
            backups = _backups(rt, list(_configs(rt, link, ids).values()), "mode --save")
        results = configure.parallel(jobs, lambda r: configure.write_node(link, r))
        for r in results:
            r.backup = backups.get(r.node_id)
    _finish(rt, _results_doc(rt, bus, simulated, results),
            _changes_human(rt, bus, simulated, results), configure.failure(results, "mode"))


def _parse_mode(rt: Runtime, text: str) -> int:
    from tkcli.errors import UsageError

    model = rt.model
    t = text.strip().lower()
    if t in model.modes:
        return model.modes[t]
    if t.isdigit() and int(t) in model.mode_names:
        return int(t)
    allowed = ", ".join(f"{k} ({v})" for k, v in model.modes.items())
    raise UsageError(f"unknown control mode {text!r}; allowed: {allowed}")


def _mode_report(rt: Runtime, bus: str, simulated: bool, ids: list[int],
                 values: dict[int, list[Any]]) -> None:
    from tkcli.errors import NoResponse, PartialFailure
    from tkcli.render.output import table

    model = rt.model
    rows, docs, errors = [], [], []
    for n in ids:
        v = values[n][0]
        if isinstance(v, TkError):
            errors.append(v)
            rows.append([n, f"({v.kind.replace('_', ' ')})", ""])
            docs.append({"node_id": n, "error": v.as_dict()})
        else:
            rows.append([n, model.display(model.param("control_mode"), v), v])
            docs.append({"node_id": n, "control_mode": v,
                         "control_mode_name": model.mode_names.get(int(v), "unknown")})
    doc = {"bus": bus, "simulated": simulated, "nodes": docs}

    def human() -> None:
        if len(ids) == 1 and not errors:
            click.echo(rows[0][1])
            return
        click.echo(bus_line(bus, simulated))
        table(["node", "mode", "0x2020"], rows, rich=rt.fancy)

    err: TkError | None = None
    if errors and len(errors) == len(ids):
        err = errors[0] if len(ids) == 1 else NoResponse(
            "no node answered the read of 0x2020: " + errors[0].message, node=ids[0])
    elif errors:
        err = PartialFailure(f"{len(errors)} of {len(ids)} nodes could not be read: "
                             + "; ".join(e.message for e in errors))
    _finish(rt, doc, human, err)


# -- save ------------------------------------------------------------------------------------


@click.command("save", epilog="""\b
Examples:
  tkcli -i sim save 3
  tkcli -i sim save all --yes""")
@click.argument("nodes")
@dry_run_option
@yes_option
@json_option
def save(nodes: str, dry_run: bool, yes: bool) -> None:
    """Store the present configuration of NODES to EEPROM (0x1010 'save', once).

    A backup of each node's configuration is written first.
    """
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import configure
    from tkcli.ops import nodes as node_ops

    rt = runtime()
    spec = parse_nodes(nodes)
    if dry_run:
        rt.print_plan(_per_node_plan(spec, [
            (configure.plan_backup, "SDO read  node N configuration (backup file)"),
            (configure.plan_save, "SDO write node N 0x1010:1 = 'save' (once)")]))
        return
    if _multi(spec):
        rt.confirm(f"save the configuration of {_targets(spec, nodes)} to EEPROM?", yes)
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        configs = _configs(rt, link, ids)
        backups = _backups(rt, [configs[n] for n in ids], "save")
        jobs = [configure.NodeResult(n, save=True, backup=backups[n]) for n in ids]
        results = configure.parallel(jobs, lambda r: configure.write_node(link, r))
        bus, simulated = link.describe(), link.simulated
    doc = _results_doc(rt, bus, simulated, results)

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        for r in results:
            click.echo(f"node {r.node_id}: " + ("saved to EEPROM (0x1010)" if r.saved else
                                                f"NOT saved: {r.error.message if r.error else ''}"))

    _finish(rt, doc, human, configure.failure(results, "save"))


def _per_node_plan(spec: list[int] | None, makers: list[tuple[Callable[[int], str], str]],
                   probe: bool = True) -> list[str]:
    """Dry-run steps, each maker over every node in turn; ``all`` is shown as node N."""
    steps = ["SDO probe nodes 1-127 (0x1000) to find every node ('all')"] \
        if spec is None and probe else []
    for make, generic in makers:
        steps += [make(n) for n in spec] if spec is not None else [generic]
    return steps


# -- restore-defaults ------------------------------------------------------------------------


@click.command("restore-defaults", epilog="""\b
Examples:
  tkcli -i sim restore-defaults 3 --yes
  tkcli -i sim restore-defaults 3 --dry-run

Node ID and bitrate are kept. The backup written first restores the old values:
  tkcli -i sim apply BACKUP.yaml --save""")
@click.argument("nodes")
@boot_timeout_option
@dry_run_option
@yes_option
@json_option
def restore_defaults(nodes: str, boot_timeout: float, dry_run: bool, yes: bool) -> None:
    """Restore factory defaults (0x1011 'load'), reset, report the values now in force."""
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import configure
    from tkcli.ops import nodes as node_ops

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    if dry_run:
        report = ", ".join(configure.RESTORED_PARAMS) + " (report the values now in force)"
        steps = _per_node_plan(spec, [
            (configure.plan_backup, "SDO read  node N configuration (backup file)"),
            (configure.plan_load, "SDO write node N 0x1011:1 = 'load' (once)")])
        steps.append("listen for the boot-up frames")
        steps += _per_node_plan(spec, [
            (configure.plan_reset, "NMT reset node N"),
            (lambda n: f"SDO read  node {n} {report}", f"SDO read  node N {report}")],
            probe=False)
        rt.print_plan(steps)
        return
    rt.confirm(f"restore the factory defaults of {_targets(spec, nodes)} (gains, mode, "
               "heartbeat; the node is reset)?", yes)
    with rt.link() as link:
        ids = node_ops.resolve(link, spec, tk_only=True)
        configs = _configs(rt, link, ids)
        backups = _backups(rt, [configs[n] for n in ids], "restore-defaults")
        results = configure.restore_defaults(link, ids, boot_timeout)
        for r in results:
            r.backup = backups[r.node_id]
        bus, simulated = link.describe(), link.simulated
    docs = []
    for r in results:
        d: dict[str, Any] = {"node_id": r.node_id, "loaded": r.loaded, "boot_up_heard": r.booted,
                             "values": {k: configure.tidy(v) for k, v in r.values.items()},
                             "backup": r.backup}
        if r.error is not None:
            d["error"] = r.error.as_dict()
        docs.append(d)
    doc = {"bus": bus, "simulated": simulated, "nodes": docs}

    def human() -> None:
        from tkcli.render.output import table

        click.echo(bus_line(bus, simulated))
        rows = []
        for r in results:
            if r.error is not None:
                click.echo(f"node {r.node_id}: FAILED: {r.error.message}")
                continue
            click.echo(f"node {r.node_id}: defaults restored and in force after the reset"
                       + ("" if r.booted else " (no boot-up heard, but it answers)"))
            for k, v in r.values.items():
                p = model.param(k)
                rows.append([r.node_id, k, configure.text(model, p, v), p.unit])
        if rows:
            table(["node", "param", "value", "unit"], rows, rich=rt.fancy)

    err = None
    failed = [r for r in results if r.error is not None]
    if failed:
        from tkcli.errors import PartialFailure

        first = failed[0].error
        assert first is not None
        err = first if len(results) == 1 else PartialFailure(
            "restore-defaults failed on " + "; ".join(
                f"node {r.node_id}: {r.error.message}" for r in failed if r.error),
            node=failed[0].node_id, failed=[r.node_id for r in failed])
    _finish(rt, doc, human, err)


# -- set-node-id -----------------------------------------------------------------------------


@click.command("set-node-id", epilog="""\b
Examples:
  tkcli -i sim set-node-id 1 9 --yes
  tkcli -i sim set-node-id 1 9 --dry-run

The transaction: check NEW_ID is free, back up, write 0x2001, read back, save (0x1010),
reset the node, wait for its boot-up on NEW_ID, verify serial and 0x2001 there. If it
does not reappear, tkcli searches IDs 1-127 for its serial and says where it is.""")
@click.argument("node")
@click.argument("new_id")
@boot_timeout_option
@dry_run_option
@yes_option
@json_option
def set_node_id(node: str, new_id: str, boot_timeout: float, dry_run: bool,
                yes: bool) -> None:
    """Change a node's ID (1-63), verified on the new ID."""
    from tkcli.device.nodes import parse_node
    from tkcli.errors import UsageError
    from tkcli.ops import node_id as ops

    rt = runtime()
    old = parse_node(node)
    new = ops.check_new_id(new_id)
    if new == old:
        raise UsageError(f"node {old} already has ID {new}; nothing to do")
    if dry_run:
        rt.print_plan(ops.plan(rt.model, old, new))
        return
    rt.confirm(f"change node {old} to node ID {new}?", yes)
    with rt.link() as link:
        ident = ops.prepare(link, old, new)
        from tkcli.cli.backups import backup

        path = backup(rt, link, old, f"set-node-id {old} -> {new}")
        result = ops.change(link, ident, new, boot_timeout)
        result.backup = str(path)
        bus, simulated = link.describe(), link.simulated
    doc = {"bus": bus, "simulated": simulated, **result.as_dict()}

    def human() -> None:
        click.echo(bus_line(bus, simulated))
        for s in result.steps:
            click.echo(f"  {s}")
        click.echo(f"node {old} (serial {result.serial}) is now node {new}: verified")

    rt.emit(doc, human)


# -- set-baud --------------------------------------------------------------------------------


@click.command("set-baud", epilog="""\b
Examples:
  tkcli -i sim set-baud all 500k --yes
  tkcli -i sim -b 500k scan              # the bus at the new rate afterwards
  tkcli -i sim set-baud 3 1M --dry-run

RATE is 250k, 500k, 1M (or 250000...) or the index 0-2. All nodes are changed as one
transaction: write all, verify all, save all, reset all, reopen at the new rate, verify
all. A failure before the reset puts the old value back on every node.""")
@click.argument("nodes")
@click.argument("rate")
@boot_timeout_option
@dry_run_option
@yes_option
@json_option
def set_baud(nodes: str, rate: str, boot_timeout: float, dry_run: bool, yes: bool) -> None:
    """Change the bitrate of one node or all of them (coordinated, verified)."""
    from tkcli.device.model import format_bitrate
    from tkcli.device.nodes import parse_nodes
    from tkcli.ops import baud
    from tkcli.ops import nodes as node_ops

    rt = runtime()
    spec = parse_nodes(nodes)
    model = rt.model
    index = model.baud_index(rate)
    new_rate = model.baud_table[index]
    text = format_bitrate(new_rate)
    interface = "sim" if rt.simulated else rt.interface
    if dry_run:
        rt.print_plan(baud.plan(model, spec, index, interface, rt.channel))
        return
    rt.confirm(f"change the bitrate of {_targets(spec, nodes)} to {text}bit/s?", yes)
    with rt.link() as link:
        ids = node_ops.resolve(link, spec)
        baud.check_all_tk(link, ids)
        configs = _configs(rt, link, ids)
        if all(configs[n].baud == index for n in ids) and link.bitrate == new_rate:
            bus, simulated = link.describe(), link.simulated
            rt.emit({"bus": bus, "simulated": simulated, "changed": False, "bitrate": new_rate,
                     "nodes": [{"node_id": n} for n in ids]},
                    lambda: click.echo(f"{bus_line(bus, simulated)}\n"
                                       f"every node is already at {text}bit/s; nothing to do"))
            return
        _backups(rt, [configs[n] for n in ids], f"set-baud {text}")
        result = baud.change(link, [configs[n] for n in ids], index, boot_timeout,
                             rt.progress)
        bus, simulated = link.describe(), link.simulated
    doc = {"bus": bus, "simulated": simulated, **result.as_dict(model)}
    done = result.error is None or (result.reopened and any(n.verified for n in result.nodes))
    rate_hint = None
    if done or result.os_commands:
        rate_hint = f"from now on use -b {text} (or TKCLI_BITRATE={text})"
        if spec is not None:
            from tkcli.device.nodes import format_nodes

            rate_hint = (f"node(s) {format_nodes(ids)} now talk at {text}bit/s: reach them "
                         f"with -b {text} (or TKCLI_BITRATE={text}); nodes not named keep "
                         "their bitrate")
    doc["use_bitrate"] = text if rate_hint else None

    def human() -> None:
        from tkcli.render.output import table

        click.echo(bus_line(bus, simulated))
        rows = [[n.node_id, n.serial, format_bitrate(model.baud_table.get(n.old_index)),
                 n.state_text(model, new_rate)] for n in result.nodes]
        table(["node", "serial", "was", "now"], rows, rich=rt.fancy)
        if result.os_commands:
            click.echo("the nodes were reset to the new rate; now set the interface to it:")
            for c in result.os_commands:
                click.echo(f"  sudo {c}")
            click.echo(f"then check: tkcli -i {rt.interface} -c {rt.channel or 'can0'} scan")
        if spec is None:
            click.echo(f"'all' was the {len(result.nodes)} node(s) that answered; a node that "
                       "was silent keeps its bitrate", err=True)
        if rate_hint:
            click.echo(rate_hint, err=True)

    _finish(rt, doc, human, result.error)
